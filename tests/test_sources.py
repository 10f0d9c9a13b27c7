"""Scripted sources: the all-static scene runs on Drake primitives with the same values."""

from pathlib import Path

import numpy as np
import pytest

import stap_drake.diagram as diagram_module
from stap_drake.scenario import load_scenario
from stap_drake.simulate import run_scenario
from stap_drake.sources import ScriptedSource, StaticSource, make_scripted_source

DIAGRAMS = Path(__file__).resolve().parents[1] / "diagrams"

STATIC_WITH_OBSTACLE = """
obstacles:
  - motion: !Static {position: [0.3, 0.2, 0.0]}
    shape: {radius_m: 0.03}
"""


def _outputs(system, t):
    ctx = system.CreateDefaultContext()
    ctx.SetTime(t)
    return [
        system.GetOutputPort(n).Eval(ctx) for n in ("target_pose", "target_velocity", "obstacles")
    ]


@pytest.mark.parametrize("name", ["fig8", "iiwa_static"])
def test_static_source_gives_the_scripted_values(name):
    sc = load_scenario(DIAGRAMS / f"{name}.yaml", scenario_text=STATIC_WITH_OBSTACLE)
    fast = make_scripted_source(sc.target, sc.obstacles)
    assert isinstance(fast, StaticSource)
    ref = ScriptedSource(sc.target, sc.obstacles)
    for t in (0.0, 1.7, 30.0):
        for a, b in zip(_outputs(fast, t), _outputs(ref, t), strict=True):
            np.testing.assert_array_equal(a, b)


def test_a_moving_scene_keeps_the_scripted_source():
    sc = load_scenario(DIAGRAMS / "fig11.yaml")
    assert isinstance(make_scripted_source(sc.target, sc.obstacles), ScriptedSource)


def test_fig8_runs_the_same_with_either_source(monkeypatch):
    """The closed loop is bit-identical: the source is only a cheaper implementation."""
    sc = load_scenario(DIAGRAMS / "fig8.yaml", scenario_text="{duration_s: 0.5}")
    fast = run_scenario(sc, None, progress=False)["log"]
    monkeypatch.setattr(
        diagram_module,
        "make_perception",
        lambda scenario, plant: ScriptedSource(scenario.target, scenario.obstacles),
    )
    ref = run_scenario(sc, None, progress=False)["log"]
    for key in ("q", "q_d", "qdot_d"):
        np.testing.assert_array_equal(fast[key], ref[key])
