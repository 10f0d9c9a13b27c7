"""Scenario loading: every bad input is a ScenarioError whose one-line message names the field.

``BAD_INPUTS`` is shared with test_cli.py, which feeds the same inputs to the CLI.
"""

from pathlib import Path

import pytest

from stap_drake.scenario import ScenarioError, load_scenario
from stap_drake.sources.config import Circle, Static

REPO = Path(__file__).resolve().parent.parent
FIG8 = REPO / "diagrams" / "fig8.yaml"

#: id -> (kind, payload, substrings the message must contain).
#: kind "text": --scenario-text on top of fig8.yaml; "file": a YAML file with that content;
#: "missing": a file that does not exist; "name": --scenario-name of the named-map file.
BAD_INPUTS = {
    "unknown_key": ("text", "{bogus_key: 1}", ["bogus_key"]),
    "unknown_nested_key_in_file": ("file", "planner:\n  k_aa: 1.0\n", ["k_aa", "bad.yaml"]),
    "wrong_joint_count": ("text", "{q0_deg: [1, 2, 3]}", ["q0_deg", "7", "3"]),
    "nan_number": ("text", "{duration_s: .nan}", ["duration_s", "finite"]),
    "inf_in_list": ("text", "{q0_deg: [0, 0, 0, .inf, 0, 0, 0]}", ["q0_deg[3]", "finite"]),
    "inf_nested_in_file": ("file", "planner:\n  k_a: -.inf\n", ["planner.k_a", "finite"]),
    "missing_file": ("missing", "no_such_scenario.yaml", ["no_such_scenario.yaml", "not found"]),
    "bad_law": ("text", "{planner: {law: sta_bogus}}", ["planner.law", "sta_bogus"]),
    "bad_form": ("text", "{planner: {form: sloppy}}", ["planner.form", "sloppy"]),
    "bad_preset_in_file": ("file", "preset: fastest\n", ["bad.yaml", "preset", "fastest"]),
    "bad_motion_tag": ("text", "{target: {motion: !Spiral {}}}", ["Spiral", "motion"]),
    "bad_hardware_tag": ("text", "{hardware: !FooHardware {}}", ["FooHardware", "hardware"]),
    "malformed_yaml_text": ("text", "{duration_s: [1, 2", ["--scenario-text"]),
    "malformed_yaml_file": ("file", "duration_s: 5\n  bad: : x\n", ["bad.yaml"]),
    "non_positive_duration": ("text", "{duration_s: 0}", ["duration_s", "> 0"]),
    "unknown_scenario_name": ("name", "nothere", ["nothere"]),
}

NAMED_SCENARIOS = """\
short:
  duration_s: 0.05
  q0_deg: [0, 0, 0, 0, 0, 0, 0]
  target:
    motion: !Circle {center: [0.2, 0.3, 0.0], radius_m: 0.05, period_s: 8}
other:
  duration_s: 3.0
"""


def write_named_file(folder: Path) -> Path:
    path = folder / "named.yaml"
    path.write_text(NAMED_SCENARIOS)
    return path


def materialise(case_id: str, folder: Path) -> dict:
    """The load_scenario keyword arguments (filename, scenario_name, scenario_text) of a case."""
    kind, payload, _ = BAD_INPUTS[case_id]
    if kind == "text":
        return dict(filename=FIG8, scenario_text=payload)
    if kind == "file":
        path = folder / "bad.yaml"
        path.write_text(payload)
        return dict(filename=path)
    if kind == "missing":
        return dict(filename=folder / payload)
    if kind == "name":
        return dict(filename=write_named_file(folder), scenario_name=payload)
    raise AssertionError(kind)


@pytest.mark.parametrize("case_id", sorted(BAD_INPUTS))
def test_bad_input_raises_scenario_error_naming_the_field(case_id, tmp_path):
    kwargs = materialise(case_id, tmp_path)
    with pytest.raises(ScenarioError) as info:
        load_scenario(**kwargs)
    message = str(info.value)
    assert "\n" not in message.strip()
    for part in BAD_INPUTS[case_id][2]:
        assert part in message, f"{part!r} not in {message!r}"


def test_scenario_error_is_a_value_error():
    """Input validation raises a ValueError subclass (never an assert), so callers that
    catch ValueError see it. (pytest.raises(ScenarioError) alone does not check this.)"""
    assert issubclass(ScenarioError, ValueError)
    assert not issubclass(ScenarioError, AssertionError)


def test_fig8_file_loads_with_table2_values():
    s = load_scenario(FIG8)
    assert s.q0_deg == [-1, 5, 8, 10, 10, 20, 20]
    assert isinstance(s.target.motion, Static)
    assert s.target.motion.position == [0.249, 0.279, 1.605]
    p = s.planner
    assert (p.k_a, p.k_r, p.rho, p.eta_p, p.eta_d, p.lambda_sq, p.epsilon) == (
        25.0,
        1.0,
        15.0,
        0.05,
        0.05,
        0.01,
        3.0,
    )


def test_named_scenario_then_override_text(tmp_path):
    path = write_named_file(tmp_path)
    short = load_scenario(path, scenario_name="short")
    assert short.duration_s == 0.05
    assert short.q0_deg == [0, 0, 0, 0, 0, 0, 0]
    assert isinstance(short.target.motion, Circle)
    other = load_scenario(path, scenario_name="other")
    assert other.duration_s == 3.0
    assert other.q0_deg == [-1.0, 5, 8, 10, 10, 20, 20]  # default kept
    # The override text goes on top of the named entry.
    both = load_scenario(path, scenario_name="short", scenario_text="{planner: {k_a: 19.0}}")
    assert both.duration_s == 0.05 and both.planner.k_a == 19.0
    # Loading does not leak state between calls (defaults are not mutated).
    assert load_scenario(path, scenario_name="other").planner.k_a == 25.0


def test_preset_paper_is_the_literal_reproduction_and_explicit_fields_override_it(tmp_path):
    path = tmp_path / "paper.yaml"
    path.write_text("preset: paper\n")
    paper = load_scenario(path)
    assert paper.preset == "paper"
    assert (paper.planner.form, paper.planner.avoidance_form) == ("literal", "literal")
    assert paper.planner.resolved() == dict(
        null_space_damping=False, s_function_on_output=True, limit_shaping=False
    )
    # A field the file sets overrides the preset; the others keep it.
    path.write_text("preset: paper\nplanner: {form: robust}\n")
    mixed = load_scenario(path)
    assert (mixed.planner.form, mixed.planner.avoidance_form) == ("robust", "literal")
    # The preset of the override text applies under the file's own fields.
    over = load_scenario(FIG8, scenario_text="{preset: paper, planner: {avoidance_form: damper}}")
    assert (over.planner.form, over.planner.avoidance_form) == ("robust", "damper")
    # The default preset is today's defaults.
    default = load_scenario(tmp_path / "paper.yaml", scenario_text="{preset: recommended}")
    assert default.preset == "recommended" and default.planner.avoidance_form == "damper"
    assert load_scenario().preset == "recommended"
