"""Drake's differential IK baselines in the planner's slot: structure, limits, runs.

``drake_diffik`` (DoDifferentialInverseKinematics) and ``drake_diks``
(DifferentialInverseKinematicsSystem with a CollisionConstraint) both obey the
planner's joint velocity and acceleration limits; the acceleration bound is
checked on the planned velocity's finite difference (1e-6 rad/s^2 of
round-off allowed).
"""

from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from stap_drake.baselines import BASELINE_LAWS, DrakeDiffIkPlanner, make_baseline_planner
from stap_drake.diagram import build_diagram
from stap_drake.hardware import make_controller_plant
from stap_drake.numerics.laws import ALL_LAWS, LAWS
from stap_drake.planner import PlannerParams, StapPlanner
from stap_drake.scenario import load_scenario
from stap_drake.simulate import run_scenario

FIG8 = Path(__file__).resolve().parent.parent / "diagrams" / "fig8.yaml"


def _ports(system):
    ins = {
        system.get_input_port(i).get_name(): system.get_input_port(i).size()
        for i in range(system.num_input_ports())
    }
    outs = {
        system.get_output_port(i).get_name(): system.get_output_port(i).size()
        for i in range(system.num_output_ports())
    }
    return ins, outs


def test_laws_tuple():
    assert set(BASELINE_LAWS) == {"drake_diffik", "drake_diks"}
    assert ALL_LAWS == LAWS + BASELINE_LAWS


@pytest.mark.parametrize("law", ["drake_diffik", "drake_diks"])
@pytest.mark.parametrize("num_obstacles", [0, 2])
def test_ports_match_planner(num_obstacles, law):
    from stap_drake.scenario import Scenario
    from stap_drake.sources.config import ObstacleSpec, Sphere

    plant = make_controller_plant()
    params = PlannerParams(law=law)
    scenario = Scenario()
    scenario.obstacles = [
        ObstacleSpec(name=f"o{i}", shape=Sphere(0.01)) for i in range(num_obstacles)
    ]
    dik = make_baseline_planner(
        law,
        plant,
        params,
        model=scenario.model,
        obstacles=scenario.obstacles,
        num_obstacles=num_obstacles,
    )
    stap = StapPlanner(plant, PlannerParams(), num_obstacles=num_obstacles)
    assert _ports(dik) == _ports(stap)
    assert dik.layout.size == stap.layout.size
    assert dik.get_name() == "planner"


def test_unknown_baseline_raises():
    with pytest.raises(ValueError, match="planner.law"):
        make_baseline_planner("sta_tanh", make_controller_plant(), PlannerParams())


def _step(status: float, duration=0.05):
    """The baseline alone with fixed inputs; returns (q0, position_command after duration)."""
    plant = make_controller_plant()
    dik = DrakeDiffIkPlanner(plant, PlannerParams(law="drake_diffik"))
    context = dik.CreateDefaultContext()
    q0 = np.radians([-1.0, 5, 8, 10, 10, 20, 20])
    dik.GetInputPort("measured_state").FixValue(context, np.concatenate([q0, np.zeros(7)]))
    dik.GetInputPort("target_pose").FixValue(context, [0.249, 0.279, 1.605])
    dik.GetInputPort("target_velocity").FixValue(context, np.zeros(3))
    dik.GetInputPort("obstacles").FixValue(context, np.zeros(0))
    dik.GetInputPort("status_valid").FixValue(context, [status])
    sim = Simulator(dik, context)
    sim.Initialize()
    sim.AdvanceTo(duration)
    q_cmd = dik.GetOutputPort("position_command").Eval(context)
    v_cmd = dik.GetOutputPort("velocity_command").Eval(context)
    return q0, q_cmd, v_cmd


def test_moves_when_valid_and_holds_when_not():
    q0, q_cmd, v_cmd = _step(1.0)
    assert np.linalg.norm(q_cmd - q0) > 0.01
    v_max = 0.95 * 3.0
    assert np.all(np.abs(v_cmd) <= v_max + 1e-6)
    q0, q_cmd, v_cmd = _step(0.0)
    np.testing.assert_allclose(q_cmd, q0, atol=1e-9)
    np.testing.assert_allclose(v_cmd, 0.0, atol=1e-6)


def test_build_diagram_picks_baseline():
    scenario = load_scenario(FIG8, scenario_text="{planner: {law: drake_diffik}}")
    built = build_diagram(scenario)
    assert isinstance(built.planner, DrakeDiffIkPlanner)
    assert isinstance(build_diagram(load_scenario(FIG8)).planner, StapPlanner)


@pytest.mark.parametrize("law", ["drake_diffik", "drake_diks"])
def test_fig8_baselines_keep_the_planners_limits(law):
    # Before the limits were passed on, drake_diffik planned 2854 rad/s^2 on fig8.
    scenario = load_scenario(FIG8, scenario_text=f"{{duration_s: 1.5, planner: {{law: {law}}}}}")
    summary = run_scenario(scenario, None, progress=False)
    plant = make_controller_plant()
    a_max = 0.95 * plant.GetAccelerationUpperLimits()[0]
    assert summary["max_joint_accel_rad_s2"] <= a_max + 1e-6
    assert summary["max_planned_joint_speed_rad_s"] <= 0.95 * 3.0 + 1e-6
    # ... and they move towards the target (0.28 m away at the start).
    assert summary["final_position_error_m"] < 0.1
    assert summary["law"] == law
