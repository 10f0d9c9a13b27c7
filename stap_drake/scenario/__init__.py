"""Scenario schema: what a run is made of, loaded from YAML.

Loading follows Drake's ``hardware_sim``: the file first (optionally one
named entry of it), then override text, each with ``yaml_load_typed`` so an
unknown key is an error. Lengths are metres, angles radians unless a field
name says ``_deg``. Motions and hardware backends are YAML-tagged variants,
e.g. ``motion: !Circle {center: [0.2, 0.3, 0.0], radius_m: 0.05, period_s: 8}``.

The scenario composes the seams' configurations: each field's struct and its
checks live with the seam (:mod:`stap_drake.sources.config` for ``target``
and ``obstacles``, :mod:`stap_drake.perception.config` for ``perception``,
...). Here are only the loading (:mod:`~stap_drake.scenario.yaml_check`
names the field and the line of a schema mismatch), the checks that cross
seams, and the one :func:`~stap_drake.scenario.preflight.preflight` against
the arm's model.
"""

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from pydrake.common.yaml import yaml_load_typed

from stap_drake.avoidance.config import check_avoidance
from stap_drake.errors import ScenarioError, check_positive
from stap_drake.hardware.config import LcmHardware, SimHardware, check_hardware
from stap_drake.perception.config import Camera, Lcm, Scripted, validate_perception

# The planner seam's struct: from stap_drake.planner.config once that module holds it.
from stap_drake.planner.config import PlannerParams, check_planner
from stap_drake.scenario.preflight import preflight
from stap_drake.scenario.presets import (
    DEFAULT_PRESET,
    check_preset,
    preset_planner,
    switch_preset,
)
from stap_drake.scenario.yaml_check import check_document, first_line, parse
from stap_drake.sources.config import (
    Capsule,
    ObstacleSpec,
    TargetSpec,
    check_obstacles,
    check_shapes,
)


@dataclass
class VisualizationParams:
    trail_points: int = 150
    frames_per_second: float = 30.0


@dataclass
class Scenario:
    #: The planner's defaults: ``recommended`` (the package's) or ``paper`` (the literal
    #: reproduction); the ``planner:`` fields the YAML sets override them
    #: (:mod:`stap_drake.scenario.presets`).
    preset: str = DEFAULT_PRESET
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
    perception: Scripted | Camera | Lcm = field(default_factory=Scripted)
    visualization: VisualizationParams = field(default_factory=VisualizationParams)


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
        raw, node = parse(str(path), filename=str(path))
        check_document(str(path), raw, node, Scenario, child_name=scenario_name)
        entry = raw[scenario_name] if scenario_name is not None else raw
        # The preset sets the planner's defaults; the file's fields override them.
        # An override's preset is the file's too (the file's fields still win).
        preset = _preset_of(entry, str(path))
        preset = _named_preset(scenario_text) or preset or DEFAULT_PRESET
        scenario = Scenario(preset=preset, planner=preset_planner(preset))
        try:
            scenario = yaml_load_typed(
                schema=Scenario,
                filename=str(path),
                child_name=scenario_name,
                defaults=scenario,
            )
        except Exception as e:  # pydrake raises RuntimeError/KeyError/TypeError here
            raise ScenarioError(f"{path}: {first_line(e)}") from None
        scenario = dataclasses.replace(scenario, preset=preset)
    if scenario_text:
        return override_scenario(scenario, scenario_text)
    validate(scenario)
    return scenario


def override_scenario(base: Scenario, text: str, where: str = "--scenario-text") -> Scenario:
    """A new, validated scenario: ``base`` with the YAML ``text`` merged in.

    ``base`` is not modified. Errors name ``where`` and the field.
    """
    raw, node = parse(where, data=text)
    check_document(where, raw, node, Scenario)
    preset = _preset_of(raw, where)
    if preset is not None and preset != base.preset:
        # The new preset's defaults, under the fields the text sets.
        old = check_preset(base.preset)
        base = dataclasses.replace(
            base, preset=preset, planner=switch_preset(base.planner, old, preset)
        )
    try:
        scenario = yaml_load_typed(schema=Scenario, data=text, defaults=base)
    except Exception as e:
        raise ScenarioError(f"{where}: {first_line(e)}") from None
    validate(scenario)
    return scenario


def _preset_of(raw, where: str) -> str | None:
    """The checked ``preset:`` of a parsed document (None where it names none)."""
    if not isinstance(raw, dict) or "preset" not in raw:
        return None
    return check_preset(raw["preset"], f"{where}: preset")


def _named_preset(text: str | None) -> str | None:
    """The ``preset:`` of override text (checked), or None."""
    if not text:
        return None
    raw, _ = parse("--scenario-text", data=text)
    return _preset_of(raw, "--scenario-text")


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


def validate(s: Scenario, num_joints: int | None = None, target_size: int | None = None) -> None:
    """Checks values that the YAML schema cannot; raises ScenarioError.

    Args:
        s: the scenario.
        num_joints, target_size: the arm's joint count and task size (3
            planar, 6 spatial) if already known (then the model is not
            loaded and the start is not checked against its limits).
    """
    _check_finite(s, "")
    check_preset(s.preset)
    target_size = preflight(s, num_joints, target_size)
    check_positive(s.duration_s, "duration_s")
    check_hardware(s.hardware)
    check_shapes(s.obstacles)
    check_planner(s.planner)
    check_avoidance(s.planner)
    check_obstacles(s.obstacles)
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
