"""Scenario schema: what a run is made of, loaded from YAML.

Loading follows Drake's ``hardware_sim``: the file first (optionally one
named entry of it), then override text, each with ``yaml_load_typed`` so an
unknown key is an error. Lengths are metres, angles radians unless a field
name says ``_deg``. Motions and hardware backends are YAML-tagged variants,
e.g. ``motion: !Circle {center: [0.2, 0.3, 0.0], radius_m: 0.05, period_s: 8}``.
"""

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from pydrake.common.yaml import yaml_load_typed

from stap_drake.planner import PlannerParams


class ScenarioError(ValueError):
    """A scenario is malformed; the message names the field."""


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

    The speed ramps up smoothly over ``ramp_s`` so the velocity is continuous.
    """

    center: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    radius_m: float = 0.05
    period_s: float = 10.0
    phase_rad: float = 0.0
    start_time_s: float = 0.0
    ramp_s: float = 1.0


Motion = Static | ConstantVelocity | Waypoints | Circle


# ------------------------------------------------------------------ objects
@dataclass
class TargetSpec:
    """The tracked object: planar pose ``(x, y, phi)``."""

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
class ObstacleSpec:
    name: str = "obstacle"
    shape: Sphere | Cylinder = field(default_factory=Sphere)
    #: Motion of the obstacle centre ``(x, y, z)``.
    motion: Motion = field(default_factory=Static)


# ------------------------------------------------------------------ hardware
@dataclass
class SimHardware:
    """The arm simulated by a discrete MultibodyPlant with joint PD drivers."""

    plant_time_step_s: float = 0.001
    bus_period_s: float = 0.001
    #: Joint driver gains (N m/rad, N m s/rad), as a position/velocity servo.
    kp: float = 400.0
    kd: float = 8.0


@dataclass
class LcmHardware:
    """A real (or separately simulated) arm over LCM (``lcmt_iiwa_*`` messages)."""

    lcm_url: str = "udpm://239.255.76.67:7667?ttl=0"
    command_channel: str = "IIWA_COMMAND"
    status_channel: str = "IIWA_STATUS"
    bus_period_s: float = 0.005
    status_timeout_s: float = 0.1
    first_status_timeout_s: float = 10.0
    #: The adapter never commands a joint farther than this from its last measured
    #: position (radians); keep it below the driver's own jump refusal threshold.
    max_command_jump_rad: float = 0.1


@dataclass
class VisualizationParams:
    trail_points: int = 150
    frames_per_second: float = 30.0


@dataclass
class Scenario:
    model: str = "planar7"
    q0_deg: list[float] = field(default_factory=lambda: [-1.0, 5, 8, 10, 10, 20, 20])
    duration_s: float = 20.0
    planner: PlannerParams = field(default_factory=PlannerParams)
    #: Track the attitude ``phi`` (N = 3) or only the position (N = 2).
    track_attitude: bool = True
    target: TargetSpec = field(default_factory=TargetSpec)
    obstacles: list[ObstacleSpec] = field(default_factory=list)
    hardware: SimHardware | LcmHardware = field(default_factory=SimHardware)
    visualization: VisualizationParams = field(default_factory=VisualizationParams)


# ------------------------------------------------------------------ loading
def _first_line(e: Exception) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def load_scenario(
    filename: str | Path | None = None,
    *,
    scenario_name: str | None = None,
    scenario_text: str | None = None,
) -> Scenario:
    """Loads and validates a scenario.

    Args:
        filename: YAML file: one scenario, or a map of named scenarios.
        scenario_name: entry of that map to use.
        scenario_text: YAML overrides applied on top (e.g. ``"{duration_s: 5}"``).

    Returns:
        The validated scenario.

    Raises:
        ScenarioError: with one line naming the file and field that is wrong.
    """
    scenario = Scenario()
    if filename is not None:
        path = Path(filename)
        if not path.is_file():
            raise ScenarioError(f"{path}: scenario file not found")
        try:
            scenario = yaml_load_typed(
                schema=Scenario,
                filename=str(path),
                child_name=scenario_name,
                defaults=scenario,
            )
        except Exception as e:  # pydrake raises RuntimeError/KeyError/TypeError here
            raise ScenarioError(f"{path}: {_first_line(e)}") from None
    if scenario_text:
        return override_scenario(scenario, scenario_text)
    validate(scenario)
    return scenario


def override_scenario(base: Scenario, text: str, where: str = "--scenario-text") -> Scenario:
    """A new, validated scenario: ``base`` with the YAML ``text`` merged in.

    ``base`` is not modified. Errors name ``where`` and the field.
    """
    try:
        scenario = yaml_load_typed(schema=Scenario, data=text, defaults=base)
    except Exception as e:
        raise ScenarioError(f"{where}: {_first_line(e)}") from None
    validate(scenario)
    return scenario


def _check_finite(value, where: str):
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return
    if isinstance(value, int | float):
        if not math.isfinite(value):
            raise ScenarioError(f"{where}: must be a finite number, got {value}")
        return
    if isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _check_finite(v, f"{where}[{i}]")
        return
    if dataclasses.is_dataclass(value):
        for f in dataclasses.fields(value):
            _check_finite(getattr(value, f.name), f"{where}.{f.name}" if where else f.name)


def _positive(value, where):
    if not value > 0:
        raise ScenarioError(f"{where}: must be > 0, got {value}")


def _check_motion(m, dim: int, where: str):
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
        _positive(m.radius_m, f"{where}.radius_m")
        _positive(m.period_s, f"{where}.period_s")
        if m.ramp_s < 0:
            raise ScenarioError(f"{where}.ramp_s: must be >= 0")


def validate(s: Scenario, num_joints: int | None = None) -> None:
    """Checks values that the YAML schema cannot; raises ScenarioError."""
    _check_finite(s, "")
    if num_joints is None:
        from stap_drake.models import num_joints_of

        try:
            num_joints = num_joints_of(s.model)
        except Exception as e:
            raise ScenarioError(f"model: {_first_line(e)}") from None
    if len(s.q0_deg) != num_joints:
        raise ScenarioError(
            f"q0_deg: expected {num_joints} joint angles for model {s.model!r}, got {len(s.q0_deg)}"
        )
    _positive(s.duration_s, "duration_s")
    p = s.planner
    for name in (
        "k_a",
        "rho",
        "eta_d",
        "period_s",
        "task_length_unit_m",
        "d_m_m",
        "limit_shaping_tau_s",
        "fixed_proportion_gain",
    ):
        _positive(getattr(p, name), f"planner.{name}")
    for name in ("k_r", "eta_p", "lambda_sq", "epsilon"):
        if getattr(p, name) < 0:
            raise ScenarioError(f"planner.{name}: must be >= 0")
    if not 0 < p.limit_fraction <= 1:
        raise ScenarioError("planner.limit_fraction: must be in (0, 1]")
    from stap_drake.laws import ALL_LAWS

    if p.law not in ALL_LAWS:
        raise ScenarioError(f"planner.law: {p.law!r} is not one of {', '.join(ALL_LAWS)}")
    if p.form not in ("robust", "literal"):
        raise ScenarioError(f"planner.form: {p.form!r} is not 'robust' or 'literal'")
    if p.avoidance_form not in ("robust", "literal"):
        raise ScenarioError(f"planner.avoidance_form: {p.avoidance_form!r} is not robust/literal")
    _check_motion(s.target.motion, 3, "target.motion")
    names = set()
    for i, o in enumerate(s.obstacles):
        where = f"obstacles[{i}]"
        if o.name in names:
            raise ScenarioError(f"{where}.name: {o.name!r} is used twice")
        names.add(o.name)
        _positive(o.shape.radius_m, f"{where}.shape.radius_m")
        _check_motion(o.motion, 3, f"{where}.motion")
    hw = s.hardware
    _positive(hw.bus_period_s, "hardware.bus_period_s")
    if isinstance(hw, SimHardware):
        _positive(hw.plant_time_step_s, "hardware.plant_time_step_s")
    else:
        _positive(hw.status_timeout_s, "hardware.status_timeout_s")
        _positive(hw.first_status_timeout_s, "hardware.first_status_timeout_s")
    if s.visualization.trail_points < 0:
        raise ScenarioError("visualization.trail_points: must be >= 0")
    _positive(s.visualization.frames_per_second, "visualization.frames_per_second")
