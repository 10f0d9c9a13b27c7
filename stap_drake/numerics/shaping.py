"""Limit shaping, compiled: the planned acceleration a joint may take and stay in its limits.

:func:`acceleration_band` is one joint's interval (the derivation is in its
docstring), :func:`soft_saturate_one` the smooth map of the law's acceleration
into it, :func:`integration_rate` the rate of ``z`` against it; the period's core
(:mod:`stap_drake.numerics.core`) calls them per joint. :func:`acceleration_bounds` and
:func:`soft_saturate` apply them to arrays (tests, tools).
"""

from __future__ import annotations

import math

import numpy as np

from stap_drake.numerics.jit import njit
from stap_drake.numerics.linalg import _clip

#: Share of ``a_max`` the braking curve plans with. The rest (0.2 %) is room for the
#: minimum band width of :func:`acceleration_band` below the braking value.
BRAKE_FRACTION = 0.998
#: Distance (rad) and speed (rad/s) kept from the limits, so that rounding in
#: ``w / eta_d`` and ``q_d + qdot_d dT`` cannot put a command an ulp past them.
LIMIT_MARGIN = 1e-9


@njit(cache=True)
def _upper_acceleration(d, v, v_max, a_max, tau, period):
    """Upper acceleration bound for one side: distance ``d`` to it, velocity ``v`` towards it.

    ``V(d) = sqrt((B dT)^2 + 2 B d) - B dT`` is the braking speed (``B =
    BRAKE_FRACTION a_max``); below the curve the joint approaches it with the lag
    ``tau`` (never faster than in one step), above it it gets back in one step.
    """
    ad = BRAKE_FRACTION * a_max * period
    v_brake = math.sqrt(ad * ad + 2.0 * BRAKE_FRACTION * a_max * d) - ad
    gap = min(v_max - LIMIT_MARGIN, v_brake) - v
    a = gap / max(tau, period) if gap >= 0.0 else gap / period
    return min(a, a_max)


@njit(cache=True)
def acceleration_band(q, qdot, q_lower, q_upper, v_max, a_max, tau, period_s):
    """One joint's planned-acceleration interval ``(a_lo, a_hi)`` that keeps ``q_d`` inside
    its limits.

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

    The band is widened to at least ``1e-3 a_max`` (:func:`soft_saturate` needs
    ``lo < hi``), on the side away from the limit the joint moves towards;
    ``B < a_max`` leaves room for that inside ``[-a_max, a_max]``.

    Args:
        q, qdot: the joint's planned position ``q_d`` and velocity ``qdot_d`` (rad, rad/s).
        q_lower, q_upper: its position limits (rad).
        v_max, a_max: its velocity and acceleration limits (> 0).
        tau: time constant of the approach to the braking curve (s).
        period_s: the planner period ``dT`` the integration uses (s).

    Returns:
        ``(a_lo, a_hi)`` with ``-a_max <= a_lo < a_hi <= a_max`` (rad/s^2) for every
        state reachable from a safe one.
    """
    d_hi = max(q_upper - q - LIMIT_MARGIN, 0.0)
    d_lo = max(q - q_lower - LIMIT_MARGIN, 0.0)
    hi = max(_upper_acceleration(d_hi, qdot, v_max, a_max, tau, period_s), -a_max)
    lo = min(-_upper_acceleration(d_lo, -qdot, v_max, a_max, tau, period_s), a_max)
    # Keep a strictly positive width, giving way on the side the joint moves away from
    # (inside [-a_max, a_max] always; past the braking curve by more than one step,
    # which no safe start reaches, that may cost the guarantee).
    width = 1e-3 * a_max
    if hi - lo < width:
        if qdot >= 0.0:
            lo = max(hi - width, -a_max)
            hi = lo + width
        else:
            hi = min(lo + width, a_max)
            lo = hi - width
    return lo, hi


@njit(cache=True)
def soft_saturate_one(x, lo, hi):
    """Smooth, monotone S-shaped map of ``x`` into ``(lo, hi)``: returns ``(y, t)``.

    ``y = m + h t``, ``t = tanh((x - m) / h)`` (``m``, ``h`` the band's middle and
    half-width): slope 1 at the centre, ``tanh``-shaped towards the bounds, so the
    planned acceleration is shaped into its limits without steps; ``t`` gives the
    slope ``1 - t^2`` (conditional integration of ``z``). Requires ``lo < hi``. tanh
    rounds to +-1 for a far-out ``x``, and ``m +- h`` can round past a bound by an
    ulp: the result is kept strictly inside.
    """
    mid = 0.5 * (hi + lo)
    half = 0.5 * (hi - lo)
    t = math.tanh((x - mid) / half)
    y = mid + half * t
    return _clip(y, np.nextafter(lo, hi), np.nextafter(hi, lo)), t


@njit(cache=True)
def acceleration_bounds(q, qdot, q_lower, q_upper, v_max, a_max, tau, period_s):
    """:func:`acceleration_band` of every joint (arrays of s): ``(a_lo, a_hi)``."""
    s = q.shape[0]
    a_lo = np.empty(s)
    a_hi = np.empty(s)
    for j in range(s):
        a_lo[j], a_hi[j] = acceleration_band(
            q[j], qdot[j], q_lower[j], q_upper[j], v_max[j], a_max[j], tau, period_s
        )
    return a_lo, a_hi


@njit(cache=True)
def soft_saturate(x, lo, hi):
    """:func:`soft_saturate_one` of every element (arrays): ``y``."""
    y = np.empty(x.shape[0])
    for j in range(x.shape[0]):
        y[j], _ = soft_saturate_one(x[j], lo[j], hi[j])
    return y


@njit(cache=True)
def integration_rate(sw, x, lo, hi, t):
    """The rate of ``z`` with conditional integration against the limit shaping.

    ``z`` integrates the switching term ``sw`` so that ``(k_r / 2) z`` supplies the
    part of ``u`` that the proportional term ``k_a |beta|^1/2 sw`` cannot. Limit
    shaping hands the arm ``a = sigma(x)``, ``x = u / eta_d``, with ``sigma`` the
    soft saturation into ``[lo, hi]`` (:func:`soft_saturate_one`, whose ``t`` is
    passed here), of slope ``sigma'(x) = 1 - t^2``. While a joint is held at a speed
    or position limit, ``sigma' ~ 0``: ``z`` keeps integrating a demand that never
    reaches the arm (windup) and, once the limit is left, has to be unwound at
    ``|zdot| = |tanh(rho beta)|``, which is small exactly when ``beta`` is small;
    meanwhile the wound-up ``z`` opposes the task and the error stalls (measured on
    iiwa14: ``z`` at 0.65 after 0.7 s at the speed limit, then 0.075/s of unwinding
    and the error held near 80 mm for 10 s).

    Conditional integration (Astrom & Hagglund), made smooth: ``zdot = sw sigma'(x)``
    if ``sw (x - m) > 0`` (pushing further out of the band's middle ``m``), else
    ``sw``. Unwinding is never slowed, ``|zdot| <= 1`` as before, and away from the
    band's edges (``sigma' ~ 1``) the law is unchanged.
    """
    mid = 0.5 * (hi + lo)
    if sw * (x - mid) > 0.0:
        return sw * (1.0 - t * t)
    return sw
