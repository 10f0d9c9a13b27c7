"""The ``perception:`` scenario field: where the planner's target and obstacles come from.

``!Scripted {}`` (default) feeds the planner the scripted truth. ``!Camera
{...}`` renders the scene with a camera, detects the object and the obstacles
in each frame and filters the detections; the planner sees only the estimates.
SI units throughout (m, rad, s, Hz); image quantities are in pixels and 8-bit
intensity levels, as their names say.
"""

import math
from dataclasses import dataclass, field

FILTERS = ("kalman", "gaussian")


@dataclass
class Scripted:
    """The scripted truth, sampled exactly at the planner's rate (no camera)."""


@dataclass
class Camera:
    """A fixed colour camera, a colour-blob detector and a filter."""

    #: Frames per second; a frame is rendered, detected and filtered at each.
    frame_rate_hz: float = 30.0
    width_px: int = 320
    height_px: int = 240
    #: Vertical field of view (pinhole, square pixels, centred principal point).
    fov_y_rad: float = 0.75
    #: Camera centre in world (m) and the point it looks at; ``up_hint`` is the
    #: world direction that appears upwards in the image.
    position_m: list[float] = field(default_factory=lambda: [0.2, 0.15, 1.0])
    look_at_m: list[float] = field(default_factory=lambda: [0.2, 0.15, 0.0])
    up_hint: list[float] = field(default_factory=lambda: [0.0, 1.0, 0.0])
    #: Standard deviation of Gaussian noise added to each colour channel (8-bit levels).
    pixel_noise_std: float = 6.0
    #: Time from capturing a frame to its estimate reaching the planner.
    latency_s: float = 0.0
    #: ``kalman`` (constant-velocity Kalman filter, extrapolated to the output time)
    #: or ``gaussian`` (the paper's Gaussian smoothing of the last detections).
    filter: str = "kalman"
    #: Kalman: spectral density of the white acceleration (m^2/s^3; per frame
    #: ``Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]``) and the detector's position
    #: noise (std, m). 0.001 smooths 1.5 mm detections to ~0.85 mm at 30 Hz.
    kalman_accel_psd_m2_s3: float = 0.001
    measurement_std_m: float = 0.0015
    #: Gaussian: kernel width and window, in frames (causal half-kernel).
    gaussian_sigma_frames: float = 1.5
    gaussian_window_frames: int = 6
    #: A missed item coasts on its velocity for at most this long, then holds.
    max_coast_s: float = 0.3
    #: While an obstacle is missed its bounding radius grows by its estimated
    #: speed times the time since it was last seen, up to this much (m).
    max_radius_growth_m: float = 0.03
    #: The object: a flat disc of this radius, its top this far below the arm's
    #: plane (z = 0), with a marker bar along its x axis for the attitude.
    object_radius_m: float = 0.03
    object_depth_m: float = 0.03
    #: Morphological opening/closing kernel (pixels) and the smallest blob kept.
    morphology_kernel_px: int = 3
    min_blob_area_px: int = 6
    #: Seed of the pixel noise.
    seed: int = 0


def validate_perception(
    p, num_obstacles: int, error, model: str = "planar7", *, spatial: bool = False
) -> None:
    """Checks the ``perception`` field; raises ``error`` (ScenarioError) naming the field.

    Args:
        p: a ``Scripted`` or ``Camera``.
        num_obstacles: obstacles in the scenario (the camera tells them apart by colour).
        error: the exception class to raise.
        model: the arm model's name (for the message).
        spatial: whether the task is spatial (the camera handles planar tasks only, so far).
    """
    if isinstance(p, Scripted):
        return
    if spatial:
        raise error(
            f"perception: !Camera supports the planar arm only, not {model!r} "
            "(no spatial depth camera yet)"
        )
    from stap_drake.perception.scene import OBSTACLE_COLOURS

    def where(name):
        return f"perception.{name}"

    for name in ("frame_rate_hz", "fov_y_rad", "measurement_std_m", "kalman_accel_psd_m2_s3"):
        if not getattr(p, name) > 0:
            raise error(f"{where(name)}: must be > 0, got {getattr(p, name)}")
    for name in ("width_px", "height_px"):
        v = getattr(p, name)
        if not 16 <= v <= 4096:
            raise error(f"{where(name)}: must be an integer in [16, 4096], got {v}")
    if not p.fov_y_rad < math.pi * 0.95:
        raise error(f"{where('fov_y_rad')}: must be below 0.95 pi, got {p.fov_y_rad}")
    for name in ("pixel_noise_std", "latency_s", "max_coast_s", "max_radius_growth_m"):
        if getattr(p, name) < 0:
            raise error(f"{where(name)}: must be >= 0, got {getattr(p, name)}")
    if p.latency_s > 1.0:
        raise error(f"{where('latency_s')}: must be at most 1 s, got {p.latency_s}")
    for name in ("position_m", "look_at_m", "up_hint"):
        if len(getattr(p, name)) != 3:
            raise error(f"{where(name)}: expected 3 numbers, got {len(getattr(p, name))}")
    view = [b - a for a, b in zip(p.position_m, p.look_at_m, strict=True)]
    n = math.sqrt(sum(c * c for c in view))
    if n < 1e-6:
        raise error(f"{where('look_at_m')}: must differ from perception.position_m")
    up = p.up_hint
    cross = [
        view[1] * up[2] - view[2] * up[1],
        view[2] * up[0] - view[0] * up[2],
        view[0] * up[1] - view[1] * up[0],
    ]
    if math.sqrt(sum(c * c for c in cross)) < 1e-6 * n * max(1e-12, math.hypot(*up)):
        raise error(f"{where('up_hint')}: must not be parallel to the viewing direction")
    if p.filter not in FILTERS:
        raise error(f"{where('filter')}: {p.filter!r} is not one of {', '.join(FILTERS)}")
    if not p.gaussian_sigma_frames > 0:
        raise error(f"{where('gaussian_sigma_frames')}: must be > 0")
    if p.gaussian_window_frames < 1:
        raise error(f"{where('gaussian_window_frames')}: must be >= 1")
    for name in ("object_radius_m", "object_depth_m"):
        if not getattr(p, name) > 0:
            raise error(f"{where(name)}: must be > 0, got {getattr(p, name)}")
    if p.morphology_kernel_px < 1:
        raise error(f"{where('morphology_kernel_px')}: must be >= 1")
    if p.min_blob_area_px < 1:
        raise error(f"{where('min_blob_area_px')}: must be >= 1")
    if num_obstacles > len(OBSTACLE_COLOURS):
        raise error(
            f"perception: the camera tells at most {len(OBSTACLE_COLOURS)} obstacles apart "
            f"by colour, the scenario has {num_obstacles}"
        )
    # The planar detector back-projects onto horizontal planes: it must look down.
    if not (p.position_m[2] > 0 and view[2] < -0.5 * n):
        raise error(
            f"{where('position_m')}: the camera must be above the arm's plane (z > 0) and "
            "look down at it (within 60 degrees of vertical)"
        )
