"""The compiled functions of :mod:`stap_drake.numerics`, called the way numpy code calls them.

The compiled functions take contiguous float arrays of one joint or row each; the
tests pass lists, scalars that broadcast, ``None`` for "unweighted", and want the
DLS inverse as a matrix. These wrappers only convert arguments: every number comes
from the compiled code that ships.
"""

import numpy as np

from stap_drake.numerics import core, linalg, shaping


def _arrays(*xs, like=None):
    size = np.broadcast(*(np.asarray(x, float) for x in (*xs, like) if x is not None)).shape
    return [np.ascontiguousarray(np.broadcast_to(np.asarray(x, float), size)) for x in xs]


def dls_inverse(J, lambda_sq, weights=None):
    """The compiled weighted DLS solve as the s x N matrix ``J*`` (column k: ``J* e_k``)."""
    J = np.ascontiguousarray(J, dtype=float)
    n, s = J.shape
    lam = np.ascontiguousarray(np.broadcast_to(np.asarray(lambda_sq, float), (n,)))
    winv = np.ones(s) if weights is None else 1.0 / np.asarray(weights, float)
    return np.column_stack([linalg._dls_apply(J, lam, winv, e) for e in np.eye(n)])


def joint_limit_weights(q, q_lower, q_upper, qdot=None):
    """The compiled joint-limit weights (relaxed where ``qdot`` is given)."""
    q, lo, hi = _arrays(q, q_lower, q_upper)
    v = np.zeros_like(q) if qdot is None else _arrays(qdot, like=q)[0]
    return linalg._joint_limit_weights(q, lo, hi, v, qdot is not None)


def variable_damping(J, weights, row_scale, lambda_max_sq, sigma_threshold):
    """The compiled per-row variable damping."""
    J = np.ascontiguousarray(J, dtype=float)
    winv = np.ones(J.shape[1]) if weights is None else 1.0 / np.asarray(weights, float)
    r = np.ascontiguousarray(row_scale, dtype=float)
    return linalg._variable_damping(J, winv, r, lambda_max_sq, sigma_threshold)


def soft_saturate(x, lo, hi):
    """The compiled soft saturation, element-wise (scalars give a float)."""
    scalar = np.ndim(x) == 0 and np.ndim(lo) == 0 and np.ndim(hi) == 0
    x_, lo_, hi_ = (np.atleast_1d(a) for a in _arrays(x, lo, hi))
    y = shaping.soft_saturate(x_, lo_, hi_)
    return float(y[0]) if scalar else y.reshape(np.shape(x_))


def acceleration_bounds(q, qdot, q_lower, q_upper, v_max, a_max, tau, period_s=0.001):
    """The compiled limit-shaping band of every joint: ``(a_lo, a_hi)``."""
    args = [np.atleast_1d(a) for a in _arrays(q, qdot, q_lower, q_upper, v_max, a_max)]
    a_lo, a_hi = shaping.acceleration_bounds(*args, tau, period_s)
    if np.ndim(q) == 0 and np.ndim(qdot) == 0:
        return float(a_lo[0]), float(a_hi[0])
    return a_lo, a_hi


def _winv(weights, s):
    return np.ones(s) if weights is None else 1.0 / np.asarray(weights, float)


def damper_filter(Js, weights, qdot_cmd, a, zdot, c, a_lo, a_hi, v_max, a_max, D, b, period):
    """The compiled damper filter on the acceleration ``a`` (``eta_d = 1``, so ``wdot = a``
    exactly): returns the filtered ``(a, zdot)``, the inputs left as they were."""
    a, zdot = np.array(a, dtype=float), np.array(zdot, dtype=float)
    Js, D = (np.ascontiguousarray(m, dtype=float) for m in (Js, D))
    # No damper margins: the protective stop's trigger is not asked.
    core.damper_filter(
        Js, _winv(weights, Js.shape[1]), np.asarray(qdot_cmd, float), a, 1.0, zdot, c,
        np.asarray(a_lo, float), np.asarray(a_hi, float), np.asarray(v_max, float),
        np.asarray(a_max, float), D, np.asarray(b, float), period, np.zeros(0), 0.0,
    )  # fmt: skip
    return a, zdot
