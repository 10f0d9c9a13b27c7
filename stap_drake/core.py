"""The planner's numeric core: one period of the method on plain arrays (the reference).

:class:`~stap_drake.planner.StapPlanner` splits a period in two:

1. the Drake part (Python): the end-effector pose and Jacobian from the
   MultibodyPlant, the task error and rows, the SceneGraph clearance queries
   of the avoidance term;
2. this core: everything after those calls (the task and system errors
   ``alpha``/``beta`` with the weighted DLS inverse and the null-space term,
   the avoidance solve, the S-function, the law and limit shaping).

:func:`plan_core` is the readable numpy reference, composed of the functions
in :mod:`stap_drake.laws`. :func:`stap_drake.kernel.plan_core` is the same
function compiled with numba, with the identical signature; the tests compare
the two. ``PlannerParams.backend`` selects one ("compiled" by default).

The signature is fixed and generic in the number of task rows N (2, 3 or 6)
and joints s. Scalar parameters travel in two small arrays so that the
compiled function never recompiles for a new parameter set:

- ``gains`` (float64, ``NUM_GAINS``), indexed by the ``G_*`` constants;
- ``flags`` (int64, ``NUM_FLAGS``), indexed by the ``F_*`` constants.

Build both with :func:`pack_params`.
"""

from __future__ import annotations

import numpy as np

from stap_drake.numerics import laws

# Indices into ``gains``.
G_ETA_P = 0
G_ETA_D = 1
G_LAMBDA_SQ = 2
G_EPSILON = 3
G_K_A = 4
G_K_R = 5
G_RHO = 6
G_LIMIT_TAU = 7
G_FIXED_GAIN = 8
G_AVOID_SPEED = 9  # bound on the norm of v (rad/s), robust avoidance
G_PERIOD = 10  # the planner period dT the integration uses (s), for limit shaping
G_DAMP_MAX = 11  # variable damping: largest unit-free lambda^2
G_DAMP_SIGMA = 12  # variable damping: unit-free singular value where it starts
G_ROW_SCALE = 13  # variable damping: 6 slots, task units per unit-free unit, per task row
G_CENTERING_SPEED = 19  # joint centering in the null space: speed at a limit (rad/s), 0 = off
G_DAMPER_HORIZON = (
    20  # damper form: the QP's box is what a_max reaches from qdot in this (s), 0 = off
)
NUM_GAINS = 21

# Indices into ``flags``.
F_LAW = 0  # LAW_CODES
F_NULL_SPACE_DAMPING = 1
F_S_FUNCTION_ON_OUTPUT = 2
F_LIMIT_SHAPING = 3
F_JOINT_LIMIT_WEIGHTING = 4
F_AVOIDANCE = 5  # AVOID_*
F_AVOID_BLOCK_ROWS = 6  # rows per obstacle point (AVOID_SUMMED)
F_DAMPING = 7  # DAMPING_CODES
F_JOINT_LIMIT_RELAXATION = 8
F_INTEGRAL_ANTI_WINDUP = 9  # z integrates only what the limit shaping lets through
F_ESCAPE_TRUST_REGION = 10  # passing form: the escape's bounded step is a trust-region step
F_ESCAPE_BOX = 11  # passing form: the escape is bounded per joint (the speed box), not in norm
F_DAMPER_FILTER = 12  # damper form: the dampers also filter the planned acceleration (round 7)
NUM_FLAGS = 13

DAMPING_CODES = {"constant": 0, "variable": 1, "error_scaled": 2}
DAMPING_CONSTANT, DAMPING_VARIABLE, DAMPING_ERROR_SCALED = 0, 1, 2

LAW_CODES = {"sta_tanh": 0, "sta_sign": 1, "fixed_proportion": 2}
LAW_STA_TANH, LAW_STA_SIGN, LAW_FIXED_PROPORTION = 0, 1, 2

#: No avoidance term (``J_obs`` has no rows).
AVOID_NONE = 0
#: Robust form: one stacked DLS over all close points, then ``||v||`` bounded smoothly.
AVOID_STACKED = 1
#: Literal form (eq. 3 as printed): one DLS per point (``F_AVOID_BLOCK_ROWS`` rows), summed.
AVOID_SUMMED = 2
#: Passing form: the stacked escape solved inside the task's null space first; the
#: rest of it (what the null space cannot give) added, with the priority scaled by it.
AVOID_PASSING = 3
#: Damper form (round 6): the passing form's escape in the task's null space as the
#: nominal motion, then a QP with one velocity damper per close point (hard, relaxed by a
#: penalised slack only where infeasible) and the joint speed box: docs/AVOIDANCE.md,
#: "Round 6". ``J_obs`` holds ``r k`` escape rows, then ``K`` damper rows, and the
#: ``gamma`` argument carries ``K`` (the form has no priority; round 7's per-link
#: dampers make ``K`` differ from ``k``).
AVOID_DAMPER = 4
#: Damper form: in the QP's cost ``|Js d|^2 + mu |d|_W^2`` over the correction ``d`` of the
#: nominal joint velocity, ``mu`` is this times the task Jacobian's mean squared singular
#: value (weighted): moving the end effector costs 1 / DAMPER_NULL_WEIGHT (400) times what
#: the same joint speed costs in the task's null space.
DAMPER_NULL_WEIGHT = 0.05**2
#: Damper form: the slack ``sigma`` of an infeasible damper (task units/s) costs
#: ``DAMPER_SLACK_WEIGHT / 2 sigma^2``, against ``|Js d|^2 / 2`` for the task (same units).
DAMPER_SLACK_WEIGHT = 1e6
#: Damper QP: the least width of a joint's velocity box (rad/s); equal bounds would both
#: be active at once and make the KKT system singular.
DAMPER_BOX_MIN_WIDTH = 1e-9
#: Damper filter: the least width of a joint's box in the filter's QP (rad/s, 1 rad/s^2
#: over a 1 ms period); the filtered acceleration is clipped into the band afterwards.
DAMPER_FILTER_MIN_WIDTH = 1e-3
#: Damper filter (round 7): ``z`` integrates ``1 - tanh(|d a| / (this a_max))`` of its
#: rate where the filter's acceleration correction ``d a`` opposes it (continuous in
#: ``d a``: a correction of 10 % of ``a_max`` stops it three quarters).
DAMPER_FILTER_HOLD = 0.1
#: Damper form: iteration limit of the active-set QP (it ends within 2 s + 2 k + a few).
DAMPER_QP_MAX_ITER = 60
#: Passing form with priority: the task's inverse inside the escape's null space is
#: damped by this fraction of the task Jacobian's RMS singular value (weighted), so
#: that a task nearly out of reach there does not ask for unbounded joint speed.
ESCAPE_NULL_DAMPING = 0.05
#: Passing form, trust-region escape: bisection steps on ``log mu`` (each halves the
#: bracket; 60 leave it below round-off for any bracket the solve builds).
TRUST_REGION_STEPS = 60
#: The trust-region bracket's lower end, relative to the DLS damping (or, without damping,
#: to 1e-9 of the mean squared singular value): ``v(mu_min)`` is the unbounded step.
TRUST_REGION_MU_MIN = 1e-6
#: Passing form: the escape's bounded step (``PlannerParams.passing_escape``).
PASSING_ESCAPES = ("trust_region", "scaled")
#: Passing form: what bounds the escape (``PlannerParams.passing_speed_bound``): ``box``
#: (round 5) every joint's speed, ``max_j |v_j| / c_j`` with ``c_j = min(v_max, the
#: planner's limit of joint j)``; ``ball`` (rounds 2-4) the Euclidean norm ``|v|``.
PASSING_SPEED_BOUNDS = ("box", "ball")


def pack_params(params, switches: dict, avoidance_mode: int, block_rows: int, row_scale=None):
    """``(gains, flags)`` arrays for :func:`plan_core` from planner parameters.

    Args:
        params: a :class:`~stap_drake.planner.PlannerParams`.
        switches: ``params.resolved()`` (the three robust switches).
        avoidance_mode: ``AVOID_NONE``, ``AVOID_STACKED`` or ``AVOID_SUMMED``.
        block_rows: rows of ``J_obs`` per obstacle point (2 planar, 3 spatial).
        row_scale: per task row (N <= 6), task units per unit-free unit, for
            ``damping: variable`` (see :func:`stap_drake.laws.variable_damping`).

    Returns:
        ``gains`` (float64) and ``flags`` (int64).
    """
    gains = np.zeros(NUM_GAINS)
    gains[G_ETA_P] = params.eta_p
    gains[G_ETA_D] = params.eta_d
    gains[G_LAMBDA_SQ] = params.lambda_sq
    gains[G_EPSILON] = params.epsilon
    gains[G_K_A] = params.k_a
    gains[G_K_R] = params.k_r
    gains[G_RHO] = params.rho
    gains[G_LIMIT_TAU] = params.limit_shaping_tau_s
    gains[G_FIXED_GAIN] = params.fixed_proportion_gain
    gains[G_AVOID_SPEED] = (
        params.passing_max_speed_rad_s
        if avoidance_mode in (AVOID_PASSING, AVOID_DAMPER)
        else params.max_avoidance_speed_rad_s
    )
    gains[G_PERIOD] = params.period_s
    gains[G_DAMP_MAX] = params.damping_lambda_max_sq
    gains[G_DAMP_SIGMA] = params.damping_sigma_threshold
    gains[G_CENTERING_SPEED] = params.joint_centering_speed_rad_s
    gains[G_DAMPER_HORIZON] = params.damper_accel_horizon_s
    if row_scale is not None:
        gains[G_ROW_SCALE : G_ROW_SCALE + len(row_scale)] = row_scale
    flags = np.zeros(NUM_FLAGS, dtype=np.int64)
    flags[F_LAW] = LAW_CODES[params.law]
    flags[F_NULL_SPACE_DAMPING] = bool(switches["null_space_damping"])
    flags[F_S_FUNCTION_ON_OUTPUT] = bool(switches["s_function_on_output"])
    flags[F_LIMIT_SHAPING] = bool(switches["limit_shaping"])
    flags[F_JOINT_LIMIT_WEIGHTING] = bool(params.joint_limit_weighting)
    flags[F_AVOIDANCE] = avoidance_mode
    flags[F_AVOID_BLOCK_ROWS] = block_rows
    flags[F_DAMPING] = DAMPING_CODES[params.damping]
    flags[F_JOINT_LIMIT_RELAXATION] = bool(params.joint_limit_relaxation)
    flags[F_INTEGRAL_ANTI_WINDUP] = bool(params.integral_anti_windup)
    flags[F_ESCAPE_TRUST_REGION] = params.passing_escape == "trust_region"
    flags[F_ESCAPE_BOX] = params.passing_speed_bound == "box"
    flags[F_DAMPER_FILTER] = bool(params.damper_filter)
    return gains, flags


def avoidance_velocity(J_obs, xdot_obs, lambda_sq, mode, block_rows, max_speed) -> np.ndarray:
    """Joint-space avoidance velocity ``v`` from the stacked rows of the close points (eq. 3).

    Args:
        J_obs: M x s translational Jacobians of the close arm points, stacked
            (task length units per rad).
        xdot_obs: M gain-weighted escape velocities ``k_o xdot_o``, stacked.
        lambda_sq: DLS damping.
        mode: ``AVOID_NONE``, ``AVOID_STACKED`` or ``AVOID_SUMMED``.
        block_rows: rows per point for ``AVOID_SUMMED``.
        max_speed: smooth bound on ``||v||`` for ``AVOID_STACKED`` (rad/s).

    Returns:
        ``v`` (s), zero without rows.
    """
    s = J_obs.shape[1]
    v = np.zeros(s)
    if mode == AVOID_NONE:
        return v
    if mode == AVOID_SUMMED:
        for r in range(0, J_obs.shape[0], block_rows):
            J_o = J_obs[r : r + block_rows]
            v = v + laws.dls_inverse(J_o, lambda_sq) @ xdot_obs[r : r + block_rows]
        return v
    if J_obs.shape[0]:
        v = laws.dls_inverse(J_obs, lambda_sq) @ xdot_obs
    nv = np.linalg.norm(v)
    if nv > 1e-12:
        v = v * (max_speed * np.tanh(nv / max_speed) / nv)
    return v


def bound_norm(v, max_speed, box=None) -> float:
    """The norm that bounds the passing form's escape (rad/s).

    ``box`` None: the Euclidean ``|v|`` (rounds 2-4). Otherwise the speed box,
    ``max_speed max_j |v_j| / box_j``: ``bound_norm(v) <= t`` keeps every joint
    within ``box_j t / max_speed`` (with ``box_j = max_speed`` for all ``j`` it is
    ``max_j |v_j|``).
    """
    if box is None:
        return float(np.linalg.norm(v))
    return float(max_speed * np.max(np.abs(v) / box))


def trust_region_step(A, x, lambda_sq, max_speed, weights=None, post=None, box=None):
    """The bounded escape step that comes closest to ``A v = x`` (Levenberg-Marquardt).

    The unbounded step is the DLS solution ``v_0 = P A*_W x`` (``P = post``, the
    identity if None); the scaled form bounds it afterwards,
    ``b(v_0) = v_0 t / |v_0|`` with ``t = max_speed tanh(|v_0| / max_speed)``.
    For an ill-conditioned ``A`` (two close points: four rows in the task's
    five-dimensional null space) ``v_0`` lies almost along the weak singular
    directions, and scaled down it moves the points by a small fraction of ``x``.
    The trust-region step keeps the norm ``t`` and chooses the direction:

        ``v(mu) = P W^-1 A^T (A W^-1 A^T + (lambda^2 + mu) I)^-1 x``,  ``|v(mu)| = t``,

    the minimiser of ``|A y - x|^2 + (lambda^2 + mu) |y|_W^2`` mapped by ``P``, which
    for ``P = I``, ``W = I`` is the step of norm ``t`` that minimises
    ``|A v - x|`` (Levenberg-Marquardt; More 1978). With ``mu`` large it turns into the
    Jacobian-transpose step ``A^T x / mu``: each row gets a share of its demand that
    grows with that row's strength, so weak directions no longer take the bound.
    ``mu`` is found by bisection on ``log mu`` (``TRUST_REGION_STEPS`` steps) between
    ``mu_min = TRUST_REGION_MU_MIN lambda^2`` (``v(mu_min)`` is ``v_0`` to round-off; if
    it is within the bound already, it is scaled to ``t``) and a bracket end found by
    factors of ten from the mean squared singular value of ``A W^-1/2``.

    With ``box`` the bound is the speed box (:func:`bound_norm`) instead of ``|v|``:
    ``mu`` is chosen so that ``bound_norm(v(mu)) = t``, the most loaded joint at its
    share of the box. ``|v(mu)|_box`` is continuous and tends to 0 as ``mu`` grows (it
    need not be monotone in ``mu`` as ``|v(mu)|`` is), and the bisection keeps
    ``|v(lo)| > t >= |v(hi)|``, so it ends on a step with the bounded norm (one of
    them, if several ``mu`` give it).

    Args:
        A: M x s rows (task length units per rad).
        x: M demands.
        lambda_sq: the DLS damping ``lambda^2`` of the unbounded step.
        max_speed: the bound on ``|v|`` (rad/s).
        weights: joint-limit weights (diagonal of ``W``), or None.
        post: s x s map applied to the solution (the task's null-space projector), or None.
        box: per-joint speed bounds (s, rad/s) for :func:`bound_norm`, or None (``|v|``).

    Returns:
        ``v`` (s), ``|v| = max_speed tanh(|v_0| / max_speed)`` (the norm of ``box``).
    """
    A = np.asarray(A, dtype=float)

    def norm(y):
        return bound_norm(y, max_speed, box)

    def solve(mu):
        y = laws.dls_inverse(A, lambda_sq + mu, weights) @ x
        return y if post is None else post @ y

    v = solve(0.0)
    n0 = norm(v)
    if n0 <= 1e-12:
        return v
    t = max_speed * np.tanh(n0 / max_speed)
    winv = np.ones(A.shape[1]) if weights is None else 1.0 / np.asarray(weights, dtype=float)
    scale = float(np.sum(A * A * winv)) / A.shape[0]
    if not scale > 0.0:
        return v * (t / n0)
    lo = TRUST_REGION_MU_MIN * max(lambda_sq, 1e-9 * scale)
    v = solve(lo)
    n = norm(v)
    if n <= t:
        return v * (t / n) if n > 1e-12 else v
    hi = scale
    for _ in range(40):
        if norm(solve(hi)) <= t:
            break
        hi *= 10.0
    for _ in range(TRUST_REGION_STEPS):
        mid = np.sqrt(lo * hi)
        if norm(solve(mid)) > t:
            lo = mid
        else:
            hi = mid
    return solve(np.sqrt(lo * hi))


def passing_velocity(
    J_obs, xdot_obs, lambda_sq, N, gamma, max_speed, weights=None, trust_region=False, box=None
):
    """Avoidance velocity and priority of the passing form.

    ``v_N = N (J_obs N)*_DLS xdot_obs`` is the escape inside the task's null
    space, its norm bounded smoothly by ``max_speed``. The share of ``xdot_obs``
    it does not deliver, ``c = clip(1 - <J_obs v_N, xdot_obs> / |xdot_obs|^2, 0, 1)``,
    measures how
    much task and escape conflict: the priority is ``gamma c`` and, where
    ``c > 0``, ``v = v_N + J_obs*_DLS (xdot_obs - J_obs v_N)``. ``||v||`` is
    bounded smoothly as in the robust form. With ``trust_region`` both bounded
    steps are :func:`trust_region_step` (the step of the bounded norm that comes
    closest to the escape) instead of the DLS solution scaled down.

    Args:
        J_obs, xdot_obs, lambda_sq: as for :func:`avoidance_velocity`.
        N: the task's null-space projector ``I - J* J`` (s x s).
        gamma: the distance-driven priority in [0, 1].
        max_speed: smooth bound on ``||v||`` (rad/s).
        weights: joint-limit weights of the DLS inverses (None: unweighted), so
            the escape does not wind the chain into its joint limits.
        trust_region: trust-region steps (``passing_escape: trust_region``).
        box: per-joint speed bounds (rad/s) where the escape is bounded per joint
            (``passing_speed_bound: box``; :func:`bound_norm`), or None (``|v|``).

    Returns:
        ``(v, priority, urgency)``.

    ``gamma`` in [0, 2] carries two numbers: ``min(gamma, 1)`` is the distance
    priority, ``gamma - 1`` (where positive) the urgency ``u`` in [0, 1] of an
    imminent contact (the avoidance rows set it only where the priority is 1).
    With priority the task stays in the escape's null space, with weight
    ``1 - u`` (see :func:`plan_core`).
    """
    s = J_obs.shape[1]
    urgency = min(max(gamma - 1.0, 0.0), 1.0)
    gamma = min(gamma, 1.0)
    if not J_obs.shape[0]:
        return np.zeros(s), 0.0, 0.0
    JN = J_obs @ N
    if trust_region:
        v = trust_region_step(JN, xdot_obs, lambda_sq, max_speed, weights, post=N, box=box)
    else:
        v = _bounded(N @ (laws.dls_inverse(JN, lambda_sq, weights) @ xdot_obs), max_speed, box)
    # What the null space delivers within the speed bound.
    achieved = J_obs @ v
    denom = float(xdot_obs @ xdot_obs)
    c = min(max(1.0 - float(achieved @ xdot_obs) / denom, 0.0), 1.0) if denom > 0 else 0.0
    priority = gamma * c
    if priority > 0.0:
        if trust_region:
            rest = trust_region_step(
                J_obs, xdot_obs - achieved, lambda_sq, max_speed, weights, box=box
            )
        else:
            rest = laws.dls_inverse(J_obs, lambda_sq, weights) @ (xdot_obs - achieved)
        v = _bounded(v + rest, max_speed, box)
    return v, priority, urgency


def damper_box(qdot, v_max, a_max, horizon):
    """The damper QP's joint velocity box: the speed limits and, with ``horizon > 0`` (s),
    what the acceleration limits reach from ``qdot`` in it (``lo <= hi`` always).

    A reference outside what the arm can reach soon is not followed soon: the dampers
    would then hold for the reference and not for the arm (docs/AVOIDANCE.md, round 6).
    """
    lo, hi = -np.asarray(v_max, dtype=float), np.asarray(v_max, dtype=float)
    if horizon > 0.0:
        lo = np.maximum(lo, qdot - a_max * horizon)
        hi = np.minimum(hi, qdot + a_max * horizon)
        lo = np.minimum(lo, hi - DAMPER_BOX_MIN_WIDTH)
    return lo, hi


def damper_qp(Js, weights, q_nom, D, b, box, hi=None):
    """The damper form's QP: the correction ``d`` of the nominal joint velocity ``q_nom``.

    Solves, over ``d`` (s) and the slacks ``sigma`` (k),

        ``min 1/2 |Js d|^2 + mu/2 |d|_W^2 + DAMPER_SLACK_WEIGHT/2 |sigma|^2``
        ``s.t. D (q_nom + d) + sigma >= b,  sigma >= 0,  lo <= q_nom + d <= hi``

    with ``mu = DAMPER_NULL_WEIGHT max(tr(Js W^-1 Js^T) / N, 1)`` (the floor keeps a
    zero task Jacobian's problem strictly convex): the velocity dampers
    ``D_i qdot >= b_i`` (one per close point, :meth:`stap_drake.avoidance.Avoidance.rows`)
    are met exactly where they can be (``sigma = 0``; the penalty only makes the
    problem feasible when they and the box cannot all hold), and what they change
    is taken from the task's null space first. Strictly convex; solved by
    :func:`stap_drake.qp.solve_reference` from a feasible start (``q_nom`` clipped to
    the box, each slack what its damper lacks there).

    Args:
        Js: task Jacobian in gain units (N x s).
        weights: joint-limit weights (diagonal of ``W``), or None.
        q_nom: the nominal joint velocity (s, rad/s).
        D: k x s damper rows (task units per rad).
        b: k damper bounds (task units/s).
        box: per-joint speed bound (s, rad/s, > 0): ``lo = -box``, ``hi = box``; or, with
            ``hi`` given, the lower bound ``lo`` (:func:`damper_box`).
        hi: the upper bound (s, ``>= lo``), or None.

    Returns:
        ``(d, sigma, status)``.
    """
    from stap_drake.numerics import qp

    n, s = Js.shape
    k = D.shape[0]
    lo_q, hi_q = (-np.asarray(box), np.asarray(box)) if hi is None else (np.asarray(box), hi)
    w = np.ones(s) if weights is None else np.asarray(weights, dtype=float)
    mu = DAMPER_NULL_WEIGHT * max(float(np.sum(Js * Js / w)) / n, 1.0)
    H = np.zeros((s + k, s + k))
    H[:s, :s] = Js.T @ Js + mu * np.diag(w)
    H[s:, s:] = DAMPER_SLACK_WEIGHT * np.eye(k)
    A = np.zeros((2 * k + 2 * s, s + k))
    lo = np.zeros(2 * k + 2 * s)
    A[:k, :s], A[:k, s:] = D, np.eye(k)
    lo[:k] = b - D @ q_nom
    A[k : 2 * k, s:] = np.eye(k)
    A[2 * k : 2 * k + s, :s] = np.eye(s)
    lo[2 * k : 2 * k + s] = lo_q - q_nom
    A[2 * k + s :, :s] = -np.eye(s)
    lo[2 * k + s :] = q_nom - hi_q
    x0 = np.zeros(s + k)
    x0[:s] = np.clip(q_nom, lo_q, hi_q) - q_nom
    x0[s:] = np.maximum(0.0, b - D @ (q_nom + x0[:s]))
    x, _, status, _ = qp.solve_reference(H, np.zeros(s + k), A, lo, x0, DAMPER_QP_MAX_ITER)
    return x[:s], x[s:], status


def escape_null_task_inverse(J_obs, Js, lambda_sq, task_lambda_sq, weights=None):
    """The task's inverse inside the escape's null space (passing form, with priority).

    ``T_o = N_o (Js N_o)*`` with ``N_o = I - J_obs* J_obs``: the joint motion
    that reaches the task as well as it can without moving the close arm
    points (weighted DLS inverses, as the rest of the core).

    Args:
        J_obs: M x s stacked Jacobians of the close points (task units/rad).
        Js: the scaled task Jacobian (N x s).
        lambda_sq: DLS damping of the escape rows.
        task_lambda_sq: DLS damping of the task rows (scalar or per row), to which
            ``ESCAPE_NULL_DAMPING^2 tr(Js W^-1 Js^T) / N`` is added.
        weights: joint-limit weights (None: unweighted).

    Returns:
        ``T_o`` (s x N).
    """
    n, s = Js.shape
    N_o = np.eye(s) - laws.dls_inverse(J_obs, lambda_sq, weights) @ J_obs
    winv = np.ones(s) if weights is None else 1.0 / np.asarray(weights, dtype=float)
    # Damping relative to the task's scale (the task can be nearly out of reach in N_o).
    lam = task_lambda_sq + ESCAPE_NULL_DAMPING**2 * float(np.sum(Js * Js * winv)) / n
    return N_o @ laws.dls_inverse(Js @ N_o, lam, weights)


#: Regularisation of the (otherwise undamped) inverse in :func:`joint_centering_velocity`,
#: task units squared (mm^2, rad^2): it only keeps the projector finite at a singularity.
CENTERING_EPS = 1e-6


def joint_centering_velocity(Js, weights, q, q_lo, q_hi, speed):
    """Null-space joint centering: the gradient-projection term (Liegeois 1977).

    The secondary objective is the range-weighted distance from the middle of
    the joint ranges, ``H(q) = sum_i (q_i - qbar_i)^2 / Delta_i`` with
    ``qbar_i = (q_lo + q_hi) / 2`` and ``Delta_i = q_hi - q_lo``. Its negative
    gradient, scaled by ``speed`` (rad/s),

        ``v_c,i = -speed dH/dq_i = -speed 2 (q_i - qbar_i) / Delta_i``,

    is ``speed`` at a limit, pointing inwards, and 0 in the middle. It is
    projected into the null space of the task with the ``W``-weighted projector
    ``P = I - Js_W^+ Js``, ``Js_W^+ = W^-1 Js^T (Js W^-1 Js^T + eps I)^-1``
    (the same joint-limit weights ``W`` as the task inverse; ``eps =
    CENTERING_EPS`` only keeps it finite at a singularity). So
    ``Js P v_c = eps (Js W^-1 Js^T + eps I)^-1 Js v_c ~ 0``: the term is
    invisible to the task. The planner adds ``P v_c`` to the null-space
    velocity ``v`` (eq. 2's ``(I - J* J) v``; the robust form drives the
    null-space part of ``qdot`` towards it). Projecting it first matters with
    damping: ``beta = 0`` leaves the task bias ``alpha = -lambda^2 (Js W^-1
    Js^T)^-1 Js eta_d (v - qdot)`` (see ``plan_core``), and an unprojected
    ``v_c`` that never vanishes (one null-space dimension cannot centre seven
    joints) would leave a steady attitude error (measured: up to 0.015 rad at
    1 rad/s on iiwa14); with ``Js P v_c ~ 0`` it adds nothing to that bias.

    Args:
        Js: task Jacobian in gain units (N x s).
        weights: joint-limit weights (diagonal of ``W``), or None.
        q: measured joint positions (s).
        q_lo, q_hi: joint limits (s).
        speed: the centering speed at a limit, rad/s (> 0).

    Returns:
        ``P v_c`` (s), rad/s.
    """
    v_c = -speed * (2.0 * q - (q_hi + q_lo)) / (q_hi - q_lo)
    return v_c - laws.dls_inverse(Js, CENTERING_EPS, weights) @ (Js @ v_c)


#: ``damping: error_scaled``: the smallest fraction of ``lambda^2`` kept (at zero error a
#: singular arm's damped system stays invertible: never a NaN).
ERROR_DAMPING_FLOOR = 1e-3


def error_scaled_damping(lambda_sq, norm_alpha, epsilon):
    """``damping: error_scaled``: ``lambda^2 min(1, max(|alpha| / epsilon, f))``.

    ``f = ERROR_DAMPING_FLOOR`` keeps the damped system invertible at zero error.

    With a constant ``lambda^2`` the damped inverse moves the error along a task
    direction of (weighted) singular value ``sigma`` at ``sigma^2 / (sigma^2 +
    lambda^2)`` of the undamped rate, however small the error. Measured on iiwa14
    (tuning seeds): the last 0.02-0.05 rad of attitude error lies along the weakest
    direction of ``Js W^-1/2`` (``sigma`` 0.02-0.05, with joints near a limit weighted
    up), where Table 2's ``lambda^2 = 0.01`` leaves 5-19 % of the rate, and the error
    is still closing at 15 s. The damping is there to bound the joint speed that a
    weak direction asks for, ``|alpha| sigma / (sigma^2 + lambda^2) <= |alpha| /
    (2 lambda)``; that speed shrinks with the error, so the damping may too. Scaled
    by the error, as in Levenberg-Marquardt (Sugihara 2011: damping proportional to
    the error), the bound is ``sqrt(|alpha| epsilon) / (2 lambda)``: unchanged for
    ``|alpha| >= epsilon`` (the S-function's error scale, where the approach runs at
    full speed), and tending to 0 with the error, while the rate along every
    direction tends to the undamped one. Limit shaping still bounds the speed the
    arm is given.

    Args:
        lambda_sq: the constant damping ``lambda^2``.
        norm_alpha: ``|alpha|`` (gain units).
        epsilon: the S-function's ``epsilon``.

    Returns:
        The damping of this period.
    """
    return lambda_sq * min(1.0, max(norm_alpha / epsilon, ERROR_DAMPING_FLOOR))


def z_anti_windup(sw, x, lo, hi):
    """The rate of ``z`` with conditional integration against the limit shaping.

    ``z`` integrates the switching term so that ``(k_r / 2) z`` supplies the
    part of ``u`` that the proportional term ``k_a |beta|^1/2 sw`` cannot.
    Limit shaping hands the arm ``a = sigma(x)``, ``x = u / eta_d``, with
    ``sigma`` the soft saturation into ``[lo, hi]``
    (:func:`stap_drake.laws.soft_saturate`), whose slope is
    ``sigma'(x) = 1 - tanh^2((x - m) / h)`` (``m``, ``h`` the band's middle and
    half-width). While a joint is held at a speed or position limit,
    ``sigma' ~ 0``: ``z`` keeps integrating a demand that never reaches the arm
    (windup) and, once the limit is left, has to be unwound at
    ``|zdot| = |tanh(rho beta)|``, which is small exactly when ``beta`` is
    small; meanwhile the wound-up ``z`` opposes the task and the error stalls
    (measured on iiwa14: ``z`` at 0.65 after 0.7 s at the speed limit, then
    0.075/s of unwinding and the error held near 80 mm for 10 s).

    Conditional integration (Astrom & Hagglund), made smooth: ``z`` integrates
    only what gets through the saturation,

        ``zdot = tanh(rho beta) sigma'(x)`` if ``tanh(rho beta) (x - m) > 0``
        (pushing further out of the band's middle), else ``tanh(rho beta)``.

    Unwinding is never slowed, ``|zdot| <= 1`` as before, and away from the
    band's edges (``sigma' ~ 1``) the law is unchanged.

    Args:
        sw: the switching term (s).
        x: the unshaped planned acceleration ``u / eta_d`` (s).
        lo, hi: the limit-shaping band (s).

    Returns:
        ``zdot`` (s).
    """
    mid = 0.5 * (hi + lo)
    half = 0.5 * (hi - lo)
    slope = 1.0 - np.tanh((x - mid) / half) ** 2
    return np.where(sw * (x - mid) > 0.0, sw * slope, sw)


def _bounded(v, max_speed, box=None):
    """``v`` with its norm (:func:`bound_norm`) bounded smoothly by ``max_speed`` (tanh)."""
    nv = bound_norm(v, max_speed, box)
    return v * (max_speed * np.tanh(nv / max_speed) / nv) if nv > 1e-12 else v


def plan_core(
    e,
    J,
    xdot_t,
    S,
    q,
    qdot,
    z,
    w,
    q_d,
    q_lo,
    q_hi,
    v_max,
    a_max,
    J_obs,
    xdot_obs,
    gamma,
    gains,
    flags,
    v_ref=None,
):
    """One period of the method after the Drake calls (numpy reference).

    Args:
        e: task error ``x_r - x`` (N; m and rad).
        J: task Jacobian (N x s; m/rad and rad/rad).
        xdot_t: target task velocity (N).
        S: per-row scaling of task coordinates to the gains' units (N;
            ``1 / task_length_unit_m`` on length rows, 1 on angle rows).
        q, qdot: measured joint positions and velocities (s).
        z, w: the two integrals (s each).
        q_d: the planned position (s).
        q_lo, q_hi, v_max, a_max: joint limits the planner respects (s each).
        J_obs, xdot_obs, gamma: avoidance rows (see :func:`avoidance_velocity`)
            and the priority ``gamma`` in [0, 1].
        gains, flags: from :func:`pack_params`.
        v_ref: a joint velocity the task asks of the null space (s; rad/s), added to
            the null-space velocity and counted with ``v`` in the S-function (a
            null-space demand, as avoidance is); None or zeros: none. The spatial
            task's ``joint_flip`` path (:mod:`stap_drake.task.spatial`).

    Returns:
        ``(alpha, beta, u, v, varrho, zdot, wdot, qdot_cmd)``: the task error
        (N, in gain units), the system error, the control input, the
        avoidance velocity, the S-function, the derivatives of ``z`` and
        ``w``, and the planned velocity command (s each; ``varrho`` a float).
    """
    eta_p, eta_d, lambda_sq = gains[G_ETA_P], gains[G_ETA_D], gains[G_LAMBDA_SQ]
    zeros = np.zeros(q.shape[0])
    Js = S[:, None] * J
    alpha = eta_p * S * e + eta_d * S * (xdot_t - J @ qdot)
    weights = (
        laws.joint_limit_weights(q, q_lo, q_hi, qdot if flags[F_JOINT_LIMIT_RELAXATION] else None)
        if flags[F_JOINT_LIMIT_WEIGHTING]
        else None
    )
    task_lambda_sq = lambda_sq
    if flags[F_DAMPING] == DAMPING_ERROR_SCALED:
        task_lambda_sq = error_scaled_damping(
            lambda_sq, float(np.linalg.norm(alpha)), gains[G_EPSILON]
        )
    elif flags[F_DAMPING] == DAMPING_VARIABLE:
        row_scale = gains[G_ROW_SCALE : G_ROW_SCALE + Js.shape[0]]
        task_lambda_sq = laws.variable_damping(
            Js, weights, row_scale, gains[G_DAMP_MAX], gains[G_DAMP_SIGMA]
        )
    J_star = laws.dls_inverse(Js, task_lambda_sq, weights)

    urgency = 0.0
    damper = flags[F_AVOIDANCE] == AVOID_DAMPER
    D = b_damper = None
    if damper:
        # r k escape rows, then K = gamma damper rows; the escape without priority.
        k = damper_rows(gamma, J_obs.shape[0])
        D, b_damper = J_obs[J_obs.shape[0] - k :], xdot_obs[J_obs.shape[0] - k :]
        J_obs, xdot_obs, gamma = J_obs[: J_obs.shape[0] - k], xdot_obs[: J_obs.shape[0] - k], 0.0
    if flags[F_AVOIDANCE] == AVOID_PASSING or damper:
        N = np.eye(q.shape[0]) - J_star @ Js
        v, gamma, urgency = passing_velocity(
            J_obs,
            xdot_obs,
            lambda_sq,
            N,
            gamma,
            gains[G_AVOID_SPEED],
            weights,
            bool(flags[F_ESCAPE_TRUST_REGION]),
            np.minimum(gains[G_AVOID_SPEED], v_max) if flags[F_ESCAPE_BOX] else None,
        )
    else:
        v = avoidance_velocity(
            J_obs,
            xdot_obs,
            lambda_sq,
            flags[F_AVOIDANCE],
            flags[F_AVOID_BLOCK_ROWS],
            gains[G_AVOID_SPEED],
        )
    # The null-space velocity: avoidance, plus the secondary objective (if on).
    v_null = v if v_ref is None else v + v_ref
    if gains[G_CENTERING_SPEED] > 0.0:
        v_null = v_null + joint_centering_velocity(
            Js, weights, q, q_lo, q_hi, gains[G_CENTERING_SPEED]
        )
    if flags[F_NULL_SPACE_DAMPING]:
        # v is a joint velocity: compare it with qdot on the same eta_d scale
        # as the task term. beta = 0 gives N qdot = N v exactly only for
        # lambda = 0: with damping (Js times beta = 0) it leaves a steady task bias
        # alpha = -lambda^2 (Js W^-1 Js^T)^-1 Js eta_d (v - qdot) (0.071 on the
        # attitude row at Table 3's lambda^2 = 3); ``damping: variable`` is zero
        # away from singularities, and so is the bias.
        null_term = eta_d * (v_null - qdot)
    else:
        null_term = v_null
    # gamma = 0: the paper's null-space avoidance; gamma -> 1 (robust form,
    # obstacle about to touch): avoidance takes priority over tracking.
    if flags[F_AVOIDANCE] == AVOID_PASSING and gamma * (1.0 - urgency) > 0.0:
        # Passing form: with priority the task is not dropped but kept in the
        # escape's null space, until contact is imminent (docs/AVOIDANCE.md,
        # "swapped priority").
        task_inv = (1.0 - gamma) * J_star + gamma * (1.0 - urgency) * escape_null_task_inverse(
            J_obs, Js, lambda_sq, task_lambda_sq, weights
        )
        beta = task_inv @ alpha + null_term - task_inv @ (Js @ null_term)
    else:
        task = (1.0 - gamma) * (J_star @ alpha)
        beta = task + null_term - (1.0 - gamma) * (J_star @ (Js @ null_term))
    if damper and D.shape[0]:
        # beta = eta_d (q_nom - qdot) with null-space damping: the QP corrects q_nom.
        lo, hi = damper_box(qdot, v_max, a_max, gains[G_DAMPER_HORIZON])
        d, _, _ = damper_qp(Js, weights, qdot + beta / eta_d, D, b_damper, lo, hi)
        beta = beta + eta_d * d

    v_demand = v if v_ref is None else v + v_ref
    varrho = laws.s_function(
        float(np.linalg.norm(alpha)), float(np.linalg.norm(v_demand)), eta_d, gains[G_EPSILON]
    )
    law = flags[F_LAW]
    if law == LAW_FIXED_PROPORTION:
        u = zeros
        zdot = wdot = zeros
        qdot_cmd = gains[G_FIXED_GAIN] * beta
    else:
        sw = laws.switching(beta, "sta_tanh" if law == LAW_STA_TANH else "sta_sign", gains[G_RHO])
        u = laws.super_twisting(beta, z, gains[G_K_A], gains[G_K_R], sw)
        zdot = sw
        qdot_cmd = w * varrho if flags[F_S_FUNCTION_ON_OUTPUT] else w / eta_d
        if flags[F_LIMIT_SHAPING]:
            a_lo, a_hi = laws.acceleration_bounds(
                q_d, qdot_cmd, q_lo, q_hi, v_max, a_max, gains[G_LIMIT_TAU], gains[G_PERIOD]
            )
            wdot = eta_d * laws.soft_saturate(u / eta_d, a_lo, a_hi)
            if flags[F_INTEGRAL_ANTI_WINDUP]:
                zdot = z_anti_windup(sw, u / eta_d, a_lo, a_hi)
            if damper and flags[F_DAMPER_FILTER] and D.shape[0]:
                # qdot+ = qdot_cmd + dT c a with a = wdot / eta_d the shaped acceleration
                c = varrho * eta_d if flags[F_S_FUNCTION_ON_OUTPUT] else 1.0
                a, zdot = damper_filter(
                    Js, weights, qdot_cmd, wdot / eta_d, zdot, c, a_lo, a_hi, v_max, a_max,
                    D, b_damper, gains[G_PERIOD],
                )  # fmt: skip
                wdot = eta_d * a
        else:
            wdot = u
    return alpha, beta, u, v, varrho, zdot, wdot, qdot_cmd


def damper_rows(gamma, rows) -> int:
    """The damper form's number of damper rows ``K``, carried in ``gamma`` (at most ``rows``)."""
    return int(min(max(round(gamma), 0), rows))


def damper_filter(Js, weights, qdot_cmd, a, zdot, c, a_lo, a_hi, v_max, a_max, D, b, period):
    """Round 7: the dampers held by the planned velocity of the next period.

    The planner's next planned velocity is ``qdot+ = qdot_cmd + dT c a``, with ``a``
    the shaped acceleration of the period, in the limit-shaping band ``[a_lo, a_hi]``
    (``c = 1``; with ``s_function_on_output`` ``c`` is the S-function times ``eta_d``).
    The filter solves :func:`damper_qp` on ``qdot+``:

        ``min |Js d|^2 + mu |d|_W^2 + rho |sigma|^2``
        ``s.t. D (x_nom + d) + sigma >= b,  lo <= x_nom + d <= hi``

    with ``x_nom = qdot+`` and ``[lo, hi] = qdot_cmd + dT c [a_lo, a_hi]`` intersected
    with ``[-v_max, v_max]`` (so the joint position, speed and acceleration limits hold
    as without it), and returns the acceleration that plans ``x_nom + d``. Where the
    correction opposes the super-twisting law's push (``zdot d < 0``), ``z`` integrates
    less, down to nothing for a correction large against ``DAMPER_FILTER_HOLD a_max``
    (conditional integration, made continuous: what the filter holds back is not wound
    up).
    ``d = 0`` wherever the dampers already hold at ``qdot+``.

    Args:
        Js, weights: as for :func:`damper_qp`.
        qdot_cmd: the planned velocity of this period (s, rad/s).
        a: the law's shaped acceleration (s, rad/s^2, inside ``[a_lo, a_hi]``).
        zdot: the law's ``zdot`` (s).
        c: the scale above (the filter is skipped for ``c <= 0``).
        a_lo, a_hi: the limit-shaping band (s, rad/s^2).
        v_max, a_max: joint speed and acceleration limits (s; rad/s, rad/s^2).
        D, b: the damper rows and bounds (K x s, K).
        period: ``dT`` (s).

    Returns:
        ``(a, zdot)`` filtered.
    """
    if c <= 0.0 or D.shape[0] == 0:
        return a, zdot
    h = period * c
    lo = np.maximum(qdot_cmd + h * a_lo, -v_max)
    hi = np.minimum(qdot_cmd + h * a_hi, v_max)
    # A joint's two bounds must not (nearly) meet: at a joint limit the band is 1e-3
    # a_max wide, and a box of 1e-6 rad/s made the QP's KKT system singular
    # (tests/test_kernel.py). The QP gets at least DAMPER_FILTER_MIN_WIDTH; the result
    # is clipped into the band below.
    lo = np.minimum(lo, hi - DAMPER_FILTER_MIN_WIDTH)
    d, _, _ = damper_qp(Js, weights, qdot_cmd + h * a, D, b, lo, hi)
    hold = 1.0 - np.tanh(np.abs(d / h) / (DAMPER_FILTER_HOLD * a_max))
    return np.clip(a + d / h, a_lo, a_hi), np.where(zdot * d < 0.0, hold * zdot, zdot)
