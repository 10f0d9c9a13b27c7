"""The maths of the method, as plain functions on numpy arrays.

Equation numbers refer to the paper (``shared/paper/stap_paper.txt``).
Every function here is pure: the planner LeafSystem composes them, the tests
check them one by one.
"""

from __future__ import annotations

import numpy as np

LAWS = ("sta_tanh", "sta_sign", "fixed_proportion")
#: Every law a scenario may name: ``LAWS`` (inside StapPlanner) and the baselines that
#: replace the planner (``stap_drake.baselines.BASELINE_LAWS``).
ALL_LAWS = LAWS + ("drake_diffik",)


def dls_inverse(J: np.ndarray, lambda_sq: float, weights=None) -> np.ndarray:
    """Damped-least-squares (optionally weighted) inverse of ``J`` (eq. 2).

    ``J* = W^-1 J^T (J W^-1 J^T + lambda^2 I)^-1``; with ``weights=None``
    (``W = I``) this is the paper's ``J^T (J J^T + lambda^2 I)^-1``.

    Args:
        J: N x s Jacobian.
        lambda_sq: damping ``lambda^2`` >= 0 (task units squared).
        weights: length-s positive joint weights (diagonal of ``W``), or None.

    Returns:
        The s x N inverse.
    """
    J = np.asarray(J, dtype=float)
    JWinv_T = J.T if weights is None else J.T / np.asarray(weights, dtype=float)[:, None]
    A = J @ JWinv_T
    A.flat[:: A.shape[0] + 1] += lambda_sq
    # A is N x N (N <= 6), symmetric positive definite and well conditioned for
    # lambda > 0: its explicit inverse is accurate, and numpy's per-call overhead
    # (not arithmetic) makes np.linalg.inv about twice as fast as np.linalg.solve here.
    return JWinv_T @ np.linalg.inv(A)


def joint_limit_weights(q, q_lower, q_upper) -> np.ndarray:
    """Joint-limit weights ``w_i = 1 + |dH/dq_i|`` (Chan & Dubey, 1995).

    ``H = sum_i (q_max - q_min)^2 / (4 (q_max - q_i)(q_i - q_min))`` grows
    without bound at a limit, so a joint near its limit gets a large weight
    and moves little. In the middle of the range ``w_i = 1``.
    """
    q = np.asarray(q, dtype=float)
    lo = np.asarray(q_lower, dtype=float)
    hi = np.asarray(q_upper, dtype=float)
    span = hi - lo
    # Keep the distances strictly positive so that a measured value on (or
    # slightly past) a limit gives a large finite weight, never inf/NaN.
    d_hi = np.maximum(hi - q, 1e-6 * span)
    d_lo = np.maximum(q - lo, 1e-6 * span)
    grad = span**2 * (d_lo - d_hi) / (4.0 * d_hi**2 * d_lo**2)
    return 1.0 + np.minimum(np.abs(grad), 1e6)


def s_function(norm_alpha: float, norm_v: float, eta_d: float, epsilon: float) -> float:
    """Error-based S-function ``varrho`` (eq. 13).

    ``varrho = (|alpha| + |v|) / (eta_d (|alpha| + |v| + epsilon))``; it rises
    from 0 at zero error to ``1 / eta_d`` for errors much larger than
    ``epsilon``.
    """
    s = norm_alpha + norm_v
    return s / (eta_d * (s + epsilon))


def switching(beta: np.ndarray, law: str, rho: float) -> np.ndarray:
    """The switching term: ``tanh(rho beta)`` (eq. 11) or ``sgn(beta)`` (eq. 10)."""
    if law == "sta_tanh":
        return np.tanh(rho * beta)
    if law == "sta_sign":
        return np.sign(beta)
    raise ValueError(f"law {law!r} has no switching term")


def super_twisting(beta: np.ndarray, z: np.ndarray, k_a: float, k_r: float, sw: np.ndarray):
    """Super-twisting control input ``u = k_a |beta|^1/2 sw + (k_r / 2) z`` (eqs. 10-11).

    Args:
        beta: system error.
        z: integral of the switching term.
        k_a, k_r: gains.
        sw: the switching term for ``beta`` (see :func:`switching`).
    """
    return k_a * np.sqrt(np.abs(beta)) * sw + 0.5 * k_r * z


def _clip(x, lo, hi):
    """``np.clip`` by its definition, without its Python-level dispatch (about 1 us a call)."""
    return np.minimum(np.maximum(x, lo), hi)


def soft_saturate(x, lo, hi):
    """Smooth, monotone S-shaped map of ``x`` into ``(lo, hi)``.

    Identity-like slope 1 at the centre of the interval, ``tanh``-shaped
    towards the bounds; used to shape planned accelerations into their limits
    without steps. Requires ``lo < hi`` element-wise.
    """
    mid = 0.5 * (hi + lo)
    half = 0.5 * (hi - lo)
    y = mid + half * np.tanh((x - mid) / half)
    # tanh rounds to +-1 for far-out x and mid +- half can round past a bound by
    # an ulp: keep the result strictly inside, as documented.
    return _clip(y, np.nextafter(lo, hi), np.nextafter(hi, lo))


def acceleration_bounds(q, qdot, q_lower, q_upper, v_max, a_max, tau: float):
    """Per-joint planned-acceleration interval that keeps every limit reachable.

    The velocity is steered towards the nearest of: the velocity limit, and
    the largest speed from which the joint can still brake before its position
    limit at ``a_max`` (``sqrt(2 a_max d)``). ``tau`` is the time constant of
    that steering. The interval always contains a braking acceleration, so it
    is never empty.

    Returns:
        ``(a_lo, a_hi)`` arrays with ``-a_max <= a_lo < a_hi <= a_max``.
    """
    q = np.asarray(q, dtype=float)
    qdot = np.asarray(qdot, dtype=float)
    d_hi = np.maximum(q_upper - q, 0.0)
    d_lo = np.maximum(q - q_lower, 0.0)
    v_hi = np.minimum(v_max, np.sqrt(2.0 * a_max * d_hi))
    v_lo = -np.minimum(v_max, np.sqrt(2.0 * a_max * d_lo))
    a_hi = _clip((v_hi - qdot) / tau, -a_max, a_max)
    a_lo = _clip((v_lo - qdot) / tau, -a_max, a_max)
    # Keep a strictly positive width: a tiny band around the braking value.
    width = np.maximum(a_hi - a_lo, 1e-3 * a_max)
    # Keep the widened band inside [-a_max, a_max] (both ends clip to the same
    # bound when the joint is far over speed); it still contains [a_lo, a_hi].
    centre = _clip(0.5 * (a_hi + a_lo), -a_max + 0.5 * width, a_max - 0.5 * width)
    return centre - 0.5 * width, centre + 0.5 * width


def avoidance_gain(d: float, d_m: float) -> float:
    """Paper's avoidance gain ``k_o = (d_m / d)^2 - 1`` inside ``d_m`` (eq. 3)."""
    if d >= d_m:
        return 0.0
    return (d_m / max(d, 1e-9)) ** 2 - 1.0
