"""``stap-drake world-camera``: the simulated world's camera, publishing images on LCM.

Beside ``stap-drake arm-driver`` (which plays the arm), this process plays
what the camera sees: the scenario's scripted object and obstacles, and the
arm at the joints the driver reports on its status channel. It poses the
perception scene (:class:`~stap_drake.perception.camera.CameraPerception`'s
scene and ``RgbdSensor``, the same code as the in-process ``!Camera``),
renders a frame at the camera's rate and publishes it as ``lcmt_image_array``
(``ImageToLcmImageArrayT``, zlib), stamped as :mod:`.messages` says.

The world runs on the planner's clock: the scene time is the ``utime`` of
the newest non-empty ``lcmt_iiwa_command`` (the planner's simulation time,
stamped by Drake's ``IiwaCommandSender`` every bus period, 5 ms); before the
first command the scene is shown at time 0, so the perception process can
lock on before the planner starts. The planner's truth (its own script on its
own clock) is then what the camera saw, to a command period, even when a
loaded machine keeps the planner slower than real time.

A frame whose render overruns its period delays the next one (the rate
drops; frames are never queued).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from drake import lcmt_iiwa_command, lcmt_iiwa_status, lcmt_image_array
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm
from pydrake.systems.lcm import _Serializer_
from pydrake.systems.sensors import ImageToLcmImageArrayT, PixelType

from stap_drake.perception.camera import CameraPerception
from stap_drake.perception.lcm.messages import drain
from stap_drake.perception.scene import is_spatial


class WorldCamera:
    """Renders the scenario's scene at given scene times and arm joints.

    Args:
        scenario: the scenario (its target, obstacles, model and camera).
        camera: the ``Camera`` config.
    """

    def __init__(self, scenario, camera):
        from stap_drake.hardware.sim import make_controller_plant

        self.camera = dataclasses.replace(camera)
        self.spatial = is_spatial(scenario.target)
        plant = make_controller_plant(scenario.model)
        self.num_joints = plant.num_positions()
        self._rig = CameraPerception(
            self.camera,
            scenario.target,
            scenario.obstacles,
            plant,
            model=scenario.model,
            ee_frame=scenario.ee_frame,
            track_attitude=scenario.track_attitude,
        )
        self._ctx = self._rig.CreateDefaultContext()
        self._sensor = self._rig.camera
        self._sensor_ctx = self._sensor.GetMyContextFromRoot(self._ctx)
        self._to_lcm = ImageToLcmImageArrayT(True)  # zlib
        self._color_in = self._to_lcm.DeclareImageInputPort[PixelType.kRgba8U]("color")
        self._depth_in = None
        if self.spatial:
            self._depth_in = self._to_lcm.DeclareImageInputPort[PixelType.kDepth32F]("depth")
        self._lcm_ctx = self._to_lcm.CreateDefaultContext()
        self._serializer = _Serializer_[lcmt_image_array]()

    def render(self, scene_t: float, q) -> tuple:
        """``(color, depth or None)``: the scene at ``scene_t``, the arm at ``q``."""
        self._ctx.SetTime(float(scene_t))
        self._rig.GetInputPort("arm_positions").FixValue(self._ctx, np.asarray(q, dtype=float))
        color = self._sensor.color_image_output_port().Eval(self._sensor_ctx)
        depth = None
        if self.spatial:
            depth = self._sensor.depth_image_32F_output_port().Eval(self._sensor_ctx)
        return color, depth

    def message(self, scene_t: float, q, wall_utime: int) -> bytes:
        """One encoded ``lcmt_image_array`` (images' utime: scene time; the array's: wall)."""
        color, depth = self.render(scene_t, q)
        self._lcm_ctx.SetTime(float(scene_t))
        self._color_in.FixValue(self._lcm_ctx, AbstractValue.Make(color))
        if depth is not None:
            self._depth_in.FixValue(self._lcm_ctx, AbstractValue.Make(depth))
        value = self._to_lcm.image_array_t_msg_output_port().EvalAbstract(self._lcm_ctx)
        msg = lcmt_image_array.decode(self._serializer.Serialize(value))
        msg.header.utime = int(wall_utime)
        return msg.encode()


def run_world_camera(
    scenario,
    camera,
    *,
    lcm_url: str,
    image_lcm_url: str,
    image_channel: str,
    status_channel: str,
    command_channel: str,
    duration_s: float | None = None,
    should_stop=lambda: False,
    log=print,
) -> dict:
    """Publishes the camera's frames until ``duration_s`` (wall) or ``should_stop()``.

    Returns:
        A summary: frames published, mean render time (s), achieved rate (Hz)
        and whether the script's clock started.
    """
    world = WorldCamera(scenario, camera)
    lcm = DrakeLcm(lcm_url)  # the arm's bus: status and commands in
    images = lcm if image_lcm_url == lcm_url else DrakeLcm(image_lcm_url)
    q = [np.radians(np.asarray(scenario.q0_deg, dtype=float))]
    scene = []  # the planner's clock: the newest non-empty command's utime (s)

    def on_status(data):
        try:
            msg = lcmt_iiwa_status.decode(data)
        except Exception:  # noqa: BLE001 (the arm's adapter counts bad messages)
            return
        p = np.asarray(msg.joint_position_measured, dtype=float)
        if msg.num_joints == world.num_joints and np.all(np.isfinite(p)):
            q[0] = p

    def on_command(data):
        try:
            msg = lcmt_iiwa_command.decode(data)
        except Exception:  # noqa: BLE001
            return
        if msg.num_joints > 0 and np.isfinite(msg.utime):
            scene[:] = [max(msg.utime * 1e-6, scene[0] if scene else 0.0)]

    lcm.Subscribe(status_channel, on_status)
    lcm.Subscribe(command_channel, on_command)
    period = 1.0 / world.camera.frame_rate_hz
    start = time.monotonic()
    next_frame = start
    frames, render_s = 0, 0.0
    log(
        f"world-camera: {world.camera.width_px}x{world.camera.height_px} at "
        f"{world.camera.frame_rate_hz:g} Hz on {image_channel!r}, {image_lcm_url}; "
        f"the arm from {status_channel!r}, {lcm_url}"
    )
    while not should_stop():
        now = time.monotonic()
        if duration_s is not None and now - start >= duration_s:
            break
        if now < next_frame:
            lcm.HandleSubscriptions(max(1, int((next_frame - now) * 1000)))
            continue
        drain(lcm)  # the newest status and command
        wall = time.time()
        scene_t = scene[0] if scene else 0.0
        c0 = time.monotonic()
        data = world.message(scene_t, q[0], int(wall * 1e6))
        render_s += time.monotonic() - c0
        images.Publish(image_channel, data)
        frames += 1
        next_frame = max(next_frame + period, time.monotonic())
    elapsed = max(1e-9, time.monotonic() - start)
    return {
        "frames": frames,
        "frame_rate_hz": frames / elapsed,
        "render_mean_s": render_s / max(1, frames),
        "script_started": bool(scene),
        "last_scene_time_s": scene[0] if scene else 0.0,
    }
