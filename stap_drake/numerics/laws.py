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
ALL_LAWS = LAWS + ("drake_diffik", "drake_diks")


def dls_inverse(J: np.ndarray, lambda_sq: float, weights=None) -> np.ndarray:
    """Damped-least-squares (optionally weighted) inverse of ``J`` (eq. 2).

    ``J* = W^-1 J^T (J W^-1 J^T + lambda^2 I)^-1``; with ``weights=None``
    (``W = I``) this is the paper's ``J^T (J J^T + lambda^2 I)^-1``.

    Args:
        J: N x s Jacobian.
        lambda_sq: damping ``lambda^2`` >= 0 (task units squared): one number
            (the paper's ``lambda^2 I``), or one per task row (``diag(lambda_i^2)``,
            as :func:`variable_damping` gives).
        weights: length-s positive joint weights (diagonal of ``W``), or None.

    Returns:
        The s x N inverse.

    With ``W != I`` the paper's Proposition (``J* alpha`` orthogonal to
    ``(I - J* J) v``) holds in the ``W`` inner product ``<a, b>_W = a^T W b``
    (exactly at ``lambda = 0``), not in the Euclidean one.
    """
    J = np.asarray(J, dtype=float)
    JWinv_T = J.T if weights is None else J.T / np.asarray(weights, dtype=float)[:, None]
    A = J @ JWinv_T
    A.flat[:: A.shape[0] + 1] += lambda_sq
    # A is N x N (N <= 6), symmetric positive definite and well conditioned for
    # lambda > 0: its explicit inverse is accurate, and numpy's per-call overhead
    # (not arithmetic) makes np.linalg.inv about twice as fast as np.linalg.solve here.
    return JWinv_T @ np.linalg.inv(A)


def variable_damping(
    J, weights, row_scale, lambda_max_sq: float, sigma_threshold: float
) -> np.ndarray:
    """Per-row damping that does not depend on the length unit, and vanishes away from
    singularities (Nakamura & Hanafusa 1986; Chiaverini 1997).

    The rows of ``J`` are first made unit-free, ``J_n = diag(1 / r) J``: a
    position row divided by a characteristic length of the arm (its reach, in
    the task's length unit), an attitude row by 1. With ``sigma`` the smallest
    singular value of ``J_n W^-1/2``, the unit-free damping is
    ``lambda_n^2 = lambda_max^2 (1 - (sigma / sigma_threshold)^2)`` below the
    threshold and 0 above it. Damping ``J_n`` by ``lambda_n^2 I`` is damping
    ``J`` by ``diag(lambda_n^2 r_i^2)``, which this returns: changing the length
    unit scales ``r`` with ``J``'s position rows, so ``J* alpha`` is unchanged.

    Args:
        J: N x s Jacobian in task units.
        weights: length-s joint weights (diagonal of ``W``), or None.
        row_scale: length-N ``r`` (task units per unit-free unit).
        lambda_max_sq: largest unit-free damping (at a singularity).
        sigma_threshold: unit-free singular value below which damping starts.

    Returns:
        Length-N ``lambda_i^2`` for :func:`dls_inverse`.
    """
    r = np.asarray(row_scale, dtype=float)
    Jn = np.asarray(J, dtype=float) / r[:, None]
    JnW = Jn.T if weights is None else Jn.T / np.asarray(weights, dtype=float)[:, None]
    sigma_sq = max(float(np.linalg.eigvalsh(Jn @ JnW)[0]), 0.0)
    ratio = sigma_sq / sigma_threshold**2
    lam = lambda_max_sq * (1.0 - ratio) if ratio < 1.0 else 0.0
    return lam * r * r


def joint_limit_weights(q, q_lower, q_upper, qdot=None) -> np.ndarray:
    """Joint-limit weights ``w_i = 1 + |dH/dq_i|`` (Chan & Dubey, 1995).

    ``H = sum_i (q_max - q_min)^2 / (4 (q_max - q_i)(q_i - q_min))`` grows
    without bound at a limit, so a joint near its limit gets a large weight
    and moves little. In the middle of the range ``w_i = 1``.

    With ``qdot`` given, the weight relaxes to 1 for a joint moving away from
    its nearer limit (``dH/dq_i qdot_i < 0``, i.e. ``|dH/dq_i|`` decreasing), as
    Chan & Dubey do, so that leaving a limit is not slowed down.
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
    penalty = np.minimum(np.abs(grad), 1e6)
    if qdot is not None:
        penalty = np.where(grad * np.asarray(qdot, dtype=float) < 0.0, 0.0, penalty)
    return 1.0 + penalty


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


#: Share of ``a_max`` the braking curve plans with. The rest (0.2 %) is room for the
#: minimum band width of :func:`acceleration_bounds` below the braking value.
BRAKE_FRACTION = 0.998
#: Distance (rad) and speed (rad/s) kept from the limits, so that rounding in
#: ``w / eta_d`` and ``q_d + qdot_d dT`` cannot put a command an ulp past them.
LIMIT_MARGIN = 1e-9


def _braking_speed(d, a_brake, period_s):
    """Largest speed ``v`` with ``v dT + v^2 / (2 a_brake) <= d`` (``d >= 0``)."""
    ad = a_brake * period_s
    return np.sqrt(ad * ad + 2.0 * a_brake * d) - ad


def _upper_acceleration(d, v, v_max, a_max, tau, period_s):
    """Upper acceleration bound for one side: distance ``d`` to it, velocity ``v`` towards it."""
    v_hi = np.minimum(v_max - LIMIT_MARGIN, _braking_speed(d, BRAKE_FRACTION * a_max, period_s))
    gap = v_hi - v
    # Below the curve: approach it with the lag tau (never faster than in one step);
    # above it (the curve moved down by up to a_brake dT in the last step): back in one step.
    lag = np.maximum(tau, period_s)
    return np.minimum(np.where(gap >= 0.0, gap / lag, gap / period_s), a_max)


def acceleration_bounds(
    q, qdot, q_lower, q_upper, v_max, a_max, tau: float, period_s: float = 0.001
):
    """Per-joint planned-acceleration interval that keeps ``q_d`` inside its limits.

    The planner integrates a discrete double integrator with period ``dT``
    (``period_s``): at step k the update event sets ``qdot_d = v_k = w_k / eta_d``
    and ``q_d = p_k = p_{k-1} + v_k dT``; then explicit Euler gives
    ``v_{k+1} = v_k + a_k dT`` with ``a_k`` the shaped acceleration, evaluated at
    ``(p_k, v_k)``, i.e. at this function's ``(q, qdot)``. Hence
    ``p_{k+1} = p_k + v_{k+1} dT``.

    Derivation (upper limit ``q_hi``; the lower one is its mirror image). Let
    ``B = BRAKE_FRACTION a_max`` and call ``(p, v)`` *safe* if
    ``p + max(v, 0)^2 / (2 B) <= q_hi``.

    1. *The next state is safe iff* ``v_{k+1} <= V(d)``, ``d = q_hi - p_k``,
       ``V(d) = sqrt((B dT)^2 + 2 B d) - B dT`` (the root of
       ``v dT + v^2/(2B) = d``). So ``a_k <= (V(d) - v_k) / dT`` keeps it safe,
       and a safe ``p`` is inside the limit.
    2. *Full braking keeps a safe state safe*: if ``v_k >= B dT``, ``a_k = -B``
       gives ``p_k + v_k^2/(2B) - B dT^2/2 <= q_hi``; if ``v_k < B dT`` the
       velocity becomes negative and ``p`` does not grow. So for a safe state
       ``(V(d) - v_k) / dT >= -B``: the bound never asks for more than ``B``.
    3. *The lag* ``tau``: below the curve (``v_k <= V``) the bound is
       ``(V - v_k) / max(tau, dT)``, no more than the one-step bound of 1, so
       the joint approaches the curve smoothly; above it (the curve has
       dropped by at most ``B dT`` since the last step) the bound is the
       one-step ``(V - v_k) / dT``, at least ``-B`` by 2. The old continuous
       lag ``(sqrt(2 a_max d) - v) / tau`` stayed above the curve, where
       following it needs ``a_max v / v_hi > a_max``: it overshot.
    4. The velocity limit gets the same rule with ``V = v_max``, so
       ``|v_{k+1}| <= v_max``.

    By induction from a safe start (the planner seeds ``q_d`` inside the limits
    at rest), every planned ``q_d`` stays inside ``[q_lower, q_upper]`` and
    ``|qdot_d| <= v_max``, so the planner's last-resort clip never acts and
    ``qdot_d`` is exactly the change of ``q_d`` over ``dT``. This holds for
    ``qdot_d = w / eta_d`` (the robust form); with the S-function on the
    output the velocity is not the integral of the bounded acceleration. The
    limits are planned ``LIMIT_MARGIN`` inside, against rounding.

    The band is widened to at least ``1e-3 a_max`` (``soft_saturate`` needs
    ``lo < hi``), on the side away from the limit the joint moves towards;
    ``B < a_max`` leaves room for that inside ``[-a_max, a_max]``.

    Args:
        q, qdot: the planned position ``q_d`` and velocity ``qdot_d`` (rad, rad/s).
        q_lower, q_upper: position limits (rad).
        v_max, a_max: velocity and acceleration limits (> 0).
        tau: time constant of the approach to the braking curve (s).
        period_s: the planner period ``dT`` the integration uses (s).

    Returns:
        ``(a_lo, a_hi)`` arrays with ``-a_max <= a_lo < a_hi <= a_max`` (rad/s^2)
        for every state reachable from a safe one.
    """
    q = np.asarray(q, dtype=float)
    qdot = np.asarray(qdot, dtype=float)
    d_hi = np.maximum(q_upper - q - LIMIT_MARGIN, 0.0)
    d_lo = np.maximum(q - q_lower - LIMIT_MARGIN, 0.0)
    a_hi = _upper_acceleration(d_hi, qdot, v_max, a_max, tau, period_s)
    a_lo = -_upper_acceleration(d_lo, -qdot, v_max, a_max, tau, period_s)
    a_hi = np.maximum(a_hi, -a_max)
    a_lo = np.minimum(a_lo, a_max)
    # Keep a strictly positive width, giving way on the side the joint moves away from.
    width = 1e-3 * a_max
    narrow = a_hi - a_lo < width
    up = qdot >= 0.0
    # (Inside [-a_max, a_max] always; past the braking curve by more than one step,
    # which no safe start reaches, that may cost the guarantee.)
    lo_up = np.maximum(a_hi - width, -a_max)
    hi_down = np.minimum(a_lo + width, a_max)
    a_lo, a_hi = (
        np.where(narrow, np.where(up, lo_up, hi_down - width), a_lo),
        np.where(narrow, np.where(up, lo_up + width, hi_down), a_hi),
    )
    return a_lo, a_hi


def avoidance_gain(d: float, d_m: float) -> float:
    """Paper's avoidance gain ``k_o = (d_m / d)^2 - 1`` inside ``d_m`` (eq. 3).

    In this package ``d`` is the surface-to-surface distance between the obstacle
    and the arm's collision geometry, not the paper's distance to the obstacle's
    centre, so ``d_m`` here is the paper's ``d_m`` less the obstacle's radius.
    """
    if d >= d_m:
        return 0.0
    return (d_m / max(d, 1e-9)) ** 2 - 1.0
