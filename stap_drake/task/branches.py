"""The spatial task's attitude branch and joint flip, compiled: the one implementation.

What the choices mean is in :mod:`stap_drake.task.spatial`; the joint wrap, which
starts a flip where no single wrap helps, is :mod:`stap_drake.task.wrap`. The Python
task (:class:`stap_drake.task.spatial.SpatialTask`) and the compiled planner period
call these same functions.
"""

import math

import numpy as np

from stap_drake.numerics.jit import njit
from stap_drake.numerics.linalg import dls_apply
from stap_drake.task.chain import chain_kinematics
from stap_drake.task.rotation import cross_into, mat_mat_into, mat_vec, rotation_vector_into

#: Values of ``attitude_branch`` (see the module docstring).
ATTITUDE_BRANCHES = ("shortest", "limit_aware", "joint_wrap", "joint_flip")
#: Damping ``lambda_p^2`` of the branch prediction's least-squares step, in SI units
#: squared (m^2 on the position rows, rad^2 on the attitude rows: for an arm of about
#: 1 m reach both are about unit-free). Bounds the predicted step near a singularity
#: (by ``1 / (2 lambda_p)`` ~ 16 rad per unit of error) without changing it elsewhere.
BRANCH_PREDICTION_LAMBDA_SQ = 1e-3
#: Margin ``m`` of the branch choice, rad: the short branch must leave the limits by
#: more than this to switch, and the long one must leave them by more than this to
#: let the latch go.
BRANCH_MARGIN_RAD = 0.1
#: Below this short angle (rad) the axis is undefined: short branch, latch released.
_BRANCH_MIN_ANGLE = 1e-6


#: ``joint_wrap``: the spin's speed and acceleration, fractions of the wrap joint's model
#: limits (inside the planner's ``limit_fraction``, so that the tracking has headroom).
WRAP_SPEED_FRACTION = 0.75
WRAP_ACCEL_FRACTION = 0.5
#: ``joint_wrap`` starts only for a joint this close to the limit (rad) that the
#: predicted end point crosses: blocked, not merely heading there (the prediction is
#: a linear step, unreliable far from the target).
WRAP_NEAR_LIMIT_RAD = 0.2
#: Entries of the ``joint_wrap`` task state: ``[code, psi, psi_dot, last_code]``.
WRAP_STATE_SIZE = 4
#: ``joint_flip``: the task state is the wrap's, then ``[speed, accel]`` of the flip's
#: progress (1/s, 1/s^2) and the configuration ``q_0`` (s) where the flip started.
FLIP_STATE_EXTRA = 2
#: ``joint_flip``: the first flip code (flip triple k has code ``FLIP_CODE_0 + k``; the
#: wrap codes are +-1, +-2).
FLIP_CODE_0 = 3
#: Seeded configurations on which :func:`flip_triples` checks a flip's invariance, and
#: the tolerance of the check (m and rad; the flip is exact, so round-off).
FLIP_CHECK_SAMPLES = 5
#: ``joint_flip`` starts only on an arm at rest: every joint slower than this (rad/s).
#: The flip answers a constrained minimum, where the arm has stopped with the error
#: left; while the arm still moves (measured: 0.4-2.2 rad/s where the prediction
#: fails in passing during the approach) the prediction is a linear step taken far
#: from where the arm will stop.
FLIP_REST_SPEED_RAD_S = 0.05
#: ``joint_wrap`` and ``joint_flip`` on an arm at rest (every joint slower than
#: ``FLIP_REST_SPEED_RAD_S``): the prediction need only leave the limits by more than
#: this (rad) to start the search. An arm stopped against one limit short of the target
#: (measured, rest case 3795: joint 1 at 169.9 deg of 170, 0.12 rad of attitude left,
#: the prediction 0.026 rad past the limit) is at a constrained minimum as surely as one
#: pinned far past it; ``BRANCH_MARGIN_RAD`` is for the moving arm, whose linear
#: prediction fails in passing. A converged arm's prediction is its zero error's.
STALL_MARGIN_RAD = 0.01
#: ``joint_flip``: gain of the path's feedback in the null space, 1/s (Table 2's
#: ``eta_p / eta_d``, the task's own ratio of position to velocity gain).
FLIP_PATH_GAIN = 1.0
FLIP_CHECK_TOL = 1e-9


@njit(cache=True)
def step_violation(q, dq, q_lo, q_hi):
    """How far ``q + dq`` lies outside ``[q_lo, q_hi]``: its largest excess, rad (0: inside)."""
    v = 0.0
    for j in range(q.shape[0]):
        x = q[j] + dq[j]
        v = max(v, x - q_hi[j], q_lo[j] - x)
    return v


@njit(cache=True)
def choose_attitude_branch(e_full, J_full, q, q_lo, q_hi, latch):
    """The limit-aware attitude branch (:mod:`stap_drake.task.spatial`), in place.

    Args:
        e_full: the whole pose error ``[p_r - p; theta k]`` (6,), its attitude part
            the short rotation vector; replaced by the long one where chosen.
        J_full: the task-ordered Jacobian rows ``[v; w]`` (6, s), SI units.
        q: measured joint positions (s,).
        q_lo, q_hi: joint limits (s,).
        latch: ``k_L`` (3,), the latched long branch's axis or zeros; updated.
    """
    theta = math.sqrt(e_full[3] ** 2 + e_full[4] ** 2 + e_full[5] ** 2)
    if theta <= _BRANCH_MIN_ANGLE:
        latch[0], latch[1], latch[2] = 0.0, 0.0, 0.0
        return
    n, s = J_full.shape
    e_long = e_full.copy()
    f = -(2.0 * math.pi - theta) / theta
    for i in range(3, 6):
        e_long[i] = f * e_full[i]
    lam = np.full(n, BRANCH_PREDICTION_LAMBDA_SQ)
    ones = np.ones(s)
    v_s = step_violation(q, dls_apply(J_full, lam, ones, e_full), q_lo, q_hi)
    v_l = step_violation(q, dls_apply(J_full, lam, ones, e_long), q_lo, q_hi)
    latched = latch[0] != 0.0 or latch[1] != 0.0 or latch[2] != 0.0
    if latched:
        k_dot = (e_full[3] * latch[0] + e_full[4] * latch[1] + e_full[5] * latch[2]) / theta
        if k_dot > 0.0 or v_l > BRANCH_MARGIN_RAD:
            latch[0], latch[1], latch[2] = 0.0, 0.0, 0.0
            latched = False
    elif v_s > BRANCH_MARGIN_RAD and v_l <= 0.0:
        for i in range(3):
            latch[i] = -e_full[3 + i] / theta
        latched = True
    if latched:
        for i in range(3, 6):
            e_full[i] = e_long[i]


@njit(cache=True)
def task_kinematics(q, A, axis, kind, qidx, T_E, R, p, J):
    """``(R, p, J)`` of ``q`` into ``R`` (3, 3), ``p`` (3,), ``J`` (6, s), rows ``[v; w]``."""
    s = q.shape[0]
    X = np.empty((4, 4))
    J6 = np.empty((6, s))
    chain_kinematics(q, A, axis, kind, qidx, T_E, X, J6)
    for i in range(3):
        p[i] = X[i, 3]
        for j in range(3):
            R[i, j] = X[i, j]
    for j in range(s):
        for i in range(3):
            J[i, j] = J6[3 + i, j]
            J[3 + i, j] = J6[i, j]


@njit(cache=True)
def flip_configuration(q, triple, q_mid):
    """``q`` with the spherical triple ``(a, b, c)`` flipped: ``q_a -+ pi, -q_b, q_c -+ pi``.

    Each outer joint turns by pi towards the middle of its range ``q_mid`` (``-pi``
    above it, ``+pi`` below), the middle joint changes sign.
    """
    f = q.copy()
    for j in (triple[0], triple[2]):
        f[j] = q[j] - math.pi if q[j] > q_mid[j] else q[j] + math.pi
    f[triple[1]] = -q[triple[1]]
    return f


@njit(cache=True)
def _triple_margin(q, q_lo, q_hi, triple):
    """The smallest distance of the triple's joints from their limits, rad."""
    m = math.inf
    for j in triple:
        m = min(m, q[j] - q_lo[j], q_hi[j] - q[j])
    return m


@njit(cache=True)
def start_flip(
    q, e_full, q_lo, q_hi, state, triples, v_lim, a_lim, q_mid, A, axis, kind, qidx, T_E
):
    """``joint_flip``: the flip to start (its code, 0: none), its rate into ``state``.

    Called where the prediction leaves the limits by more than ``BRANCH_MARGIN_RAD``
    and no single wrap clears it. A triple qualifies when one of its joints is blocked
    (within ``WRAP_NEAR_LIMIT_RAD`` of a limit), its flip ``q_f`` of ``q`` is inside the
    limits, and the same prediction taken from ``q_f`` (the same pose, so the same
    error) stays inside them; of those, the one whose ``q_f`` is farthest from the
    limits. A finished flip is not offered again at once (it would undo itself).
    ``A .. T_E``: the arm's serial chain (:mod:`stap_drake.task.chain`).
    """
    s = q.shape[0]
    best, best_margin = 0, 0.0
    R = np.empty((3, 3))
    p = np.empty(3)
    J_f = np.empty((6, s))
    lam = np.full(6, BRANCH_PREDICTION_LAMBDA_SQ)
    ones = np.ones(s)
    for k in range(triples.shape[0]):
        code = FLIP_CODE_0 + k
        if code == int(state[3]):
            continue
        t = triples[k]
        if _triple_margin(q, q_lo, q_hi, t) > WRAP_NEAR_LIMIT_RAD:
            continue
        q_f = flip_configuration(q, t, q_mid)
        margin = math.inf
        for j in range(s):
            margin = min(margin, q_f[j] - q_lo[j], q_hi[j] - q_f[j])
        if margin <= best_margin:
            continue
        task_kinematics(q_f, A, axis, kind, qidx, T_E, R, p, J_f)
        if step_violation(q_f, dls_apply(J_f, lam, ones, e_full), q_lo, q_hi) > 0.0:
            continue
        best, best_margin = code, margin
    if best:
        t = triples[best - FLIP_CODE_0]
        q_f = flip_configuration(q, t, q_mid)
        speed, accel = math.inf, math.inf
        for j in t:
            d = abs(q_f[j] - q[j])
            if d > 0.0:
                speed = min(speed, WRAP_SPEED_FRACTION * v_lim[j] / d)
                accel = min(accel, WRAP_ACCEL_FRACTION * a_lim[j] / d)
        state[4], state[5] = speed, accel
        for j in range(s):
            state[6 + j] = q[j]
    return best


@njit(cache=True)
def flip_target(
    X_WE, R_r, x_r, xdot, e_full, state, triples, q_mid, A, axis, kind, qidx, T_E, h, q, v_ref
):
    """``joint_flip``: one period of a running flip, in place.

    The joint path ``q(s) = q_0 + s (q_f - q_0)`` (``q_f`` the flip of ``q_0``) moves the
    end effector by ``D(s) = X(q(s)) X(q_0)^-1``, and ``D(0) = D(1) = I``; the virtual
    target is ``X_v = D(s) X_r``, ``s`` on the wrap's trapezoid from 0 to 1 (speed and
    acceleration in ``state[4:6]``), its twist ``J(q(s)) s_dot (q_f - q_0)`` plus the
    target's own, carried along (``xdot``, replaced). The task alone leaves the motion
    along its null space to the weights (which hold the joints near a limit, the ones
    the flip turns): the path's own velocity and a pull towards it, ``v_ref = s_dot
    (q_f - q_0) + k (q(s) - q)`` (``k = FLIP_PATH_GAIN``), go to the null space
    (``v_ref``, written), so that ``J* J qdot + (I - J* J) qdot`` follows the path.
    """
    code = int(state[0])
    speed, accel = state[4], state[5]
    psi_dot = min(state[2] + accel * h, speed, math.sqrt(2.0 * accel * max(1.0 - state[1], 0.0)))
    psi = state[1] + psi_dot * h
    if psi >= 1.0:
        state[0], state[1], state[2], state[3] = 0.0, 0.0, 0.0, code
        return
    state[1], state[2] = psi, psi_dot
    s = q_mid.shape[0]
    q_0 = state[6 : 6 + s].copy()
    dq = flip_configuration(q_0, triples[code - FLIP_CODE_0], q_mid) - q_0
    R_0 = np.empty((3, 3))
    p_0 = np.empty(3)
    J_0 = np.empty((6, s))
    task_kinematics(q_0, A, axis, kind, qidx, T_E, R_0, p_0, J_0)
    R_s = np.empty((3, 3))
    p_s = np.empty(3)
    J_s = np.empty((6, s))
    q_s = q_0 + psi * dq
    task_kinematics(q_s, A, axis, kind, qidx, T_E, R_s, p_s, J_s)
    for j in range(s):
        v_ref[j] = psi_dot * dq[j] + FLIP_PATH_GAIN * (q_s[j] - q[j])
    R_D = np.empty((3, 3))  # R_s R_0^T
    for i in range(3):
        for j in range(3):
            R_D[i, j] = R_s[i, 0] * R_0[j, 0] + R_s[i, 1] * R_0[j, 1] + R_s[i, 2] * R_0[j, 2]
    p_v = p_s + mat_vec(R_D, x_r[:3] - p_0)
    R_v = np.empty((3, 3))
    mat_mat_into(R_D, R_r, R_v)
    twist = np.zeros(6)
    for i in range(6):
        for j in range(s):
            twist[i] += J_s[i, j] * (psi_dot * dq[j])
    w_r = mat_vec(R_D, xdot[3:6].copy())
    v_r = mat_vec(R_D, xdot[:3].copy())
    tmp = np.empty(3)
    cross_into(twist[3:6], p_v - p_s, tmp)
    for i in range(3):
        xdot[i] = twist[i] + tmp[i] + v_r[i]
        xdot[3 + i] = twist[3 + i] + w_r[i]
        e_full[i] = p_v[i] - X_WE[i, 3]
    E = np.empty((3, 3))  # R_v R^T
    for i in range(3):
        for j in range(3):
            E[i, j] = R_v[i, 0] * X_WE[j, 0] + R_v[i, 1] * X_WE[j, 1] + R_v[i, 2] * X_WE[j, 2]
    rotation_vector_into(E, e_full[3:6])
