"""The damper form's compiled rows (``avoidance.limits.compiled``) against the Python path.

The compiled kernel builds the contact rows (one per obstacle-shape pair within
``damper_influence_m``), the self-collision rows and their braking-barrier bounds in
one call; ``backend: reference`` builds the same rows in numpy on SceneGraph's
distance queries. On random arm states and moving obstacles the two must give the
same rows: the set of rows (their order may differ: the Python path sorts pairs by
body), each row and bound within 1e-5 task units. The tolerance: SceneGraph's
distances agree with the closed forms to about 1e-12 m, and the bound's bias is their
second difference over a 1 ms step of ``qdot``, which multiplies that by 1e6 (observed
differences are below 5e-7).

The QP leaves out dampers that hold everywhere in its box; the solution must not
change: checked against the QP with every row.
"""

import copy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from stap_drake.avoidance.forms import make_avoidance
from stap_drake.numerics.escape import _damper_qp
from stap_drake.scenario import load_scenario

#: Rows and bounds, task units (module docstring).
TOL = 1e-5


def _pair(path, sweep):
    sc = load_scenario(path)
    p = sc.planner
    p.damper_sweep_horizon_s = p.damper_sweep_horizon_s if sweep else 0.0
    fast = make_avoidance(p, sc.model, sc.obstacles, sc.ee_frame)
    ref_p = copy.deepcopy(p)
    ref_p.backend = "reference"
    ref = make_avoidance(ref_p, sc.model, sc.obstacles, sc.ee_frame)
    return sc, fast, ref


def _random_rows(sc, rng):
    rows = np.zeros((len(sc.obstacles), 7))
    for i, o in enumerate(sc.obstacles):
        if sc.model == "planar7":
            rows[i, :3] = rng.uniform([0.0, -0.6, 0.0], [0.9, 0.6, 0.0])
            rows[i, 3:5] = rng.normal(0.0, 0.1, 2)
        else:
            rows[i, :3] = rng.uniform([-0.6, -0.6, 0.2], [0.6, 0.6, 1.1])
            rows[i, 3:6] = rng.normal(0.0, 0.1, 3)
        rows[i, 6] = o.shape.radius_m
    return rows


@pytest.mark.parametrize("path", ["diagrams/fig11.yaml", "diagrams/iiwa_moving.yaml"])
@pytest.mark.parametrize("sweep", [False, True])
def test_compiled_rows_match_the_python_path(path, sweep):
    sc, fast, ref = _pair(path, sweep)
    assert fast._kernel is not None and ref._kernel is None
    rng = np.random.default_rng(11)
    q0 = np.radians(sc.q0_deg)
    s = len(q0)
    total = 0
    for _ in range(40):
        q = q0 + rng.normal(0.0, 0.3, s)
        qdot = rng.normal(0.0, 0.5, s)
        rows = _random_rows(sc, rng)
        a, b = fast.rows(q, rows, qdot), ref.rows(q, rows, qdot)
        A = np.c_[a.J_obs, a.xdot_obs]
        Bm = np.c_[b.J_obs, b.xdot_obs]
        assert A.shape == Bm.shape
        assert a.num_damper_rows == b.num_damper_rows == len(A)
        if len(A):
            gap = np.abs(A[:, None, :] - Bm[None, :, :]).max(axis=2)
            assert gap.min(axis=1).max() < TOL
            assert gap.min(axis=0).max() < TOL
        assert a.clearance == pytest.approx(b.clearance, abs=1e-9)
        total += len(A)
    assert total > 100  # the states put obstacles near the arm


@pytest.mark.parametrize("path", ["diagrams/fig11.yaml", "diagrams/iiwa_moving.yaml"])
def test_compiled_sweep_rows_match_the_python_path(path):
    """The sweep rows, built in the kernel's call (``sweep_rows_at``), against
    ``sweep_dampers`` on SceneGraph's shapes: obstacles 0.1-0.3 m from a random arm
    shape heading for it at 0.05-0.3 m/s, so that many states have sweep rows (the
    random states above rarely do). The same set of rows within ``TOL``; the sweep
    rows are the ones without a pair's distance (NaN)."""
    sc, fast, ref = _pair(path, True)
    rng = np.random.default_rng(23)
    q0 = np.radians(sc.q0_deg)
    s, planar = len(q0), sc.model == "planar7"
    swept = 0
    for _ in range(60):
        q = q0 + rng.normal(0.0, 0.3, s)
        qdot = rng.normal(0.0, 0.3, s)
        rows = _random_rows(sc, rng)
        shapes = ref._model.arm_segments(q, rows)
        p, _, r = shapes[rng.integers(len(shapes))]
        u = rng.normal(size=3)
        if planar:
            u[2] = 0.0
        u /= np.linalg.norm(u)
        rows[0, :3] = p.mean(axis=0) + (r + rows[0, 6] + rng.uniform(0.1, 0.3)) * u
        rows[0, 3:6] = -rng.uniform(0.05, 0.3) * u
        a, b = fast.rows(q, rows, qdot), ref.rows(q, rows, qdot)
        A = np.c_[a.J_obs, a.xdot_obs]
        Bm = np.c_[b.J_obs, b.xdot_obs]
        assert A.shape == Bm.shape
        assert np.isnan(a.distance).sum() == np.isnan(b.distance).sum()
        swept += int(np.isnan(a.distance).sum())
        if len(A):
            gap = np.abs(A[:, None, :] - Bm[None, :, :]).max(axis=2)
            assert gap.min(axis=1).max() < TOL
            assert gap.min(axis=0).max() < TOL
    assert swept >= 10  # measured: 30 planar, 18 spatial


def test_the_rows_change_with_the_arm_speed():
    """The braking barrier reads qdot: a faster approach gets a tighter bound (the rows'
    ``info`` closing speed follows it, and the danger weight grows), so the kernel
    cannot be ignoring the velocity."""
    sc, fast, _ = _pair("diagrams/fig11.yaml", False)
    q = np.radians(sc.q0_deg)
    rows = _random_rows(sc, np.random.default_rng(3))
    rows[0, :3] = [0.45, 0.12, 0.0]
    rows[0, 3:6] = 0.0
    G, h, info, _ = (
        x.copy() if isinstance(x, np.ndarray) else x
        for x in fast._kernel.rows(q, np.zeros(len(q)), rows)
    )  # views: copied
    assert len(h)
    g = G[0] / np.linalg.norm(G[0])
    G2, h2, info2, _ = fast._kernel.rows(q, -0.3 * g, rows)  # towards the obstacle
    assert info2[0, 2] > info[0, 2] + 1e-3  # closing faster
    assert np.linalg.norm(G2[0]) > np.linalg.norm(G[0])  # weighted up
    # A tighter bound: less approach allowed (per unit row: the danger weight scales
    # the row and its bound alike).
    assert h2[0] / np.linalg.norm(G2[0]) > h[0] / np.linalg.norm(G[0])


def test_qp_without_redundant_rows_is_the_same_solution():
    """Rows that hold over the whole box are left out of the QP: same solution as with a
    copy that is never redundant (1e-9 rad/s: the active-set solve's round-off)."""
    rng = np.random.default_rng(5)
    s = 7
    for _ in range(50):
        Js = rng.normal(size=(3, s))
        winv = rng.uniform(0.5, 1.0, s)
        q_nom = rng.normal(0.0, 0.3, s)
        lo, hi = q_nom - 0.5, q_nom + 0.5
        D = rng.normal(size=(12, s))
        b = D @ q_nom + rng.normal(0.0, 0.5, 12)
        b[:6] -= 10.0  # these six hold over the whole box
        d, sigma, status = _damper_qp(Js, winv, q_nom, D, b, lo, hi)
        d6, sigma6, status6 = _damper_qp(Js, winv, q_nom, D[6:], b[6:], lo, hi)
        assert status == status6 == 0
        np.testing.assert_allclose(d, d6, atol=1e-9)
        np.testing.assert_allclose(sigma[6:], sigma6, atol=1e-9)
        assert np.all(sigma[:6] == 0.0)


@pytest.mark.parametrize("path", ["diagrams/fig11.yaml", "diagrams/iiwa_moving.yaml"])
def test_compiled_segments_match_the_plant(path):
    """``arm_segments`` on the compiled chain (the sweep dampers' shapes) equals the
    plant's ``CalcPointsPositions`` and ``CalcJacobianTranslationalVelocity`` (1e-12:
    the same rigid transforms composed in another order)."""
    sc, fast, ref = _pair(path, True)
    rng = np.random.default_rng(2)
    q0 = np.radians(sc.q0_deg)
    rows = np.zeros((len(sc.obstacles), 7))
    for _ in range(5):
        q = q0 + rng.normal(0.0, 0.5, len(q0))
        got, want = fast._model.arm_segments(q, rows), ref._model.arm_segments(q, rows)
        assert len(got) == len(want) > 0
        for (p, J, r), (p_ref, J_ref, r_ref) in zip(got, want, strict=True):
            np.testing.assert_allclose(p, p_ref, atol=1e-12)
            np.testing.assert_allclose(J, J_ref, atol=1e-12)
            assert r == r_ref


def test_the_rows_compile_before_the_first_period():
    """Building the avoidance compiles (or loads from numba's cache) the period's rows
    call (:func:`period_rows`, the sweep rows in it) in the one specialization the
    planner's compiled period then runs, so that the first period with a moving obstacle
    does not compile it inside the control loop (in a fresh checkout the benchmark's
    first fig11 run went at 1.16x real time, the next at 3.67x). In a fresh process,
    where nothing else has called it: one signature after building the avoidance, and
    still one after a simulated run of fig11 (a second would be a compile in the loop)."""
    code = (
        "from stap_drake.avoidance.forms import make_avoidance\n"
        "from stap_drake.avoidance.limits.compiled import period_rows\n"
        "from stap_drake.scenario import load_scenario\n"
        "from stap_drake.simulate import run_scenario\n"
        "sc = load_scenario('diagrams/fig11.yaml', scenario_text='{duration_s: 0.2}')\n"
        "assert not period_rows.signatures\n"
        "make_avoidance(sc.planner, sc.model, sc.obstacles, sc.ee_frame)\n"
        "print(len(period_rows.signatures))\n"
        "run_scenario(sc, progress=False)\n"
        "print(len(period_rows.signatures))\n"
    )
    repo = Path(__file__).resolve().parents[1]
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=repo, timeout=600
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["1", "1"]


@pytest.mark.parametrize("path", ["diagrams/fig11.yaml", "diagrams/iiwa_moving.yaml"])
@pytest.mark.parametrize("stop", [False, True])
def test_the_planners_one_call_rows_update_as_the_avoidance_rows_do(path, stop):
    """The planner's compiled period takes the damper rows straight from the kernel's
    buffers (:meth:`DamperKernel.period`); through :meth:`Avoidance.rows` (an
    ``AvoidanceRows``: copies, its margins from numpy) the same update must follow, bit
    for bit, on random arm states near moving obstacles. A wrong slice, count or
    clearance in the one-call path changes the QP's rows and so the commands; a wrong
    margin only with the protective stop on (the margins are its trigger), hence both."""
    from stap_drake.hardware.sim import make_controller_plant
    from stap_drake.planner.diagnostics import MODE_PLANNING
    from stap_drake.planner.system import StapPlanner

    sc = load_scenario(path)
    sc.planner.damper_protective_stop = stop
    avoidance = make_avoidance(sc.planner, sc.model, sc.obstacles, sc.ee_frame)
    plant = make_controller_plant(sc.model)
    planner = StapPlanner(
        plant, sc.planner, num_obstacles=len(sc.obstacles), avoidance=avoidance,
        ee_frame=sc.ee_frame,
    )  # fmt: skip
    s = plant.num_positions()
    rng = np.random.default_rng(5)
    q0 = np.radians(sc.q0_deg)
    pose = planner.task.pose(q0)
    rows_seen = 0
    for _ in range(30):
        q = q0 + rng.normal(0.0, 0.3, s)
        qdot = rng.normal(0.0, 0.5, s)
        rows = _random_rows(sc, rng)
        ctx = planner.CreateDefaultContext()
        planner.GetInputPort("measured_state").FixValue(ctx, np.r_[q, qdot])
        planner.GetInputPort("target_pose").FixValue(ctx, pose + rng.normal(0, 0.02, len(pose)))
        planner.GetInputPort("target_velocity").FixValue(ctx, np.zeros(len(pose)))
        planner.GetInputPort("obstacles").FixValue(ctx, rows.ravel())
        planner.GetInputPort("status_valid").FixValue(ctx, [1.0])
        planner.ExecuteInitializationEvents(ctx)
        ctx.SetContinuousState(rng.normal(0.0, 0.05, 2 * s))
        ctx.SetDiscreteState(0, q)
        ctx.SetDiscreteState(2, np.r_[np.zeros(2 * s), MODE_PLANNING, 0.0])
        out = []
        for one_call in (True, False):
            planner._rows.kernel = None if one_call else False  # False: Avoidance.rows
            state = ctx.Clone().get_mutable_state()
            planner._update(ctx, state)
            dv = state.get_discrete_state()
            out.append([dv.get_value(i).copy() for i in range(dv.num_groups())])
        assert planner._rows.kernel is False  # the second pass did take the rows path
        for a, b in zip(*out, strict=True):
            np.testing.assert_array_equal(a, b)
        rows_seen += len(avoidance.rows(q, rows, qdot).xdot_obs)
    assert rows_seen > 30  # the states do put obstacles within the rows' reach
