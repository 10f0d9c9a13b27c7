"""``StapPlanner.plan()`` and the numeric core pinned against the paper's formulas.

Fast unit tests (no simulation): every quantity of one period (``alpha``, ``beta``
with its null-space term, ``u``, ``zdot``, ``wdot``, the command) is recomputed here
from an independent formula: the planar arm's kinematics by hand (Table 1 lengths,
cumulative angles), the DLS inverse by ``np.linalg.solve``, the joint-limit gradient
by differentiating ``H`` by hand. Both backends (compiled, and the same code
uncompiled as ``backend: reference``) must agree with it.

Tolerance: the formulas are the same up to the order of floating-point operations;
``Js W^-1 Js^T + lambda^2 I`` has condition number up to ~1e7 here (mm rows against
a rad row), so 1e-8 relative (to the norm of each vector) leaves margin over
cond * eps ~ 2e-9, and is far below any change of a gain or a term (>= 1e-3).
"""

import numpy as np
import pytest

from stap_drake.hardware import make_controller_plant
from stap_drake.numerics import params
from stap_drake.numerics.backend import plan_core_function
from stap_drake.planner import PlannerParams, StapPlanner

LINKS_M = np.array([0.118, 0.088, 0.088, 0.088, 0.088, 0.088, 0.05785])
RTOL = 1e-8


def _fk(q):
    """Planar pose (x, y, phi) and its Jacobian, by hand (base at the origin)."""
    th = np.cumsum(q)
    x = np.array([np.sum(LINKS_M * np.cos(th)), np.sum(LINKS_M * np.sin(th)), th[-1]])
    J = np.zeros((3, len(q)))
    for i in range(len(q)):
        J[0, i] = -np.sum(LINKS_M[i:] * np.sin(th[i:]))
        J[1, i] = np.sum(LINKS_M[i:] * np.cos(th[i:]))
        J[2, i] = 1.0
    return x, J


def _weights(q, lo, hi):
    """1 + |dH/dq| of H = sum (hi - lo)^2 / (4 (hi - q)(q - lo)), differentiated by hand."""
    span = hi - lo
    grad = span**2 * (2 * q - hi - lo) / (4 * (hi - q) ** 2 * (q - lo) ** 2)
    return 1.0 + np.abs(grad)


def _dls(Js, lambda_sq, w):
    Winv = np.diag(1.0 / w)
    A = Js @ Winv @ Js.T + lambda_sq * np.eye(Js.shape[0])
    return Winv @ Js.T @ np.linalg.solve(A, np.eye(Js.shape[0]))


def _close(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert np.linalg.norm(a - b) <= RTOL * max(np.linalg.norm(b), 1e-12), (a, b)


@pytest.fixture(scope="module")
def plant():
    return make_controller_plant()


@pytest.fixture(scope="module")
def state(plant):
    """A state with every term switched on: joints near limits (weights >> 1), motion,
    both integrals non-zero, a moving target (feed-forward)."""
    rng = np.random.default_rng(15)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    q = np.radians([-1.0, 5, 8, 10, 10, 20, 20])
    q[2] = hi[2] - 0.05  # close to a limit: its weight is ~ 60
    q[5] = lo[5] + 0.1
    return dict(
        q=q,
        qdot=rng.normal(scale=0.2, size=7),
        x_r=np.array([0.249, 0.279, 1.605]),
        xdot_r=np.array([0.03, -0.02, 0.1]),
        z=rng.normal(scale=0.5, size=7),
        w=rng.normal(scale=0.01, size=7),
        q_d=q + 0.001,
    )


def _plan(plant, state, **params):
    planner = StapPlanner(plant, PlannerParams(**params))
    s = state
    return planner.plan(s["q"], s["qdot"], s["x_r"], s["xdot_r"], s["z"], s["w"], s["q_d"], None)


def _expected(plant, state, p: PlannerParams):
    """The robust form's period, by the formulas of README 'What the method does'."""
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    q, qdot = state["q"], state["qdot"]
    x, J = _fk(q)
    e = state["x_r"] - x
    e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
    S = np.array([1e3, 1e3, 1.0])  # mm, mm, rad
    Js = S[:, None] * J
    alpha = p.eta_p * S * e + p.eta_d * S * (state["xdot_r"] - J @ qdot)
    w_jl = _weights(q, lo, hi) if p.joint_limit_weighting else np.ones(7)
    J_star = _dls(Js, p.lambda_sq, w_jl)
    n = p.eta_d * (np.zeros(7) - qdot)  # null-space damping, no obstacle (v = 0)
    beta = J_star @ alpha + (np.eye(7) - J_star @ Js) @ n
    u = p.k_a * np.sqrt(np.abs(beta)) * np.tanh(p.rho * beta) + 0.5 * p.k_r * state["z"]
    return dict(alpha=alpha, beta=beta, u=u, zdot=np.tanh(p.rho * beta))


@pytest.mark.parametrize("backend", ["reference", "compiled"])
def test_plan_matches_the_formulas(plant, state, backend):
    p = PlannerParams(backend=backend, limit_shaping=False)
    ev = _plan(plant, state, backend=backend, limit_shaping=False)
    want = _expected(plant, state, p)
    _close(ev.alpha, want["alpha"])
    _close(ev.beta, want["beta"])
    _close(ev.u, want["u"])
    _close(ev.zdot, want["zdot"])
    _close(ev.wdot, want["u"])  # shaping off: w' = u
    _close(ev.qdot_cmd, state["w"] / p.eta_d)  # robust: qdot_d = w / eta_d


@pytest.mark.parametrize("backend", ["reference", "compiled"])
def test_each_term_matters_so_the_pin_bites(plant, state, backend):
    """Dropping the feed-forward, the weights or the k_r term changes the result by far
    more than the tolerance: the pin above would catch each of those mistakes."""
    p = PlannerParams(backend=backend, limit_shaping=False)
    want = _expected(plant, state, p)
    no_ff = dict(state, xdot_r=np.zeros(3))
    assert np.linalg.norm(_expected(plant, no_ff, p)["beta"] - want["beta"]) > 1e-3
    p_now = PlannerParams(backend=backend, limit_shaping=False, joint_limit_weighting=False)
    ev = _plan(plant, state, backend=backend, limit_shaping=False, joint_limit_weighting=False)
    _close(ev.beta, _expected(plant, state, p_now)["beta"])
    assert np.linalg.norm(ev.beta - want["beta"]) > 1e-3 * np.linalg.norm(want["beta"])
    u_kr = want["u"] + 0.5 * p.k_r * state["z"]  # k_r in place of k_r / 2
    assert np.linalg.norm(u_kr - want["u"]) > 1e-2


@pytest.mark.parametrize("backend", ["reference", "compiled"])
def test_shaped_acceleration_is_inside_the_bounds_and_slope_one_far_from_them(
    plant, state, backend
):
    """With shaping on, w' / eta_d lies inside the limit interval; for a small u far
    from every limit the shaping is nearly the identity (tanh slope 1 at the centre)."""
    p = PlannerParams(backend=backend)
    ev = _plan(plant, state, backend=backend)
    a = ev.wdot / p.eta_d
    a_max = p.limit_fraction * plant.GetAccelerationUpperLimits()
    assert np.all(np.abs(a) < a_max)
    small = dict(state, z=np.zeros(7), qdot=np.zeros(7), xdot_r=np.zeros(3), w=np.zeros(7))
    small["x_r"] = _fk(state["q"])[0] + [1e-6, -1e-6, 0.0]  # 1 um away: tiny u
    small["q_d"] = np.zeros(7)  # mid-range: wide symmetric interval
    ev = _plan(plant, small, backend=backend)
    # |u / eta_d| < 1 rad/s^2 in [-19, 19]: tanh(x/19)*19 differs from x by < x^3/(3*19^2).
    x = ev.u / p.eta_d
    assert np.max(np.abs(x)) < 1.0
    np.testing.assert_allclose(ev.wdot / p.eta_d, x, atol=np.max(np.abs(x)) ** 3 / 1000 + 1e-15)


@pytest.mark.parametrize("backend", ["reference", "compiled"])
def test_literal_form_and_fixed_proportion_commands(plant, state, backend):
    """Literal: beta = J* alpha (v = 0), qdot_d = varrho w. Fixed proportion: K beta."""
    p = PlannerParams(backend=backend, form="literal")
    ev = _plan(plant, state, backend=backend, form="literal")
    want = _expected(plant, state, p)
    x, J = _fk(state["q"])
    S = np.array([1e3, 1e3, 1.0])
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    J_star = _dls(S[:, None] * J, p.lambda_sq, _weights(state["q"], lo, hi))
    _close(ev.beta, J_star @ want["alpha"])
    na = np.linalg.norm(want["alpha"])
    varrho = na / (p.eta_d * (na + p.epsilon))
    assert ev.varrho == pytest.approx(varrho, rel=1e-12)
    _close(ev.qdot_cmd, varrho * state["w"])
    ev = _plan(plant, state, backend=backend, law="fixed_proportion")
    _close(ev.qdot_cmd, p.fixed_proportion_gain * want["beta"])
    assert np.all(ev.wdot == 0.0) and np.all(ev.u == 0.0)


@pytest.mark.parametrize("backend", ["reference", "compiled"])
def test_core_avoidance_priority_and_push_match_the_formulas(plant, state, backend):
    """The core with avoidance rows: v = J_o* xdot_o (bounded), and the priority gamma
    blends beta = (1 - gamma) J* alpha + n - (1 - gamma) J* Js n, n = eta_d (v - qdot)."""
    fn = plan_core_function(backend)
    p = PlannerParams()
    rng = np.random.default_rng(7)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    v_max = p.limit_fraction * plant.GetVelocityUpperLimits()
    a_max = p.limit_fraction * plant.GetAccelerationUpperLimits()
    q, qdot = state["q"], state["qdot"]
    x, J = _fk(q)
    e = state["x_r"] - x
    e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
    S = np.array([1e3, 1e3, 1.0])
    J_obs = rng.normal(scale=50.0, size=(4, 7))  # two close points, 2 rows each (mm/rad)
    xdot_obs = rng.normal(scale=20.0, size=4)
    gains, flags = params.pack_params(p, p.resolved(), params.AVOID_STACKED, 2)
    for gamma in (0.0, 0.3, 1.0):
        out = fn(
            e, J, state["xdot_r"], S, q, qdot, state["z"], state["w"], state["q_d"],
            lo, hi, v_max, a_max, J_obs, xdot_obs, gamma, gains, flags,
        )  # fmt: skip
        alpha, beta, v = out[0], out[1], out[3]
        v_raw = _dls(J_obs, p.lambda_sq, np.ones(7)) @ xdot_obs
        nv, vm = np.linalg.norm(v_raw), p.max_avoidance_speed_rad_s
        _close(v, v_raw * vm * np.tanh(nv / vm) / nv)
        Js = S[:, None] * J
        J_star = _dls(Js, p.lambda_sq, _weights(q, lo, hi))
        n = p.eta_d * (v - qdot)
        want = (1 - gamma) * J_star @ alpha + n - (1 - gamma) * J_star @ (Js @ n)
        _close(beta, want)
    # gamma = 1 ignores the task entirely: beta is the avoidance push alone.
    _close(beta, n)
