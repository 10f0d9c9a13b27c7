"""The ``perception:`` scenario field: where the planner's target and obstacles come from.

``!Scripted {}`` (default) feeds the planner the scripted truth. ``!Camera
{...}`` renders the scene with a camera, detects the object and the obstacles
in each frame and filters the detections; the planner sees only the estimates.
SI units throughout (m, rad, s, Hz); image quantities are in pixels and 8-bit
intensity levels, as their names say.
"""

import math
from dataclasses import dataclass

FILTERS = ("kalman", "gaussian")
#: Default views ``(position_m, look_at_m, up_hint)``. Planar: straight down
#: on the arm's plane from 1 m. Spatial (the iiwa's workspace in front of its
#: base): from 1.5 m in front, to the side and above, looking at the middle of
#: the reach, z up in the image.
PLANAR_VIEW = ([0.2, 0.15, 1.0], [0.2, 0.15, 0.0], [0.0, 1.0, 0.0])
SPATIAL_VIEW = ([1.6, -0.8, 0.9], [0.4, 0.0, 0.45], [0.0, 0.0, 1.0])
#: Range of the depth camera (m): its clipping planes.
DEPTH_RANGE_M = (0.05, 10.0)

#: Colours (RGB, 0..1) the detector segments by hue; the arm is blue-violet
#: (hue 222-313 degrees) and the background pale blue (low saturation).
OBJECT_RGB = (0.95, 0.82, 0.10)  # hue ~51 deg
MARKER_RGB = (0.10, 0.70, 0.15)  # hue ~125 deg
OBSTACLE_COLOURS = (
    (0.90, 0.10, 0.10),  # red, hue 0
    (0.10, 0.80, 0.85),  # cyan, hue ~184
    (1.00, 0.50, 0.00),  # orange, hue 30
    (0.10, 0.90, 0.60),  # spring green, hue ~158
)


@dataclass
class Scripted:
    """The scripted truth, sampled exactly at the planner's rate (no camera)."""


@dataclass
class Camera:
    """A fixed camera, a colour-blob detector and a filter.

    Planar task: a colour camera looking down at the arm's plane; pixels are
    back-projected onto known horizontal planes. Spatial task: an RGB-D camera
    outside the workspace; each blob's centroid is back-projected with its
    depth. ``position_m``, ``look_at_m`` and ``up_hint`` left out take the
    task's default view (:data:`PLANAR_VIEW` or :data:`SPATIAL_VIEW`).
    """

    #: Frames per second; a frame is rendered, detected and filtered at each.
    frame_rate_hz: float = 30.0
    width_px: int = 320
    height_px: int = 240
    #: Vertical field of view (pinhole, square pixels, centred principal point).
    fov_y_rad: float = 0.75
    #: Camera centre in world (m) and the point it looks at; ``up_hint`` is the
    #: world direction that appears upwards in the image. None: the task's
    #: default (filled in by :func:`validate_perception`).
    position_m: list[float] | None = None
    look_at_m: list[float] | None = None
    up_hint: list[float] | None = None
    #: Standard deviation of Gaussian noise added to each colour channel (8-bit levels).
    pixel_noise_std: float = 6.0
    #: Time from capturing a frame to its estimate reaching the planner.
    latency_s: float = 0.0
    #: Each frame's correction of the filtered estimates is blended in over the next
    #: frame period (from the previous frame's prediction, linearly), not stepped in
    #: at the frame: the planner's inputs are continuous in time. False: stepped.
    blend_corrections: bool = True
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
    #: Widen an obstacle seen only partly (the arm hides part of it) by the bound of
    #: a partial blob's centre error (``Detector.partial_error_bound``) for three
    #: frames. None (default): with depth, the spatial RGB-D camera (measured 16 mm
    #: off for a 40 mm sphere behind the elbow), not the planar top view (within
    #: 2.4 mm on fig11_vision, where the 0.71 r bound doubled its jerk RMS).
    widen_partly_hidden: bool | None = None
    #: The object. Planar: a flat disc of this radius, its top this far below
    #: the arm's plane (z = 0), with a marker bar along its x axis for the
    #: attitude. Spatial: a sphere of this radius whose surface is this far in
    #: front of the target point along the target's z axis (the tool's approach
    #: direction): its centre is ``object_depth_m + object_radius_m`` away.
    object_radius_m: float = 0.03
    object_depth_m: float = 0.03
    #: Spatial: standard deviation of Gaussian noise added to each depth pixel (m).
    depth_noise_std_m: float = 0.001
    #: Morphological opening/closing kernel (pixels) and the smallest blob kept.
    morphology_kernel_px: int = 3
    min_blob_area_px: int = 6
    #: Seed of the pixel noise.
    seed: int = 0


#: Default LCM channels of the camera's images and of the perception process's estimates.
#: The images go on a bus of their own (another multicast port), so the arm's
#: 1 kHz processes never receive the camera's large fragmented messages.
IMAGE_CHANNEL = "CAMERA_IMAGES"
IMAGE_LCM_URL = "udpm://239.255.76.67:7668?ttl=0"
ESTIMATE_CHANNEL = "PERCEPTION_ESTIMATES"


@dataclass
class Lcm:
    """Estimates from a perception process on an LCM bus (``stap-drake perceive``).

    The planner's source reads the newest estimate message, measures its age
    (wall clock now minus the frame's capture time) and predicts each item
    forward by that age on its filtered velocity. A missed detection holds
    the item and widens its margin; an estimate stream that stops makes the
    arm hold where it is. See docs/PERCEPTION.md, "Perception as a process".
    """

    lcm_url: str = "udpm://239.255.76.67:7667?ttl=0"
    estimate_channel: str = ESTIMATE_CHANNEL
    #: How often the bus is looked at (s).
    poll_period_s: float = 0.005
    #: How long to wait for the first estimate before starting (s).
    first_estimate_timeout_s: float = 20.0
    #: A stream that has given no new estimate for this long (s) is stale: the
    #: target is held at the end effector's pose from then on (the arm stops) and
    #: the obstacles are held. (An estimate's age, the pipeline's latency, is
    #: predicted over and widened for, not counted here.)
    stale_timeout_s: float = 0.25
    #: Items are predicted forward by their age at most this long (s); an
    #: obstacle's estimate older than this keeps its velocity and its radius
    #: grows by its speed times the age beyond it.
    max_predict_s: float = 0.3
    #: Each obstacle's radius is widened by this many standard deviations of
    #: its position estimate ...
    uncertainty_sigmas: float = 3.0
    #: ... and by its speed times the estimate's age, in all by at most this (m).
    max_margin_growth_m: float = 0.05
    #: The target is held (zero velocity) once the frames have missed it this long (s,
    #: at the newest frame's capture: the pipeline's latency does not count).
    target_hold_s: float = 0.1


def check_lcm_perception(p: Lcm, error) -> None:
    """Checks an ``Lcm`` perception config; raises ``error`` naming the field."""
    from stap_drake.hardware.config import lcm_url_problem

    problem = lcm_url_problem(p.lcm_url, "perception.lcm_url")
    if problem:
        raise error(problem)
    if not p.estimate_channel:
        raise error("perception.estimate_channel: must not be empty")
    for name in ("poll_period_s", "first_estimate_timeout_s", "stale_timeout_s"):
        v = getattr(p, name)
        if not (math.isfinite(v) and v > 0):
            raise error(f"perception.{name}: must be > 0, got {v}")
    for name in ("max_predict_s", "uncertainty_sigmas", "max_margin_growth_m", "target_hold_s"):
        v = getattr(p, name)
        if not (math.isfinite(v) and v >= 0):
            raise error(f"perception.{name}: must be >= 0, got {v}")
    if p.stale_timeout_s < p.poll_period_s:
        raise error(
            f"perception.stale_timeout_s: must be >= perception.poll_period_s "
            f"({p.poll_period_s}), got {p.stale_timeout_s}"
        )


def camera_view(camera, *, spatial: bool) -> tuple[list, list, list]:
    """``(position_m, look_at_m, up_hint)`` of ``camera``, the task's default where left out.

    Args:
        camera: a ``Camera``.
        spatial: whether the task is spatial.
    """
    default = SPATIAL_VIEW if spatial else PLANAR_VIEW
    given = (camera.position_m, camera.look_at_m, camera.up_hint)
    return tuple(
        list(map(float, v if v is not None else d)) for v, d in zip(given, default, strict=True)
    )


def validate_perception(
    p, num_obstacles: int, error, model: str = "planar7", *, spatial: bool = False
) -> None:
    """Checks the ``perception`` field; raises ``error`` (ScenarioError) naming the field.

    Args:
        p: a ``Scripted`` or ``Camera``.
        num_obstacles: obstacles in the scenario (the camera tells them apart by colour).
        error: the exception class to raise.
        model: the arm model's name (for the message).
        spatial: whether the task is spatial (an RGB-D camera) or planar.

    The camera's view fields left out (None) are checked as the task's default view.
    """
    if isinstance(p, Scripted):
        return
    if isinstance(p, Lcm):
        check_lcm_perception(p, error)
        return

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
    for name in (
        "pixel_noise_std",
        "depth_noise_std_m",
        "latency_s",
        "max_coast_s",
        "max_radius_growth_m",
    ):
        if getattr(p, name) < 0:
            raise error(f"{where(name)}: must be >= 0, got {getattr(p, name)}")
    if p.latency_s > 1.0:
        raise error(f"{where('latency_s')}: must be at most 1 s, got {p.latency_s}")
    if p.widen_partly_hidden not in (None, True, False):
        raise error(
            f"{where('widen_partly_hidden')}: must be true, false or null, "
            f"got {p.widen_partly_hidden!r}"
        )
    for name in ("position_m", "look_at_m", "up_hint"):
        v = getattr(p, name)
        if v is not None and len(v) != 3:
            raise error(f"{where(name)}: expected 3 numbers, got {len(v)}")
    position, look_at, up = camera_view(p, spatial=spatial)
    view = [b - a for a, b in zip(position, look_at, strict=True)]
    n = math.sqrt(sum(c * c for c in view))
    if n < 1e-6:
        raise error(f"{where('look_at_m')}: must differ from perception.position_m")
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
    if spatial:
        # The depth camera measures only within its clipping range.
        lo, hi = DEPTH_RANGE_M
        if not 4 * lo < n < 0.8 * hi:
            raise error(
                f"{where('look_at_m')}: {n:.3g} m from perception.position_m; the depth "
                f"camera measures {lo:g} to {hi:g} m, so the point it looks at must be "
                f"{4 * lo:g} to {0.8 * hi:g} m away"
            )
        return
    # The planar detector back-projects onto horizontal planes: it must look down.
    if not (position[2] > 0 and view[2] < -0.5 * n):
        raise error(
            f"{where('position_m')}: the camera must be above the arm's plane (z > 0) and "
            "look down at it (within 60 degrees of vertical)"
        )
