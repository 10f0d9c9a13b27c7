"""A small dense quadratic program solver: primal active set (the ``damper`` avoidance form).

Solves the strictly convex QP

    ``min_x 1/2 x^T H x + g^T x   subject to   A x >= b``

from a feasible start ``x0`` (Nocedal & Wright, *Numerical Optimization*,
2nd ed., algorithm 16.3). ``H`` must be symmetric positive definite: the
problems here have 7-9 variables and 2 s + 2 k constraints (the joint speed
box and, per close point, one velocity damper and its slack's sign), so every
iteration solves the equality-constrained subproblem on the working set ``W``
through its KKT system by Gaussian elimination with partial pivoting:

    ``[H  -A_W^T] [p  ]   [-(H x + g)]``
    ``[A_W   0  ] [lam] = [    0     ]``

- ``p = 0`` (to round-off, or right after a full step, which lands on the
  minimiser on ``W``: with multipliers of 1e8 the computed ``p`` is round-off
  of 1e-8, not zero): ``x`` minimises on ``W``; if every multiplier ``lam >= 0`` it is
  the QP's solution (the KKT conditions hold), else the constraint with the
  most negative multiplier leaves ``W``;
- ``p != 0``: the longest step ``alpha <= 1`` along ``p`` that stays feasible;
  a constraint that blocks it joins ``W``. A blocking row has ``A_i p < 0``
  while ``A_W p = 0``, so it is independent of ``W``'s rows: the KKT matrix
  stays nonsingular.

Every iterate is feasible, so a problem cut off at ``max_iter`` (degenerate
cycling; never seen on the planner's problems) still returns a feasible
point, with status 1, and so does one whose KKT matrix is singular (a zero or
non-finite pivot: a row that joined the working set dependent on it; seen once,
in one trial, as a ``ZeroDivisionError`` that ended the simulation), with
status 2. Only an exact zero counts: these KKT systems mix the slacks' 1e6
curvature with unit rows, so a small pivot relative to the matrix is normal
(a relative test of 1e-14 stopped valid solves; tests/test_kernel.py found it).
:func:`solve` is compiled with numba; ``backend: reference`` runs the same
function uncompiled (tests/test_qp.py checks both against Drake's Clarabel).
"""

from __future__ import annotations

import math

import numpy as np

from stap_drake.numerics.jit import njit

#: Status codes of :func:`solve`.
QP_OPTIMAL, QP_MAX_ITER, QP_SINGULAR = 0, 1, 2
#: A step with ``|p|_inf <= QP_STEP_TOL (1 + |x|_inf)`` counts as zero; a multiplier
#: above ``-QP_MULT_TOL (1 + |lam|_inf)`` as non-negative.
QP_STEP_TOL = 1e-11
QP_MULT_TOL = 1e-10


@njit(cache=True)
def _gauss_solve_into(K, x):
    """``x <- K^-1 x`` by Gaussian elimination with partial pivoting (``K`` is
    overwritten); False (``x`` unusable) if a pivot is zero or not finite."""
    n = K.shape[0]
    for c in range(n):
        piv, big = c, abs(K[c, c])
        for r in range(c + 1, n):
            if abs(K[r, c]) > big:
                piv, big = r, abs(K[r, c])
        if not (big > 0.0 and big < math.inf):  # zero, inf or NaN
            return False
        if piv != c:
            for j in range(n):
                K[c, j], K[piv, j] = K[piv, j], K[c, j]
            x[c], x[piv] = x[piv], x[c]
        d = K[c, c]
        for r in range(c + 1, n):
            f = K[r, c] / d
            if f != 0.0:
                for j in range(c, n):
                    K[r, j] -= f * K[c, j]
                x[r] -= f * x[c]
    for c in range(n - 1, -1, -1):
        acc = x[c]
        for j in range(c + 1, n):
            acc -= K[c, j] * x[j]
        x[c] = acc / K[c, c]
    return True


@njit(cache=True)
def solve(H, g, A, b, x0, max_iter, lam_out):
    """The active-set solve: returns ``(x, status, iterations)`` and writes
    the multipliers into ``lam_out`` (m)."""
    n, m = H.shape[0], A.shape[0]
    x = x0.copy()
    work = np.empty(m, dtype=np.int64)
    in_work = np.zeros(m, dtype=np.bool_)
    k = 0
    at_min = False
    for i in range(m):
        lam_out[i] = 0.0
    for it in range(max_iter):
        K = np.zeros((n + k, n + k))
        rhs = np.zeros(n + k)
        for i in range(n):
            acc = g[i]
            for j in range(n):
                K[i, j] = H[i, j]
                acc += H[i, j] * x[j]
            rhs[i] = -acc
        for w in range(k):
            row = work[w]
            for j in range(n):
                K[j, n + w] = -A[row, j]
                K[n + w, j] = A[row, j]
        if not _gauss_solve_into(K, rhs):
            return x, QP_SINGULAR, it + 1
        sol = rhs
        pmax, xmax = 0.0, 0.0
        for j in range(n):
            pmax = max(pmax, abs(sol[j]))
            xmax = max(xmax, abs(x[j]))
        if at_min or pmax <= QP_STEP_TOL * (1.0 + xmax):
            at_min = False
            worst, lmax = -1, 0.0
            for w in range(k):
                lmax = max(lmax, abs(sol[n + w]))
            for w in range(k):
                if worst < 0 or sol[n + w] < sol[n + worst]:
                    worst = w
            if k == 0 or sol[n + worst] >= -QP_MULT_TOL * (1.0 + lmax):
                for w in range(k):
                    lam_out[work[w]] = sol[n + w]
                return x, QP_OPTIMAL, it + 1
            in_work[work[worst]] = False
            for w in range(worst, k - 1):
                work[w] = work[w + 1]
            k -= 1
            continue
        alpha, block = 1.0, -1
        for i in range(m):
            if in_work[i]:
                continue
            ap, ax, amax = 0.0, 0.0, 0.0
            for j in range(n):
                ap += A[i, j] * sol[j]
                ax += A[i, j] * x[j]
                amax = max(amax, abs(A[i, j]))
            if ap >= -1e-14 * (1.0 + amax):
                continue
            t = max((b[i] - ax) / ap, 0.0)
            if t < alpha:
                alpha, block = t, i
        for j in range(n):
            x[j] += alpha * sol[j]
        if block >= 0:
            work[k] = block
            in_work[block] = True
            k += 1
        else:
            at_min = True
    return x, QP_MAX_ITER, max_iter
