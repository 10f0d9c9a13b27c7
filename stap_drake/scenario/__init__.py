"""Scenario schema: what a run is made of, loaded from YAML.

Loading follows Drake's ``hardware_sim``: the file first (optionally one
named entry of it), then override text, each with ``yaml_load_typed`` so an
unknown key is an error. Lengths are metres, angles radians unless a field
name says ``_deg``. Motions and hardware backends are YAML-tagged variants,
e.g. ``motion: !Circle {center: [0.2, 0.3, 0.0], radius_m: 0.05, period_s: 8}``.
"""

import collections.abc
import dataclasses
import difflib
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from pydrake.common import pretty_class_name
from pydrake.common.yaml import yaml_load, yaml_load_typed

from stap_drake.errors import ScenarioError, check_positive
from stap_drake.perception.config import Camera, Scripted, validate_perception
from stap_drake.planner import DAMPINGS, PlannerParams
from stap_drake.sources.config import (
    Capsule,
    ObstacleSpec,
    TargetSpec,
    check_motion,
    check_obstacles,
    check_shapes,
    motion_size,
)


# ------------------------------------------------------------------ hardware
@dataclass
class SimHardware:
    """The arm simulated by a discrete MultibodyPlant with joint PD drivers."""

    plant_time_step_s: float = 0.001
    bus_period_s: float = 0.001
    #: Joint driver gains (N m/rad, N m s/rad), as a position/velocity servo;
    #: None: the model's (``stap_drake.models.servo_gains``: 400 / 8 for planar7,
    #: 20000 / 400 for iiwa14).
    kp: float | None = None
    kd: float | None = None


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
    #: 0: the planner process runs at normal priority; 1-99: its loop runs under
    #: SCHED_FIFO at this priority with memory locked (needs CAP_SYS_NICE; see
    #: :mod:`stap_drake.hardware.realtime`).
    realtime_priority: int = 0


@dataclass
class VisualizationParams:
    trail_points: int = 150
    frames_per_second: float = 30.0


@dataclass
class Scenario:
    #: A shipped model (planar7, iiwa14), a URDF/SDF path or a package:// URL.
    model: str = "planar7"
    #: Name of the end-effector frame in the model.
    ee_frame: str = "ee"
    q0_deg: list[float] = field(default_factory=lambda: [-1.0, 5, 8, 10, 10, 20, 20])
    duration_s: float = 20.0
    planner: PlannerParams = field(default_factory=PlannerParams)
    #: Track the attitude ``phi`` (N = 3) or only the position (N = 2).
    track_attitude: bool = True
    target: TargetSpec = field(default_factory=TargetSpec)
    obstacles: list[ObstacleSpec] = field(default_factory=list)
    hardware: SimHardware | LcmHardware = field(default_factory=SimHardware)
    #: Where the planner's target and obstacles come from (``!Scripted`` truth or
    #: ``!Camera``: see :mod:`stap_drake.perception`).
    perception: Scripted | Camera = field(default_factory=Scripted)
    visualization: VisualizationParams = field(default_factory=VisualizationParams)


# ------------------------------------------------------------------ loading
def _first_line(e: Exception) -> str:
    text = str(e).strip().splitlines()
    return text[0] if text else type(e).__name__


def variant_tags(annotation) -> list[str]:
    """The YAML tags a tagged field accepts, from its type annotation.

    ``Static | ConstantVelocity`` gives ``["!Static", "!ConstantVelocity"]``
    (the names ``yaml_load_typed`` matches tags against); a field that is not
    a union of classes gives ``[]``.
    """
    return [
        f"!{pretty_class_name(a).split('[', 1)[0]}"
        for a in typing.get_args(annotation)
        if isinstance(a, type) and a is not type(None) and a not in _SCALARS
    ]


_SCALARS = (bool, int, float, str)


class _Problem(Exception):
    """A schema mismatch at ``path`` (a list of keys and indices) of the YAML data."""

    def __init__(self, path: list, message: str, *, at_key: bool = False, repeated=False):
        super().__init__(message)
        self.path = path
        self.message = message
        #: Point at the key itself (an unknown key) rather than at its value.
        self.at_key = at_key
        #: Point at the key's last occurrence (a repeated key).
        self.repeated = repeated


def _dotted(path: list) -> str:
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _kind(value) -> str:
    if isinstance(value, dict):
        tag = value.get("_tag")
        return f"a mapping tagged {tag}" if tag else "a mapping"
    if isinstance(value, list):
        return "a list"
    if value is None:
        return "null"
    return repr(value)


def _check_yaml(value, schema, path: list) -> None:
    """Checks raw YAML data (``pydrake.common.yaml.yaml_load``) against ``schema``.

    Mirrors what ``yaml_load_typed`` accepts, but raises a :class:`_Problem`
    that knows where it is, so the message can name the dotted path (and the
    line) instead of the last key. Tag lists come from the type annotations,
    so every tagged field, present or future, is covered.
    """
    origin, args = typing.get_origin(schema), typing.get_args(schema)
    if schema is typing.Any:
        return
    if schema in (float, int):
        if isinstance(value, bool) or not isinstance(value, int | float | str):
            raise _Problem(path, f"expected a number, got {_kind(value)}")
        if isinstance(value, str):
            try:
                schema(value)
            except ValueError:
                raise _Problem(path, f"expected a number, got {value!r}") from None
        elif schema is int and isinstance(value, float) and not value.is_integer():
            raise _Problem(path, f"expected an integer, got {value!r}")
        return
    if schema is bool:
        if not isinstance(value, bool) and value not in ("true", "false"):
            raise _Problem(path, f"expected true or false, got {_kind(value)}")
        return
    if schema is str:
        if not isinstance(value, str):
            raise _Problem(path, f"expected a string, got {_kind(value)}")
        return
    if origin in (list, typing.List):  # noqa: UP006 -- matches what pydrake accepts
        if not isinstance(value, list):
            raise _Problem(path, f"expected a list, got {_kind(value)}")
        for i, item in enumerate(value):
            _check_yaml(item, args[0], [*path, i])
        return
    if origin in (dict, collections.abc.Mapping):
        if not isinstance(value, dict):
            raise _Problem(path, f"expected a mapping, got {_kind(value)}")
        for key, item in value.items():
            _check_yaml(item, args[1], [*path, key])
        return
    if origin in (typing.Union, types.UnionType):
        options = [a for a in args if a is not type(None)]
        if value is None:
            if type(None) in args:
                return
            raise _Problem(path, "expected a value, got null")
        if len(options) == 1:  # Optional[X]
            _check_yaml(value, options[0], path)
            return
        tags = variant_tags(schema)
        if isinstance(value, dict) and "_tag" in value:
            tag = value["_tag"]
            for option in options:
                if f"!{pretty_class_name(option).split('[', 1)[0]}" == tag:
                    _check_yaml({k: v for k, v in value.items() if k != "_tag"}, option, path)
                    return
            raise _Problem(path, f"unknown tag {tag}; expected one of {', '.join(tags)}")
        if isinstance(value, dict):
            _check_yaml(value, options[0], path)  # untagged: the first option, as pydrake
            return
        if type(value) in args or not tags:
            return
        raise _Problem(path, f"expected one of {', '.join(tags)}, got {_kind(value)}")
    if dataclasses.is_dataclass(schema):
        name = schema.__name__
        if not isinstance(value, dict):
            raise _Problem(path, f"expected a mapping of {name} fields, got {_kind(value)}")
        if "_tag" in value:
            raise _Problem(path, f"{name} takes no tag, got {value['_tag']}")
        hints = typing.get_type_hints(schema)
        fields = [f.name for f in dataclasses.fields(schema)]
        for key, item in value.items():
            if key not in fields:
                close = difflib.get_close_matches(str(key), fields, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise _Problem([*path, key], f"unknown field{hint}", at_key=True)
            _check_yaml(item, hints[key], [*path, key])
        return
    # Anything else (Path, numpy arrays, ...) is left to yaml_load_typed.


def _check_unique_keys(node, path: list) -> None:
    """PyYAML keeps the last of repeated keys silently; a scenario must not repeat one."""
    if isinstance(node, yaml.MappingNode):
        seen = set()
        for key, child in node.value:
            if key.value in seen:
                raise _Problem([*path, key.value], "repeated key", at_key=True, repeated=True)
            seen.add(key.value)
            _check_unique_keys(child, [*path, key.value])
    elif isinstance(node, yaml.SequenceNode):
        for i, child in enumerate(node.value):
            _check_unique_keys(child, [*path, i])


def _node_mark(node, path: list, at_key: bool, repeated: bool = False):
    """The start mark of the YAML node at ``path`` (or of the deepest one that exists).

    ``at_key``: the mark of the last key rather than of its value;
    ``repeated``: of the last occurrence of that key (a repeated key).
    """
    mark = node.start_mark if node is not None else None
    for i, part in enumerate(path):
        final = i == len(path) - 1
        if isinstance(node, yaml.MappingNode):
            matches = [(k, v) for k, v in node.value if k.value == part]
            if not matches:
                return mark
            key, node = matches[-1] if final and repeated else matches[0]
            mark = key.start_mark if final and at_key else node.start_mark
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int):
            if part >= len(node.value):
                return mark
            node = node.value[part]
            mark = node.start_mark
        else:
            return mark
    return mark


def _at(mark) -> str:
    return f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""


def _parse(where: str, *, data: str | None = None, filename: str | None = None):
    """Parses YAML text or a file into (raw data, node tree); syntax errors name line and column."""
    text = data if data is not None else Path(filename).read_text()
    try:
        empty = not text.strip()  # pydrake's yaml_load takes "" for "no data given"
        raw = None if empty else yaml_load(data=text)
        node = None if empty else yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as e:
        context = f" ({e.context})" if e.context else ""
        raise ScenarioError(f"{where}, {_at(e.problem_mark)}: {e.problem}{context}") from None
    except yaml.YAMLError as e:
        raise ScenarioError(f"{where}: {_first_line(e)}") from None
    return raw, node


def _check_document(where: str, raw, node, *, child_name: str | None = None) -> None:
    """Checks a parsed scenario document; raises ScenarioError naming path and line."""
    if child_name is not None:
        if not isinstance(raw, dict) or child_name not in raw:
            names = ", ".join(str(k) for k in raw) if isinstance(raw, dict) else ""
            raise ScenarioError(
                f"{where}: --scenario-name {child_name!r} is not an entry of the file"
                + (f" (entries: {names})" if names else "")
            )
        raw = raw[child_name]
        node = _child_node(node, child_name)
        where = f"{where} [{child_name}]"
    try:
        _check_unique_keys(node, [])
        _check_yaml(raw, Scenario, [])
    except _Problem as p:
        mark = _node_mark(node, p.path, p.at_key, p.repeated)
        at = f", {_at(mark)}" if mark is not None else ""
        name = _dotted(p.path)
        field_part = f"{name}: " if name else ""
        raise ScenarioError(f"{where}{at}: {field_part}{p.message}") from None


def _child_node(node, name):
    if isinstance(node, yaml.MappingNode):
        for key, child in node.value:
            if key.value == name:
                return child
    return None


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
        ScenarioError: with one line naming the file, the field's dotted path
            and, for YAML errors, the line and column.
    """
    scenario = Scenario()
    if filename is not None:
        path = Path(filename)
        if not path.is_file():
            raise ScenarioError(f"{path}: scenario file not found")
        raw, node = _parse(str(path), filename=str(path))
        _check_document(str(path), raw, node, child_name=scenario_name)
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
    raw, node = _parse(where, data=text)
    _check_document(where, raw, node)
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


def _nonnegative(value, where):
    if not (math.isfinite(value) and value >= 0.0):
        raise ScenarioError(f"{where}: must be finite and >= 0, got {value}")


def check_start_deg(q0_deg, plant, model: str, where: str = "q0_deg") -> None:
    """Raises ScenarioError unless a start configuration lies inside the joint limits.

    Args:
        q0_deg: joint angles in degrees, one per position of ``plant``.
        plant: finalized plant of the arm alone.
        model: the model's name, for the message.
        where: the field or option named in the message.
    """
    from pydrake.multibody.tree import JointIndex

    names = [""] * plant.num_positions()
    for i in range(plant.num_joints()):
        joint = plant.get_joint(JointIndex(i))
        for k in range(joint.num_positions()):
            names[joint.position_start() + k] = joint.name()
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    for i, q in enumerate(q0_deg):
        if not math.isfinite(q):
            raise ScenarioError(f"{where}[{i}]: must be a finite number, got {q}")
        # 1e-9 rad: a start given exactly at a limit in degrees is inside.
        if not lower[i] - 1e-9 <= math.radians(q) <= upper[i] + 1e-9:
            raise ScenarioError(
                f"{where}[{i}]: {q:g} deg is outside the joint limits "
                f"[{math.degrees(lower[i]):.4g}, {math.degrees(upper[i]):.4g}] of model "
                f"{model!r} (joint {names[i]!r})"
            )


def _check_hardware(hw) -> None:
    """Hardware values that would otherwise fail only when the diagram is built."""
    if isinstance(hw, SimHardware):
        # Drake aborts the process on negative servo gains (set_controller_gains).
        if hw.kp is not None and not hw.kp > 0:
            raise ScenarioError(f"hardware.kp: must be > 0, got {hw.kp}")
        if hw.kd is not None and not hw.kd >= 0:
            raise ScenarioError(f"hardware.kd: must be >= 0, got {hw.kd}")
    elif isinstance(hw, LcmHardware):
        from stap_drake.hardware.lcm_bus import check_config

        try:
            check_config(hw)
        except ValueError as e:
            raise ScenarioError(_first_line(e)) from None


def validate(s: Scenario, num_joints: int | None = None, target_size: int | None = None) -> None:
    """Checks values that the YAML schema cannot; raises ScenarioError.

    Args:
        s: the scenario.
        num_joints, target_size: the arm's joint count and task size (3
            planar, 6 spatial) if already known (then the model is not
            loaded and the start is not checked against its limits).
    """
    _check_finite(s, "")
    plant = None
    if num_joints is not None and target_size is None:
        # The model is not loaded: take the target's own size if it is a task's.
        n = motion_size(s.target.motion)
        target_size = n if n in (3, 6) else 3
    if num_joints is None:
        from stap_drake.hardware import make_controller_plant
        from stap_drake.models import check_arm
        from stap_drake.task import is_planar_arm

        try:
            plant = make_controller_plant(s.model)
            check_arm(plant, s.ee_frame, s.model)
        except Exception as e:
            raise ScenarioError(f"model: {_first_line(e)}") from None
        num_joints = plant.num_positions()
        target_size = 3 if is_planar_arm(plant) else 6
    if len(s.q0_deg) != num_joints:
        raise ScenarioError(
            f"q0_deg: expected {num_joints} joint angles for model {s.model!r}, got {len(s.q0_deg)}"
        )
    if plant is not None:
        check_start_deg(s.q0_deg, plant, s.model)
    check_positive(s.duration_s, "duration_s")
    _check_hardware(s.hardware)
    check_shapes(s.obstacles)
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
        "damping_sigma_threshold",
        "avoidance_urgency_s",
        "passing_max_speed_rad_s",
    ):
        check_positive(getattr(p, name), f"planner.{name}")
    for name in (
        "k_r",
        "eta_p",
        "lambda_sq",
        "epsilon",
        "damping_lambda_max_sq",
        "joint_centering_speed_rad_s",
    ):
        if getattr(p, name) < 0:
            raise ScenarioError(f"planner.{name}: must be >= 0")
    if not 0 < p.limit_fraction <= 1:
        raise ScenarioError("planner.limit_fraction: must be in (0, 1]")
    from stap_drake.laws import ALL_LAWS

    if p.law not in ALL_LAWS:
        raise ScenarioError(f"planner.law: {p.law!r} is not one of {', '.join(ALL_LAWS)}")
    if p.form not in ("robust", "literal"):
        raise ScenarioError(f"planner.form: {p.form!r} is not 'robust' or 'literal'")
    if p.damping not in DAMPINGS:
        raise ScenarioError(f"planner.damping: {p.damping!r} is not one of {', '.join(DAMPINGS)}")
    if p.characteristic_length_m < 0:
        raise ScenarioError("planner.characteristic_length_m: must be >= 0 (0: the arm's reach)")
    if p.avoidance_form not in ("robust", "literal", "passing", "damper"):
        raise ScenarioError(
            f"planner.avoidance_form: {p.avoidance_form!r} is not robust/literal/passing/damper"
        )
    from stap_drake.task import ATTITUDE_BRANCHES

    if p.attitude_branch not in ATTITUDE_BRANCHES:
        raise ScenarioError(
            f"planner.attitude_branch: {p.attitude_branch!r} is not one of"
            f" {', '.join(ATTITUDE_BRANCHES)}"
        )
    from stap_drake.core import PASSING_ESCAPES

    if p.passing_escape not in PASSING_ESCAPES:
        raise ScenarioError(
            f"planner.passing_escape: {p.passing_escape!r} is not one of "
            f"{', '.join(PASSING_ESCAPES)}"
        )
    from stap_drake.core import PASSING_SPEED_BOUNDS

    if p.passing_speed_bound not in PASSING_SPEED_BOUNDS:
        raise ScenarioError(
            f"planner.passing_speed_bound: {p.passing_speed_bound!r} is not one of "
            f"{', '.join(PASSING_SPEED_BOUNDS)}"
        )
    if not (math.isfinite(p.passing_normal_weight) and p.passing_normal_weight >= 1.0):
        raise ScenarioError(
            f"planner.passing_normal_weight: must be finite and >= 1, got {p.passing_normal_weight}"
        )
    if p.damper_pairs not in ("closest", "links"):
        raise ScenarioError(
            f"planner.damper_pairs: {p.damper_pairs!r} is not one of closest, links"
        )
    if p.damper_profile not in ("linear", "braking"):
        raise ScenarioError(
            f"planner.damper_profile: {p.damper_profile!r} is not one of linear, braking"
        )
    if not (math.isfinite(p.damper_brake_m_s2) and p.damper_brake_m_s2 > 0.0):
        raise ScenarioError(
            f"planner.damper_brake_m_s2: must be finite and > 0, got {p.damper_brake_m_s2}"
        )
    _nonnegative(p.damper_sweep_horizon_s, "planner.damper_sweep_horizon_s")
    if p.damper_nominal not in ("passing", "none"):
        raise ScenarioError(
            f"planner.damper_nominal: {p.damper_nominal!r} is not one of passing, none"
        )
    if not (
        math.isfinite(p.damper_safety_m)
        and math.isfinite(p.damper_influence_m)
        and 0.0 <= p.damper_safety_m < p.damper_influence_m
    ):
        raise ScenarioError(
            "planner.damper_safety_m: must be >= 0 and below planner.damper_influence_m, got "
            f"{p.damper_safety_m} and {p.damper_influence_m}"
        )
    if not (
        math.isfinite(p.damper_safety_min_m) and 0.0 <= p.damper_safety_min_m <= p.damper_safety_m
    ):
        raise ScenarioError(
            "planner.damper_safety_min_m: must be >= 0 and at most planner.damper_safety_m, "
            f"got {p.damper_safety_min_m} and {p.damper_safety_m}"
        )
    _nonnegative(p.damper_safety_time_s, "planner.damper_safety_time_s")
    _nonnegative(p.damper_accel_horizon_s, "planner.damper_accel_horizon_s")
    _nonnegative(p.damper_speed_m_s, "planner.damper_speed_m_s")
    from stap_drake.planner import BACKENDS

    if p.backend not in BACKENDS:
        raise ScenarioError(f"planner.backend: {p.backend!r} is not one of {', '.join(BACKENDS)}")
    check_motion(s.target.motion, target_size, "target.motion")
    check_obstacles(s.obstacles)
    hw = s.hardware
    check_positive(hw.bus_period_s, "hardware.bus_period_s")
    if isinstance(hw, SimHardware):
        check_positive(hw.plant_time_step_s, "hardware.plant_time_step_s")
    else:
        check_positive(hw.status_timeout_s, "hardware.status_timeout_s")
        check_positive(hw.first_status_timeout_s, "hardware.first_status_timeout_s")
        from stap_drake.hardware.realtime import check_priority

        problem = check_priority(hw.realtime_priority, "hardware.realtime_priority")
        if problem:
            raise ScenarioError(problem)
    validate_perception(
        s.perception, len(s.obstacles), ScenarioError, s.model, spatial=target_size == 6
    )
    if isinstance(s.perception, Camera):
        for i, o in enumerate(s.obstacles):
            if isinstance(o.shape, Capsule):
                raise ScenarioError(
                    f"obstacles[{i}].shape: !Capsule is not seen by perception: !Camera "
                    "(its detector fits spheres and discs); use !Scripted"
                )
    if s.visualization.trail_points < 0:
        raise ScenarioError("visualization.trail_points: must be >= 0")
    check_positive(s.visualization.frames_per_second, "visualization.frames_per_second")
