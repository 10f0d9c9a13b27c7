"""The avoidance velocity of eq. 3 and its robust forms, compiled.

The literal and robust (stacked, bounded) eq. 3 term, the passing form's
escape in the task's null space (scaled or trust-region step), the task's
inverse inside the escape's null space, and the damper form's QP.
"""

from __future__ import annotations

import math

import numpy as np

from stap_drake.numerics.jit import njit
from stap_drake.numerics.linalg import (
    _clip,
    _dls_apply,
    _matmul,
    _matvec_into,
    _norm,
    _null_projector,
)
from stap_drake.numerics.params import (
    AVOID_NONE,
    AVOID_SUMMED,
    DAMPER_NULL_WEIGHT,
    DAMPER_QP_MAX_ITER,
    DAMPER_SLACK_WEIGHT,
    ESCAPE_NULL_DAMPING,
    TRUST_REGION_MU_MIN,
    TRUST_REGION_STEPS,
)
from stap_drake.numerics.qp import solve as qp_solve


@njit(cache=True)
def _avoidance_velocity(J_obs, xdot_obs, lambda_sq, mode, block_rows, max_speed):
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
    m, s = J_obs.shape
    v = np.zeros(s)
    if mode == AVOID_NONE:
        return v
    ones = np.ones(s)
    lam = np.full(m, lambda_sq)
    if mode == AVOID_SUMMED:
        for r in range(0, m, block_rows):
            v += _dls_apply(
                J_obs[r : r + block_rows],
                lam[r : r + block_rows],
                ones,
                xdot_obs[r : r + block_rows],
            )
        return v
    if m:
        v = _dls_apply(J_obs, lam, ones, xdot_obs)
    nv = _norm(v)
    if nv > 1e-12:
        v *= max_speed * math.tanh(nv / max_speed) / nv
    return v


@njit(cache=True)
def _bound_norm(v, ibox):
    """The norm that bounds the passing form's escape (rad/s).

    ``ibox`` empty: the Euclidean ``|v|``. Otherwise the speed box,
    ``max_j |v_j| ibox_j`` with ``ibox_j = max_speed / box_j``: a bound ``t`` on it keeps
    every joint within ``box_j t / max_speed`` (with ``box_j = max_speed`` for all ``j``
    it is ``max_j |v_j|``).
    """
    if ibox.shape[0] == 0:
        return _norm(v)
    out = 0.0
    for j in range(v.shape[0]):
        out = max(out, abs(v[j]) * ibox[j])
    return out


@njit(cache=True)
def _solve_mapped(A, lam, winv, x, P, out, ibox):
    """``out = P A*(lam) x`` (``lam`` the per-row damping); returns its bound norm."""
    _matvec_into(P, _dls_apply(A, lam, winv, x), out)
    return _bound_norm(out, ibox)


@njit(cache=True)
def _trust_region_step(A, x, lambda_sq, winv, max_speed, P, ibox):
    """The bounded escape step that comes closest to ``A v = x`` (Levenberg-Marquardt).

    The unbounded step is the DLS solution ``v_0 = P A*_W x`` (``P``, the task's
    null-space projector or the identity); the scaled form bounds it afterwards,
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

    With ``ibox`` the bound is the speed box (:func:`_bound_norm`) instead of ``|v|``:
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
        winv: inverse joint-limit weights (diagonal of ``W^-1``, s).
        P: s x s map applied to the solution (the task's null-space projector, or I).
        ibox: as for :func:`_bound_norm` (empty: ``|v|``).

    Returns:
        ``v`` (s), ``|v| = max_speed tanh(|v_0| / max_speed)`` (the norm of ``ibox``).
    """
    m, s = A.shape
    v = np.empty(s)
    lam = np.full(m, lambda_sq)
    n0 = _solve_mapped(A, lam, winv, x, P, v, ibox)
    if n0 <= 1e-12:
        return v
    t = max_speed * math.tanh(n0 / max_speed)
    scale = 0.0
    for i in range(m):
        for j in range(s):
            scale += A[i, j] * A[i, j] * winv[j]
    scale /= m
    if not scale > 0.0:
        return v * (t / n0)
    lo = TRUST_REGION_MU_MIN * max(lambda_sq, 1e-9 * scale)
    n = _solve_mapped(A, lam + lo, winv, x, P, v, ibox)
    if n <= t:
        return v * (t / n) if n > 1e-12 else v
    hi = scale
    for _ in range(40):
        if _solve_mapped(A, lam + hi, winv, x, P, v, ibox) <= t:
            break
        hi *= 10.0
    for _ in range(TRUST_REGION_STEPS):
        mid = math.sqrt(lo * hi)
        if _solve_mapped(A, lam + mid, winv, x, P, v, ibox) > t:
            lo = mid
        else:
            hi = mid
    _solve_mapped(A, lam + math.sqrt(lo * hi), winv, x, P, v, ibox)
    return v


@njit(cache=True)
def _passing_velocity(
    J_obs, xdot_obs, lambda_sq, Js, task_lambda_sq, winv, gamma, max_speed, trust_region, ibox
):
    """Avoidance velocity and priority of the passing form.

    ``v_N = N (J_obs N)*_DLS xdot_obs`` is the escape inside the task's null
    space, its norm bounded smoothly by ``max_speed``. The share of ``xdot_obs``
    it does not deliver, ``c = clip(1 - <J_obs v_N, xdot_obs> / |xdot_obs|^2, 0, 1)``,
    measures how
    much task and escape conflict: the priority is ``gamma c`` and, where
    ``c > 0``, ``v = v_N + J_obs*_DLS (xdot_obs - J_obs v_N)``. ``||v||`` is
    bounded smoothly as in the robust form. With ``trust_region`` both bounded
    steps are :func:`_trust_region_step` (the step of the bounded norm that comes
    closest to the escape) instead of the DLS solution scaled down.

    Args:
        J_obs, xdot_obs, lambda_sq: as for :func:`_avoidance_velocity`.
        Js, task_lambda_sq: the task Jacobian (gain units) and its damping (N), from which
            the task's null-space projector ``N = I - J* Js`` is built (no rows: ``N = I``).
        gamma: the distance-driven priority in [0, 1].
        max_speed: smooth bound on ``||v||`` (rad/s).
        winv: inverse joint-limit weights of the DLS inverses (ones: unweighted), so
            the escape does not wind the chain into its joint limits.
        trust_region: trust-region steps (``passing_escape: trust_region``).
        ibox: ``max_speed / box`` where the escape is bounded per joint
            (``passing_speed_bound: box``; :func:`_bound_norm`), or empty (``|v|``).

    Returns:
        ``(v, priority, urgency)``.

    ``gamma`` in [0, 2] carries two numbers: ``min(gamma, 1)`` is the distance
    priority, ``gamma - 1`` (where positive) the urgency ``u`` in [0, 1] of an
    imminent contact (the avoidance rows set it only where the priority is 1).
    With priority the task stays in the escape's null space, with weight
    ``1 - u`` (see :mod:`stap_drake.numerics.core`).
    """
    m, s = J_obs.shape
    v = np.zeros(s)
    urgency = _clip(gamma - 1.0, 0.0, 1.0)
    gamma = min(gamma, 1.0)
    if m == 0:
        return v, 0.0, 0.0
    N = _null_projector(Js, task_lambda_sq, winv)
    JN = _matmul(J_obs, N)
    lam = np.full(m, lambda_sq)
    if trust_region:
        v = _trust_region_step(JN, xdot_obs, lambda_sq, winv, max_speed, N, ibox)
    else:
        _matvec_into(N, _dls_apply(JN, lam, winv, xdot_obs), v)
        nv = _bound_norm(v, ibox)
        if nv > 1e-12:
            v *= max_speed * math.tanh(nv / max_speed) / nv
    achieved = np.zeros(m)
    dot, denom = 0.0, 0.0
    for i in range(m):
        acc = 0.0
        for j in range(s):
            acc += J_obs[i, j] * v[j]
        achieved[i] = acc
        dot += acc * xdot_obs[i]
        denom += xdot_obs[i] * xdot_obs[i]
    c = _clip(1.0 - dot / denom, 0.0, 1.0) if denom > 0.0 else 0.0
    priority = gamma * c
    if priority > 0.0:
        if trust_region:
            v += _trust_region_step(
                J_obs, xdot_obs - achieved, lambda_sq, winv, max_speed, np.eye(s), ibox
            )
        else:
            v += _dls_apply(J_obs, lam, winv, xdot_obs - achieved)
        nv = _bound_norm(v, ibox)
        if nv > 1e-12:
            v *= max_speed * math.tanh(nv / max_speed) / nv
    return v, priority, urgency


@njit(cache=True)
def _escape_null_task(J_obs, Js, lambda_sq, task_lambda_sq, winv, r):
    """The task's inverse inside the escape's null space applied to ``r`` (passing form).

    ``T_o = N_o (Js N_o)*`` with ``N_o = I - J_obs* J_obs``: the joint motion
    that reaches the task as well as it can without moving the close arm
    points (weighted DLS inverses, as the rest of the core).

    Args:
        J_obs: M x s stacked Jacobians of the close points (task units/rad).
        Js: the scaled task Jacobian (N x s).
        lambda_sq: DLS damping of the escape rows.
        task_lambda_sq: DLS damping of the task rows (scalar or per row), to which
            ``ESCAPE_NULL_DAMPING^2 tr(Js W^-1 Js^T) / N`` is added.
        winv: inverse joint-limit weights (s).
        r: N task-space values.

    Returns:
        ``T_o r`` (s).
    """
    m, s = J_obs.shape
    n = Js.shape[0]
    lam = np.full(m, lambda_sq)
    N_o = _null_projector(J_obs, lam, winv)
    JsN = _matmul(Js, N_o)
    tr = 0.0
    for i in range(n):
        for j in range(s):
            tr += Js[i, j] * Js[i, j] * winv[j]
    y = _dls_apply(JsN, task_lambda_sq + ESCAPE_NULL_DAMPING**2 * tr / n, winv, r)
    return _matvec_into(N_o, y, np.zeros(s))


@njit(cache=True)
def damper_rows(gamma, rows):
    """The damper form's number of damper rows ``K``, carried in ``gamma`` (at most ``rows``)."""
    return min(max(int(round(gamma)), 0), rows)


@njit(cache=True)
def _damper_qp(Js, winv, q_nom, D, b, lo_q, hi_q):
    """The damper form's QP: the correction ``d`` of the nominal joint velocity ``q_nom``.

    Solves, over ``d`` (s) and the slacks ``sigma`` (k),

        ``min 1/2 |Js d|^2 + mu/2 |d|_W^2 + DAMPER_SLACK_WEIGHT/2 |sigma|^2``
        ``s.t. D (q_nom + d) + sigma >= b,  sigma >= 0,  lo <= q_nom + d <= hi``

    with ``mu = DAMPER_NULL_WEIGHT max(tr(Js W^-1 Js^T) / N, 1)`` (the floor keeps a
    zero task Jacobian's problem strictly convex): the velocity dampers
    ``D_i qdot >= b_i`` (one per close point, from the avoidance rows)
    are met exactly where they can be (``sigma = 0``; the penalty only makes the
    problem feasible when they and the box cannot all hold), and what they change
    is taken from the task's null space first. Strictly convex; solved by
    :func:`stap_drake.numerics.qp.solve` from a feasible start (``q_nom`` clipped to
    the box, each slack what its damper lacks there).

    Args:
        Js: task Jacobian in gain units (N x s).
        winv: inverse joint-limit weights (diagonal of ``W^-1``, s).
        q_nom: the nominal joint velocity (s, rad/s).
        D: k x s damper rows (task units per rad).
        b: k damper bounds (task units/s).
        lo_q, hi_q: the joint velocity box (s, rad/s, ``lo_q <= hi_q``).

    Returns:
        ``(d, sigma, status)``.
    """
    n, s = Js.shape
    k = D.shape[0]
    tr = 0.0
    for i in range(n):
        for j in range(s):
            tr += Js[i, j] * Js[i, j] * winv[j]
    mu = DAMPER_NULL_WEIGHT * max(tr / n, 1.0)
    H = np.zeros((s + k, s + k))
    for a in range(s):
        for c in range(s):
            acc = 0.0
            for i in range(n):
                acc += Js[i, a] * Js[i, c]
            H[a, c] = acc
        H[a, a] += mu / winv[a]
    for i in range(k):
        H[s + i, s + i] = DAMPER_SLACK_WEIGHT
    m = 2 * k + 2 * s
    A = np.zeros((m, s + k))
    lo = np.empty(m)
    x0 = np.zeros(s + k)
    for j in range(s):
        x0[j] = _clip(q_nom[j], lo_q[j], hi_q[j]) - q_nom[j]
        A[2 * k + j, j] = 1.0
        lo[2 * k + j] = lo_q[j] - q_nom[j]
        A[2 * k + s + j, j] = -1.0
        lo[2 * k + s + j] = q_nom[j] - hi_q[j]
    for i in range(k):
        dq, dx = 0.0, 0.0
        for j in range(s):
            A[i, j] = D[i, j]
            dq += D[i, j] * q_nom[j]
            dx += D[i, j] * (q_nom[j] + x0[j])
        A[i, s + i] = 1.0
        lo[i] = b[i] - dq
        A[k + i, s + i] = 1.0
        lo[k + i] = 0.0
        x0[s + i] = max(0.0, b[i] - dx)
    x, status, _ = qp_solve(H, np.zeros(s + k), A, lo, x0, DAMPER_QP_MAX_ITER, np.empty(m))
    return x[:s].copy(), x[s:].copy(), status
