"""The damper form's QP (numerics.qp, escape._damper_qp) against Drake's MathematicalProgram.

Random strictly convex QPs ``min 1/2 x^T H x + g^T x, A x >= b`` (3-10 variables,
2-24 constraints, many of them active at the solution) from a feasible start:
the active-set solution must satisfy the KKT conditions and agree with
Drake's Clarabel solver (an interior-point method, a different algorithm).

Tolerances. The active set ends on an exact solve of the KKT system of the
final working set, so its KKT residuals are round-off: stationarity and
complementarity to ``1e-9`` relative to the problem's scale. Clarabel stops
at its own tolerance (1e-8 relative by default; set to 1e-10 here), so the
two solutions are compared to ``1e-6`` relative to ``1 + |x|``, a bound far
below anything the planner could notice (its joint speeds are rad/s) and
far above both solvers' residuals. The compiled solver and the same function
uncompiled (``backend: reference``) run the same code: ``1e-9`` on ``x`` (LLVM
may contract or reorder the arithmetic; the multipliers are checked by the KKT
conditions: not unique where more constraints are active than there are
variables).
"""

import numpy as np
import pytest
from pydrake.solvers import ClarabelSolver, MathematicalProgram, SolverOptions

from stap_drake.numerics import escape, qp
from stap_drake.numerics.jit import uncompiled
from stap_drake.numerics.params import DAMPER_NULL_WEIGHT, DAMPER_SLACK_WEIGHT


def _random_qp(rng):
    n = int(rng.integers(3, 11))
    m = int(rng.integers(2, 25))
    M = rng.normal(size=(n, n))
    H = M @ M.T + 10.0 ** rng.uniform(-3, 0) * np.eye(n)
    g = rng.normal(size=n) * 10.0 ** rng.uniform(-1, 2)
    A = rng.normal(size=(m, n))
    x0 = rng.normal(size=n)
    # Feasible start: some constraints active at x0, the rest slack.
    b = A @ x0 - np.where(rng.random(m) < 0.3, 0.0, rng.uniform(0, 2, m))
    return H, g, A, b, x0


def _drake(H, g, A, b):
    prog = MathematicalProgram()
    x = prog.NewContinuousVariables(H.shape[0], "x")
    prog.AddQuadraticCost(H, g, x, is_convex=True)
    prog.AddLinearConstraint(A, b, np.full(b.shape, np.inf), x)
    result = _clarabel(prog)
    assert result.is_success()
    return result.GetSolution(x)


def _clarabel(prog):
    """Clarabel with its tolerances at 1e-10 (default 1e-8; the damper problems weigh the
    slack 1e6 times the task, where 1e-8 left 2.5e-4 rad/s in ``d``)."""
    solver = ClarabelSolver()
    opts = SolverOptions()
    for name in ("tol_gap_abs", "tol_gap_rel", "tol_feas", "tol_ktratio"):
        opts.SetOption(solver.solver_id(), name, 1e-10)
    return solver.Solve(prog, None, opts)


@pytest.mark.parametrize("seed", range(200))
def test_active_set_agrees_with_drake(seed):
    rng = np.random.default_rng(seed)
    H, g, A, b, x0 = _random_qp(rng)
    lam = np.empty(A.shape[0])
    x, status, _ = uncompiled(qp.solve)(H, g, A, b, x0, 100, lam)
    assert status == qp.QP_OPTIMAL
    scale = 1.0 + np.abs(H).max() * (1.0 + np.abs(x).max()) + np.abs(g).max()
    # KKT: feasible, dual feasible, stationary, complementary.
    assert np.all(A @ x - b >= -1e-9 * scale)
    assert np.all(lam >= -1e-9 * scale)
    assert np.abs(H @ x + g - A.T @ lam).max() <= 1e-9 * scale
    assert np.abs(lam * (A @ x - b)).max() <= 1e-9 * scale
    ref = _drake(H, g, A, b)
    assert np.abs(x - ref).max() <= 1e-6 * (1.0 + np.abs(ref).max())
    # The compiled solver: the same code.
    lam_c = np.empty(A.shape[0])
    xc, status_c, _ = qp.solve(H, g, A, b, x0, 100, lam_c)
    assert status_c == qp.QP_OPTIMAL
    assert np.abs(xc - x).max() <= 1e-9 * (1.0 + np.abs(x).max())
    # Its multipliers need not equal the uncompiled run's (where more constraints are active
    # than there are variables they are not unique): they satisfy the KKT conditions.
    assert np.all(lam_c >= -1e-9 * scale)
    assert np.abs(H @ xc + g - A.T @ lam_c).max() <= 1e-9 * scale


def _damper_problem(rng, opposing=False):
    """A planar-arm-like damper problem: 2 task rows (mm), 7 joints, two close points."""
    s = 7
    Js = rng.normal(0, 300.0, (2, s))
    weights = rng.uniform(1.0, 3.0, s)
    q_nom = rng.normal(0, 0.5, s)
    D = rng.normal(0, 200.0, (2, s))
    if opposing:
        D[1] = -D[0]  # two obstacles pressing from opposite sides on one row
        b = np.array([150.0, 150.0])  # both points must separate at 0.15 m/s: infeasible
    else:
        b = D @ q_nom + rng.uniform(10.0, 80.0, 2)  # both violated by q_nom, feasible
    box = np.full(s, 2.85)
    return Js, weights, q_nom, D, b, box


def _damper_qp(Js, weights, q_nom, D, b, box):
    """The compiled damper QP on the speed box ``[-box, box]``."""
    return escape._damper_qp(Js, 1.0 / weights, q_nom, D, b, -box, box)


def _drake_damper(Js, weights, q_nom, D, b, box, slack):
    """The same problem in Drake: hard dampers (``slack`` False) or with the penalised slack."""
    s, k = Js.shape[1], D.shape[0]
    mu = DAMPER_NULL_WEIGHT * max(float(np.sum(Js * Js / weights)) / Js.shape[0], 1.0)
    prog = MathematicalProgram()
    d = prog.NewContinuousVariables(s, "d")
    prog.AddQuadraticCost(Js.T @ Js + mu * np.diag(weights), np.zeros(s), d, is_convex=True)
    prog.AddBoundingBoxConstraint(-box - q_nom, box - q_nom, d)
    if slack:
        sig = prog.NewContinuousVariables(k, "sigma")
        prog.AddQuadraticCost(DAMPER_SLACK_WEIGHT * np.eye(k), np.zeros(k), sig, True)
        prog.AddBoundingBoxConstraint(0.0, np.inf, sig)
        prog.AddLinearConstraint(
            np.hstack([D, np.eye(k)]), b - D @ q_nom, np.full(k, np.inf), np.concatenate([d, sig])
        )
    else:
        prog.AddLinearConstraint(D, b - D @ q_nom, np.full(k, np.inf), d)
    result = _clarabel(prog)
    return result.is_success(), result.GetSolution(d)


@pytest.mark.parametrize("seed", range(20))
def test_damper_qp_meets_feasible_dampers_exactly(seed):
    """Feasible dampers hold (the slack is round-off) and ``d`` is the hard QP's solution."""
    rng = np.random.default_rng(100 + seed)
    Js, weights, q_nom, D, b, box = _damper_problem(rng)
    ok, ref = _drake_damper(Js, weights, q_nom, D, b, box, slack=False)
    if not ok:
        pytest.skip("drawn problem infeasible within the box")
    d, sigma, status = _damper_qp(Js, weights, q_nom, D, b, box)
    assert status == qp.QP_OPTIMAL
    qd = q_nom + d
    # Penalty 1e6: a feasible damper is violated by at most its multiplier / 1e6,
    # measured below 1e-3 mm/s on these rows (asserted: 1e-2 mm/s).
    assert np.all(D @ qd - b >= -1e-2)
    assert np.all(np.abs(qd) <= box + 1e-12)
    assert np.abs(d - ref).max() <= 1e-4 * (1.0 + np.abs(ref).max())


def test_damper_qp_without_violated_dampers_leaves_the_nominal():
    rng = np.random.default_rng(7)
    Js, weights, q_nom, D, b, box = _damper_problem(rng)
    b = D @ q_nom - 10.0  # both dampers hold at q_nom
    d, sigma, status = _damper_qp(Js, weights, q_nom, D, b, box)
    assert status == qp.QP_OPTIMAL and np.abs(d).max() == 0.0 and np.all(sigma == 0.0)


def test_infeasible_dampers_are_relaxed_by_the_slack():
    """Two dampers that cannot both hold: the QP still returns a finite step inside the
    box that meets them as well as it can (Drake on the same penalised problem), and
    Drake confirms the hard problem has no solution."""
    rng = np.random.default_rng(3)
    Js, weights, q_nom, D, b, box = _damper_problem(rng, opposing=True)
    ok, _ = _drake_damper(Js, weights, q_nom, D, b, box, slack=False)
    assert not ok  # D[1] = -D[0] with both bounds positive: infeasible
    d, sigma, status = _damper_qp(Js, weights, q_nom, D, b, box)
    assert status == qp.QP_OPTIMAL and np.all(np.isfinite(d))
    assert np.all(np.abs(q_nom + d) <= box + 1e-12)
    assert sigma.max() > 1.0  # the slack is used (mm/s)
    # Slack balanced between the two: each damper misses by about the same amount.
    assert np.all(D @ (q_nom + d) + sigma >= b - 1e-6)
    ok, ref = _drake_damper(Js, weights, q_nom, D, b, box, slack=True)
    assert ok and np.abs(d - ref).max() <= 1e-4 * (1.0 + np.abs(ref).max())


def test_a_singular_kkt_matrix_returns_the_feasible_iterate():
    """A singular KKT system (here ``H`` = 0, so the first one is)
    ends the solve with ``QP_SINGULAR`` and the last feasible iterate, compiled and
    uncompiled, instead of a ZeroDivisionError."""
    n = 3
    H, g = np.zeros((n, n)), np.ones(n)
    A, b = np.eye(n), -np.ones(n)
    x0 = np.array([0.5, -0.25, 0.0])
    lam = np.full(n, np.nan)
    x, status, it = uncompiled(qp.solve)(H, g, A, b, x0, 100, lam)
    assert status == qp.QP_SINGULAR and it == 1 and np.array_equal(x, x0)
    assert np.all(lam == 0.0)
    lam_c = np.full(n, np.nan)
    xc, status_c, it_c = qp.solve(H, g, A, b, x0, 100, lam_c)
    assert status_c == qp.QP_SINGULAR and it_c == 1 and np.array_equal(xc, x0)
    assert np.all(lam_c == 0.0)
    # Only an exact zero pivot counts (a tiny one is a valid, badly scaled system).
    for eps, ok in ((0.0, False), (np.nan, False), (1e-300, True)):
        K = np.array([[1e6, 0.0], [0.0, eps]])
        assert qp._gauss_solve_into(K, np.array([1.0, 1.0])) is ok
    rhs = np.array([2e6, 3e-13])
    assert qp._gauss_solve_into(np.array([[1e6, 0.0], [0.0, 1e-13]]), rhs)
    assert rhs == pytest.approx([2.0, 3.0], rel=1e-12)
