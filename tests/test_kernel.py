"""The compiled numeric core against the oracle (tests/oracle.py), and the reference backend
against the compiled one.

Property-based (hypothesis): random task sizes N in {2, 3, 6}, joints s in
2..9, configurations anywhere in (and past) the joint range, Jacobians that
are generic, rank deficient or zero (singular arms), errors up to 10 m
(unreachable targets), and avoidance rows of up to 8 close points with gains
up to their bound and full priority (obstacles in contact).

Tolerance against the oracle. The two compute the same formulas in a different
order (the kernel solves the damped N x N system by Cholesky, the oracle inverts
it), so they differ by rounding amplified by the conditioning of that system,
``cond(A) <= (||J||^2 + lambda^2) / lambda^2``. Each comparison allows
``1e3 * eps * cond(A)`` relative to the size of the oracle's value (``eps`` =
2.2e-16; ``cond(A)`` of the actual damped matrix, so variable damping that
vanishes away from singularities is covered), floored at 1e-9; on fig8's inputs
the observed differences are ~1e-15 relative. Downstream of ``beta`` the law
takes ``sqrt(|beta|)`` and ``sign(beta)``, which amplify rounding without bound
where ``beta`` crosses zero: those joints are compared only where ``|beta|`` is
well clear of the tolerance (the others are still checked finite and inside
their limits). The oracle has no damper QP (it is checked against daqp in
tests/test_qp.py); that form is covered by the reference backend's comparison.

Reference backend: ``backend: reference`` runs the same code uncompiled
(:func:`stap_drake.numerics.jit.uncompiled`). numba compiles without fast-math
(no reassociation, no fused multiply-add) and calls the same libm for ``tanh``,
``sqrt``, so the IEEE operations are the same, in the same order: the two are
required to agree bit for bit.
"""

import types
from pathlib import Path

import numpy as np
import oracle
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from stap_drake.numerics import escape, laws, params
from stap_drake.numerics.backend import plan_core, plan_core_function
from stap_drake.planner import PlannerParams

EPS = np.finfo(float).eps
FIELDS = ("alpha", "beta", "u", "v", "varrho", "zdot", "wdot", "qdot_cmd")
ROW_SCALE = {n: np.where(np.arange(n) % 3 == 2, 1.0, 450.0) for n in (2, 3, 6)}


def _params(
    law,
    form,
    avoidance_form,
    weighting,
    lambda_sq,
    damping,
    relaxation,
    n,
    centering=0.0,
    aw=False,
    settles=True,
):
    p = PlannerParams(law=law, form=form, avoidance_form=avoidance_form)
    p.joint_centering_speed_rad_s = centering
    p.joint_centering_settles = settles
    p.integral_anti_windup = aw
    p.joint_limit_weighting = weighting
    p.joint_limit_relaxation = relaxation
    p.lambda_sq = lambda_sq
    p.damping = damping
    mode = {
        "robust": params.AVOID_STACKED,
        "literal": params.AVOID_SUMMED,
        "damper": params.AVOID_DAMPER,
    }[avoidance_form]
    # Task units per unit-free unit: a 0.45 m reach in mm on length rows, 1 on angles.
    return p, params.pack_params(p, p.resolved(), mode, 2, row_scale=ROW_SCALE[n])


@st.composite
def inputs(draw):
    """One random period: (args of plan_core, lambda_sq, params)."""
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    n = draw(st.sampled_from([2, 3, 6]))
    s = draw(st.integers(2, 9))
    law = draw(st.sampled_from(laws.LAWS))
    form = draw(st.sampled_from(["robust", "literal"]))
    avoidance_form = draw(st.sampled_from(["robust", "literal", "damper"]))
    opts = {
        "weighting": draw(st.booleans()),
        "lambda_sq": draw(st.sampled_from([1e-4, 1e-2, 1.0, 100.0])),
        "damping": draw(st.sampled_from(["constant", "variable", "error_scaled"])),
        "relaxation": draw(st.booleans()),
        "centering": draw(st.sampled_from([0.0, 0.3, 2.0])),
        "aw": draw(st.booleans()),
        "settles": draw(st.booleans()),
    }
    p, (gains, flags) = _params(law, form, avoidance_form, n=n, **opts)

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
    if avoidance_form == "damper":  # K dampers a qdot >= b (one per close point and more)
        # K = k or any other count (the sweep dampers); the core reads K from the
        # priority slot.
        dampers = draw(st.sampled_from([points, max(points - 1, 0), min(points + 1, 8)]))
        J_obs = rng.normal(0, 300.0, (dampers, s))
        xdot_obs = rng.normal(0, 200.0, dampers)
        gamma = float(dampers)
    if avoidance_form == "literal" or form == "literal":
        gamma = 0.0 if avoidance_form == "literal" else gamma
    args = (e, J, xdot_t, S, q, qdot, z, w, q_d, q_lo, q_hi, v_max, a_max, J_obs, xdot_obs)
    args += (float(gamma), gains, flags)
    if draw(st.booleans()):  # a null-space velocity from the task (joint_flip's path)
        args += (rng.normal(0, draw(st.sampled_from([1e-3, 1.0])), s),)
    return args, p, avoidance_form


def _oracle(args, p, avoidance_form, model=oracle):
    """The oracle's period for the kernel's arguments (its options from ``p``)."""
    o = model.options(p, p.resolved(), avoidance_form, 2, ROW_SCALE[args[0].size])
    return model.plan_core(*args[:16], o, *args[18:])


def _tolerance(args, lambda_sq):
    """``1e3 eps cond(A)`` of the damped systems the core solves (task and avoidance)."""
    e, J, xdot_t, S, q, qdot, q_lo, q_hi, J_obs = (args[i] for i in (0, 1, 2, 3, 4, 5, 9, 10, 13))
    gains, flags = args[16], args[17]
    Js = S[:, None] * J
    weights = np.ones(q.size)
    alpha = gains[params.G_ETA_P] * S * e + gains[params.G_ETA_D] * S * (xdot_t - J @ qdot)
    if flags[params.F_JOINT_LIMIT_WEIGHTING]:
        relax = flags[params.F_JOINT_LIMIT_RELAXATION]
        step = oracle.relaxation_step(Js, alpha, lambda_sq) if relax else None
        weights = oracle.joint_limit_weights(q, q_lo, q_hi, step)
    lam = np.full(Js.shape[0], lambda_sq)
    if flags[params.F_DAMPING] == params.DAMPING_ERROR_SCALED:
        lam[:] = oracle.error_scaled_damping(
            lambda_sq, float(np.linalg.norm(alpha)), gains[params.G_EPSILON]
        )
    elif flags[params.F_DAMPING] == params.DAMPING_VARIABLE:
        row_scale = gains[params.G_ROW_SCALE : params.G_ROW_SCALE + Js.shape[0]]
        lam = oracle.variable_damping(
            Js, weights, row_scale, gains[params.G_DAMP_MAX], gains[params.G_DAMP_SIGMA]
        )
    cond = np.linalg.cond(Js @ (Js.T / weights[:, None]) + np.diag(lam))
    if gains[params.G_CENTERING_SPEED] > 0.0:
        # The centering projector's nearly undamped system (params.CENTERING_EPS).
        cond = max(
            cond,
            np.linalg.cond(
                Js @ (Js.T / weights[:, None]) + params.CENTERING_EPS * np.eye(Js.shape[0])
            ),
        )
    if J_obs.shape[0]:
        cond = max(cond, (np.linalg.norm(J_obs, 2) ** 2 + lambda_sq) / lambda_sq)
    return max(1e3 * EPS * cond, 1e-9)


def _close(a, b, rtol, what, floor=1.0):
    a, b = np.atleast_1d(np.asarray(a, float)), np.atleast_1d(np.asarray(b, float))
    scale = max(floor, float(np.max(np.abs(b), initial=0.0)))
    err = float(np.max(np.abs(a - b), initial=0.0))
    assert err <= rtol * scale, f"{what}: kernel - oracle = {err:.3g} > {rtol:.3g} * {scale:.3g}"


def _compare(got, ref, tol):
    """The kernel's results ``got`` against the oracle's ``ref`` (dicts by FIELDS)."""
    for name in ("alpha", "v", "beta", "varrho", "qdot_cmd"):
        _close(got[name], ref[name], tol, name)
    # sqrt/sign/tanh of beta: compare where beta is clear of its own tolerance.
    beta = ref["beta"]
    clear = np.abs(beta) > 1e4 * tol * max(1.0, float(np.max(np.abs(beta))))
    for name in ("u", "zdot", "wdot"):
        # sqrt(|beta|) turns a relative error tol into ~tol / 2 (clear joints only)
        _close(got[name][clear], ref[name][clear], 1e2 * tol, name)


def _oracle_case(case):
    args, p, avoidance_form = case
    assume(avoidance_form != "damper")
    return args, p, avoidance_form


@settings(max_examples=3000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(inputs())
def test_kernel_agrees_with_oracle(case):
    args, p, avoidance_form = _oracle_case(case)
    ref = dict(zip(FIELDS, _oracle(args, p, avoidance_form), strict=True))
    got = dict(zip(FIELDS, plan_core(*args), strict=True))
    _compare(got, ref, _tolerance(args, p.lambda_sq))
    for name in FIELDS:
        assert np.all(np.isfinite(got[name])), f"kernel {name} not finite"


def _mutant(old, new):
    """A copy of the oracle with one formula changed (``old`` -> ``new`` in its source)."""
    src = Path(oracle.__file__).read_text()
    assert src.count(old) == 1, old
    mod = types.ModuleType("oracle_mutant")
    exec(compile(src.replace(old, new), "oracle_mutant", "exec"), mod.__dict__)
    return mod


#: Wrong signs and a dropped term, each in a copy of the oracle.
MUTANTS = {
    "null-space damping sign": ('o["eta_d"] * (v_null - qdot)', 'o["eta_d"] * (v_null + qdot)'),
    "DLS damping sign": ("J @ Winv @ J.T + np.diag(lam)", "J @ Winv @ J.T - np.diag(lam)"),
    "eq. 7 feed-forward sign": ("(xdot_t - J @ qdot)", "(xdot_t + J @ qdot)"),
    "eq. 3 bound dropped": (
        "return bounded(dls_inverse(J_obs, lambda_sq) @ xdot_obs, max_speed)",
        "return dls_inverse(J_obs, lambda_sq) @ xdot_obs",
    ),
}


@pytest.mark.parametrize("mutant", MUTANTS)
def test_a_perturbed_oracle_is_caught(mutant):
    """Mutation check of the comparison itself: the kernel agrees with the oracle on this
    period, and no longer with a copy of the oracle whose formula is perturbed."""
    rng = np.random.default_rng(3)
    s, n = 7, 3
    p = PlannerParams(joint_limit_weighting=False)
    gains, flags = params.pack_params(p, p.resolved(), params.AVOID_STACKED, 2, ROW_SCALE[n])
    lim = np.full(s, 2.0)
    J_obs = rng.normal(0, 300.0, (2, s))
    args = (rng.normal(0, 0.1, n), rng.normal(0, 0.3, (n, s)), rng.normal(0, 0.1, n))
    args += (np.array([1e3, 1e3, 1.0]), np.zeros(s), rng.uniform(-1, 1, s), np.zeros(s))
    args += (np.ones(s), np.zeros(s), -lim, lim, lim, np.full(s, 10.0), J_obs)
    args += (rng.normal(0, 500.0, 2), 0.0, gains, flags)
    got = dict(zip(FIELDS, plan_core(*args), strict=True))
    tol = _tolerance(args, p.lambda_sq)
    _compare(got, dict(zip(FIELDS, _oracle(args, p, "robust"), strict=True)), tol)
    wrong = _oracle(args, p, "robust", _mutant(*MUTANTS[mutant]))
    with pytest.raises(AssertionError, match="kernel - oracle"):
        _compare(got, dict(zip(FIELDS, wrong, strict=True)), tol)


_REFERENCE = plan_core_function("reference")


def _same(a, b):
    return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(inputs())
def test_reference_backend_is_the_compiled_code_bit_for_bit(case):
    """Every form (damper QP and filter included): identical results."""
    args, _, _ = case
    got = plan_core(*args)
    ref = _REFERENCE(*args)
    for name, a, b in zip(FIELDS, got, ref, strict=True):
        assert _same(a, b), f"{name}: compiled {a} != uncompiled {b}"


def test_uncompiled_clone_runs_python_all_the_way_down():
    """The clone's globals hold clones, never a numba dispatcher (a breakpoint in any callee
    is reached)."""
    from numba.core.dispatcher import Dispatcher

    from stap_drake.numerics import core
    from stap_drake.numerics.jit import uncompiled

    clone = uncompiled(core.plan_core_into)
    assert not isinstance(clone, Dispatcher) and clone is uncompiled(core.plan_core_into)
    seen, todo = set(), [clone]
    while todo:
        fn = todo.pop()
        if id(fn) in seen:
            continue
        seen.add(id(fn))
        for name in fn.__code__.co_names:
            value = fn.__globals__.get(name)
            assert not isinstance(value, Dispatcher), name
            if callable(value) and hasattr(value, "__wrapped_dispatcher__"):
                todo.append(value)
    assert len(seen) > 10  # the core, the escape, the DLS, the QP, the shaping...
    assert uncompiled(np.sum) is np.sum


@settings(max_examples=1000, deadline=None)
@given(inputs())
def test_kernel_planned_acceleration_inside_limits(case):
    """With limit shaping the planned acceleration ``wdot / eta_d`` stays in ``[-a_max, a_max]``."""
    args, p, _ = case
    gains, flags = args[16], args[17]
    if not flags[params.F_LIMIT_SHAPING] or flags[params.F_LAW] == params.LAW_FIXED_PROPORTION:
        return
    wdot = plan_core(*args)[6]
    a_max = args[12]
    accel = wdot / gains[params.G_ETA_D]
    assert np.all(np.isfinite(accel))
    # wdot = eta_d * a and back: allow the two roundings of that round trip (4 ulp).
    assert np.all(np.abs(accel) <= a_max * (1.0 + 4.0 * EPS)), (accel, a_max)


def test_without_limit_shaping_the_planned_acceleration_leaves_the_limits():
    """The same check fails with the safety feature off (unreachable target, large error)."""
    rng = np.random.default_rng(0)
    s, n = 7, 3
    p = PlannerParams(limit_shaping=False)
    gains, flags = params.pack_params(p, p.resolved(), params.AVOID_NONE, 2)
    J = rng.normal(0, 0.3, (n, s))
    a_max = np.full(s, 10.0)
    lim = np.full(s, 2.0)
    args = (np.array([5.0, 5.0, 1.0]), J, np.zeros(n), np.array([1e3, 1e3, 1.0]))
    args += (np.zeros(s), np.zeros(s), np.zeros(s), np.zeros(s), np.zeros(s))
    args += (-lim, lim, lim, a_max, np.zeros((0, s)), np.zeros(0), 0.0, gains, flags)
    accel = plan_core(*args)[6] / p.eta_d
    assert np.max(np.abs(accel)) > a_max[0]
    assert np.max(np.abs(_oracle(args, p, "robust")[6] / p.eta_d)) > a_max[0]


def test_kernel_on_fig8_inputs_matches_the_oracle_to_rounding():
    """On a real arm state (planar7 at fig8's start, kinematics from Drake) the kernel and the
    oracle agree to 1e-13 relative (the damped system is well conditioned there)."""
    from stap_drake.hardware import make_controller_plant
    from stap_drake.kinematics import ArmKinematics, pose_error

    plant = make_controller_plant("planar7")
    kin = ArmKinematics(plant)
    q = np.radians([-1.0, 5, 8, 10, 10, 20, 20])
    x, J = kin.pose_and_jacobian(q)
    e = pose_error([0.249, 0.279, 1.605], x)
    p = PlannerParams()
    gains, flags = params.pack_params(p, p.resolved(), params.AVOID_NONE, 2)
    s = q.size
    args = (e, J, np.zeros(3), np.array([1e3, 1e3, 1.0]), q, np.full(s, 0.01))
    args += (np.full(s, 0.01), np.full(s, 0.002), q, plant.GetPositionLowerLimits())
    args += (plant.GetPositionUpperLimits(), 0.95 * plant.GetVelocityUpperLimits())
    args += (0.95 * plant.GetAccelerationUpperLimits(), np.zeros((0, s)), np.zeros(0), 0.0)
    args += (gains, flags)
    ref = _oracle(args, p, "robust")
    for name, a, b in zip(FIELDS, plan_core(*args), ref, strict=True):
        _close(a, b, 1e-13, name)


def test_damper_rows_reads_the_count_from_the_priority_slot():
    assert escape.damper_rows(3.0, 8) == 3 and escape.damper_rows(9.0, 8) == 8
    assert escape.damper_rows(-1.0, 8) == 0 and escape.damper_rows(2.4, 8) == 2


def test_s_function_is_eq_13():
    assert laws.s_function(3.0, 1.0, 2.0, 4.0) == pytest.approx(4.0 / (2.0 * 8.0), rel=1e-15)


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
