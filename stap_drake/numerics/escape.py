"""The avoidance velocity of eq. 3 and its robust forms, compiled.

The literal and robust (stacked, bounded) eq. 3 term, the passing form's
escape in the task's null space (scaled or trust-region step), the task's
inverse inside the escape's null space, and the damper form's QP.
"""

from __future__ import annotations

import math

import numpy as np

from stap_drake.core import (
    AVOID_NONE,
    AVOID_SUMMED,
    DAMPER_NULL_WEIGHT,
    DAMPER_QP_MAX_ITER,
    DAMPER_SLACK_WEIGHT,
    ESCAPE_NULL_DAMPING,
    TRUST_REGION_MU_MIN,
    TRUST_REGION_STEPS,
)
from stap_drake.numerics.jit import njit
from stap_drake.numerics.linalg import (
    _clip,
    _dls_apply,
    _matmul,
    _matvec_into,
    _norm,
    _null_projector,
)
from stap_drake.numerics.qp import solve as qp_solve


@njit(cache=True)
def _avoidance_velocity(J_obs, xdot_obs, lambda_sq, mode, block_rows, max_speed):
    """Mirror of :func:`stap_drake.core.avoidance_velocity`."""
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
    """Mirror of :func:`stap_drake.core.bound_norm`: ``|v|`` where ``ibox`` is empty, else
    ``max_j |v_j| ibox_j`` (``ibox_j = max_speed / box_j``)."""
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
    """Mirror of :func:`stap_drake.core.trust_region_step` (``post = P``; ``ibox`` as for
    :func:`_bound_norm`)."""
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
    """Mirror of :func:`stap_drake.core.passing_velocity`, with ``N = I - J* Js`` built here
    (``ibox``: empty for the Euclidean bound, else ``max_speed / box``)."""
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
    """Mirror of ``stap_drake.core.escape_null_task_inverse(...) @ r``: ``N_o (Js N_o)* r``."""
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
def _damper_qp(Js, winv, q_nom, D, b, lo_q, hi_q):
    """Mirror of :func:`stap_drake.core.damper_qp` (bounds ``lo_q <= q_nom + d <= hi_q``):
    returns ``(d, sigma, status)``."""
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
