"""The vision tracker: frames in, the planner's target and obstacle estimates out.

At each frame (an initialization event at t = 0, then a periodic event at the
frame rate) the tracker takes the rendered colour image, adds the pixel
noise, detects, and updates one filter per item. Every update leaves a
snapshot stamped with its capture time; an output at time ``t`` is computed
from the newest snapshot captured at or before ``t - latency_s`` and brought
to ``t`` by the filter (so a latency costs what a real pipeline's would).

Planar task: the target is ``(x, y, phi)``, its position from the camera and
its attitude from the object's marker (or 0, untracked). Spatial task: the
target is ``(p, rotation vector)``; the depth camera measures positions only,
so the attitude (and the angular velocity) is the scenario's scripted one at
the output time, and the measured position is the object sphere's centre
less its offset along the scripted attitude's z axis
(:func:`~stap_drake.perception.scene.object_offset`).

Missed detections hold and age the estimate (see :mod:`.filters`) and show
in ``perception_status``. Before the object is first seen the target is the
end effector's own pose (the planner holds still); an obstacle never seen is
placed far away. No output can be NaN.
"""

import copy
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer
from pydrake.systems.sensors import ImageDepth32F, ImageRgba8U

from stap_drake.kinematics import wrap_angle
from stap_drake.perception.detector import Detection, Detector
from stap_drake.perception.filters import make_filter
from stap_drake.perception.scene import object_offset
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.sources.motion import MotionFn
from stap_drake.task import make_task
from stap_drake.task.rotation import rotation_matrix

#: Where an obstacle that has never been seen is reported (far above the arm).
UNSEEN_OBSTACLE_P_W = np.array([0.0, 0.0, 10.0])
#: A partly hidden detection widens its obstacle for this many frames, its own and the
#: next two (the filters follow a measurement within a frame or two; measured on
#: iiwa_moving_vision: 3.3 mm of estimate error half a frame after the first whole
#: blob, after 16 mm while the blobs were partial). ``Camera.widen_partly_hidden``.
PARTIAL_HOLD_FRAMES = 3
#: Noise of the attitude filter: detector std (rad) and the white angular
#: acceleration's spectral density (rad^2/s^3).
ATTITUDE_MEAS_STD_RAD = 0.05
ATTITUDE_ACCEL_PSD = 1.0


@dataclass
class Snapshot:
    t_capture: float
    target: object  # filter copy
    attitude: object  # filter copy or None
    obstacles: list
    detection: Detection
    fallback_pose: np.ndarray
    measured_target: np.ndarray | None = None
    #: Per obstacle, the widening for partly hidden detections (m).
    partial_margin: list = field(default_factory=list)


@dataclass
class TrackerState:
    """Everything the tracker remembers (lives in the Context's abstract state)."""

    target: object
    attitude: object
    obstacles: list
    history: list = field(default_factory=list)
    rng: object = None
    fallback_pose: np.ndarray = field(default_factory=lambda: np.zeros(3))
    frames: int = 0
    target_detected: int = 0
    attitude_detected: int = 0
    obstacles_detected: list = field(default_factory=list)
    last_phi: float = 0.0
    #: Per obstacle, the capture time of its last partly hidden detection.
    last_partial_t: list = field(default_factory=list)


def status_size(num_obstacles: int) -> int:
    """``perception_status``: [all fresh, target age (s), obstacle ages (s)...]."""
    return 2 + num_obstacles


def detections_size(num_obstacles: int, spatial: bool = False) -> int:
    """``detections`` of one frame.

    Planar: [seen, x, y, phi] for the object, then [seen, x, y] per obstacle.
    Spatial: [seen, x, y, z] of the measured target point, then [seen, x, y, z]
    of each obstacle's centre.
    """
    return 4 + (4 if spatial else 3) * num_obstacles


class VisionTracker(LeafSystem):
    """Detector and filters on the camera's frames.

    .. pydrake_system::

        name: VisionTracker
        input_ports:
        - color_image
        - depth_image (spatial task only)
        - arm_positions
        output_ports:
        - target_pose
        - target_velocity
        - obstacles
        - perception_status
        - detections

    Args:
        camera: the ``Camera`` config.
        target: the ``TargetSpec`` (its scripted attitude, for the spatial task).
        obstacles: the ``ObstacleSpec`` list (their radii).
        detector: a :class:`Detector` for this camera.
        controller_plant: the arm alone (end-effector pose before the object is seen).
        ee_frame: the end-effector frame.
        track_attitude: whether the planar target's attitude is tracked.
    """

    def __init__(
        self,
        camera,
        target,
        obstacles,
        detector: Detector,
        controller_plant,
        *,
        ee_frame: str,
        track_attitude: bool,
    ):
        super().__init__()
        cam = camera
        self._cam = cam
        self._detector = detector
        self._spatial = detector.spatial
        self._k = detector.position_size  # measured position coordinates
        pose_size = 6 if self._spatial else 3  # target_pose and target_velocity
        self._track_attitude = track_attitude and not self._spatial
        self._script = MotionFn(target.motion)
        self._radii = np.array([o.shape.radius_m for o in obstacles], dtype=float)
        self._n = len(obstacles)
        self._frame_period = 1.0 / cam.frame_rate_hz
        # Partly hidden obstacles widened for PARTIAL_HOLD_FRAMES (by default with depth).
        widen = self._spatial if cam.widen_partly_hidden is None else cam.widen_partly_hidden
        self._partial_bounds = [
            detector.partial_error_bound(r) if widen else 0.0 for r in self._radii
        ]
        self._partial_hold_s = (PARTIAL_HOLD_FRAMES - 0.5) * self._frame_period
        self._latency = float(cam.latency_s)
        self._task = make_task(controller_plant, ee_frame)
        self._image = self.DeclareAbstractInputPort(
            "color_image", AbstractValue.Make(ImageRgba8U())
        )
        self._depth = None
        if self._spatial:
            self._depth = self.DeclareAbstractInputPort(
                "depth_image", AbstractValue.Make(ImageDepth32F())
            )
        self._q = self.DeclareVectorInputPort("arm_positions", controller_plant.num_positions())
        self._state = self.DeclareAbstractState(AbstractValue.Make(self._initial_state()))
        deps = {self.time_ticket(), self.all_state_ticket()}
        self._out = self.DeclareCacheEntry(
            description="estimates",
            value_producer=ValueProducer(
                allocate=lambda: AbstractValue.Make(None), calc=self._calc_estimates
            ),
            prerequisites_of_calc=deps,
        )
        ticket = {self._out.ticket()}
        for name, size, key in (
            ("target_pose", pose_size, "pose"),
            ("target_velocity", pose_size, "velocity"),
            ("obstacles", OBSTACLE_STRIDE * self._n, "obstacles"),
            ("perception_status", status_size(self._n), "status"),
            ("detections", detections_size(self._n, self._spatial), "detections"),
        ):
            self.DeclareVectorOutputPort(
                name, size, self._copier(key), prerequisites_of_calc=ticket
            )
        self.DeclareInitializationUnrestrictedUpdateEvent(self._frame)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            self._frame_period, self._frame_period, self._frame
        )

    # ---------------------------------------------------------------- state
    def _initial_state(self) -> TrackerState:
        cam = self._cam
        return TrackerState(
            target=make_filter(cam, self._k),
            attitude=(
                make_filter(cam, 1, meas_std=ATTITUDE_MEAS_STD_RAD, accel_psd=ATTITUDE_ACCEL_PSD)
                if self._track_attitude
                else None
            ),
            obstacles=[make_filter(cam, 3) for _ in range(self._n)],
            rng=np.random.default_rng(cam.seed),
            obstacles_detected=[0] * self._n,
            last_partial_t=[-np.inf] * self._n,
            fallback_pose=np.zeros(6 if self._spatial else 3),
        )

    def tracker_state(self, context) -> TrackerState:
        """The tracker's state in ``context`` (this system's or the root's)."""
        return self.GetMyContextFromRoot(context).get_abstract_state(0).get_value()

    def frame_counts(self, context) -> dict:
        """Frames processed and detections counted so far (for the summary)."""
        st = self.tracker_state(context)
        return {
            "frames": st.frames,
            "target_detected": st.target_detected,
            "attitude_detected": st.attitude_detected,
            "obstacles_detected": list(st.obstacles_detected),
        }

    def _frame(self, context, state):
        st = copy.deepcopy(context.get_abstract_state(0).get_value())
        rgb = np.asarray(self._image.Eval(context).data)[:, :, :3]
        depth = None
        if self._spatial:
            depth = np.asarray(self._depth.Eval(context).data)[:, :, 0]
        self.step(st, context.get_time(), rgb, depth, lambda: self._q.Eval(context))
        state.get_mutable_abstract_state(0).set_value(st)

    def initial_state(self) -> TrackerState:
        """A fresh tracker state (for running :meth:`step` outside a diagram)."""
        return self._initial_state()

    def step(self, st: TrackerState, t: float, rgb, depth=None, arm_positions=None) -> None:
        """Detects in one frame captured at ``t`` and updates the filters in ``st``.

        The one frame step of the in-diagram tracker and of the perception
        process (``stap-drake perceive``).

        Args:
            st: the tracker state, updated in place.
            t: the frame's capture time (s).
            rgb: the colour image (h, w, 3), 8-bit.
            depth: the depth image (h, w) in m (spatial task), else None.
            arm_positions: a callable giving the arm's joints (the end
                effector's pose before the object is first seen), or None to
                leave that pose as it is.
        """
        noisy = self._detector.noisy(rgb, st.rng)
        if self._spatial:
            det = self._detector.detect(noisy, depth, st.rng)
        else:
            det = self._detector.detect(noisy)
        st.frames += 1
        z = self._measured_target(t, det)
        if z is not None:
            st.target.update(t, z)
            st.target_detected += 1
        if st.attitude is not None and det.target_phi is not None:
            # Unwrap next to the last estimate so the attitude is continuous.
            phi = st.last_phi + wrap_angle(det.target_phi - st.last_phi)
            st.attitude.update(t, [phi])
            st.last_phi = phi
            st.attitude_detected += 1
        for i, p in enumerate(det.obstacles):
            if p is not None and np.all(np.isfinite(p)):
                st.obstacles[i].update(t, p)
                st.obstacles_detected[i] += 1
                if det.obstacles_partial[i]:
                    st.last_partial_t[i] = t
        partial_margin = [
            bound if t - t_p < self._partial_hold_s else 0.0
            for bound, t_p in zip(self._partial_bounds, st.last_partial_t, strict=True)
        ]
        if st.target.t is None and arm_positions is not None:
            st.fallback_pose = np.asarray(self._task.pose(arm_positions()), dtype=float)
        snap = Snapshot(
            t,
            copy.deepcopy(st.target),
            copy.deepcopy(st.attitude),
            copy.deepcopy(st.obstacles),
            det,
            st.fallback_pose.copy(),
            z,
            partial_margin,
        )
        st.history.append(snap)
        # Keep the newest snapshot already delivered, the one before it (the correction
        # blend's start) and every one after it.
        ready = [k for k, s in enumerate(st.history) if s.t_capture + self._latency <= t + 1e-9]
        if ready:
            del st.history[: max(ready[-1] - 1, 0)]

    def _measured_target(self, t: float, det: Detection) -> np.ndarray | None:
        """The target position this frame measured (None: missed): planar ``(x, y)``;
        spatial, the sphere's centre less its offset along the scripted attitude."""
        if det.target_p is None or not np.all(np.isfinite(det.target_p)):
            return None
        if not self._spatial:
            return np.asarray(det.target_p, dtype=float)
        r = self._script(t)[0][3:6]
        return np.asarray(det.target_p, dtype=float) - rotation_matrix(r) @ object_offset(self._cam)

    # ---------------------------------------------------------------- outputs
    def _snapshot(self, st: TrackerState, t: float) -> tuple[Snapshot, bool]:
        ready = [s for s in st.history if s.t_capture + self._latency <= t + 1e-9]
        if ready:
            return ready[-1], True
        return st.history[0], False  # before the first frame is delivered

    def _blend_start(self, st: TrackerState, snap: Snapshot, t: float):
        """``(previous snapshot, beta)``: the newest snapshot's correction is blended in
        from the previous one's prediction, ``beta`` rising from 0 at its delivery to 1
        a frame interval later; ``(None, 1)`` where nothing is blended."""
        if not self._cam.blend_corrections:
            return None, 1.0
        k = next((i for i, s in enumerate(st.history) if s is snap), 0)
        if k == 0:
            return None, 1.0
        prev = st.history[k - 1]
        gap = snap.t_capture - prev.t_capture
        if gap <= 0.0:
            return None, 1.0
        beta = (t - snap.t_capture - self._latency) / gap
        return (None, 1.0) if beta >= 1.0 else (prev, max(beta, 0.0))

    def _calc_estimates(self, context, value):
        st = context.get_abstract_state(0).get_value()
        value.set_value(self.estimates(st, context.get_time()))

    def estimates(self, st: TrackerState, t: float, blend: bool = True) -> dict:
        """The outputs at time ``t`` from ``st``: a dict ``pose``, ``velocity``,
        ``obstacles``, ``status``, ``detections`` (the output ports' values).

        ``blend``: with the camera's ``blend_corrections``, the newest frame's
        correction enters over a frame interval (the in-diagram source); False: the
        newest frame's estimates as they are (the perception process, whose reader
        predicts them forward).
        """
        out = {}
        size = 6 if self._spatial else 3
        if not st.history:  # only before initialization
            out["pose"], out["velocity"] = np.zeros(size), np.zeros(size)
            out["obstacles"] = (
                np.tile(np.r_[UNSEEN_OBSTACLE_P_W, 0, 0, 0, 0], self._n) if self._n else np.zeros(0)
            )
            out["status"] = np.zeros(status_size(self._n))
            out["detections"] = np.zeros(detections_size(self._n, self._spatial))
            return out
        snap, delivered = self._snapshot(st, t)
        fresh = delivered and t - snap.t_capture <= self._latency + self._frame_period + 1e-9
        k = self._k
        pose, vel = snap.fallback_pose.copy(), np.zeros(size)
        prev, beta = self._blend_start(st, snap, t) if blend else (None, 1.0)

        def filtered(f, f_prev):
            """The filter's estimate at ``t``, blended from the previous snapshot's."""
            e = f.estimate(t)
            e_prev = None if f_prev is None or f_prev.t == f.t else f_prev.estimate(t)
            if e is None or e_prev is None:
                return e
            return tuple((1.0 - beta) * a + beta * b for a, b in zip(e_prev, e, strict=True))

        est = filtered(snap.target, prev.target if prev else None)
        target_age = t - snap.target.t if est is not None else t + self._frame_period
        all_seen = est is not None and snap.target.t == snap.t_capture
        if est is not None:
            pose[:k], vel[:k] = est
            if self._spatial:  # the camera measures no attitude: the script's
                x_s, v_s = self._script(t)
                pose[3:], vel[3:] = x_s[3:6], v_s[3:6]
            else:
                pose[2] = 0.0
        if snap.attitude is not None:
            a = filtered(snap.attitude, prev.attitude if prev else None)
            if a is not None:
                pose[2], vel[2] = a[0][0], a[1][0]
        elif est is not None and not self._spatial:
            pose[2] = 0.0  # attitude untracked
        rows, ages = [], []
        prev_obstacles = prev.obstacles if prev else [None] * self._n
        for f, f_prev, r, partial in zip(
            snap.obstacles, prev_obstacles, self._radii, snap.partial_margin, strict=True
        ):
            e = filtered(f, f_prev)
            if e is None:
                rows.append(np.r_[UNSEEN_OBSTACLE_P_W, 0, 0, 0, r])
                ages.append(t + self._frame_period)
                all_seen = False
                continue
            age = t - f.t
            missed = age - self._latency - self._frame_period
            growth = 0.0
            if missed > 1e-9:
                growth = min(np.linalg.norm(f.v) * missed, self._cam.max_radius_growth_m)
            all_seen &= f.t == snap.t_capture
            rows.append(np.r_[e[0], e[1], r + growth + partial])
            ages.append(age)
        det = snap.detection
        d = [0.0, 0.0, 0.0, 0.0]
        if snap.measured_target is not None:
            extra = [] if self._spatial else [det.target_phi or 0.0]
            d = [1.0, *snap.measured_target, *extra]
        for p in det.obstacles:
            d += [0.0] * (k + 1) if p is None else [1.0, *p[:k]]
        out["pose"] = _finite(pose)
        out["velocity"] = _finite(vel)
        out["obstacles"] = _finite(np.concatenate(rows)) if rows else np.zeros(0)
        out["status"] = _finite(np.r_[float(fresh and all_seen), target_age, ages])
        out["detections"] = _finite(np.asarray(d, dtype=float))
        return out

    def _copier(self, key):
        def calc(context, output: BasicVector):
            output.SetFromVector(self._out.Eval(context)[key])

        return calc


def _finite(x: np.ndarray) -> np.ndarray:
    """``x`` with any non-finite entry replaced by 0 (defence in depth: never a NaN out)."""
    x = np.asarray(x, dtype=float)
    return np.where(np.isfinite(x), x, 0.0)
