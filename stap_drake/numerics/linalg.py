"""Weighted damped least squares and the small dense linear algebra of a period, compiled.

The arrays are small (N <= 6 task rows, s <= 9 joints), so every routine is a
loop over them: a period costs about a microsecond instead of the ~60 numpy
calls the same formulas take as array expressions. The DLS inverse is never
formed: ``J* r = W^-1 J^T A^-1 r`` with ``A = J W^-1 J^T + lambda^2 I`` solved
by a Cholesky factorisation (``A`` is symmetric positive definite for
``lambda^2 > 0``).
"""

from __future__ import annotations

import math

import numpy as np

from stap_drake.numerics.jit import njit
from stap_drake.numerics.params import CENTERING_EPS, ERROR_DAMPING_FLOOR


@njit(cache=True)
def _dls_apply(J, lambda_sq, winv, r):
    """``J* r`` for the damped-least-squares (weighted) inverse of ``J`` (eq. 2).

    ``J* = W^-1 J^T (J W^-1 J^T + diag(lambda_i^2))^-1``; with ``W = I`` and one
    ``lambda^2`` this is the paper's ``J^T (J J^T + lambda^2 I)^-1``. The inverse is never
    formed: ``A = J W^-1 J^T + diag(lambda_sq)`` is factored by Cholesky.

    Args:
        J: N x s Jacobian.
        lambda_sq: the damping of each row (N, task units squared, > 0 or the
            Jacobian of full row rank): the paper's ``lambda^2 I`` repeated, or
            :func:`_variable_damping`'s per-row values.
        winv: ``1 / weights`` (s), the inverse joint weights (diagonal of ``W^-1``).
        r: N task-space values.

    Returns:
        ``J* r`` (s). With ``W != I`` the paper's Proposition (``J* alpha`` orthogonal
        to ``(I - J* J) v``) holds in the ``W`` inner product (exactly at ``lambda = 0``).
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
    Js^T)^-1 Js eta_d (v - qdot)`` (see :mod:`stap_drake.numerics.core`), and an unprojected
    ``v_c`` that never vanishes (one null-space dimension cannot centre seven
    joints) would leave a steady attitude error (measured: up to 0.015 rad at
    1 rad/s on iiwa14); with ``Js P v_c ~ 0`` it adds nothing to that bias.

    Args:
        Js: task Jacobian in gain units (N x s).
        winv: inverse joint-limit weights (diagonal of ``W^-1``).
        q: measured joint positions (s).
        q_lo, q_hi: joint limits (s).
        speed: the centering speed at a limit, rad/s (> 0).

    Returns:
        ``P v_c`` (s), rad/s.
    """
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
def _joint_centering_step(Js, winv, q, q_lo, q_hi, rate, speed):
    """Null-space joint centering that finishes: the constrained Newton step of ``H``.

    ``H(q) = sum_i (q_i - qbar_i)^2 / Delta_i`` as in :func:`_joint_centering_velocity`,
    whose gradient flow ``-speed dH/dq`` moves along the self-motion at the rate
    ``speed n^T diag(2 / Delta) n`` (``n`` the unit null-space direction): on iiwa14,
    0.3 rad/s at a limit is 0.05-0.15 /s, a time constant of 7-20 s, so at the task's
    arrival (the task converges at ``eta_p / eta_d``, 1 /s) the centering is far from
    its fixed point and creeps on for tens of seconds. Here the rate is set: with
    ``D = diag(2 / Delta)`` the Hessian of ``H``, the step to the minimum of ``H`` on
    the task's linearised self-motion (``Js dq = 0``) is

        ``dq* = -P_D (q - qbar)``,  ``P_D = I - D^-1 Js^T (Js D^-1 Js^T + eps I)^-1 Js``

    (the KKT condition ``D (q + dq - qbar) = Js^T mu``), here with ``D`` times the
    joint-limit weights ``W`` (``winv`` = ``W^-1``, as the gradient projection and the task
    inverse use them), so that a joint near its limit is moved little: unweighted, the
    step drove joint 5 into its limit on two held-out poses (1010/1020 cases 7 and 8),
    which then stopped 8 mm and 0.08 rad off. The term is ``rate dq*``,
    scaled as a whole so that no joint is asked for more than ``speed``. Near its fixed
    point (the minimum of ``H`` on the self-motion, where ``dq* = 0``) it converges at
    ``rate`` whatever the curvature of ``H`` along the self-motion; ``Js dq* ~ 0`` as in
    :func:`_joint_centering_velocity`.

    Args:
        Js: task Jacobian in gain units (N x s).
        winv: inverse joint-limit weights (diagonal of ``W^-1``).
        q: measured joint positions (s).
        q_lo, q_hi: joint limits (s).
        rate: the convergence rate, 1/s (> 0).
        speed: the largest joint speed it asks for, rad/s (> 0).

    Returns:
        The null-space velocity (s), rad/s.
    """
    n, s = Js.shape
    v = np.empty(s)
    dinv = np.empty(s)
    for j in range(s):
        v[j] = -rate * (q[j] - 0.5 * (q_hi[j] + q_lo[j]))
        dinv[j] = 0.5 * (q_hi[j] - q_lo[j]) * winv[j]
    r = np.empty(n)
    for i in range(n):
        acc = 0.0
        for j in range(s):
            acc += Js[i, j] * v[j]
        r[i] = acc
    v = v - _dls_apply(Js, np.full(n, CENTERING_EPS), dinv, r)
    top = 0.0
    for j in range(s):
        top = max(top, abs(v[j]))
    if top > speed:
        v *= speed / top
    return v


@njit(cache=True)
def _joint_limit_weights(q, lo, hi, direction, relax):
    """Joint-limit weights ``w_i = 1 + |dH/dq_i|`` (Chan & Dubey, 1995).

    ``H = sum_i (q_max - q_min)^2 / (4 (q_max - q_i)(q_i - q_min))`` grows
    without bound at a limit, so a joint near its limit gets a large weight
    and moves little. In the middle of the range ``w_i = 1``.

    With ``relax``, the weight relaxes to 1 for a joint that ``direction`` moves away
    from its nearer limit (``dH/dq_i direction_i < 0``), so that leaving a limit is not
    slowed down. Chan & Dubey relax on the measured velocity; the planner passes the
    direction the task asks for (the unweighted DLS step of its error): a joint at
    rest against its limit is otherwise never relaxed, and the weighted inverse has
    no motion for an error that only moving it off the limit reduces.
    """
    s = q.shape[0]
    out = np.empty(s)
    for i in range(s):
        span = hi[i] - lo[i]
        d_hi = max(hi[i] - q[i], 1e-6 * span)
        d_lo = max(q[i] - lo[i], 1e-6 * span)
        grad = span * span * (d_lo - d_hi) / (4.0 * d_hi * d_hi * d_lo * d_lo)
        penalty = min(abs(grad), 1e6)
        if relax and grad * direction[i] < 0.0:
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
    """Per-row damping that does not depend on the length unit, and vanishes away from
    singularities (Nakamura & Hanafusa 1986; Chiaverini 1997).

    The rows of ``J`` are first made unit-free, ``J_n = diag(1 / r) Js``: a
    position row divided by a characteristic length of the arm (its reach, in
    the task's length unit), an attitude row by 1. With ``sigma`` the smallest
    singular value of ``J_n W^-1/2``, the unit-free damping is
    ``lambda_n^2 = lambda_max^2 (1 - (sigma / sigma_threshold)^2)`` below the
    threshold and 0 above it. Damping ``J_n`` by ``lambda_n^2 I`` is damping
    ``J`` by ``diag(lambda_n^2 r_i^2)``, which this returns: changing the length
    unit scales ``r`` with ``J``'s position rows, so ``J* alpha`` is unchanged.

    Args:
        Js: N x s Jacobian in task units.
        winv: inverse joint weights (diagonal of ``W^-1``, s).
        row_scale: length-N ``r`` (task units per unit-free unit).
        lambda_max_sq: largest unit-free damping (at a singularity).
        sigma_threshold: unit-free singular value below which damping starts.

    Returns:
        Length-N ``lambda_i^2`` for :func:`_dls_apply`.
    """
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
    ratio = max(norm_alpha / epsilon, ERROR_DAMPING_FLOOR)
    return lambda_sq * min(1.0, ratio)
