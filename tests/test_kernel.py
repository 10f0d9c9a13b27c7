"""The compiled numeric core (stap_drake.kernel) agrees with the numpy reference (stap_drake.core).

Property-based (hypothesis): random task sizes N in {2, 3, 6}, joints s in
2..9, configurations anywhere in (and past) the joint range, Jacobians that
are generic, rank deficient or zero (singular arms), errors up to 10 m
(unreachable targets), and avoidance rows of up to 8 close points with gains
up to their bound and full priority (obstacles in contact).

Tolerance. The two compute the same formulas in a different order (the
kernel solves the damped N x N system by Cholesky instead of inverting it),
so they differ by rounding amplified by the conditioning of that system,
``cond(A) <= (||J||^2 + lambda^2) / lambda^2``. Each comparison allows
``1e3 * eps * cond(A)`` relative to the size of the reference value
(``eps`` = 2.2e-16; ``cond(A)`` of the actual damped matrix, so variable
damping that vanishes away from singularities is covered), floored at
1e-9; on fig8's inputs the observed
differences are ~1e-15 relative. Downstream of ``beta`` the law takes
``sqrt(|beta|)`` and ``sign(beta)``, which amplify rounding without bound
where ``beta`` crosses zero: those joints are compared only where
``|beta|`` is well clear of the tolerance (the others are still checked
finite and inside their limits).
"""

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from stap_drake import core
from stap_drake.numerics import core as kernel
from stap_drake.numerics import laws
from stap_drake.planner import PlannerParams

EPS = np.finfo(float).eps
FIELDS = ("alpha", "beta", "u", "v", "varrho", "zdot", "wdot", "qdot_cmd")


def _params(
    law, form, avoidance_form, weighting, lambda_sq, damping, relaxation, n, centering=0.0, aw=False
):
    p = PlannerParams(law=law, form=form, avoidance_form=avoidance_form)
    p.joint_centering_speed_rad_s = centering
    p.integral_anti_windup = aw
    p.joint_limit_weighting = weighting
    p.joint_limit_relaxation = relaxation
    p.lambda_sq = lambda_sq
    p.damping = damping
    mode = {
        "robust": core.AVOID_STACKED,
        "literal": core.AVOID_SUMMED,
        "passing": core.AVOID_PASSING,
        "damper": core.AVOID_DAMPER,
    }[avoidance_form]
    # Task units per unit-free unit: a 0.45 m reach in mm on length rows, 1 on angles.
    row_scale = np.where(np.arange(n) % 3 == 2, 1.0, 450.0)
    return p, core.pack_params(p, p.resolved(), mode, 2, row_scale=row_scale)


@st.composite
def inputs(draw):
    """One random period: (args of plan_core, lambda_sq, params)."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n = draw(st.sampled_from([2, 3, 6]))
    s = draw(st.integers(2, 9))
    law = draw(st.sampled_from(laws.LAWS))
    form = draw(st.sampled_from(["robust", "literal"]))
    avoidance_form = draw(st.sampled_from(["robust", "literal", "passing", "damper"]))
    weighting = draw(st.booleans())
    lambda_sq = draw(st.sampled_from([1e-4, 1e-2, 1.0, 100.0]))
    damping = draw(st.sampled_from(["constant", "variable", "error_scaled"]))
    relaxation = draw(st.booleans())
    centering = draw(st.sampled_from([0.0, 0.3, 2.0]))
    anti_windup = draw(st.booleans())
    p, (gains, flags) = _params(
        law,
        form,
        avoidance_form,
        weighting,
        lambda_sq,
        damping,
        relaxation,
        n,
        centering,
        anti_windup,
    )

    if avoidance_form in (
        "passing",
        "damper",
    ):  # round 4's trust-region escape, or round 3's scaled one
        flags[core.F_ESCAPE_TRUST_REGION] = draw(st.booleans())
        # ... bounded per joint (round 5's speed box) or in norm (rounds 2-4)
        flags[core.F_ESCAPE_BOX] = draw(st.booleans())
    q_lo = -rng.uniform(0.5, 3.0, s)
    q_hi = rng.uniform(0.5, 3.0, s)
    v_max = rng.uniform(0.5, 3.0, s)
    a_max = rng.uniform(2.0, 30.0, s)
    where = draw(st.sampled_from(["inside", "at_limits", "past_limits"]))
    q = rng.uniform(q_lo, q_hi)
    if where == "at_limits":
        q = np.where(rng.random(s) < 0.5, q_lo, q_hi)
    elif where == "past_limits":
        q = np.where(rng.random(s) < 0.5, q_lo - 0.01, q_hi + 0.01)
    q_d = np.clip(q + rng.normal(0, 0.01, s), q_lo, q_hi)
    if draw(st.booleans()):
        q_d = np.where(rng.random(s) < 0.5, q_lo, q_hi)  # planned position on a limit

    kind = draw(st.sampled_from(["generic", "rank_deficient", "zero_row", "zero"]))
    J = rng.normal(0, 0.3, (n, s))
    if kind == "rank_deficient":
        J[-1] = J[0] * rng.normal()  # two task rows dependent: singular arm
    elif kind == "zero_row":
        J[rng.integers(n)] = 0.0
    elif kind == "zero":
        J[:] = 0.0
    S = np.where(np.arange(n) % 3 == 2, 1.0, 1.0 / p.task_length_unit_m)
    e = rng.normal(0, draw(st.sampled_from([1e-6, 1e-3, 0.1, 10.0])), n)  # 10 m: unreachable
    xdot_t = rng.normal(0, 0.1, n)
    qdot = rng.uniform(-v_max, v_max)
    z = rng.normal(0, 1.0, s)
    w = p.eta_d * rng.uniform(-v_max, v_max)

    points = draw(st.integers(0, 8))
    J_obs = rng.normal(0, 300.0, (2 * points, s))  # task units (mm) per rad
    if points and draw(st.booleans()):
        J_obs[1] = 0.0  # a point on the base: singular rows
    gain = draw(st.sampled_from([0.0, 1.0, p.max_avoidance_gain]))  # contact: at the bound
    xdot_obs = gain * rng.normal(0, 50.0, 2 * points)
    gamma = draw(st.sampled_from([0.0, 0.3, 1.0])) if points else 0.0
    if avoidance_form == "damper":  # r k escape rows, then K dampers a qdot >= b
        # K = k (round 6: one per close point) or any other count (round 7: one per
        # link and obstacle); the core reads K from the priority slot.
        dampers = draw(st.sampled_from([points, max(points - 1, 0), min(points + 1, 8)]))
        J_obs = np.vstack([J_obs, rng.normal(0, 300.0, (dampers, s))])
        xdot_obs = np.concatenate([xdot_obs, rng.normal(0, 200.0, dampers)])
        gamma = float(dampers)
        flags[core.F_DAMPER_FILTER] = draw(st.booleans())  # round 7's acceleration filter
    if avoidance_form == "passing" and points and draw(st.booleans()):
        gamma = 1.0 + draw(st.sampled_from([0.4, 1.0]))  # passing: priority 1 plus urgency
    if avoidance_form == "literal" or form == "literal":
        gamma = 0.0 if avoidance_form == "literal" else gamma
    args = (e, J, xdot_t, S, q, qdot, z, w, q_d, q_lo, q_hi, v_max, a_max, J_obs, xdot_obs)
    args += (float(gamma), gains, flags)
    if draw(st.booleans()):  # a null-space velocity from the task (joint_flip's path)
        args += (rng.normal(0, draw(st.sampled_from([1e-3, 1.0])), s),)
    return args, p


def _tolerance(args, lambda_sq):
    """``1e3 eps cond(A)`` of the damped systems the core solves (task and avoidance)."""
    e, J, xdot_t, S, q, qdot, q_lo, q_hi, J_obs = (args[i] for i in (0, 1, 2, 3, 4, 5, 9, 10, 13))
    gains, flags = args[16], args[17]
    Js = S[:, None] * J
    weights = np.ones(q.size)
    if flags[core.F_JOINT_LIMIT_WEIGHTING]:
        relax = qdot if flags[core.F_JOINT_LIMIT_RELAXATION] else None
        weights = laws.joint_limit_weights(q, q_lo, q_hi, relax)
    lam = np.full(Js.shape[0], lambda_sq)
    if flags[core.F_DAMPING] == core.DAMPING_ERROR_SCALED:
        alpha = gains[core.G_ETA_P] * S * e + gains[core.G_ETA_D] * S * (xdot_t - J @ qdot)
        lam[:] = core.error_scaled_damping(
            lambda_sq, float(np.linalg.norm(alpha)), gains[core.G_EPSILON]
        )
    elif flags[core.F_DAMPING] == core.DAMPING_VARIABLE:
        row_scale = gains[core.G_ROW_SCALE : core.G_ROW_SCALE + Js.shape[0]]
        lam = laws.variable_damping(
            Js, weights, row_scale, gains[core.G_DAMP_MAX], gains[core.G_DAMP_SIGMA]
        )
    cond = np.linalg.cond(Js @ (Js.T / weights[:, None]) + np.diag(lam))
    if gains[core.G_CENTERING_SPEED] > 0.0:
        # The centering projector's nearly undamped system (core.CENTERING_EPS).
        cond = max(
            cond,
            np.linalg.cond(
                Js @ (Js.T / weights[:, None]) + core.CENTERING_EPS * np.eye(Js.shape[0])
            ),
        )
    if J_obs.shape[0]:
        cond = max(cond, (np.linalg.norm(J_obs, 2) ** 2 + lambda_sq) / lambda_sq)
    if flags[core.F_AVOIDANCE] == core.AVOID_DAMPER and J_obs.shape[0]:
        # The damper QP's KKT systems: the Hessian's joint block (core.damper_qp) and
        # the constraint rows, the slacks' penalty against the smallest curvature.
        mu = core.DAMPER_NULL_WEIGHT * max(float(np.sum(Js * Js / weights)) / Js.shape[0], 1.0)
        H = Js.T @ Js + mu * np.diag(weights)
        k = core.damper_rows(args[15], J_obs.shape[0])
        D, h_min = J_obs[J_obs.shape[0] - k :], np.linalg.eigvalsh(H)[0]
        # The QP takes q_nom (from the task solve, with its rounding) through its own
        # KKT solves: the task solve's rounding is amplified by the QP's conditioning
        # (hypothesis found rank-deficient tasks above the larger of the two alone).
        cond = cond * max(
            np.linalg.cond(H),
            core.DAMPER_SLACK_WEIGHT / h_min,
            np.linalg.norm(D, 2) ** 2 / h_min if k else 0.0,
        )
    return max(1e3 * EPS * cond, 1e-9)


def _close(a, b, rtol, what, floor=1.0):
    a, b = np.atleast_1d(np.asarray(a, float)), np.atleast_1d(np.asarray(b, float))
    scale = max(floor, float(np.max(np.abs(b), initial=0.0)))
    err = float(np.max(np.abs(a - b), initial=0.0))
    assert err <= rtol * scale, f"{what}: kernel - reference = {err:.3g} > {rtol:.3g} * {scale:.3g}"


@settings(max_examples=3000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(inputs())
def test_kernel_agrees_with_reference(case):
    args, p = case
    # The damper QP cut off at its iteration limit (status 1: degenerate cycling, seen
    # only on these random rows, e.g. eight random dampers on a rank-one task) returns
    # a feasible point that depends on the path, not the QP's solution: nothing to
    # compare there (stap_drake/qp.py).
    statuses = []
    damper_qp = core.damper_qp

    def recorded(*a, **k):
        out = damper_qp(*a, **k)
        statuses.append(out[2])
        return out

    core.damper_qp = recorded
    try:
        ref = dict(zip(FIELDS, core.plan_core(*args), strict=True))
    finally:
        core.damper_qp = damper_qp
    assume(all(st_ == 0 for st_ in statuses))
    got = dict(zip(FIELDS, kernel.plan_core(*args), strict=True))
    tol = _tolerance(args, p.lambda_sq)
    # Damper form: beta = eta_d (q_nom + d - qdot) is formed from q_nom = qdot + beta_0 /
    # eta_d, and where the QP puts a joint on its box (q_nom + d = v_max) its beta
    # carries the rounding of eta_d |qdot|, eta_d v_max: the scale of that comparison.
    floor = 1.0
    if args[17][core.F_AVOIDANCE] == core.AVOID_DAMPER:
        floor = max(1.0, args[16][core.G_ETA_D] * max(np.abs(args[5]).max(), args[11].max()))
    for name in ("alpha", "v", "beta", "varrho", "qdot_cmd"):
        _close(got[name], ref[name], tol, name, floor if name == "beta" else 1.0)
    # sqrt/sign/tanh of beta: compare where beta is clear of its own tolerance.
    beta = ref["beta"]
    clear = np.abs(beta) > 1e4 * tol * max(1.0, float(np.max(np.abs(beta))))
    # Round 7's filter holds z back by 1 - tanh(|da| / (DAMPER_FILTER_HOLD a_max)) of the
    # acceleration correction da: wdot's rounding reaches zdot divided by that scale.
    z_scale = 1.0
    if args[17][core.F_AVOIDANCE] == core.AVOID_DAMPER and args[17][core.F_DAMPER_FILTER]:
        a_scale = args[16][core.G_ETA_D] * core.DAMPER_FILTER_HOLD * args[12].min()
        z_scale = max(1.0, float(np.max(np.abs(ref["wdot"]), initial=0.0)) / a_scale)
    for name in ("u", "zdot", "wdot"):
        if ref[name].shape == beta.shape:
            # sqrt(|beta|) turns a relative error tol into ~tol / 2 (clear joints only)
            rtol = 1e2 * tol * (z_scale if name == "zdot" else 1.0)
            _close(got[name][clear], ref[name][clear], rtol, name)
    for name in FIELDS:
        assert np.all(np.isfinite(got[name])), f"kernel {name} not finite"


@settings(max_examples=1000, deadline=None)
@given(inputs())
def test_kernel_planned_acceleration_inside_limits(case):
    """With limit shaping the planned acceleration ``wdot / eta_d`` stays in ``[-a_max, a_max]``."""
    args, p = case
    gains, flags = args[16], args[17]
    if not flags[core.F_LIMIT_SHAPING] or flags[core.F_LAW] == core.LAW_FIXED_PROPORTION:
        return
    wdot = kernel.plan_core(*args)[6]
    a_max = args[12]
    accel = wdot / gains[core.G_ETA_D]
    assert np.all(np.isfinite(accel))
    # wdot = eta_d * a and back: allow the two roundings of that round trip (4 ulp).
    assert np.all(np.abs(accel) <= a_max * (1.0 + 4.0 * EPS)), (accel, a_max)


def test_without_limit_shaping_the_planned_acceleration_leaves_the_limits():
    """The same check fails with the safety feature off (unreachable target, large error)."""
    rng = np.random.default_rng(0)
    s, n = 7, 3
    p = PlannerParams(limit_shaping=False)
    gains, flags = core.pack_params(p, p.resolved(), core.AVOID_NONE, 2)
    J = rng.normal(0, 0.3, (n, s))
    a_max = np.full(s, 10.0)
    lim = np.full(s, 2.0)
    args = (np.array([5.0, 5.0, 1.0]), J, np.zeros(n), np.array([1e3, 1e3, 1.0]))
    args += (np.zeros(s), np.zeros(s), np.zeros(s), np.zeros(s), np.zeros(s))
    args += (-lim, lim, lim, a_max, np.zeros((0, s)), np.zeros(0), 0.0, gains, flags)
    for backend in (core.plan_core, kernel.plan_core):
        accel = backend(*args)[6] / p.eta_d
        assert np.max(np.abs(accel)) > a_max[0]


def test_kernel_on_fig8_inputs_matches_to_rounding():
    """On a real arm state (planar7 at fig8's start) the two agree to 1e-13 relative."""
    from stap_drake.hardware import make_controller_plant
    from stap_drake.kinematics import ArmKinematics, pose_error

    plant = make_controller_plant("planar7")
    kin = ArmKinematics(plant)
    q = np.radians([-1.0, 5, 8, 10, 10, 20, 20])
    x, J = kin.pose_and_jacobian(q)
    e = pose_error([0.249, 0.279, 1.605], x)
    p = PlannerParams()
    gains, flags = core.pack_params(p, p.resolved(), core.AVOID_NONE, 2)
    s = q.size
    args = (e, J, np.zeros(3), np.array([1e3, 1e3, 1.0]), q, np.full(s, 0.01))
    args += (np.full(s, 0.01), np.full(s, 0.002), q, plant.GetPositionLowerLimits())
    args += (plant.GetPositionUpperLimits(), 0.95 * plant.GetVelocityUpperLimits())
    args += (0.95 * plant.GetAccelerationUpperLimits(), np.zeros((0, s)), np.zeros(0), 0.0)
    args += (gains, flags)
    for name, a, b in zip(FIELDS, kernel.plan_core(*args), core.plan_core(*args), strict=True):
        _close(a, b, 1e-13, name)


@pytest.mark.parametrize("backend", ["compiled", "reference"])
def test_planner_commands_stay_finite_and_inside_limits(backend):
    """StapPlanner, either backend, random states incl. at the limits: q_d, qdot_d legal."""
    from stap_drake.hardware import make_controller_plant
    from stap_drake.planner import MODE_PLANNING, StapPlanner

    plant = make_controller_plant("planar7")
    planner = StapPlanner(plant, PlannerParams(backend=backend))
    ctx = planner.CreateDefaultContext()
    s = plant.num_positions()
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    v_max = plant.GetVelocityUpperLimits()
    rng = np.random.default_rng(7)
    state = ctx.Clone().get_mutable_state()
    for i in range(300):
        at_limit = np.where(rng.random(s) < 0.5, lo, hi)
        q = np.where(rng.random(s) < 0.3, at_limit, rng.uniform(lo, hi))
        planner.GetInputPort("measured_state").FixValue(ctx, np.r_[q, rng.uniform(-v_max, v_max)])
        # Targets 2 m away are often out of reach.
        planner.GetInputPort("target_pose").FixValue(ctx, rng.normal(0, 2.0, 3))
        planner.GetInputPort("target_velocity").FixValue(ctx, rng.normal(0, 1.0, 3))
        planner.GetInputPort("obstacles").FixValue(ctx, np.zeros(0))
        planner.GetInputPort("status_valid").FixValue(ctx, [1.0])
        if i == 0:
            planner.ExecuteInitializationEvents(ctx)
        ctx.SetContinuousState(np.r_[rng.normal(0, 1, s), 0.05 * rng.uniform(-v_max, v_max)])
        ctx.SetDiscreteState(2, np.r_[np.zeros(2 * s), MODE_PLANNING, 0.0])
        planner._update(ctx, state)
        nxt = state.get_discrete_state()
        q_d, qdot_d = nxt.get_vector(0).get_value(), nxt.get_vector(1).get_value()
        assert np.all(np.isfinite(nxt.get_vector(2).get_value()))
        assert np.all(np.isfinite(q_d)) and np.all(np.isfinite(qdot_d))
        assert np.all(q_d >= lo) and np.all(q_d <= hi)
        assert np.all(np.abs(qdot_d) <= v_max)
        ctx.SetDiscreteState(0, q_d)


def test_backend_is_validated():
    from stap_drake.hardware import make_controller_plant
    from stap_drake.planner import StapPlanner

    with pytest.raises(ValueError, match="planner.backend"):
        StapPlanner(make_controller_plant("planar7"), PlannerParams(backend="cuda"))
