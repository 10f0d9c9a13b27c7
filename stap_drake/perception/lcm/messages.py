"""The perception bus's messages: camera images and timestamped estimates.

**Images** are Drake's ``lcmt_image_array`` (what ``hardware_sim`` and
``RgbdSensor`` pipelines publish), written by ``ImageToLcmImageArrayT`` and
read by ``LcmImageArrayToImages``: one colour image (and, for the spatial
task, one 32-bit depth image), zlib-compressed. Two clocks are stamped:

- ``header.utime`` of the array: the **wall clock** (``CLOCK_REALTIME``,
  microseconds) when the frame was captured, for the latency figures.
- ``header.utime`` of each image: the **scene time**, the frame's capture
  time in the planner's clock (Drake's convention for simulated sensors; the
  simulated world takes it from the planner's commands). The filters run on
  it, the planner measures each estimate's age from it, and for the spatial
  task the target's (unmeasured) attitude is the script's at that time. A
  real camera must stamp frames in the controller's time base.

**Estimates** are Drake's ``lcmt_robot_state`` used as a record of named
scalars (``joint_name[i]`` = ``joint_position[i]``, single precision: 0.1 um
at 1 m). ``utime`` is the scene time of the frame they come from (exact, in
microseconds: the planner measures the estimate's age from it). Per item
(``target``, then each obstacle by its scenario name):

| name | meaning |
|---|---|
| ``ITEM.seen`` | 1: detected in this frame; 0: missed (held or coasting) |
| ``ITEM.age_s`` | time since it was last detected, at capture (s); 1e6 never seen |
| ``ITEM.x``, ``.y``, ``.z`` | position at capture (m); planar target: ``.x``, ``.y``, ``.phi`` |
| ``ITEM.vx``, ``.vy``, ``.vz`` | filtered velocity (m/s); planar target ``.vphi`` (rad/s) |
| ``ITEM.sigma_m`` | the filter's 1-sigma position uncertainty (m) |
| ``OBSTACLE.radius_m`` | bounding radius, grown while the obstacle is missed (m) |

plus ``frame`` (frames processed), ``pipeline_s`` (wall clock from capture to
publication) and ``publish_wall_mod_s`` (the wall clock at publication modulo
1000 s; the planner adds the transit to ``pipeline_s``). Named entries make a
mismatched pair of processes fail loudly (a missing name is refused) rather
than read the wrong numbers, and any LCM tool (``lcm-spy``, ``drake-lcm-spy``)
decodes them without a custom type.
"""

from __future__ import annotations

import math

import numpy as np
from drake import lcmt_robot_state

#: Age reported for an item that was never detected (s).
NEVER_SEEN_AGE_S = 1.0e6
#: ``publish_wall_mod_s`` is the wall clock modulo this (s): ``joint_position``
#: is single precision, exact to ~0.1 ms below 1000 s.
WALL_MODULUS_S = 1000.0


def target_axes(spatial: bool) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Position and velocity coordinate names of the target."""
    if spatial:
        return ("x", "y", "z"), ("vx", "vy", "vz")
    return ("x", "y", "phi"), ("vx", "vy", "vphi")


OBSTACLE_AXES = (("x", "y", "z"), ("vx", "vy", "vz"))


def encode_estimate(utime: int, values: dict) -> bytes:
    """An ``lcmt_robot_state`` record of named scalars, encoded."""
    msg = lcmt_robot_state()
    msg.utime = int(utime)
    msg.num_joints = len(values)
    msg.joint_name = list(values)
    msg.joint_position = [float(v) for v in values.values()]
    return msg.encode()


def decode_estimate(data: bytes) -> tuple[int, dict]:
    """``(utime, {name: value})`` of an encoded estimate.

    Raises:
        ValueError: the bytes are not an ``lcmt_robot_state`` or hold a
            non-finite value.
    """
    try:
        msg = lcmt_robot_state.decode(data)
    except Exception as e:  # noqa: BLE001 (any malformed message)
        raise ValueError(f"not an lcmt_robot_state: {e}") from e
    values = dict(zip(msg.joint_name, msg.joint_position, strict=True))
    bad = [k for k, v in values.items() if not math.isfinite(v)]
    if bad:
        raise ValueError(f"non-finite value for {bad[0]!r}")
    return int(msg.utime), values


def estimate_values(
    estimates: dict, st, obstacle_names, *, spatial: bool, frame_t: float, meas_std: float = 0.0
):
    """The named scalars of one frame's estimates.

    Args:
        estimates: :meth:`VisionTracker.estimates` at the frame's capture time.
        st: the tracker's state after the frame (its filters).
        obstacle_names: the scenario's obstacle names, in order.
        spatial: whether the task is spatial.
        frame_t: the frame's scene time (s).
        meas_std: the detector's noise (m), the uncertainty reported by a
            filter without a covariance (the Gaussian smoother).
    """
    out = {"frame": float(st.frames), "scene_time_s": float(frame_t)}
    status = estimates["status"]
    pos_names, vel_names = target_axes(spatial)
    pose, vel = estimates["pose"], estimates["velocity"]
    target_seen = st.target.t is not None
    age = float(status[1]) if target_seen else NEVER_SEEN_AGE_S
    out["target.seen"] = float(target_seen and age < 1e-9)
    out["target.age_s"] = age
    for i, (pn, vn) in enumerate(zip(pos_names, vel_names, strict=True)):
        out[f"target.{pn}"] = float(pose[i])
        out[f"target.{vn}"] = float(vel[i])
    out["target.sigma_m"] = _position_std(st.target, meas_std)
    rows = np.asarray(estimates["obstacles"]).reshape(-1, 7)
    for i, name in enumerate(obstacle_names):
        f = st.obstacles[i]
        age = float(status[2 + i]) if f.t is not None else NEVER_SEEN_AGE_S
        out[f"{name}.seen"] = float(f.t is not None and age < 1e-9)
        out[f"{name}.age_s"] = age
        for k, (pn, vn) in enumerate(zip(*OBSTACLE_AXES, strict=True)):
            out[f"{name}.{pn}"] = float(rows[i, k])
            out[f"{name}.{vn}"] = float(rows[i, 3 + k])
        out[f"{name}.sigma_m"] = _position_std(f, meas_std)
        out[f"{name}.radius_m"] = float(rows[i, 6])
    return out


def _position_std(f, meas_std: float) -> float:
    """A filter's 1-sigma position uncertainty (the Kalman filter's own; else its
    measurement noise, the Gaussian smoother having no covariance)."""
    if f.t is None:
        return 0.0
    std = getattr(f, "position_std", None)
    if std is not None:
        return std()
    return float(meas_std)


def drain(lcm, limit: int = 10000) -> int:
    """Handles every message already received on ``lcm``; returns how many.

    ``DrakeLcm.HandleSubscriptions`` handles at most one message per call, so a
    loop that calls it once per frame falls behind a 200 Hz status stream.
    """
    n = 0
    while n < limit and lcm.HandleSubscriptions(0) > 0:
        n += 1
    return n
