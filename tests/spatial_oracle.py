"""A numpy oracle of the spatial task's rotation maps, attitude branch, joint wrap and
joint flip, for the tests of the compiled implementation (:mod:`stap_drake.task.rotation`,
:mod:`stap_drake.task.branches`, :mod:`stap_drake.task.wrap`).

Written with numpy's linear algebra (``np.linalg.solve`` for the branch prediction,
matrix products) and Drake-free callables for the flip's kinematics, so that it
shares no code with the compiled functions it checks; the constants are the
package's.
"""

import math

import numpy as np

from stap_drake.task.branches import (
    _BRANCH_MIN_ANGLE,
    BRANCH_MARGIN_RAD,
    BRANCH_PREDICTION_LAMBDA_SQ,
    FLIP_CODE_0,
    FLIP_PATH_GAIN,
    FLIP_REST_SPEED_RAD_S,
    STALL_MARGIN_RAD,
    WRAP_ACCEL_FRACTION,
    WRAP_NEAR_LIMIT_RAD,
    WRAP_SPEED_FRACTION,
)

#: Below this angle (rad) the series forms are used (no division by sin).
_SMALL = 1e-8
#: Above ``pi - _NEAR_PI`` the axis is read from the symmetric part of R.
_NEAR_PI = 1e-3


def rotation_vector(R) -> np.ndarray:
    """The rotation vector ``theta k`` of a rotation matrix, ``theta`` in [0, pi].

    Near 180 deg the axis comes from the symmetric part of ``R`` (accurate
    there) with the sign of the antisymmetric part; at exactly 180 deg both
    ``k`` and ``-k`` are the same rotation and the one whose largest
    component is positive is returned, so the choice is consistent.

    Args:
        R: a 3 x 3 rotation matrix.

    Returns:
        The rotation vector (3,), rad.
    """
    R = np.asarray(R, dtype=float)
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    c = min(1.0, max(-1.0, 0.5 * (r00 + r11 + r22 - 1.0)))
    # sin(theta) k, from the antisymmetric part.
    wx, wy, wz = 0.5 * (r21 - r12), 0.5 * (r02 - r20), 0.5 * (r10 - r01)
    sin_t = math.sqrt(wx * wx + wy * wy + wz * wz)
    # atan2 of (sin, cos) is accurate at every angle (arccos is not near 0 and pi).
    theta = math.atan2(sin_t, c)
    if theta < _SMALL:
        return np.array([wx, wy, wz])  # theta k to first order
    if theta < math.pi - _NEAR_PI:
        f = theta / sin_t
        return np.array([f * wx, f * wy, f * wz])
    # Near pi: (R + R^T) / 2 - cos(theta) I = (1 - cos(theta)) k k^T.
    B = 0.5 * (R + R.T) - c * np.eye(3)
    i = int(np.argmax(np.diag(B)))
    k = B[:, i] / math.sqrt(max(B[i, i], 1e-300) * (1.0 - c))
    k /= np.linalg.norm(k)
    s = float(k[0] * wx + k[1] * wy + k[2] * wz)
    if abs(s) > 1e-12:
        k = k if s > 0 else -k
    elif k[int(np.argmax(np.abs(k)))] < 0:
        k = -k
    return theta * k


def rotation_matrix(r) -> np.ndarray:
    """The rotation matrix of a rotation vector ``theta k`` (Rodrigues).

    Args:
        r: rotation vector (3,), rad.

    Returns:
        A 3 x 3 rotation matrix.
    """
    x, y, z = (float(v) for v in r)
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < _SMALL:
        a, b = 1.0, 0.5
    else:
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / (theta * theta)
    # I + a K + b K^2 with K = [r]x and K^2 = r r^T - theta^2 I.
    return np.array(
        [
            [1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y],
            [b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x],
            [b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)],
        ]
    )


def flip_configuration(q, triple, q_mid):
    """``q`` with the spherical triple ``(a, b, c)`` flipped: ``q_a -+ pi, -q_b, q_c -+ pi``.

    Each outer joint turns by pi towards the middle of its range ``q_mid`` (``-pi``
    above it, ``+pi`` below), the middle joint changes sign.
    """
    f = np.array(q, dtype=float)
    a, b, c = (int(i) for i in triple)
    for j in (a, c):
        f[j] = q[j] - np.pi if q[j] > q_mid[j] else q[j] + np.pi
    f[b] = -q[b]
    return f


def at_rest(qdot) -> bool:
    """``joint_flip``: the arm has stopped, every joint slower than ``FLIP_REST_SPEED_RAD_S``
    (None: no velocity given, taken as at rest)."""
    return qdot is None or float(np.max(np.abs(qdot))) < FLIP_REST_SPEED_RAD_S


def _limit_margin(q, q_lo, q_hi) -> float:
    """The smallest distance of ``q`` from its limits, rad (negative: outside)."""
    return float(np.min(np.minimum(q - q_lo, q_hi - q)))


def _prediction(J, e):
    """The branch prediction's damped least-squares step ``J^T (J J^T + lambda_p^2 I)^-1 e``."""
    return J.T @ np.linalg.solve(J @ J.T + BRANCH_PREDICTION_LAMBDA_SQ * np.eye(len(e)), e)


def start_flip(q, e_full, q_lo, q_hi, state, flip, kin) -> int:
    """``joint_flip``: the flip to start (its code, 0: none), its rate into ``state``.

    Called where the prediction ``q_b`` leaves the limits by more than
    ``BRANCH_MARGIN_RAD`` and no single wrap clears it. A triple qualifies when one
    of its joints is blocked (within ``WRAP_NEAR_LIMIT_RAD`` of a limit), its flip
    ``q_f`` of ``q`` is inside the limits, and the same prediction taken from ``q_f``
    (the same pose, so the same error) stays inside them; of those, the one whose
    ``q_f`` is farthest from the limits. A finished flip is not offered again at once
    (it would undo itself).
    """
    triples, v_lim, a_lim, q_mid = flip
    best, best_margin = 0, 0.0
    for k in range(triples.shape[0]):
        code = FLIP_CODE_0 + k
        if code == int(state[3]):
            continue
        t = triples[k]
        if _limit_margin(q[t], q_lo[t], q_hi[t]) > WRAP_NEAR_LIMIT_RAD:
            continue
        q_f = flip_configuration(q, t, q_mid)
        margin = _limit_margin(q_f, q_lo, q_hi)
        if margin <= best_margin:
            continue
        J_f = kin(q_f)[2]
        if limit_violation(q_f + _prediction(J_f, e_full), q_lo, q_hi) > 0.0:
            continue
        best, best_margin = code, margin
    if best:
        t = triples[best - FLIP_CODE_0]
        dq = np.abs(flip_configuration(q, t, q_mid) - q)[t]
        moving = dq > 0.0
        state[4] = np.min(WRAP_SPEED_FRACTION * v_lim[t][moving] / dq[moving])
        state[5] = np.min(WRAP_ACCEL_FRACTION * a_lim[t][moving] / dq[moving])
        state[6:] = q
    return best


def flip_target(R, p, R_r, p_r, xdot_r, e_full, state, flip, kin, h, q, v_ref) -> None:
    """``joint_flip``: one period of a running flip (module docstring), in place.

    The joint path ``q(s) = q_0 + s (q_f - q_0)`` (``q_f`` the flip of ``q_0``) moves the
    end effector by ``D(s) = X(q(s)) X(q_0)^-1``, and ``D(0) = D(1) = I``; the virtual
    target is ``X_v = D(s) X_r``, ``s`` on the wrap's trapezoid from 0 to 1 (speed and
    acceleration in ``state[4:6]``), its twist ``J(q(s)) s_dot (q_f - q_0)`` plus the
    target's own, carried along. The task alone leaves the motion along its null space
    to the weights (which hold the joints near a limit, the ones the flip turns): the
    path's own velocity and a pull towards it, ``v_ref = s_dot (q_f - q_0) + k (q(s) -
    q)`` (``k = FLIP_PATH_GAIN``), go to the null space (``v_ref``, written), so that
    ``J* J qdot + (I - J* J) qdot`` follows the path.
    """
    triples, _, _, q_mid = flip
    code = int(state[0])
    speed, accel = state[4], state[5]
    psi_dot = min(state[2] + accel * h, speed, np.sqrt(2.0 * accel * max(1.0 - state[1], 0.0)))
    psi = state[1] + psi_dot * h
    if psi >= 1.0:
        state[:4] = 0.0, 0.0, 0.0, code
        return
    state[1], state[2] = psi, psi_dot
    q_0 = state[6:]
    dq = flip_configuration(q_0, triples[code - FLIP_CODE_0], q_mid) - q_0
    R_0, p_0, _ = kin(q_0)
    q_s = q_0 + psi * dq
    R_s, p_s, J_s = kin(q_s)
    v_ref[:] = psi_dot * dq + FLIP_PATH_GAIN * (q_s - q)
    R_D = R_s @ R_0.T
    p_v = p_s + R_D @ (p_r - p_0)
    R_v = R_D @ R_r
    twist = J_s @ (psi_dot * dq)  # [v; w] of the path's end effector
    w_v = twist[3:] + R_D @ xdot_r[3:]
    v_v = twist[:3] + np.cross(twist[3:], p_v - p_s) + R_D @ xdot_r[:3]
    xdot_r[:3], xdot_r[3:] = v_v, w_v
    e_full[:3] = p_v - p
    e_full[3:] = rotation_vector(R_v @ R.T)


def joint_wrap(
    R,
    p,
    R_r,
    p_r,
    xdot_r,
    e_full,
    J,
    q,
    q_lo,
    q_hi,
    state,
    wrap,
    h,
    flip=None,
    kin=None,
    qdot=None,
    v_ref=None,
) -> None:
    """The ``joint_wrap`` step of one period (module docstring), in place.

    Args:
        R, p: the end effector's rotation and position.
        R_r, p_r: the target's.
        xdot_r: the target's twist ``[v; w]`` (6,); replaced by the virtual target's.
        e_full: the whole pose error of the real target (6,); replaced by the
            virtual target's.
        J: task-ordered Jacobian rows ``[v; w]`` (6, s).
        q, q_lo, q_hi: measured joints and their limits (s,).
        state: ``[code, psi, psi_dot, last_code]`` (and, with ``flip``, the flip's
            rate and ``q_0``), updated.
        wrap: :func:`wrap_joints` of the arm.
        h: the planner period, s.
        flip: ``attitude_branch: joint_flip``: ``(triples, v_lim, a_lim, q_mid)``
            (:func:`flip_triples`, the model's speed and acceleration limits, the
            middle of the ranges); None: ``joint_wrap`` alone.
        kin: ``q -> (R, p, J)`` (J task-ordered ``[v; w]``), for ``flip``.
        qdot: measured joint velocities (s,), for ``flip`` (None: taken as at rest).
        v_ref: (s,) output for ``flip``, the null-space velocity of a running flip
            (left as it is otherwise: zeros from the caller).
    """
    idx, axis, point, rate = wrap
    code = int(state[0])
    if code == 0:
        A = J @ J.T + BRANCH_PREDICTION_LAMBDA_SQ * np.eye(6)
        q_b = q + J.T @ np.linalg.solve(A, e_full)
        rest = at_rest(qdot)
        margin = STALL_MARGIN_RAD if rest else BRANCH_MARGIN_RAD
        if limit_violation(q_b, q_lo, q_hi) > margin:
            for slot in (1, 0):
                j = int(idx[slot])
                if j < 0:
                    continue
                for n in (1, -1):
                    c = n * (slot + 1)
                    if c == -int(state[3]):
                        continue
                    # Blocked: joint j within WRAP_NEAR_LIMIT_RAD of the limit it is
                    # predicted to cross (the lower one for n = +1).
                    gap = q[j] - q_lo[j] if n > 0 else q_hi[j] - q[j]
                    if gap > WRAP_NEAR_LIMIT_RAD:
                        continue
                    q_a = q_b.copy()
                    q_a[j] += 2.0 * np.pi * n
                    if limit_violation(q_a, q_lo, q_hi) <= 0.0:
                        code = c
                        break
                if code:
                    break
            if code == 0 and flip is not None and rest:
                code = start_flip(q, e_full, q_lo, q_hi, state, flip, kin)
                if code:
                    state[0], state[1], state[2] = code, 0.0, 0.0
        if code == 0:
            return
        if code < FLIP_CODE_0:
            # Start where the arm is: joint j at q_j = q_b,j + n psi_0 (the prediction's
            # end point is psi = 0 of the orbit).
            j = int(idx[abs(code) - 1])
            psi_0 = (1.0 if code > 0 else -1.0) * (q[j] - q_b[j])
            state[0], state[1], state[2] = code, min(max(psi_0, 0.0), 2.0 * np.pi), 0.0
    if code >= FLIP_CODE_0:
        flip_target(R, p, R_r, p_r, xdot_r, e_full, state, flip, kin, h, q, v_ref)
        return
    slot, n = abs(code) - 1, (1.0 if code > 0 else -1.0)
    speed, accel = rate[slot]
    # Trapezoidal profile of psi from 0 to 2 pi (braking curve psi_dot^2 = 2 a d).
    d = 2.0 * np.pi - state[1]
    psi_dot = min(state[2] + accel * h, speed, np.sqrt(2.0 * accel * d))
    psi = state[1] + psi_dot * h
    if psi >= 2.0 * np.pi:
        state[:4] = 0.0, 0.0, 0.0, code
        return
    state[1], state[2] = psi, psi_dot
    Rot = rotation_matrix(n * psi * axis[slot])
    w_r, v_r = xdot_r[3:].copy(), xdot_r[:3].copy()
    if slot == 1:  # the last joint: its line is fixed in the EE (here: the target's) frame
        R_v = R_r @ Rot
        p_v = p_r + R_r @ (point[1] - Rot @ point[1])
        a_w, c_w = R_r @ axis[1], p_r + R_r @ point[1]
        v_r = v_r + np.cross(w_r, p_v - p_r)
    else:  # the first joint: its line is fixed in the world
        R_v = Rot @ R_r
        p_v = point[0] + Rot @ (p_r - point[0])
        a_w, c_w = axis[0], point[0]
        w_r, v_r = Rot @ w_r, Rot @ v_r
    w_spin = n * psi_dot * a_w
    xdot_r[:3] = v_r + np.cross(w_spin, p_v - c_w)
    xdot_r[3:] = w_r + w_spin
    e_full[:3] = p_v - p
    e_full[3:] = rotation_vector(R_v @ R.T)


def limit_violation(q, q_lo, q_hi) -> float:
    """How far ``q`` lies outside ``[q_lo, q_hi]``: its largest excess, rad (0: inside)."""
    return float(np.max(np.maximum(np.maximum(q - q_hi, q_lo - q), 0.0)))


def choose_attitude_branch(e_full, J, q, q_lo, q_hi, latch) -> None:
    """The limit-aware attitude branch (module docstring), in place.

    Args:
        e_full: the whole pose error ``[p_r - p; theta k]`` (6,), its attitude part
            the short rotation vector; replaced by the long one where chosen.
        J: the task-ordered Jacobian rows ``[v; w]`` (6, s), SI units.
        q: measured joint positions (s,).
        q_lo, q_hi: joint limits (s,).
        latch: ``k_L`` (3,), the latched long branch's axis or zeros; updated.
    """
    theta = float(np.linalg.norm(e_full[3:]))
    if theta <= _BRANCH_MIN_ANGLE:
        latch[:] = 0.0
        return
    k = e_full[3:] / theta
    e_long = e_full.copy()
    e_long[3:] = -(2.0 * np.pi - theta) * k
    A = J @ J.T + BRANCH_PREDICTION_LAMBDA_SQ * np.eye(len(e_full))
    v_s = limit_violation(q + J.T @ np.linalg.solve(A, e_full), q_lo, q_hi)
    v_l = limit_violation(q + J.T @ np.linalg.solve(A, e_long), q_lo, q_hi)
    if np.any(latch):
        if float(k @ latch) > 0.0 or v_l > BRANCH_MARGIN_RAD:
            latch[:] = 0.0
    elif v_s > BRANCH_MARGIN_RAD and v_l <= 0.0:
        latch[:] = -k
    if np.any(latch):
        e_full[3:] = e_long[3:]
