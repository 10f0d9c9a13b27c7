"""The baselines in the planner's slot: structure, limits, runs.

``drake_diffik`` (DoDifferentialInverseKinematics), ``drake_diks``
(DifferentialInverseKinematicsSystem with a CollisionConstraint) and the peers
``neo`` (NEO on Drake kinematics) and ``mink``/``mink_scaled`` (mink on MuJoCo,
optional extra) all obey the planner's joint velocity and acceleration limits;
the acceleration bound is checked on the planned velocity's finite difference
(1e-6 rad/s^2 of round-off allowed).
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
    assert set(BASELINE_LAWS) == {"drake_diffik", "drake_diks", "neo", "mink", "mink_scaled"}
    assert ALL_LAWS == LAWS + BASELINE_LAWS


@pytest.mark.parametrize("law", ["drake_diffik", "drake_diks", "neo", "mink"])
@pytest.mark.parametrize("num_obstacles", [0, 2])
def test_ports_match_planner(num_obstacles, law):
    if law == "mink":
        pytest.importorskip("mink")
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


@pytest.mark.parametrize("law", ["drake_diffik", "drake_diks", "neo"])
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


# ---------------------------------------------------------------- the peers: NEO, mink


def _neo_scene(model):
    from stap_drake.baselines.neo import NeoScene
    from stap_drake.sources.config import ObstacleSpec, Sphere

    return NeoScene(model, [ObstacleSpec(name="o0", shape=Sphere(0.03))])


#: (model, q, obstacle centre, obstacle velocity): the obstacle within d_i of several links.
_DAMPER_CASES = [
    ("planar7", np.radians([-1.0, 5, 8, 10, 10, 20, 20]), [0.25, 0.12, 0.0], [-0.05, 0.02, 0.0]),
    ("iiwa14", np.radians([10.0, 40, -20, -70, 15, 50, 30]), [0.35, 0.2, 0.7], [0.0, -0.1, 0.03]),
]


@pytest.mark.parametrize("case", _DAMPER_CASES, ids=[c[0] for c in _DAMPER_CASES])
def test_neo_damper_rows_match_finite_differences_of_scenegraph_distance(case):
    """Each collision row ``nᵀ J q̇ <= ξ (d − d_s)/(d_i − d_s) + nᵀ v_obs`` is the damper
    ``ḋ >= −ξ (...)`` with ``ḋ = nᵀ (v_obs − J q̇)``: its coefficients equal minus the
    gradient of that pair's SceneGraph signed distance in q, and its velocity term the
    distance's rate along v_obs, both by central differences.

    Tolerance 1e-7 (m/rad, m/m): the sphere-capsule distance is closed form in SceneGraph
    (exact to round-off); central differences with h = 1e-5 leave a truncation error of
    order h² = 1e-10 times the distance's third derivative (~1/radius² m, ~1e3) and a
    round-off of 1e-16/h = 1e-11. The same test fails by far more than that with the
    Jacobian in the link frame (the toolbox example's pitfall).
    """
    from stap_drake.baselines.neo import NeoGains, collision_damper_rows

    model, q, p_o, v_o = case
    scene = _neo_scene(model)
    rows = np.concatenate([p_o, v_o, [0.03]])
    gains = NeoGains()
    pairs = scene.pairs(q, rows, gains.d_i)
    assert len(pairs) >= 3  # several links inside d_i: one row each
    A, b = collision_damper_rows(pairs, rows, gains)
    h, tol = 1e-5, 1e-7
    for k, p in enumerate(pairs):
        grad = np.zeros(len(q))
        for j in range(len(q)):
            dq = np.zeros(len(q))
            dq[j] = h
            up = scene.distances(q + dq, rows)[p.ids]
            down = scene.distances(q - dq, rows)[p.ids]
            grad[j] = (up - down) / (2 * h)
        np.testing.assert_allclose(A[k], -grad, atol=tol)
        shift = np.concatenate([h * np.asarray(v_o), np.zeros(4)])
        rate = (
            scene.distances(q, rows + shift)[p.ids] - scene.distances(q, rows - shift)[p.ids]
        ) / (2 * h)
        damper = gains.xi * (p.distance - gains.d_s) / (gains.d_i - gains.d_s)
        assert abs((b[k] - damper) - rate) < tol
        if k == 0:
            # The pitfall: the same normal against the point Jacobian in the link frame.
            body = scene.plant.get_body(scene._body_of[p.ids[0]][0].index())
            R_WB = body.EvalPoseInWorld(scene._pc).rotation().matrix()
            assert np.max(np.abs(p.n_W @ (R_WB.T @ p.J_W) + grad)) > 1e3 * tol


def _one_crossing(law, index=0):
    from stap_drake.experiments.crossings.families import CrossingFamily
    from stap_drake.experiments.crossings.runs import run_crossing

    # Fresh seed 3390 (not a tuning seed); its first crossing meets the arm at 0.088 m/s.
    record = run_crossing(
        CrossingFamily(n=1, seed=3390), {"index": index, "law": law, "oracle": False}
    )
    assert record["status"] == "ok", record["error"]
    return record["summary"]


def test_neo_one_crossing_keeps_clear_within_the_limits():
    """NEO holds its stopping distance d_s = 50 mm on a crossing that the static-target
    arm meets (1 mm allowed: the damper is linearised once per 1 ms period)."""
    row = _one_crossing("neo")
    a_max = 0.95 * make_controller_plant().GetAccelerationUpperLimits()[0]
    assert row["finite"] and not row["collided"]
    assert row["min_clearance_m"] > 0.05 - 1e-3
    assert row["max_joint_accel_rad_s2"] <= a_max + 1e-6
    assert row["recovered"]


def test_mink_one_crossing_runs_within_the_limits():
    """mink as shipped on the same crossing: within the limits, and, its collision limit
    seeing no obstacle velocity and the target being static, it never moves: collides."""
    pytest.importorskip("mink")
    row = _one_crossing("mink")
    a_max = 0.95 * make_controller_plant().GetAccelerationUpperLimits()[0]
    assert row["finite"]
    assert row["max_joint_accel_rad_s2"] <= a_max + 1e-6
    assert row["collided"] and row["max_tracking_error_m"] < 1e-6


def test_mink_without_the_extra_is_one_line_and_exit_2(tmp_path):
    """With mink absent (a meta-path finder that refuses to import it: the package is
    missing, nothing is mocked), ``--laws mink`` is one line naming the extra, exit 2."""
    import subprocess
    import sys

    code = (
        "import sys\n"
        "class Block:\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name == 'mink' or name.startswith('mink.'):\n"
        "            raise ModuleNotFoundError(f'No module named {name!r}', name=name)\n"
        "        return None\n"
        "sys.meta_path.insert(0, Block())\n"
        "from stap_drake.cli import main\n"
        "args = ['crossings', '--laws', 'sta_tanh,mink', '--n', '1', '--out', sys.argv[1]]\n"
        "sys.exit(main(args))\n"
    )
    root = Path(__file__).resolve().parent.parent
    r = subprocess.run(
        [sys.executable, "-c", code, str(tmp_path / "out")],
        capture_output=True,
        text=True,
        cwd=root,
        env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"},
        timeout=300,
    )
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert "pip install -e '.[peers]'" in lines[0] and "mink" in lines[0]
    assert not (tmp_path / "out").exists()
