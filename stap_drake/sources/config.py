"""The ``target:`` and ``obstacles:`` scenario fields: motions, specs and shapes.

Motions are YAML-tagged variants, e.g. ``motion: !Circle {center: [0.2, 0.3,
0.0], radius_m: 0.05, period_s: 8}``; lengths are metres, angles radians.
The checks here raise :class:`~stap_drake.errors.ScenarioError` naming the
field; :mod:`stap_drake.sources.scripted` turns the motions into systems.
"""

import math
from dataclasses import dataclass, field

from stap_drake.errors import ScenarioError, check_positive


# ------------------------------------------------------------------ motions
@dataclass
class Static:
    """Stays at ``position``."""

    position: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclass
class ConstantVelocity:
    """``p(t) = start + velocity * (t - start_time_s)`` after ``start_time_s``."""

    start: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    velocity: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    start_time_s: float = 0.0


@dataclass
class Waypoints:
    """C2 cubic spline through ``points`` at ``times_s`` (relative to ``start_time_s``),
    at rest at both ends, held before the first and after the last time."""

    times_s: list[float] = field(default_factory=lambda: [0.0, 1.0])
    points: list[list[float]] = field(default_factory=lambda: [[0.0] * 3, [0.0] * 3])
    start_time_s: float = 0.0


@dataclass
class Circle:
    """Circle in the xy plane about ``center``; the other coordinates stay at ``center``.

    For a 3-D point (an obstacle) or a spatial pose, ``normal`` tilts the
    circle's plane (it stays perpendicular to ``normal``); a spatial target
    holds the attitude ``center[3:]``. The speed ramps up smoothly over
    ``ramp_s`` so the velocity is continuous.
    """

    center: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    radius_m: float = 0.05
    period_s: float = 10.0
    phase_rad: float = 0.0
    start_time_s: float = 0.0
    ramp_s: float = 1.0
    normal: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])


Motion = Static | ConstantVelocity | Waypoints | Circle


# ------------------------------------------------------------------ objects
@dataclass
class TargetSpec:
    """The tracked object's pose.

    Planar arm: ``(x, y, phi)`` (m, m, rad). Spatial arm:
    ``[x, y, z, rx, ry, rz]``: position in m, then the rotation vector
    ``theta k`` in rad (the paper's equivalent angle-axis about the base). A
    moving spatial target's ``velocity`` (ConstantVelocity) is
    ``[v (m/s), w (rad/s)]`` with ``w`` the angular velocity in the world frame.
    """

    motion: Motion = field(default_factory=lambda: Static([0.249, 0.279, 1.605]))


@dataclass
class Sphere:
    radius_m: float = 0.02


@dataclass
class Cylinder:
    """Vertical cylinder (axis along world z): a disc for the planar arm."""

    radius_m: float = 0.02
    length_m: float = 0.1


@dataclass
class Capsule:
    """A capsule: a cylinder of ``length_m`` between the centres of two hemispherical caps
    of ``radius_m`` (overall length ``length_m + 2 radius_m``), centred on the obstacle's
    position, its axis along the fixed world direction ``axis`` (the obstacle translates
    with its motion, it never rotates)."""

    radius_m: float = 0.02
    length_m: float = 0.1
    axis: list[float] = field(default_factory=lambda: [0.0, 0.0, 1.0])


@dataclass
class ObstacleSpec:
    name: str = "obstacle"
    shape: Sphere | Cylinder | Capsule = field(default_factory=Sphere)
    #: Motion of the obstacle centre ``(x, y, z)``.
    motion: Motion = field(default_factory=Static)


def motion_size(motion) -> int:
    """Number of coordinates a motion moves (3 planar/obstacle, 6 spatial pose): the
    length of its first vector."""
    if isinstance(motion, Static):
        return len(motion.position)
    if isinstance(motion, ConstantVelocity):
        return len(motion.start)
    if isinstance(motion, Waypoints):
        return len(motion.points[0]) if motion.points else 0
    return len(motion.center)


# ------------------------------------------------------------------ checks
def check_motion(m, dim: int, where: str) -> None:
    """Raises ScenarioError unless motion ``m`` moves ``dim`` coordinates and is well formed.

    Args:
        m: a motion.
        dim: 3 (planar target, obstacle) or 6 (spatial target).
        where: the field's dotted path, e.g. ``target.motion``.
    """

    def vec(v, name):
        if len(v) != dim:
            raise ScenarioError(f"{where}.{name}: expected {dim} numbers, got {len(v)}")

    if isinstance(m, Static):
        vec(m.position, "position")
    elif isinstance(m, ConstantVelocity):
        vec(m.start, "start")
        vec(m.velocity, "velocity")
    elif isinstance(m, Waypoints):
        if len(m.times_s) != len(m.points) or len(m.times_s) < 2:
            raise ScenarioError(f"{where}: times_s and points need the same length (>= 2)")
        if any(b <= a for a, b in zip(m.times_s, m.times_s[1:], strict=False)):
            raise ScenarioError(f"{where}.times_s: must be strictly increasing")
        for i, p in enumerate(m.points):
            vec(p, f"points[{i}]")
    elif isinstance(m, Circle):
        vec(m.center, "center")
        if len(m.normal) != 3 or not any(m.normal):
            raise ScenarioError(f"{where}.normal: expected 3 numbers, not all zero")
        if dim == 3 and where.startswith("target") and list(m.normal[:2]) != [0.0, 0.0]:
            raise ScenarioError(f"{where}.normal: a planar target's circle lies in the xy plane")
        check_positive(m.radius_m, f"{where}.radius_m")
        check_positive(m.period_s, f"{where}.period_s")
        if m.ramp_s < 0:
            raise ScenarioError(f"{where}.ramp_s: must be >= 0")


def check_shapes(obstacles) -> None:
    """Obstacle sizes Drake would otherwise abort on when the scene is built."""
    for i, o in enumerate(obstacles):
        if isinstance(o.shape, Cylinder | Capsule):
            check_positive(o.shape.length_m, f"obstacles[{i}].shape.length_m")
        if isinstance(o.shape, Capsule):
            where = f"obstacles[{i}].shape.axis"
            if len(o.shape.axis) != 3:
                raise ScenarioError(f"{where}: expected 3 numbers, got {len(o.shape.axis)}")
            if not math.hypot(*o.shape.axis) > 1e-9:
                raise ScenarioError(f"{where}: must be a non-zero direction")


def check_obstacles(obstacles) -> None:
    """Names used once, positive radii and 3-D motions (the shapes: :func:`check_shapes`)."""
    names = set()
    for i, o in enumerate(obstacles):
        where = f"obstacles[{i}]"
        if o.name in names:
            raise ScenarioError(f"{where}.name: {o.name!r} is used twice")
        names.add(o.name)
        check_positive(o.shape.radius_m, f"{where}.shape.radius_m")
        check_motion(o.motion, 3, f"{where}.motion")
