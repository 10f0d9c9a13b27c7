"""The planner's numeric core compiled with numba (``PlannerParams.backend: compiled``).

:func:`plan_core` has the signature and results of the numpy reference
:func:`stap_drake.core.plan_core` (see that module for the arguments); the
tests compare the two on random inputs. The reference composes
:mod:`stap_drake.laws`; this module writes the same formulas as loops over
the (small) arrays, so that a period costs about a microsecond instead of
the ~60 numpy calls of the reference. Two differences in how, not what:

- the DLS inverse is never formed: ``J* r = W^-1 J^T A^-1 r`` with
  ``A = J W^-1 J^T + lambda^2 I`` solved by a Cholesky factorisation (``A`` is
  symmetric positive definite for ``lambda^2 > 0``);
- ``beta`` uses ``J* alpha - J* (J n) = J* (alpha - J n)`` (one solve).

``cache=True`` keeps the machine code in ``__pycache__``: the first run in a
fresh checkout compiles (a few seconds), later processes load it.
"""

from __future__ import annotations

import math

import numpy as np

from stap_drake.core import (
    AVOID_DAMPER,
    AVOID_NONE,
    AVOID_PASSING,
    AVOID_SUMMED,
    CENTERING_EPS,
    DAMPER_BOX_MIN_WIDTH,
    DAMPER_FILTER_HOLD,
    DAMPER_FILTER_MIN_WIDTH,
    DAMPER_NULL_WEIGHT,
    DAMPER_QP_MAX_ITER,
    DAMPER_SLACK_WEIGHT,
    DAMPING_ERROR_SCALED,
    DAMPING_VARIABLE,
    ERROR_DAMPING_FLOOR,
    ESCAPE_NULL_DAMPING,
    F_AVOID_BLOCK_ROWS,
    F_AVOIDANCE,
    F_DAMPER_FILTER,
    F_DAMPING,
    F_ESCAPE_BOX,
    F_ESCAPE_TRUST_REGION,
    F_INTEGRAL_ANTI_WINDUP,
    F_JOINT_LIMIT_RELAXATION,
    F_JOINT_LIMIT_WEIGHTING,
    F_LAW,
    F_LIMIT_SHAPING,
    F_NULL_SPACE_DAMPING,
    F_S_FUNCTION_ON_OUTPUT,
    G_AVOID_SPEED,
    G_CENTERING_SPEED,
    G_DAMP_MAX,
    G_DAMP_SIGMA,
    G_DAMPER_HORIZON,
    G_EPSILON,
    G_ETA_D,
    G_ETA_P,
    G_FIXED_GAIN,
    G_K_A,
    G_K_R,
    G_LAMBDA_SQ,
    G_LIMIT_TAU,
    G_PERIOD,
    G_RHO,
    G_ROW_SCALE,
    LAW_FIXED_PROPORTION,
    LAW_STA_TANH,
    TRUST_REGION_MU_MIN,
    TRUST_REGION_STEPS,
)
from stap_drake.jit import njit
from stap_drake.laws import BRAKE_FRACTION, LIMIT_MARGIN
from stap_drake.qp import solve as qp_solve


@njit(cache=True)
def _dls_apply(J, lambda_sq, winv, r):
    """``J* r`` for the weighted DLS inverse of ``J`` (N x s), ``winv = 1 / weights`` (s).

    ``lambda_sq``: the damping of each row (N), as :func:`stap_drake.laws.dls_inverse`.
    """
    n, s = J.shape
    A = np.empty((n, n))
    for i in range(n):
        for k in range(i + 1):
            acc = 0.0
            for j in range(s):
                acc += J[i, j] * winv[j] * J[k, j]
            A[i, k] = acc
        A[i, i] += lambda_sq[i]
    # Cholesky A = L L^T (lower triangle, in place), then L L^T y = r.
    for i in range(n):
        for k in range(i + 1):
            acc = A[i, k]
            for j in range(k):
                acc -= A[i, j] * A[k, j]
            if i == k:
                A[i, i] = math.sqrt(acc)
            else:
                A[i, k] = acc / A[k, k]
    y = np.empty(n)
    for i in range(n):
        acc = r[i]
        for j in range(i):
            acc -= A[i, j] * y[j]
        y[i] = acc / A[i, i]
    for i in range(n - 1, -1, -1):
        acc = y[i]
        for j in range(i + 1, n):
            acc -= A[j, i] * y[j]
        y[i] = acc / A[i, i]
    out = np.zeros(s)
    for j in range(s):
        acc = 0.0
        for i in range(n):
            acc += J[i, j] * y[i]
        out[j] = winv[j] * acc
    return out


#: The DLS solve for other compiled code
#: (:mod:`stap_drake.planner.period`, :mod:`stap_drake.task.branches`).
dls_apply = _dls_apply


@njit(cache=True)
def _joint_centering_velocity(Js, winv, q, q_lo, q_hi, speed):
    """Mirror of :func:`stap_drake.core.joint_centering_velocity` (``winv = 1 / weights``)."""
    n, s = Js.shape
    v_c = np.empty(s)
    for j in range(s):
        v_c[j] = -speed * (2.0 * q[j] - (q_hi[j] + q_lo[j])) / (q_hi[j] - q_lo[j])
    r = np.empty(n)
    for i in range(n):
        acc = 0.0
        for j in range(s):
            acc += Js[i, j] * v_c[j]
        r[i] = acc
    return v_c - _dls_apply(Js, np.full(n, CENTERING_EPS), winv, r)


@njit(cache=True)
def _joint_limit_weights(q, lo, hi, qdot, relax):
    """Mirror of :func:`stap_drake.laws.joint_limit_weights` (``qdot`` used if ``relax``)."""
    s = q.shape[0]
    out = np.empty(s)
    for i in range(s):
        span = hi[i] - lo[i]
        d_hi = max(hi[i] - q[i], 1e-6 * span)
        d_lo = max(q[i] - lo[i], 1e-6 * span)
        grad = span * span * (d_lo - d_hi) / (4.0 * d_hi * d_hi * d_lo * d_lo)
        penalty = min(abs(grad), 1e6)
        if relax and grad * qdot[i] < 0.0:
            penalty = 0.0
        out[i] = 1.0 + penalty
    return out


@njit(cache=True)
def _smallest_eigenvalue(A):
    """Smallest eigenvalue of a small symmetric matrix (cyclic Jacobi rotations, in place)."""
    n = A.shape[0]
    for _sweep in range(50):
        off = 0.0
        diag = 0.0
        for i in range(n):
            diag += A[i, i] * A[i, i]
            for k in range(i + 1, n):
                off += A[i, k] * A[i, k]
        if off <= 1e-32 * diag or off == 0.0:
            break
        for p in range(n - 1):
            for r in range(p + 1, n):
                apr = A[p, r]
                if apr == 0.0:
                    continue
                theta = (A[r, r] - A[p, p]) / (2.0 * apr)
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + math.sqrt(theta * theta + 1.0))
                c = 1.0 / math.sqrt(t * t + 1.0)
                sn = t * c
                for k in range(n):
                    akp, akr = A[k, p], A[k, r]
                    A[k, p] = c * akp - sn * akr
                    A[k, r] = sn * akp + c * akr
                for k in range(n):
                    apk, ark = A[p, k], A[r, k]
                    A[p, k] = c * apk - sn * ark
                    A[r, k] = sn * apk + c * ark
    smallest = A[0, 0]
    for i in range(1, n):
        smallest = min(smallest, A[i, i])
    return smallest


@njit(cache=True)
def _variable_damping(Js, winv, row_scale, lambda_max_sq, sigma_threshold):
    """Mirror of :func:`stap_drake.laws.variable_damping` (per-row lambda^2, N)."""
    n, s = Js.shape
    A = np.empty((n, n))
    for i in range(n):
        for k in range(n):
            acc = 0.0
            for j in range(s):
                acc += Js[i, j] * winv[j] * Js[k, j]
            A[i, k] = acc / (row_scale[i] * row_scale[k])
    sigma_sq = max(_smallest_eigenvalue(A), 0.0)
    ratio = sigma_sq / (sigma_threshold * sigma_threshold)
    lam = lambda_max_sq * (1.0 - ratio) if ratio < 1.0 else 0.0
    out = np.empty(n)
    for i in range(n):
        out[i] = lam * row_scale[i] * row_scale[i]
    return out


@njit(cache=True)
def _upper_acceleration(d, v, v_max, a_max, tau, period):
    """Mirror of :func:`stap_drake.laws._upper_acceleration` (one joint)."""
    ad = BRAKE_FRACTION * a_max * period
    v_brake = math.sqrt(ad * ad + 2.0 * BRAKE_FRACTION * a_max * d) - ad
    gap = min(v_max - LIMIT_MARGIN, v_brake) - v
    a = gap / max(tau, period) if gap >= 0.0 else gap / period
    return min(a, a_max)


@njit(cache=True)
def _norm(x):
    """Euclidean norm by a loop (numba's ``np.dot`` needs SciPy's BLAS)."""
    acc = 0.0
    for i in range(x.shape[0]):
        acc += x[i] * x[i]
    return math.sqrt(acc)


@njit(cache=True)
def _clip(x, lo, hi):
    return min(max(x, lo), hi)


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
def _matvec_into(A, x, out):
    """``out = A x`` (loops, in the order the kernel has always summed)."""
    for j in range(A.shape[0]):
        acc = 0.0
        for k in range(A.shape[1]):
            acc += A[j, k] * x[k]
        out[j] = acc
    return out


@njit(cache=True)
def _matmul(A, B):
    """``A B`` (loops, summed in the same order as :func:`_matvec_into`)."""
    C = np.zeros((A.shape[0], B.shape[1]))
    for i in range(A.shape[0]):
        for k in range(B.shape[1]):
            acc = 0.0
            for j in range(A.shape[1]):
                acc += A[i, j] * B[j, k]
            C[i, k] = acc
    return C


@njit(cache=True)
def _null_projector(J, lam, winv):
    """``I - J* J`` with ``J*`` the weighted damped inverse (damping ``lam``), by columns:
    ``N e_k = e_k - J* (J e_k)``."""
    s = J.shape[1]
    N = np.empty((s, s))
    for k in range(s):
        col = _dls_apply(J, lam, winv, J[:, k].copy())
        for j in range(s):
            N[j, k] = (1.0 if j == k else 0.0) - col[j]
    return N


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


@njit(cache=True)
def plan_core_into(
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
):
    """:func:`plan_core` writing its results into ``out`` (length ``N + 6 s + 1``);
    ``v_ref`` (s) as :func:`stap_drake.core.plan_core`'s (zeros: none).

    Layout of ``out``: ``alpha`` (N), then ``beta``, ``u``, ``v``, ``zdot``,
    ``wdot``, ``qdot_cmd`` (s each), then ``varrho``. Returning seven arrays
    from numba costs far more than the maths (each is boxed into a new numpy
    object: ~10x the rest of the call); one caller-owned buffer avoids that.
    """
    n, s = J.shape
    eta_p = gains[G_ETA_P]
    eta_d = gains[G_ETA_D]
    lambda_sq = gains[G_LAMBDA_SQ]
    Js = np.empty((n, s))
    alpha = np.empty(n)
    for i in range(n):
        jq = 0.0
        for j in range(s):
            Js[i, j] = S[i] * J[i, j]
            jq += J[i, j] * qdot[j]
        alpha[i] = eta_p * S[i] * e[i] + eta_d * S[i] * (xdot_t[i] - jq)
    if flags[F_JOINT_LIMIT_WEIGHTING]:
        winv = 1.0 / _joint_limit_weights(q, q_lo, q_hi, qdot, flags[F_JOINT_LIMIT_RELAXATION])
    else:
        winv = np.ones(s)
    if flags[F_DAMPING] == DAMPING_ERROR_SCALED:
        ratio = max(_norm(alpha) / gains[G_EPSILON], ERROR_DAMPING_FLOOR)
        task_lambda_sq = np.full(n, lambda_sq * min(1.0, ratio))
    elif flags[F_DAMPING] == DAMPING_VARIABLE:
        task_lambda_sq = _variable_damping(
            Js, winv, gains[G_ROW_SCALE : G_ROW_SCALE + n], gains[G_DAMP_MAX], gains[G_DAMP_SIGMA]
        )
    else:
        task_lambda_sq = np.full(n, lambda_sq)

    urgency = 0.0
    damper = flags[F_AVOIDANCE] == AVOID_DAMPER
    # Damper form: r k escape rows, then k damper rows (core.plan_core).
    k_d = min(max(int(round(gamma)), 0), J_obs.shape[0]) if damper else 0  # core.damper_rows
    m_e = J_obs.shape[0] - k_d
    if flags[F_AVOIDANCE] == AVOID_PASSING or damper:
        if damper:
            gamma = 0.0
        if flags[F_ESCAPE_BOX]:
            ibox = np.empty(s)
            for j in range(s):
                ibox[j] = gains[G_AVOID_SPEED] / min(gains[G_AVOID_SPEED], v_max[j])
        else:
            ibox = np.empty(0)
        v, gamma, urgency = _passing_velocity(
            J_obs[:m_e].copy(),
            xdot_obs[:m_e].copy(),
            lambda_sq,
            Js,
            task_lambda_sq,
            winv,
            gamma,
            gains[G_AVOID_SPEED],
            flags[F_ESCAPE_TRUST_REGION] != 0,
            ibox,
        )
    else:
        v = _avoidance_velocity(
            J_obs,
            xdot_obs,
            lambda_sq,
            flags[F_AVOIDANCE],
            flags[F_AVOID_BLOCK_ROWS],
            gains[G_AVOID_SPEED],
        )
    # The null-space velocity: avoidance, plus the secondary objective (if on).
    v_null = v + v_ref
    if gains[G_CENTERING_SPEED] > 0.0:
        v_null += _joint_centering_velocity(Js, winv, q, q_lo, q_hi, gains[G_CENTERING_SPEED])
    if flags[F_NULL_SPACE_DAMPING]:
        null_term = eta_d * (v_null - qdot)
    else:
        null_term = v_null
    # beta = null_term + (1 - gamma) J* (alpha - Js null_term)
    r = alpha.copy()
    for i in range(n):
        acc = 0.0
        for j in range(s):
            acc += Js[i, j] * null_term[j]
        r[i] -= acc
    beta = null_term + (1.0 - gamma) * _dls_apply(Js, task_lambda_sq, winv, r)
    if flags[F_AVOIDANCE] == AVOID_PASSING and gamma * (1.0 - urgency) > 0.0:
        beta += (gamma * (1.0 - urgency)) * _escape_null_task(
            J_obs, Js, lambda_sq, task_lambda_sq, winv, r
        )
    if damper and k_d > 0:
        # beta = eta_d (q_nom - qdot) with null-space damping: the QP corrects q_nom.
        # core.damper_box
        lo_q, hi_q = -v_max.copy(), v_max.copy()
        horizon = gains[G_DAMPER_HORIZON]
        if horizon > 0.0:
            for j in range(s):
                lo_q[j] = max(lo_q[j], qdot[j] - a_max[j] * horizon)
                hi_q[j] = min(hi_q[j], qdot[j] + a_max[j] * horizon)
                lo_q[j] = min(lo_q[j], hi_q[j] - DAMPER_BOX_MIN_WIDTH)
        d, _, _ = _damper_qp(
            Js, winv, qdot + beta / eta_d, J_obs[m_e:].copy(), xdot_obs[m_e:].copy(), lo_q, hi_q
        )
        beta += eta_d * d

    total = _norm(alpha) + _norm(v + v_ref)
    varrho = total / (eta_d * (total + gains[G_EPSILON]))
    law = flags[F_LAW]
    u = np.zeros(s)
    zdot = np.zeros(s)
    wdot = np.zeros(s)
    qdot_cmd = np.empty(s)
    if law == LAW_FIXED_PROPORTION:
        for j in range(s):
            qdot_cmd[j] = gains[G_FIXED_GAIN] * beta[j]
        _store(out, alpha, beta, u, v, zdot, wdot, qdot_cmd, varrho)
        return
    rho, k_a, k_r = gains[G_RHO], gains[G_K_A], gains[G_K_R]
    tau = gains[G_LIMIT_TAU]
    period = gains[G_PERIOD]
    s_on_output = flags[F_S_FUNCTION_ON_OUTPUT]
    shaping = flags[F_LIMIT_SHAPING]
    anti_windup = flags[F_INTEGRAL_ANTI_WINDUP]
    band_lo = np.empty(s)
    band_hi = np.empty(s)
    for j in range(s):
        if law == LAW_STA_TANH:
            sw = math.tanh(rho * beta[j])
        else:
            sw = np.sign(beta[j])
        u[j] = k_a * math.sqrt(abs(beta[j])) * sw + 0.5 * k_r * z[j]
        zdot[j] = sw
        qdot_cmd[j] = w[j] * varrho if s_on_output else w[j] / eta_d
        if not shaping:
            wdot[j] = u[j]
            continue
        # acceleration_bounds (laws), per joint
        a_m = a_max[j]
        d_hi = max(q_hi[j] - q_d[j] - LIMIT_MARGIN, 0.0)
        d_lo = max(q_d[j] - q_lo[j] - LIMIT_MARGIN, 0.0)
        hi = max(_upper_acceleration(d_hi, qdot_cmd[j], v_max[j], a_m, tau, period), -a_m)
        lo = min(-_upper_acceleration(d_lo, -qdot_cmd[j], v_max[j], a_m, tau, period), a_m)
        width = 1e-3 * a_m
        if hi - lo < width:
            if qdot_cmd[j] >= 0.0:
                lo = max(hi - width, -a_m)
                hi = lo + width
            else:
                hi = min(lo + width, a_m)
                lo = hi - width
        # soft_saturate (laws)
        x = u[j] / eta_d
        mid = 0.5 * (hi + lo)
        half = 0.5 * (hi - lo)
        t = math.tanh((x - mid) / half)
        y = mid + half * t
        y = _clip(y, np.nextafter(lo, hi), np.nextafter(hi, lo))
        wdot[j] = eta_d * y
        band_lo[j] = lo
        band_hi[j] = hi
        # z_anti_windup (core): integrate only what gets through the saturation.
        if anti_windup and sw * (x - mid) > 0.0:
            zdot[j] = sw * (1.0 - t * t)
    if shaping and damper and flags[F_DAMPER_FILTER] and k_d > 0:
        # core.damper_filter: the dampers held by the next planned velocity.
        c = varrho * eta_d if s_on_output else 1.0
        if c > 0.0:
            h = period * c
            lo_x = np.empty(s)
            hi_x = np.empty(s)
            x_nom = np.empty(s)
            for j in range(s):
                lo_x[j] = max(qdot_cmd[j] + h * band_lo[j], -v_max[j])
                hi_x[j] = min(qdot_cmd[j] + h * band_hi[j], v_max[j])
                lo_x[j] = min(lo_x[j], hi_x[j] - DAMPER_FILTER_MIN_WIDTH)
                x_nom[j] = qdot_cmd[j] + h * wdot[j] / eta_d
            d, _, _ = _damper_qp(
                Js, winv, x_nom, J_obs[m_e:].copy(), xdot_obs[m_e:].copy(), lo_x, hi_x
            )
            for j in range(s):
                wdot[j] = eta_d * _clip(wdot[j] / eta_d + d[j] / h, band_lo[j], band_hi[j])
                if zdot[j] * d[j] < 0.0:
                    zdot[j] *= 1.0 - math.tanh(abs(d[j] / h) / (DAMPER_FILTER_HOLD * a_max[j]))
    _store(out, alpha, beta, u, v, zdot, wdot, qdot_cmd, varrho)


@njit(cache=True)
def _store(out, alpha, beta, u, v, zdot, wdot, qdot_cmd, varrho):
    n, s = alpha.shape[0], beta.shape[0]
    out[:n] = alpha
    out[n : n + s] = beta
    out[n + s : n + 2 * s] = u
    out[n + 2 * s : n + 3 * s] = v
    out[n + 3 * s : n + 4 * s] = zdot
    out[n + 4 * s : n + 5 * s] = wdot
    out[n + 5 * s : n + 6 * s] = qdot_cmd
    out[n + 6 * s] = varrho


def split_output(out, n: int, s: int):
    """The results in ``out`` (see :func:`plan_core_into`) as :func:`plan_core` returns them."""
    return (
        out[:n],
        out[n : n + s],
        out[n + s : n + 2 * s],
        out[n + 2 * s : n + 3 * s],
        float(out[n + 6 * s]),
        out[n + 3 * s : n + 4 * s],
        out[n + 4 * s : n + 5 * s],
        out[n + 5 * s : n + 6 * s],
    )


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
    """Compiled :func:`stap_drake.core.plan_core` (same arguments and results)."""
    n, s = J.shape
    out = np.empty(n + 6 * s + 1)
    v_ref = np.zeros(s) if v_ref is None else np.asarray(v_ref, dtype=float)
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
    return split_output(out, n, s)


class PlanCore:
    """:func:`plan_core` for a caller that runs it every period: a reused output buffer.

    Same arguments and results as :func:`plan_core`; the results are views of
    one fresh copy of the buffer, so they stay valid after the next call.
    """

    def __init__(self):
        self._out = np.empty(0)

    def __call__(self, *args):
        n, s = args[1].shape
        if self._out.size != n + 6 * s + 1:
            self._out = np.empty(n + 6 * s + 1)
        if len(args) == 18:  # no v_ref
            args = (*args, np.zeros(s))
        elif args[18] is None:
            args = (*args[:18], np.zeros(s))
        plan_core_into(*args, self._out)
        return split_output(self._out.copy(), n, s)


def warm_up() -> None:
    """Compiles (or loads from the cache) :func:`plan_core_into` now, not in the first period.

    A real-time loop must not pay the one-time cost (seconds to compile, a
    fraction of a second to load the cache) inside its first deadline.
    """
    from stap_drake.core import AVOID_NONE, NUM_FLAGS, NUM_GAINS

    s, n = 2, 2
    gains = np.ones(NUM_GAINS)
    flags = np.zeros(NUM_FLAGS, dtype=np.int64)
    flags[F_AVOIDANCE] = AVOID_NONE
    v = np.zeros(s)
    # The planner passes z, w and q_d as read-only views of its Context: that
    # signature (numba compiles one per read-only/writable pattern) is the one
    # to have ready; other callers (tests, benchmarks) load theirs on first use.
    frozen = np.zeros(s)
    frozen.setflags(write=False)
    for state in (frozen,):
        plan_core_into(
            np.zeros(n),
            np.ones((n, s)),
            np.zeros(n),
            np.ones(n),
            v,
            v,
            state,
            state,
            state,
            -np.ones(s),
            np.ones(s),
            np.ones(s),
            np.ones(s),
            np.zeros((0, s)),
            np.zeros(0),
            0.0,
            gains,
            flags,
            np.zeros(s),
            np.empty(n + 6 * s + 1),
        )
