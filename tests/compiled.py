"""The compiled functions of :mod:`stap_drake.numerics`, called the way numpy code calls them.

The compiled functions take contiguous float arrays of one joint or row each; the
tests pass lists, scalars that broadcast, ``None`` for "unweighted", and want the
DLS inverse as a matrix. These wrappers only convert arguments: every number comes
from the compiled code that ships.
"""

import numpy as np

from stap_drake.numerics import core, escape, linalg, shaping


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


def _ibox(max_speed, box):
    return np.empty(0) if box is None else max_speed / np.asarray(box, float)


def bound_norm(v, max_speed, box=None):
    """The compiled norm of the passing escape's bound (``|v|``, or the speed box)."""
    return escape._bound_norm(np.asarray(v, float), _ibox(max_speed, box))


def trust_region_step(A, x, lambda_sq, max_speed, weights=None, post=None, box=None):
    """The compiled trust-region escape step (``post``: the map after the solve, or I)."""
    A = np.ascontiguousarray(A, dtype=float)
    P = np.eye(A.shape[1]) if post is None else np.ascontiguousarray(post, dtype=float)
    winv = _winv(weights, A.shape[1])
    return escape._trust_region_step(
        A, np.asarray(x, float), lambda_sq, winv, max_speed, P, _ibox(max_speed, box)
    )


def escape_null_task_inverse(J_obs, Js, lambda_sq, task_lambda_sq, weights=None):
    """The compiled ``N_o (Js N_o)*`` as an s x N matrix (column k: applied to ``e_k``)."""
    J_obs, Js = (np.ascontiguousarray(a, dtype=float) for a in (J_obs, Js))
    n, s = Js.shape
    lam = np.ascontiguousarray(np.broadcast_to(np.asarray(task_lambda_sq, float), (n,)))
    winv = _winv(weights, s)
    cols = [escape._escape_null_task(J_obs, Js, lambda_sq, lam, winv, e) for e in np.eye(n)]
    return np.column_stack(cols)


def passing_velocity(
    J_obs, xdot_obs, lambda_sq, Js, task_lambda_sq, gamma, max_speed, weights=None,
    trust_region=False, box=None,
):  # fmt: skip
    """The compiled passing escape ``(v, priority, urgency)``, in the null space of ``Js``
    damped by ``task_lambda_sq``."""
    J_obs, Js = (np.ascontiguousarray(a, dtype=float) for a in (J_obs, Js))
    lam = np.ascontiguousarray(np.broadcast_to(np.asarray(task_lambda_sq, float), Js.shape[:1]))
    return escape._passing_velocity(
        J_obs, np.asarray(xdot_obs, float), lambda_sq, Js, lam, _winv(weights, Js.shape[1]),
        float(gamma), max_speed, trust_region, _ibox(max_speed, box),
    )  # fmt: skip


def damper_filter(Js, weights, qdot_cmd, a, zdot, c, a_lo, a_hi, v_max, a_max, D, b, period):
    """The compiled damper filter on the acceleration ``a`` (``eta_d = 1``, so ``wdot = a``
    exactly): returns the filtered ``(a, zdot)``, the inputs left as they were."""
    a, zdot = np.array(a, dtype=float), np.array(zdot, dtype=float)
    Js, D = (np.ascontiguousarray(m, dtype=float) for m in (Js, D))
    core.damper_filter(
        Js, _winv(weights, Js.shape[1]), np.asarray(qdot_cmd, float), a, 1.0, zdot, c,
        np.asarray(a_lo, float), np.asarray(a_hi, float), np.asarray(v_max, float),
        np.asarray(a_max, float), D, np.asarray(b, float), period,
    )  # fmt: skip
    return a, zdot
