"""``stap-drake perceive``: the vision computer, camera images in, estimates out, on LCM.

The paper's vision computer, as a process of its own: it reads the camera's
``lcmt_image_array`` (``LcmImageArrayToImages``), runs the scenario's
detector and filter (the very :class:`~stap_drake.perception.tracker.
VisionTracker` frame step the in-process ``!Camera`` runs) on each frame at
its capture time and publishes that frame's estimates on the estimate
channel (:mod:`.messages`). Only the newest image is processed: a frame that
arrives while the previous one is being detected replaces any older waiting
one, so a slow detector lowers the rate, never adds a queue's delay.

The configured ``latency_s`` of the camera is not applied here (the
process's latency is the real one, measured by the planner); the pixel noise
is, seeded as in the simulation.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
from drake import lcmt_image_array
from pydrake.lcm import DrakeLcm
from pydrake.systems.lcm import _Serializer_
from pydrake.systems.sensors import LcmImageArrayToImages

from stap_drake.perception.camera import make_pinhole
from stap_drake.perception.detector import Detector
from stap_drake.perception.lcm.messages import (
    WALL_MODULUS_S,
    drain,
    encode_estimate,
    estimate_values,
)
from stap_drake.perception.scene import is_spatial
from stap_drake.perception.tracker import VisionTracker


class Perceiver:
    """Detector and filters on decoded camera messages; one estimate record per frame.

    Args:
        scenario: the scenario (its target, obstacles, model).
        camera: the ``Camera`` config (detector and filter parameters).
    """

    def __init__(self, scenario, camera):
        from stap_drake.hardware.sim import make_controller_plant

        cam = dataclasses.replace(camera, latency_s=0.0)
        self.camera = cam
        self.spatial = is_spatial(scenario.target)
        self.obstacle_names = [o.name for o in scenario.obstacles]
        detector = Detector(
            cam,
            make_pinhole(cam, spatial=self.spatial),
            [o.shape.radius_m for o in scenario.obstacles],
            track_attitude=scenario.track_attitude,
            spatial=self.spatial,
        )
        self.tracker = VisionTracker(
            cam,
            scenario.target,
            scenario.obstacles,
            detector,
            make_controller_plant(scenario.model),
            ee_frame=scenario.ee_frame,
            track_attitude=scenario.track_attitude,
        )
        self.state = self.tracker.initial_state()
        self._from_lcm = LcmImageArrayToImages()
        self._ctx = self._from_lcm.CreateDefaultContext()
        self._serializer = _Serializer_[lcmt_image_array]()

    def process(self, data: bytes) -> tuple[int, dict]:
        """``(capture wall utime, named estimates, scene time)`` of one ``lcmt_image_array``.

        Raises:
            ValueError: the message is not a camera frame this process can use.
        """
        try:
            msg = lcmt_image_array.decode(data)
        except Exception as e:  # noqa: BLE001
            raise ValueError(f"not an lcmt_image_array: {e}") from e
        if msg.num_images < (2 if self.spatial else 1):
            raise ValueError(f"{msg.num_images} images; expected colour (and depth, spatial)")
        scene_t = msg.images[0].header.utime * 1e-6
        value = self._serializer.CreateDefaultValue()
        self._serializer.Deserialize(data, value)
        self._from_lcm.image_array_t_input_port().FixValue(self._ctx, value)
        color = self._from_lcm.color_image_output_port().Eval(self._ctx)
        rgb = np.asarray(color.data)[:, :, :3]
        shape = (int(self.camera.height_px), int(self.camera.width_px))
        if rgb.shape[:2] != shape:
            raise ValueError(f"image {rgb.shape[1]}x{rgb.shape[0]}, camera {shape[1]}x{shape[0]}")
        depth = None
        if self.spatial:
            depth = np.asarray(self._from_lcm.depth_image_output_port().Eval(self._ctx).data)
            depth = depth[:, :, 0]
        self.tracker.step(self.state, scene_t, rgb, depth, None)
        est = self.tracker.estimates(self.state, scene_t, blend=False)
        values = estimate_values(
            est,
            self.state,
            self.obstacle_names,
            spatial=self.spatial,
            frame_t=scene_t,
            meas_std=self.camera.measurement_std_m,
        )
        return int(msg.header.utime), values, scene_t


def run_perceive(
    scenario,
    camera,
    *,
    lcm_url: str,
    image_lcm_url: str,
    image_channel: str,
    estimate_channel: str,
    duration_s: float | None = None,
    should_stop=lambda: False,
    log=print,
) -> dict:
    """Processes frames until ``duration_s`` (wall) or ``should_stop()``; returns a summary."""
    perceiver = Perceiver(scenario, camera)
    lcm = DrakeLcm(lcm_url)  # estimates out
    images = lcm if image_lcm_url == lcm_url else DrakeLcm(image_lcm_url)
    latest: list[bytes] = []
    images.Subscribe(image_channel, lambda data: latest.__setitem__(slice(None), [data]))
    start = time.monotonic()
    published, rejected, busy_s, pipeline = 0, 0, 0.0, []
    reasons = set()
    log(
        f"perceive: images on {image_channel!r} ({image_lcm_url}), estimates on "
        f"{estimate_channel!r} ({lcm_url})"
    )
    while not should_stop():
        if duration_s is not None and time.monotonic() - start >= duration_s:
            break
        images.HandleSubscriptions(20)
        if not latest:
            continue
        drain(images)  # the newest frame that is already there
        data = latest.pop()
        c0 = time.monotonic()
        try:
            utime, values, scene_t = perceiver.process(data)
        except ValueError as e:
            rejected += 1
            if str(e) not in reasons:
                reasons.add(str(e))
                log(f"perceive: frame rejected: {e}")
            continue
        busy_s += time.monotonic() - c0
        now = time.time()
        values["pipeline_s"] = max(0.0, now - utime * 1e-6)
        values["publish_wall_mod_s"] = now % WALL_MODULUS_S
        pipeline.append(values["pipeline_s"])
        lcm.Publish(estimate_channel, encode_estimate(round(scene_t * 1e6), values))
        published += 1
    elapsed = max(1e-9, time.monotonic() - start)
    return {
        "estimates": published,
        "rejected_frames": rejected,
        "estimate_rate_hz": published / elapsed,
        "detect_mean_s": busy_s / max(1, published),
        "capture_to_publish_mean_s": float(np.mean(pipeline)) if pipeline else None,
        "frames": perceiver.state.frames,
        "target_detected": perceiver.state.target_detected,
    }
