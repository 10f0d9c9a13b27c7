"""The braking barrier of the damper rows, tied to what the arm can do now.

A damper row ``g qdot >= n^T v_o - c(d)`` (``g = n^T J``, m/rad) lets a pair close at
``c(d)``. That is safe only if the arm can stop the approach in the distance left,
``x = d - d_s``. Per pair the normal deceleration the arm can supply now is

    a_bar = share * sum_j max(g_j a_hi,j, g_j a_lo,j) - |qdot^T (d^2 d / dq^2) qdot| - a_o

- ``[a_lo, a_hi]``: each joint's planned-acceleration band at the measured state (the
  limit-shaping band, :func:`stap_drake.numerics.shaping.acceleration_band`: the
  acceleration limits, less what the position and speed limits take away), mapped
  through ``g``: the largest separating acceleration ``g qddot`` in that box; ``share``
  (``damper_capacity_share``) is the part of it one row may plan with (the task and the
  other rows need the rest);
- the bias: the part of ``d''`` that the joint accelerations do not set,
  ``qdot^T H_d qdot`` (``n^T Jdot qdot`` plus the normal's turn), by a central
  difference of the pair's distance along ``qdot``;
- ``a_o = damper_obstacle_accel_m_s2``: a bound on the obstacle's acceleration.

The allowance is the exact braking speed of a discrete stop with a one-period delay
``dT``: the speed ``c`` with ``c dT + c^2 / (2 a_bar) = x``,

    c(x) = sqrt((a_bar dT)^2 + 2 a_bar x) - a_bar dT,

with ``a_bar`` held over the whole stop (:func:`stop_allowance_core`): a joint adds
separating speed at ``g_j a_j`` only until it reaches its speed limit, so over a stop
from the closing speed ``c`` the arm adds ``f(t) = share * sum_j min(g_j a_j t, |g_j|
room_j) - (|bias| + a_o) t`` by the time ``t`` (``room_j`` the joint's speed headroom in
the separating direction), and the stop takes ``T(c)``, the first ``t`` with ``f(t) =
c``. ``f`` is concave, so the approach during the stop is at most ``c T / 2``: the
barrier plans with ``a_bar(c) = c / T(c)``, at most the capacity now, and the allowance
solves ``c dT + c T(c) / 2 = x``. Where ``f`` peaks (the losses outgrow the joints that
are still below their limits) a closing speed above the peak, less one period's change
of ``f``, cannot be stopped: that pair plans with the floor below. Without the speed
limits, the capacity now promised a stop that they then cut short: on fast crossings
the arm ran from the obstacle with a joint at its limit until the obstacle caught it.

the discrete form of the barrier ``h = x - cdot^2 / (2 a_bar) >= 0`` (the planner's
position-limit argument, :func:`~stap_drake.numerics.shaping.acceleration_band`), capped
by ``x / tau`` (linear near ``d_s``) and ``x / tau`` inside it (move away). Where
``a_bar`` is at most ``DAMPER_MIN_BRAKE_M_S2`` the pair cannot brake and gets that.

The safety distance grows with the closing speed on both sides (ISO/TS 15066
speed-and-separation monitoring: the obstacle's travel and the arm's during the
reaction time ``t_s``, on top of ``d_0``):

    d_s = min(d_s,max, d_0 + t_s (|v_o| + max(0, -g qdot))),

continuous in the arm's and the obstacle's velocity.
"""

import math

import numpy as np

from stap_drake.numerics.jit import njit
from stap_drake.numerics.shaping import acceleration_band

#: The smallest braking capacity a pair plans with, m/s^2 (a pair the arm cannot brake
#: gets the linear profile ``x / tau`` of this).
DAMPER_MIN_BRAKE_M_S2 = 0.05
#: The step of the central difference of a pair's distance along ``qdot``, s.
BIAS_STEP_S = 1e-3


def joint_band(q, qdot, limits, p):
    """Each joint's planned-acceleration band ``(a_lo, a_hi)`` at the measured state,
    and its speed limits ``v_max`` (for the stop's speed headroom).

    Args:
        q, qdot: measured joint positions and velocities.
        limits: ``(q_lo, q_hi, v_max, a_max)`` the planner respects (limit fraction in).
        p: the planner parameters (``limit_shaping_tau_s``, ``period_s``).
    """
    q_lo, q_hi, v_max, a_max = limits
    lo, hi = np.empty(len(q)), np.empty(len(q))
    for j in range(len(q)):
        lo[j], hi[j] = acceleration_band(
            q[j], qdot[j], q_lo[j], q_hi[j], v_max[j], a_max[j], p.limit_shaping_tau_s, p.period_s
        )
    return lo, hi, np.ascontiguousarray(v_max, dtype=float)


def capacity(g, band, bias, p, obstacle_accel) -> float:
    """``a_bar`` of a row ``g`` (m/rad): the module docstring's capacity, m/s^2, with
    ``obstacle_accel`` the bound ``a_o`` (0 for a pair of the arm's own links)."""
    lo, hi = band[0], band[1]
    g = np.ascontiguousarray(g, dtype=float)
    return capacity_core(g, lo, hi, float(bias), p.damper_capacity_share, obstacle_accel)


@njit(cache=True)
def capacity_core(g, lo, hi, bias, share, obstacle_accel):
    """:func:`capacity` on arrays and numbers (compiled; ``share`` is
    ``damper_capacity_share``)."""
    reach = 0.0
    for j in range(g.shape[0]):
        reach += max(g[j] * hi[j], g[j] * lo[j])
    return share * reach - abs(bias) - obstacle_accel


#: Bisection steps of :func:`stop_allowance_core` (the allowance to 1e-9 of its bound).
STOP_BISECTIONS = 32


@njit(cache=True)
def _stop_peak(e, t_break, order, share, loss, period_s):
    """The largest closing speed the arm can stop, less one period's change of ``f``
    (the module docstring's ``f``; its peak, inf where it rises for ever): a stop that
    ends at the peak itself is missed between two periods."""
    slope = -loss
    for j in range(e.shape[0]):
        slope += share * e[j]
    margin = (slope + 2.0 * loss) * period_s
    t_prev, f_prev = 0.0, 0.0
    for j in order:
        if slope <= 0.0:
            return f_prev - margin
        t_b = t_break[j]
        if t_b > t_prev:
            f_prev += slope * (t_b - t_prev)
            t_prev = t_b
        slope -= share * e[j]
    if slope <= 0.0:
        return f_prev - margin
    return np.inf


@njit(cache=True)
def _stop_time(c, e, cap, t_break, order, share, loss, c_top):
    """``T(c)``: the first ``t`` with ``share * sum_j min(e_j t, cap_j) - loss t = c``
    (``t_break[j] = cap_j / e_j``, ``order`` sorting it), inf above ``c_top``
    (:func:`_stop_peak`); 0 for ``c <= 0``."""
    if c <= 0.0:
        return 0.0
    if c > c_top:
        return np.inf
    slope = -loss
    for j in range(e.shape[0]):
        slope += share * e[j]
    t_prev, f_prev = 0.0, 0.0
    for j in order:
        t_b = t_break[j]
        if t_b > t_prev:
            if slope > 0.0 and f_prev + slope * (t_b - t_prev) >= c:
                return t_prev + (c - f_prev) / slope
            f_prev += slope * (t_b - t_prev)
            t_prev = t_b
        slope -= share * e[j]
    if slope > 0.0:
        return t_prev + (c - f_prev) / slope
    return np.inf


@njit(cache=True)
def _stop_distance(c, e, cap, t_break, order, share, loss, c_top, period_s):
    """``c dT + c T(c) / 2``: the approach over the delayed stop from ``c`` (m), ``T``
    no longer than a stop at ``DAMPER_MIN_BRAKE_M_S2``."""
    t = min(_stop_time(c, e, cap, t_break, order, share, loss, c_top), c / DAMPER_MIN_BRAKE_M_S2)
    return c * period_s + 0.5 * c * t


@njit(cache=True)
def stop_allowance_core(x, g, lo, hi, qdot, v_max, bias, share, obstacle_accel, period_s, tau):
    """The approach speed (m/s) allowed ``x`` (m) from the safety distance by the stop
    that the joints' acceleration band ``[lo, hi]`` and speed limits ``v_max`` (at the
    velocities ``qdot``) can make along ``g`` (m/rad): the module docstring's
    ``c dT + c T(c) / 2 = x``, capped by ``x / tau``; ``x / tau`` for ``x <= 0``."""
    if x <= 0.0:
        return x / tau
    s = g.shape[0]
    # The common case without arrays: every joint still below its speed limit (with a
    # period to spare) when the stop at the capacity now ends, so f is linear over the
    # stop and its allowance is the capacity-now one.
    a_now = capacity_core(g, lo, hi, bias, share, obstacle_accel)
    c_now = allowance_core(x, a_now, period_s, tau)
    if a_now <= DAMPER_MIN_BRAKE_M_S2:
        return c_now  # the floor: no stop is promised
    # The first joint to reach its speed limit, and the losses with the joints that can
    # only close (as the breakpoints below count them).
    t_first, loss = np.inf, abs(bias) + obstacle_accel
    for j in range(s):
        e_j = max(g[j] * hi[j], g[j] * lo[j])
        if e_j > 0.0:
            room = v_max[j] - qdot[j] if g[j] > 0.0 else v_max[j] + qdot[j]
            t_first = min(t_first, abs(g[j]) * max(room, 0.0) / e_j)
        else:
            loss -= share * e_j
    if t_first >= c_now / a_now + (1.0 + 2.0 * loss / a_now) * period_s:
        return c_now
    e, cap, t_break = np.empty(s), np.empty(s), np.empty(s)
    for j in range(s):
        e[j] = max(g[j] * hi[j], g[j] * lo[j])
        room = v_max[j] - qdot[j] if g[j] > 0.0 else v_max[j] + qdot[j]
        cap[j] = abs(g[j]) * max(room, 0.0)
        if e[j] <= 0.0:  # a joint that can only close: in ``loss``, never capped
            e[j], cap[j], t_break[j] = 0.0, 0.0, 0.0
        else:
            t_break[j] = cap[j] / e[j]
    order = np.argsort(t_break)
    c_top = _stop_peak(e, t_break, order, share, loss, period_s)
    c_hi = c_now  # the capacity now bounds the stop's: f(t) <= a_now t
    if _stop_distance(c_hi, e, cap, t_break, order, share, loss, c_top, period_s) <= x:
        return c_hi
    c_lo = 0.0
    for _ in range(STOP_BISECTIONS):
        mid = 0.5 * (c_lo + c_hi)
        if _stop_distance(mid, e, cap, t_break, order, share, loss, c_top, period_s) <= x:
            c_lo = mid
        else:
            c_hi = mid
    return c_lo


def stop_allowance(x, g, band, qdot, bias, p, obstacle_accel, tau) -> float:
    """:func:`stop_allowance_core` with the band ``(lo, hi, v_max)`` of :func:`joint_band`
    and the planner parameters ``p`` (m/s)."""
    lo, hi, v_max = band
    return stop_allowance_core(
        float(x), np.ascontiguousarray(g, dtype=float), lo, hi,
        np.ascontiguousarray(qdot, dtype=float), v_max, float(bias),
        p.damper_capacity_share, obstacle_accel, p.period_s, tau,
    )  # fmt: skip


def braking_allowance(x, a_bar, p, tau) -> float:
    """The approach speed (m/s) allowed ``x`` (m) from the safety distance with the
    capacity ``a_bar`` (m/s^2): ``min(c(x), x / tau)``, ``x / tau`` for ``x <= 0``."""
    return allowance_core(x, a_bar, p.period_s, tau)


@njit(cache=True)
def allowance_core(x, a_bar, period_s, tau):
    """:func:`braking_allowance` with the period ``dT`` (s) as a number (compiled)."""
    if x <= 0.0:
        return x / tau
    a = max(a_bar, DAMPER_MIN_BRAKE_M_S2)
    return min(math.sqrt((a * period_s) ** 2 + 2.0 * a * x) - a * period_s, x / tau)


def safety_distance(obstacle_speed, arm_approach, p) -> float:
    """``min(d_s,max, d_0 + t_s (|v_o| + max(0, arm_approach)))`` (m; the arm's
    approach speed along the normal, m/s)."""
    return safety_core(
        obstacle_speed,
        arm_approach,
        p.damper_safety_m,
        p.damper_safety_min_m,
        p.damper_safety_time_s,
    )


@njit(cache=True)
def safety_core(obstacle_speed, arm_approach, d_max, d_0, t_s):
    """:func:`safety_distance` with ``damper_safety_m``, ``damper_safety_min_m`` and
    ``damper_safety_time_s`` as numbers (compiled)."""
    speed = obstacle_speed + max(arm_approach, 0.0)
    return min(d_max, d_0 + t_s * speed)


def second_difference(d_minus, d, d_plus, step) -> float:
    """``qdot^T H_d qdot`` from the distances at ``q -+ step qdot`` and ``q`` (m/s^2)."""
    return (d_plus - 2.0 * d + d_minus) / (step * step)
