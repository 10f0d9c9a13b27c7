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

from stap_drake.core import CENTERING_EPS
from stap_drake.numerics.jit import njit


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
