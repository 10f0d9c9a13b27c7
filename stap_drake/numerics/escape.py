"""The avoidance velocity of eq. 3 and its robust forms, compiled.

The literal and robust (stacked, bounded) eq. 3 term and the damper form's QP.
"""

from __future__ import annotations

import math

import numpy as np

from stap_drake.numerics.jit import njit
from stap_drake.numerics.linalg import (
    _clip,
    _dls_apply,
    _norm,
)
from stap_drake.numerics.params import (
    AVOID_NONE,
    AVOID_SUMMED,
    DAMPER_NULL_WEIGHT,
    DAMPER_QP_MAX_ITER,
    DAMPER_SLACK_WEIGHT,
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
        ``(d, sigma, status)`` (``sigma`` per row of ``D``).
    """
    n, s = Js.shape
    # A damper that holds everywhere in the box (min over the box of D_i qdot >= b_i)
    # can neither bind nor need its slack: leaving it out does not change the
    # solution (its slack is 0), and most far pairs' rows are such.
    k_all = D.shape[0]
    keep = np.empty(k_all, dtype=np.int64)
    k = 0
    for i in range(k_all):
        low = 0.0
        for j in range(s):
            low += min(D[i, j] * lo_q[j], D[i, j] * hi_q[j])
        if not low >= b[i]:
            keep[k] = i
            k += 1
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
        row = keep[i]
        for j in range(s):
            A[i, j] = D[row, j]
            dq += D[row, j] * q_nom[j]
            dx += D[row, j] * (q_nom[j] + x0[j])
        A[i, s + i] = 1.0
        lo[i] = b[row] - dq
        A[k + i, s + i] = 1.0
        lo[k + i] = 0.0
        x0[s + i] = max(0.0, b[row] - dx)
    x, status, _ = qp_solve(H, np.zeros(s + k), A, lo, x0, DAMPER_QP_MAX_ITER, np.empty(m))
    sigma = np.zeros(k_all)
    for i in range(k):
        sigma[keep[i]] = x[s + i]
    return x[:s].copy(), sigma, status
