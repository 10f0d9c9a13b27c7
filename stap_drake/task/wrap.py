"""The spatial task's joint wrap, compiled: the one implementation.

What it does is in :mod:`stap_drake.task.spatial` (``attitude_branch: joint_wrap``
and ``joint_flip``); :func:`wrap_joints` reads the wrap joints off the model once.
The Python task and the compiled planner period call :func:`joint_wrap`.
"""

import math

import numpy as np

from stap_drake.numerics.jit import njit
from stap_drake.numerics.linalg import dls_apply
from stap_drake.task.branches import (
    BRANCH_MARGIN_RAD,
    BRANCH_PREDICTION_LAMBDA_SQ,
    FLIP_CODE_0,
    FLIP_REST_SPEED_RAD_S,
    STALL_MARGIN_RAD,
    WRAP_ACCEL_FRACTION,
    WRAP_NEAR_LIMIT_RAD,
    WRAP_SPEED_FRACTION,
    flip_target,
    start_flip,
    step_violation,
)
from stap_drake.task.chain import KIND_REVOLUTE, serial_chain
from stap_drake.task.rotation import (
    cross_into,
    mat_mat_into,
    mat_vec,
    rotation_matrix_into,
    rotation_vector_into,
)


def wrap_joints(plant, ee_frame: str):
    """The wrap joints of an arm: its first and last actuated joints, where revolute.

    Returns:
        ``(idx, axis, point, rate)``: ``idx`` (2,) int, the joint's index in q or -1
        (slot 0: the first joint, its axis line in the world frame; slot 1: the last
        joint, its axis line in the EE frame); ``axis`` and ``point`` (2, 3), the
        unit axis and a point of the line; ``rate`` (2, 2), the spin's speed
        (rad/s) and acceleration (rad/s^2).
    """
    idx = -np.ones(2, dtype=np.int64)
    axis, point, rate = np.zeros((2, 3)), np.zeros((2, 3)), np.ones((2, 2))
    chain = serial_chain(plant, ee_frame)
    if chain is None or len(chain.kind) < 2:
        return idx, axis, point, rate
    v = plant.GetVelocityUpperLimits()
    a = plant.GetAccelerationUpperLimits()
    ends = (0, len(chain.kind) - 1)
    for slot, k in enumerate(ends):
        if chain.kind[k] != KIND_REVOLUTE:
            continue
        if slot == 0:
            A = chain.A[0]
            axis[0], point[0] = A[:3, :3] @ chain.axis[0], A[:3, 3]
        else:
            R, t = chain.T_E[:3, :3], chain.T_E[:3, 3]
            axis[1], point[1] = R.T @ chain.axis[k], -(R.T @ t)
        j = int(chain.qidx[k])
        idx[slot] = j
        rate[slot] = WRAP_SPEED_FRACTION * v[j], WRAP_ACCEL_FRACTION * a[j]
    return idx, axis, point, rate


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
    """The ``joint_wrap`` step of one period (:mod:`stap_drake.task.spatial`), in place.

    Args:
        X_WE: the end effector's pose (4, 4).
        R_r, x_r: the target's rotation (3, 3) and pose (6,) (its position read).
        xdot: the target's twist ``[v; w]`` (6,); replaced by the virtual target's.
        e_full: the whole pose error of the real target (6,); replaced by the
            virtual target's.
        J_full: task-ordered Jacobian rows ``[v; w]`` (6, s).
        q, q_lo, q_hi: measured joints and their limits (s,).
        state: ``[code, psi, psi_dot, last_code]`` (and, with a flip, the flip's
            rate and ``q_0``), updated.
        wrap_idx, wrap_axis, wrap_point, wrap_rate: :func:`wrap_joints` of the arm.
        h: the planner period, s.
        flip_triples: ``(K, 3)`` (K = 0: ``joint_wrap`` alone); with ``flip_v``,
            ``flip_a`` (the model's speed and acceleration limits) and ``q_mid`` (the
            middle of the ranges), ``joint_flip``'s flip (:func:`start_flip`).
        A, axis, kind, qidx, T_E: the arm's serial chain, for the flip.
        qdot: measured joint velocities (s,) (a flip starts only at rest).
        v_ref: (s,) output, the null-space velocity of a running flip (left as it is
            otherwise: zeros from the caller).
    """
    s = q.shape[0]
    code = int(state[0])
    if code == 0:
        lam = np.full(6, BRANCH_PREDICTION_LAMBDA_SQ)
        dq = dls_apply(J_full, lam, np.ones(s), e_full)
        violation = step_violation(q, dq, q_lo, q_hi)
        # At rest the search starts at the smaller margin (read only past it).
        rest = violation > STALL_MARGIN_RAD and np.max(np.abs(qdot)) < FLIP_REST_SPEED_RAD_S
        if violation > BRANCH_MARGIN_RAD or rest:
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
                    ok = step_violation(q, dq, q_lo, q_hi) <= 0.0
                    dq[j] -= 2.0 * math.pi * n
                    if ok:
                        code = c
                        break
                if code != 0:
                    break
            if code == 0 and flip_triples.shape[0] > 0 and rest:
                code = start_flip(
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
        flip_target(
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
        mat_mat_into(R_r, Rot, R_v)
        d_E = c - mat_vec(Rot, c)
        p_v[:] = p_r + mat_vec(R_r, d_E)
        a_w[:] = mat_vec(R_r, ax)
        c_w[:] = p_r + mat_vec(R_r, c)
        cross_into(w_r, p_v - p_r, tmp)
        v_r += tmp
    else:  # the first joint: its line fixed in the world
        mat_mat_into(Rot, R_r, R_v)
        p_v[:] = c + mat_vec(Rot, p_r - c)
        a_w[:] = ax
        c_w[:] = c
        w_r = mat_vec(Rot, w_r)
        v_r = mat_vec(Rot, v_r)
    w_spin = n * psi_dot * a_w
    cross_into(w_spin, p_v - c_w, tmp)
    for i in range(3):
        xdot[i] = v_r[i] + tmp[i]
        xdot[3 + i] = w_r[i] + w_spin[i]
        e_full[i] = p_v[i] - X_WE[i, 3]
    E = np.empty((3, 3))  # R_v R^T
    for i in range(3):
        for j in range(3):
            E[i, j] = R_v[i, 0] * X_WE[j, 0] + R_v[i, 1] * X_WE[j, 1] + R_v[i, 2] * X_WE[j, 2]
    rotation_vector_into(E, e_full[3:6])
