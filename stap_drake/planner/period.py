"""One planner period compiled end to end (``PlannerParams.backend: compiled``).

:func:`period_step` is everything :meth:`stap_drake.planner.StapPlanner._update`
does in a planning period, after the Context has been read and before it is
written: the input check, the kinematics (:mod:`stap_drake.task.chain`), the
task block (pose error, Jacobian rows, feed-forward, scaling; planar or
spatial, with the spatial task's attitude branch or joint wrap), the numeric
core (:func:`stap_drake.kernel.plan_core_into`), the command step and the
diagnostics. The planner's Python is then a handful of Context reads and
writes around one compiled call, which is what lets a
period cost a fraction of Drake's differential-IK step (``benchmarks/``).

The readable reference of every piece stays in numpy (``backend: reference``:
:mod:`stap_drake.task`, :mod:`stap_drake.core`, the planner's ``_update``);
``tests/test_period.py`` compares the two.
"""

from __future__ import annotations

import math

import numpy as np

from stap_drake.core import (
    F_LAW,
    F_S_FUNCTION_ON_OUTPUT,
    G_ETA_D,
    G_FIXED_GAIN,
    G_PERIOD,
    LAW_FIXED_PROPORTION,
)
from stap_drake.jit import njit
from stap_drake.kernel import dls_apply, plan_core_into
from stap_drake.task.chain import chain_kinematics
from stap_drake.task.spatial import (
    BRANCH_MARGIN_RAD,
    BRANCH_PREDICTION_LAMBDA_SQ,
    FLIP_CODE_0,
    FLIP_PATH_GAIN,
    FLIP_REST_SPEED_RAD_S,
    WRAP_ACCEL_FRACTION,
    WRAP_NEAR_LIMIT_RAD,
    WRAP_SPEED_FRACTION,
)

#: Task kinds: planar, spatial (shortest attitude branch), spatial with the
#: limit-aware attitude branch (:func:`stap_drake.task.spatial.choose_attitude_branch`),
#: spatial with the joint wrap (:func:`stap_drake.task.spatial.joint_wrap`).
TASK_PLANAR, TASK_SPATIAL, TASK_SPATIAL_LIMIT_AWARE, TASK_SPATIAL_JOINT_WRAP = 0, 1, 2, 3
_BRANCH_MIN_ANGLE = 1e-6

#: Results of :func:`period_step`.
STEP_OK, STEP_INVALID_INPUT, STEP_NOT_FINITE = 0, 1, 2

#: Below this angle (rad) the rotation maps use their first-order forms
#: (the value of :mod:`stap_drake.task.rotation`).
_SMALL = 1e-12
_NEAR_PI = 1e-3


@njit(cache=True)
def rotation_vector_into(R, out):
    """:func:`stap_drake.task.rotation.rotation_vector` of ``R`` into ``out`` (3,)."""
    c = min(1.0, max(-1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    wx = 0.5 * (R[2, 1] - R[1, 2])
    wy = 0.5 * (R[0, 2] - R[2, 0])
    wz = 0.5 * (R[1, 0] - R[0, 1])
    sin_t = math.sqrt(wx * wx + wy * wy + wz * wz)
    theta = math.atan2(sin_t, c)
    if theta < _SMALL:
        out[0], out[1], out[2] = wx, wy, wz
        return
    if theta < math.pi - _NEAR_PI:
        f = theta / sin_t
        out[0], out[1], out[2] = f * wx, f * wy, f * wz
        return
    # Near pi: (R + R^T) / 2 - cos(theta) I = (1 - cos(theta)) k k^T.
    B = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            B[i, j] = 0.5 * (R[i, j] + R[j, i]) - (c if i == j else 0.0)
    i = 0
    for m in range(1, 3):
        if B[m, m] > B[i, i]:
            i = m
    d = math.sqrt(max(B[i, i], 1e-300) * (1.0 - c))
    k0, k1, k2 = B[0, i] / d, B[1, i] / d, B[2, i] / d
    nk = math.sqrt(k0 * k0 + k1 * k1 + k2 * k2)
    k0, k1, k2 = k0 / nk, k1 / nk, k2 / nk
    s = k0 * wx + k1 * wy + k2 * wz
    if abs(s) > 1e-12:
        sign = 1.0 if s > 0 else -1.0
    else:
        big = 0
        ak = (abs(k0), abs(k1), abs(k2))
        for m in range(1, 3):
            if ak[m] > ak[big]:
                big = m
        kb = (k0, k1, k2)[big]
        sign = -1.0 if kb < 0 else 1.0
    out[0], out[1], out[2] = theta * sign * k0, theta * sign * k1, theta * sign * k2


@njit(cache=True)
def rotation_matrix_into(r, R):
    """:func:`stap_drake.task.rotation.rotation_matrix` of ``r`` (3,) into ``R`` (3, 3)."""
    x, y, z = r[0], r[1], r[2]
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < _SMALL:
        a, b = 1.0, 0.5
    else:
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / (theta * theta)
    R[0, 0] = 1.0 - b * (y * y + z * z)
    R[0, 1] = b * x * y - a * z
    R[0, 2] = b * x * z + a * y
    R[1, 0] = b * x * y + a * z
    R[1, 1] = 1.0 - b * (x * x + z * z)
    R[1, 2] = b * y * z - a * x
    R[2, 0] = b * x * z - a * y
    R[2, 1] = b * y * z + a * x
    R[2, 2] = 1.0 - b * (x * x + y * y)


@njit(cache=True)
def _wrap(a):
    """``stap_drake.kinematics.wrap_angle``: to (-pi, pi]."""
    return math.pi - np.mod(math.pi - a, 2.0 * math.pi)


@njit(cache=True)
def _limit_violation(q, dq, q_lo, q_hi):
    """:func:`stap_drake.task.spatial.limit_violation` of ``q + dq``."""
    v = 0.0
    for j in range(q.shape[0]):
        x = q[j] + dq[j]
        v = max(v, x - q_hi[j], q_lo[j] - x)
    return v


@njit(cache=True)
def choose_attitude_branch(e_full, J_full, q, q_lo, q_hi, latch):
    """Mirror of :func:`stap_drake.task.spatial.choose_attitude_branch` (in place)."""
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
    v_s = _limit_violation(q, dls_apply(J_full, lam, ones, e_full), q_lo, q_hi)
    v_l = _limit_violation(q, dls_apply(J_full, lam, ones, e_long), q_lo, q_hi)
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
def _mat_vec(M, v):
    """``M v`` for a 3 x 3 ``M`` (no BLAS in the compiled code)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = M[i, 0] * v[0] + M[i, 1] * v[1] + M[i, 2] * v[2]
    return out


@njit(cache=True)
def _mat_mat_into(A, B, out):
    """``A B`` of 3 x 3 matrices into ``out``."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def _cross_into(a, b, out):
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


@njit(cache=True)
def _task_kinematics(q, A, axis, kind, qidx, T_E, R, p, J):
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
def _flip_configuration(q, triple, q_mid):
    """Mirror of :func:`stap_drake.task.spatial.flip_configuration`."""
    f = q.copy()
    for j in (triple[0], triple[2]):
        f[j] = q[j] - math.pi if q[j] > q_mid[j] else q[j] + math.pi
    f[triple[1]] = -q[triple[1]]
    return f


@njit(cache=True)
def _triple_margin(q, q_lo, q_hi, triple):
    m = math.inf
    for j in triple:
        m = min(m, q[j] - q_lo[j], q_hi[j] - q[j])
    return m


@njit(cache=True)
def _start_flip(
    q, e_full, q_lo, q_hi, state, triples, v_lim, a_lim, q_mid, A, axis, kind, qidx, T_E
):
    """Mirror of :func:`stap_drake.task.spatial.start_flip`."""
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
        q_f = _flip_configuration(q, t, q_mid)
        margin = math.inf
        for j in range(s):
            margin = min(margin, q_f[j] - q_lo[j], q_hi[j] - q_f[j])
        if margin <= best_margin:
            continue
        _task_kinematics(q_f, A, axis, kind, qidx, T_E, R, p, J_f)
        if _limit_violation(q_f, dls_apply(J_f, lam, ones, e_full), q_lo, q_hi) > 0.0:
            continue
        best, best_margin = code, margin
    if best:
        t = triples[best - FLIP_CODE_0]
        q_f = _flip_configuration(q, t, q_mid)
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
def _flip_target(
    X_WE, R_r, x_r, xdot, e_full, state, triples, q_mid, A, axis, kind, qidx, T_E, h, q, v_ref
):
    """Mirror of :func:`stap_drake.task.spatial.flip_target` (in place)."""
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
    dq = _flip_configuration(q_0, triples[code - FLIP_CODE_0], q_mid) - q_0
    R_0 = np.empty((3, 3))
    p_0 = np.empty(3)
    J_0 = np.empty((6, s))
    _task_kinematics(q_0, A, axis, kind, qidx, T_E, R_0, p_0, J_0)
    R_s = np.empty((3, 3))
    p_s = np.empty(3)
    J_s = np.empty((6, s))
    q_s = q_0 + psi * dq
    _task_kinematics(q_s, A, axis, kind, qidx, T_E, R_s, p_s, J_s)
    for j in range(s):
        v_ref[j] = psi_dot * dq[j] + FLIP_PATH_GAIN * (q_s[j] - q[j])
    R_D = np.empty((3, 3))  # R_s R_0^T
    for i in range(3):
        for j in range(3):
            R_D[i, j] = R_s[i, 0] * R_0[j, 0] + R_s[i, 1] * R_0[j, 1] + R_s[i, 2] * R_0[j, 2]
    p_v = p_s + _mat_vec(R_D, x_r[:3] - p_0)
    R_v = np.empty((3, 3))
    _mat_mat_into(R_D, R_r, R_v)
    twist = np.zeros(6)
    for i in range(6):
        for j in range(s):
            twist[i] += J_s[i, j] * (psi_dot * dq[j])
    w_r = _mat_vec(R_D, xdot[3:6].copy())
    v_r = _mat_vec(R_D, xdot[:3].copy())
    tmp = np.empty(3)
    _cross_into(twist[3:6], p_v - p_s, tmp)
    for i in range(3):
        xdot[i] = twist[i] + tmp[i] + v_r[i]
        xdot[3 + i] = twist[3 + i] + w_r[i]
        e_full[i] = p_v[i] - X_WE[i, 3]
    E = np.empty((3, 3))  # R_v R^T
    for i in range(3):
        for j in range(3):
            E[i, j] = R_v[i, 0] * X_WE[j, 0] + R_v[i, 1] * X_WE[j, 1] + R_v[i, 2] * X_WE[j, 2]
    rotation_vector_into(E, e_full[3:6])


@njit(cache=True)
def joint_wrap(
    X_WE,
    R_r,
    x_r,
    xdot,
    e_full,
    J_full,
    q,
    q_lo,
    q_hi,
    state,
    wrap_idx,
    wrap_axis,
    wrap_point,
    wrap_rate,
    h,
    flip_triples,
    flip_v,
    flip_a,
    q_mid,
    A,
    axis,
    kind,
    qidx,
    T_E,
    qdot,
    v_ref,
):
    """Mirror of :func:`stap_drake.task.spatial.joint_wrap` (in place; ``xdot`` (6,) the
    target's twist ``[v; w]``, replaced by the virtual target's). ``flip_triples``
    (K, 3) (K = 0: ``joint_wrap`` alone), ``flip_v``, ``flip_a``, ``q_mid`` and the
    chain's arrays ``A .. T_E`` are the ``joint_flip`` flip's (see
    :func:`stap_drake.task.spatial.start_flip`)."""
    s = q.shape[0]
    code = int(state[0])
    if code == 0:
        lam = np.full(6, BRANCH_PREDICTION_LAMBDA_SQ)
        dq = dls_apply(J_full, lam, np.ones(s), e_full)
        if _limit_violation(q, dq, q_lo, q_hi) > BRANCH_MARGIN_RAD:
            for slot in (1, 0):
                j = wrap_idx[slot]
                if j < 0:
                    continue
                for n in (1, -1):
                    c = n * (slot + 1)
                    if c == -int(state[3]):
                        continue
                    gap = q[j] - q_lo[j] if n > 0 else q_hi[j] - q[j]
                    if gap > WRAP_NEAR_LIMIT_RAD:
                        continue
                    dq[j] += 2.0 * math.pi * n
                    ok = _limit_violation(q, dq, q_lo, q_hi) <= 0.0
                    dq[j] -= 2.0 * math.pi * n
                    if ok:
                        code = c
                        break
                if code != 0:
                    break
            rest = True
            for j in range(s):
                if abs(qdot[j]) >= FLIP_REST_SPEED_RAD_S:
                    rest = False
            if code == 0 and flip_triples.shape[0] > 0 and rest:
                code = _start_flip(
                    q,
                    e_full,
                    q_lo,
                    q_hi,
                    state,
                    flip_triples,
                    flip_v,
                    flip_a,
                    q_mid,
                    A,
                    axis,
                    kind,
                    qidx,
                    T_E,
                )
                if code != 0:
                    state[0], state[1], state[2] = code, 0.0, 0.0
        if code == 0:
            return
        if code < FLIP_CODE_0:
            j = wrap_idx[abs(code) - 1]
            psi_0 = (1.0 if code > 0 else -1.0) * (-dq[j])
            state[0], state[1], state[2] = code, min(max(psi_0, 0.0), 2.0 * math.pi), 0.0
    if code >= FLIP_CODE_0:
        _flip_target(
            X_WE,
            R_r,
            x_r,
            xdot,
            e_full,
            state,
            flip_triples,
            q_mid,
            A,
            axis,
            kind,
            qidx,
            T_E,
            h,
            q,
            v_ref,
        )
        return
    slot = abs(code) - 1
    n = 1.0 if code > 0 else -1.0
    speed, accel = wrap_rate[slot, 0], wrap_rate[slot, 1]
    d = 2.0 * math.pi - state[1]
    psi_dot = min(state[2] + accel * h, speed, math.sqrt(2.0 * accel * d))
    psi = state[1] + psi_dot * h
    if psi >= 2.0 * math.pi:
        state[0], state[1], state[2], state[3] = 0.0, 0.0, 0.0, code
        return
    state[1], state[2] = psi, psi_dot
    ax = wrap_axis[slot]
    c = wrap_point[slot]
    r = np.empty(3)
    for i in range(3):
        r[i] = n * psi * ax[i]
    Rot = np.empty((3, 3))
    rotation_matrix_into(r, Rot)
    p_r = x_r[:3]
    w_r = xdot[3:6].copy()
    v_r = xdot[:3].copy()
    R_v = np.empty((3, 3))
    p_v = np.empty(3)
    a_w = np.empty(3)
    c_w = np.empty(3)
    tmp = np.empty(3)
    if slot == 1:  # the last joint: its line fixed in the EE (the target's) frame
        _mat_mat_into(R_r, Rot, R_v)
        d_E = c - _mat_vec(Rot, c)
        p_v[:] = p_r + _mat_vec(R_r, d_E)
        a_w[:] = _mat_vec(R_r, ax)
        c_w[:] = p_r + _mat_vec(R_r, c)
        _cross_into(w_r, p_v - p_r, tmp)
        v_r += tmp
    else:  # the first joint: its line fixed in the world
        _mat_mat_into(Rot, R_r, R_v)
        p_v[:] = c + _mat_vec(Rot, p_r - c)
        a_w[:] = ax
        c_w[:] = c
        w_r = _mat_vec(Rot, w_r)
        v_r = _mat_vec(Rot, v_r)
    w_spin = n * psi_dot * a_w
    _cross_into(w_spin, p_v - c_w, tmp)
    for i in range(3):
        xdot[i] = v_r[i] + tmp[i]
        xdot[3 + i] = w_r[i] + w_spin[i]
        e_full[i] = p_v[i] - X_WE[i, 3]
    E = np.empty((3, 3))  # R_v R^T
    for i in range(3):
        for j in range(3):
            E[i, j] = R_v[i, 0] * X_WE[j, 0] + R_v[i, 1] * X_WE[j, 1] + R_v[i, 2] * X_WE[j, 2]
    rotation_vector_into(E, e_full[3:6])


@njit(cache=True)
def task_block(
    task_kind,
    X_WE,
    J6,
    x_r,
    e_full,
    J_full,
    q,
    q_lo,
    q_hi,
    task_state,
    xdot,
    wrap_idx,
    wrap_axis,
    wrap_point,
    wrap_rate,
    h,
    flip_triples,
    flip_v,
    flip_a,
    q_mid,
    A,
    axis,
    kind,
    qidx,
    T_E,
    qdot,
    v_ref,
):
    """Full pose error and task-ordered Jacobian rows; returns ``(e_pos, e_att)``.

    Planar: ``x = (p_x, p_y, atan2(R_10, R_00))``, error ``x_r - x`` with the
    angle wrapped, rows ``(v_x, v_y, w_z)`` of ``[w; v]``. Spatial: error
    ``(p_r - p, log(R_r R^T))``, rows ``(v; w)``; with the limit-aware branch
    the attitude part may then be the long rotation vector
    (:func:`choose_attitude_branch`, its latch ``task_state``), or, with the
    joint wrap, the error of and twist towards a virtual target
    (:func:`joint_wrap`; ``xdot``, the target's twist, updated in place);
    ``e_pos`` and ``e_att`` are the real target's, the short angle either way.
    """
    s = J6.shape[1]
    if task_kind == TASK_PLANAR:
        e_full[0] = x_r[0] - X_WE[0, 3]
        e_full[1] = x_r[1] - X_WE[1, 3]
        e_full[2] = _wrap(x_r[2] - math.atan2(X_WE[1, 0], X_WE[0, 0]))
        for j in range(s):
            J_full[0, j] = J6[3, j]
            J_full[1, j] = J6[4, j]
            J_full[2, j] = J6[2, j]
        return math.hypot(e_full[0], e_full[1]), abs(e_full[2])
    R_r = np.empty((3, 3))
    rotation_matrix_into(x_r[3:6], R_r)
    E = np.empty((3, 3))  # R_r R^T
    for i in range(3):
        for j in range(3):
            E[i, j] = R_r[i, 0] * X_WE[j, 0] + R_r[i, 1] * X_WE[j, 1] + R_r[i, 2] * X_WE[j, 2]
    for i in range(3):
        e_full[i] = x_r[i] - X_WE[i, 3]
    rotation_vector_into(E, e_full[3:6])
    for j in range(s):
        for i in range(3):
            J_full[i, j] = J6[3 + i, j]
            J_full[3 + i, j] = J6[i, j]
    e_pos = math.sqrt(e_full[0] ** 2 + e_full[1] ** 2 + e_full[2] ** 2)
    e_att = math.sqrt(e_full[3] ** 2 + e_full[4] ** 2 + e_full[5] ** 2)
    if task_kind == TASK_SPATIAL_LIMIT_AWARE:
        choose_attitude_branch(e_full, J_full, q, q_lo, q_hi, task_state)
    elif task_kind == TASK_SPATIAL_JOINT_WRAP:
        joint_wrap(
            X_WE,
            R_r,
            x_r,
            xdot,
            e_full,
            J_full,
            q,
            q_lo,
            q_hi,
            task_state,
            wrap_idx,
            wrap_axis,
            wrap_point,
            wrap_rate,
            h,
            flip_triples,
            flip_v,
            flip_a,
            q_mid,
            A,
            axis,
            kind,
            qidx,
            T_E,
            qdot,
            v_ref,
        )
    return e_pos, e_att


@njit(cache=True)
def period_step(
    xs,
    x_r,
    xdot_r,
    status,
    zw,
    q_d,
    task_state,
    A,
    axis,
    kind,
    qidx,
    T_E,
    task_kind,
    rows,
    S,
    q_lo,
    q_hi,
    v_max,
    a_max,
    wrap_idx,
    wrap_axis,
    wrap_point,
    wrap_rate,
    flip_triples,
    flip_v,
    flip_a,
    q_mid,
    J_obs,
    xdot_obs,
    gamma,
    k_o,
    clearance,
    gains,
    flags,
    q_d_out,
    qdot_d_out,
    held_out,
    diag_out,
):
    """One planning period (see the module docstring); returns a ``STEP_*`` code.

    Inputs as the planner reads them (``xs = [q; qdot]``, ``zw = [z; w]``;
    ``task_state``: the task's discrete state, updated in place, empty for a
    task without one); the chain arrays of a :class:`stap_drake.task.chain.SerialChain`; the task's
    kind, tracked ``rows`` and scaling ``S``; the avoidance rows of the period
    and their ``k_o``, ``clearance`` (diagnostics only); the core's ``gains``
    and ``flags``. Writes ``q_d_out``, ``qdot_d_out``, ``held_out`` (``[zdot,
    wdot, mode = 1, fresh = 0]``) and ``diag_out`` (the planner's
    ``DiagnosticsLayout``) only when it returns ``STEP_OK``; ``q_d_out`` may be
    ``q_d`` itself.
    """
    s = q_d.shape[0]
    n_full = x_r.shape[0]
    if status[0] < 0.5:
        return STEP_INVALID_INPUT
    total = 0.0
    for i in range(2 * s):
        total += xs[i]
    for i in range(n_full):
        total += x_r[i] + xdot_r[i]
    if not math.isfinite(total):
        return STEP_INVALID_INPUT
    q = xs[:s]
    qdot = xs[s:]
    z = zw[:s]
    w = zw[s:]

    X_WE = np.empty((4, 4))
    J6 = np.empty((6, s))
    chain_kinematics(q, A, axis, kind, qidx, T_E, X_WE, J6)
    e_full = np.empty(n_full)
    J_full = np.empty((n_full, s))
    xdot_full = xdot_r.copy()
    v_ref = np.zeros(s)
    e_pos, e_att = task_block(
        task_kind,
        X_WE,
        J6,
        x_r,
        e_full,
        J_full,
        q,
        q_lo,
        q_hi,
        task_state,
        xdot_full,
        wrap_idx,
        wrap_axis,
        wrap_point,
        wrap_rate,
        gains[G_PERIOD],
        flip_triples,
        flip_v,
        flip_a,
        q_mid,
        A,
        axis,
        kind,
        qidx,
        T_E,
        xs[s:],
        v_ref,
    )
    n = rows.shape[0]
    e = np.empty(n)
    J = np.empty((n, s))
    xdot_t = np.empty(n)
    for i in range(n):
        e[i] = e_full[rows[i]]
        xdot_t[i] = xdot_full[rows[i]]
        for j in range(s):
            J[i, j] = J_full[rows[i], j]

    out = np.empty(n + 6 * s + 1)
    plan_core_into(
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
        v_ref,
        out,
    )
    beta = out[n : n + s]
    zdot = out[n + 3 * s : n + 4 * s]
    wdot = out[n + 4 * s : n + 5 * s]
    varrho = out[n + 6 * s]
    h = gains[G_PERIOD]
    eta_d = gains[G_ETA_D]
    qdot = np.empty(s)
    finite = 0.0
    for j in range(s):
        w_next = w[j] + h * wdot[j]
        if flags[F_LAW] == LAW_FIXED_PROPORTION:
            qdot[j] = gains[G_FIXED_GAIN] * beta[j]
        elif flags[F_S_FUNCTION_ON_OUTPUT]:
            qdot[j] = varrho * w_next
        else:
            qdot[j] = w_next / eta_d
        finite += zdot[j] + wdot[j] + qdot[j]
    if not math.isfinite(finite):
        return STEP_NOT_FINITE
    # The planner's last-resort guard (see StapPlanner._update).
    for j in range(s):
        v = min(max(qdot[j], -v_max[j]), v_max[j])
        qdot_d_out[j] = v
        q_d_out[j] = min(max(q_d[j] + v * h, q_lo[j]), q_hi[j])
        held_out[j] = zdot[j]
        held_out[s + j] = wdot[j]
    held_out[2 * s] = 1.0
    held_out[2 * s + 1] = 0.0
    # DiagnosticsLayout: alpha (n_full), beta, u, w, v (s each), varrho,
    # position_error_m, attitude_error_rad, k_o, clearance_m, mode, fault.
    for i in range(n_full):
        diag_out[i] = out[i] if i < n else 0.0
    o = n_full
    for j in range(s):
        diag_out[o + j] = beta[j]
        diag_out[o + s + j] = out[n + s + j]
        diag_out[o + 2 * s + j] = w[j]
        diag_out[o + 3 * s + j] = out[n + 2 * s + j]
    o += 4 * s
    diag_out[o] = varrho
    diag_out[o + 1] = e_pos
    diag_out[o + 2] = e_att
    diag_out[o + 3] = k_o
    diag_out[o + 4] = clearance if math.isfinite(clearance) else -1.0
    diag_out[o + 5] = 1.0
    diag_out[o + 6] = 0.0
    return STEP_OK


def warm_up() -> None:
    """Compiles (or loads from the cache) :func:`period_step` for the argument types
    the planner passes, so that the first period does not pay for it."""
    from stap_drake.core import NUM_FLAGS, NUM_GAINS

    s, n = 2, 3
    f = np.zeros
    period_step(
        f(2 * s),
        f(n),
        f(n),
        np.ones(1),
        f(2 * s),
        f(s),
        f(0),
        np.tile(np.eye(4), (s, 1, 1)),
        np.tile(np.array([0.0, 0.0, 1.0]), (s, 1)),
        np.zeros(s, dtype=np.int64),
        np.arange(s, dtype=np.int64),
        np.eye(4),
        TASK_PLANAR,
        np.arange(n, dtype=np.int64),
        np.ones(n),
        -np.ones(s),
        np.ones(s),
        np.ones(s),
        np.ones(s),
        -np.ones(2, dtype=np.int64),
        f((2, 3)),
        f((2, 3)),
        np.ones((2, 2)),
        np.zeros((0, 3), dtype=np.int64),
        np.ones(s),
        np.ones(s),
        f(s),
        f((0, s)),
        f(0),
        0.0,
        0.0,
        np.inf,
        np.ones(NUM_GAINS),
        np.zeros(NUM_FLAGS, dtype=np.int64),
        f(s),
        f(s),
        f(2 * s + 2),
        f(n + 4 * s + 7),
    )
