"""The safe avoidance is the default: the damper form for every model.

A scenario that names no ``avoidance_form`` gets the damper form (docs/AVOIDANCE.md)
whatever its arm: the planar arm, the iiwa14 and a user's own URDF; the paper's
literal eq. 3 is one named preset away (``preset: paper``).
"""

import dataclasses
from pathlib import Path

from test_own_arm import own_arm_urdf

from stap_drake.avoidance.forms import make_avoidance
from stap_drake.experiments.crossings.families import make_crossings
from stap_drake.numerics.params import AVOID_DAMPER, AVOID_SUMMED
from stap_drake.planner.config import PlannerParams
from stap_drake.scenario import Scenario, load_scenario, override_scenario
from stap_drake.scenario.presets import PRESETS
from stap_drake.simulate import run_scenario

REPO = Path(__file__).resolve().parents[1]
SPATIAL = (
    "q0_deg: [0, 30, 0, -60, 0, 40, 0], "
    "target: {motion: !Static {position: [0.4, 0.0, 0.6, 0.0, 3.14159, 0.0]}}, "
)
SPHERE = "{name: o, shape: !Sphere {radius_m: 0.01}, motion: !Static {position: [0.3, 0.2, 0.0]}}"


def _scenario(model_text: str):
    return load_scenario(scenario_text="{" + model_text + "obstacles: [" + SPHERE + "]}")


def _models(tmp_path):
    urdf = tmp_path / "my_arm.urdf"
    urdf.write_text(own_arm_urdf())
    return {
        "planar7": "",
        "iiwa14": f"model: iiwa14, {SPATIAL}",
        "own URDF": f"model: '{urdf}', ee_frame: tool, {SPATIAL}",
    }


def test_the_default_form_is_the_damper_form_for_every_model(tmp_path):
    """The loaded planner and the avoidance the diagram builds from it run the damper
    form (the numeric core's ``AVOID_DAMPER``) on each arm; ``preset: paper`` still runs
    eq. 3 as printed. Would fail with ``robust`` as the default (what shipped before)."""
    for name, text in _models(tmp_path).items():
        s = _scenario(text)
        assert s.preset == "recommended", name
        assert s.planner.avoidance_form == "damper", name
        avoidance = make_avoidance(s.planner, s.model, s.obstacles, s.ee_frame)
        assert avoidance.core_mode == AVOID_DAMPER, name
        paper = override_scenario(s, "{preset: paper}")
        assert paper.planner.avoidance_form == "literal", name
        literal = make_avoidance(paper.planner, paper.model, paper.obstacles, paper.ee_frame)
        assert literal.core_mode == AVOID_SUMMED, name


def test_the_defaults_agree_everywhere():
    """The recommended preset, ``PlannerParams()``, ``Scenario()`` and a crossing family
    built without an override all name the damper form."""
    assert PRESETS["recommended"]["avoidance_form"] == "damper"
    assert PlannerParams().avoidance_form == "damper"
    assert Scenario().planner.avoidance_form == "damper"
    assert load_scenario().planner.avoidance_form == "damper"
    (crossing,) = make_crossings(1, 0)
    assert crossing.planner.avoidance_form == "damper"


def test_the_shipped_moving_scenarios_run_the_damper_form():
    """fig11 pins it; iiwa_moving and its camera twin get it (the default)."""
    for name in ("fig11", "iiwa_moving", "iiwa_moving_vision"):
        s = load_scenario(REPO / "diagrams" / f"{name}.yaml")
        assert s.planner.avoidance_form == "damper", name


def test_a_users_arm_avoids_a_crossing_with_no_avoidance_override(tmp_path):
    """One crossing through a link of a user's URDF arm, with the defaults alone: no
    contact (SceneGraph clearance, every 5 ms, > 0); the same run with ``avoidance:
    false`` hits the arm (the check can fail)."""
    urdf = tmp_path / "my_arm.urdf"
    urdf.write_text(own_arm_urdf())
    (s,) = make_crossings(1, 0, model=str(urdf), ee_frame="tool", speed_range=(0.08, 0.1))
    s = dataclasses.replace(s, duration_s=4.0)
    assert s.planner.avoidance_form == "damper"
    on = run_scenario(s, None, progress=False, log_period_s=0.005)
    assert not on["collided"] and on["min_clearance_m"] > 0.0
    off = override_scenario(s, "{planner: {avoidance: false}}")
    assert run_scenario(off, None, progress=False, log_period_s=0.005)["collided"]
