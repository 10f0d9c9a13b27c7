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


@njit(cache=True)
def _joint_stop(g_j, lo_j, hi_j, qdot_j, v_max_j):
    """A joint's separating acceleration along the row ``e_j = max(g_j hi_j, g_j lo_j)``
    (m/s^2) and the separating speed its headroom can still add, ``cap_j`` (m/s)."""
    room = v_max_j - qdot_j if g_j > 0.0 else v_max_j + qdot_j
    return max(g_j * hi_j, g_j * lo_j), abs(g_j) * max(room, 0.0)


@njit(cache=True)
def _next_break(g, lo, hi, qdot, v_max, t_last, j_last):
    """The next joint to reach its speed limit after the one ``j_last`` that did at
    ``t_last`` (ties by index), and its time ``cap_j / e_j``; ``(-1, inf)`` when no
    separating joint is left. A selection, so the stop needs no arrays."""
    best_j, best_t = -1, np.inf
    for j in range(g.shape[0]):
        e_j, cap_j = _joint_stop(g[j], lo[j], hi[j], qdot[j], v_max[j])
        if e_j <= 0.0:
            continue
        t_j = cap_j / e_j
        if t_j < t_last or (t_j == t_last and j <= j_last):
            continue
        if t_j < best_t:
            best_j, best_t = j, t_j
    return best_j, best_t


@njit(cache=True)
def _segment_root(x, t_0, f_0, slope, period_s):
    """The ``c`` with ``c dT + c T(c) / 2 = x`` where ``T(c) = t_0 + (c - f_0) / slope``
    (one linear piece of ``f``): the positive root of
    ``c^2 / (2 slope) + (dT + (t_0 - f_0 / slope) / 2) c - x = 0``."""
    a = 0.5 / slope
    b = period_s + 0.5 * (t_0 - f_0 / slope)
    root = math.sqrt(b * b + 4.0 * a * x)
    return 2.0 * x / (b + root) if b > 0.0 else (root - b) / (2.0 * a)


@njit(cache=True)
def stop_allowance_core(x, g, lo, hi, qdot, v_max, bias, share, obstacle_accel, period_s, tau):
    """The approach speed (m/s) allowed ``x`` (m) from the safety distance by the stop
    that the joints' acceleration band ``[lo, hi]`` and speed limits ``v_max`` (at the
    velocities ``qdot``) can make along ``g`` (m/rad): the module docstring's
    ``c dT + c T(c) / 2 = x``, capped by ``x / tau``; ``x / tau`` for ``x <= 0``.

    In closed form: ``f`` is piecewise linear in ``t`` (a piece ends where a joint
    reaches its speed limit), so ``T`` is piecewise linear in ``c`` and the approach
    ``D(c) = c dT + c T(c) / 2`` piecewise quadratic. One walk over the pieces in time
    order finds the piece where ``D`` passes ``x`` and its root (:func:`_segment_root`),
    and the peak of ``f``. ``T`` is capped by the floor's ``c / DAMPER_MIN_BRAKE_M_S2``,
    so the allowance is the larger of that root (at most the peak less one period's
    change of ``f``: a stop that ends at the peak itself is missed between two periods)
    and the floor's, capped by the capacity now's.
    No arrays: it runs per row in the compiled period."""
    if x <= 0.0:
        return x / tau
    a_now = capacity_core(g, lo, hi, bias, share, obstacle_accel)
    c_now = allowance_core(x, a_now, period_s, tau)
    if a_now <= DAMPER_MIN_BRAKE_M_S2:
        return c_now  # the floor: no stop is promised
    # In one pass: the losses (the bias, the obstacle and the joints that can only
    # close) and the first joint to reach its speed limit (as :func:`_next_break`).
    loss, j, t_first = abs(bias) + obstacle_accel, -1, np.inf
    for k in range(g.shape[0]):
        e_k, cap_k = _joint_stop(g[k], lo[k], hi[k], qdot[k], v_max[k])
        if e_k <= 0.0:
            loss -= share * e_k
        elif cap_k / e_k < t_first:
            j, t_first = k, cap_k / e_k
    # The common case: every joint still below its speed limit (with a period to spare)
    # when the stop at the capacity now ends, so f is linear over the stop and its
    # allowance is the capacity-now one.
    if t_first >= c_now / a_now + (1.0 + 2.0 * loss / a_now) * period_s:
        return c_now
    # f's pieces in time order; ``slope`` starts at a_now (the separating joints' share
    # less the losses).
    slope, t_prev, f_prev = a_now, 0.0, 0.0
    margin = (a_now + 2.0 * loss) * period_s
    root, peak = np.inf, np.inf
    while True:
        if slope <= 0.0:
            peak = f_prev
            break
        if f_prev - margin >= root:
            break  # f is past the root already: its peak cannot cap it
        if root == np.inf:
            if j < 0:
                root = _segment_root(x, t_prev, f_prev, slope, period_s)
            else:
                f_end = f_prev + slope * (t_first - t_prev)
                if f_end * period_s + 0.5 * f_end * t_first > x:
                    root = _segment_root(x, t_prev, f_prev, slope, period_s)
        if j < 0:
            break
        if t_first > t_prev:
            f_prev += slope * (t_first - t_prev)
            t_prev = t_first
        e_j, _ = _joint_stop(g[j], lo[j], hi[j], qdot[j], v_max[j])
        slope -= share * e_j
        j, t_first = _next_break(g, lo, hi, qdot, v_max, t_first, j)
    c_stop = min(root, peak - margin)  # a stop that ends at the peak is missed
    a = DAMPER_MIN_BRAKE_M_S2
    c_floor = math.sqrt((a * period_s) ** 2 + 2.0 * a * x) - a * period_s
    return min(c_now, max(c_stop, c_floor))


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


def safety_distance(obstacle_speed, arm_approach, p, obstacle_approach=0.0) -> float:
    """``min(d_s,max, d_0 + t_s (|v_o| + max(0, arm_approach))) + t_r max(0, n^T v_o)``
    (m; the arm's approach speed along the normal and the obstacle's, m/s).

    ``t_r`` (``damper_response_time_s``) is the arm's response time to a planned
    velocity: its servos reach a new planned velocity that much late, so a link that
    the plan moves out of an approaching obstacle's way at its speed ``n^T v_o`` closes
    about ``t_r n^T v_o`` further. That share stays outside the cap ``d_s,max``: it is
    what the lag takes, whatever the margin for the obstacle's speed. It reads the
    obstacle's speed alone: a share of the arm's own measured speed would make the
    bound on the next velocity a function of this one, with a gain of ``t_r / tau``
    (0.8 at the defaults), and the rows would drive the joints round a limit cycle.
    """
    return safety_core(
        obstacle_speed,
        arm_approach,
        obstacle_approach,
        p.damper_safety_m,
        p.damper_safety_min_m,
        p.damper_safety_time_s,
        p.damper_response_time_s,
    )


@njit(cache=True)
def safety_core(obstacle_speed, arm_approach, obstacle_approach, d_max, d_0, t_s, t_r):
    """:func:`safety_distance` with ``damper_safety_m``, ``damper_safety_min_m``,
    ``damper_safety_time_s`` and ``damper_response_time_s`` as numbers (compiled)."""
    speed = obstacle_speed + max(arm_approach, 0.0)
    return min(d_max, d_0 + t_s * speed) + t_r * max(obstacle_approach, 0.0)


def second_difference(d_minus, d, d_plus, step) -> float:
    """``qdot^T H_d qdot`` from the distances at ``q -+ step qdot`` and ``q`` (m/s^2)."""
    return (d_plus - 2.0 * d + d_minus) / (step * step)
