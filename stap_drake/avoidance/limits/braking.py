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
    """Each joint's planned-acceleration band ``(a_lo, a_hi)`` at the measured state.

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
    return lo, hi


def capacity(g, band, bias, p, obstacle_accel) -> float:
    """``a_bar`` of a row ``g`` (m/rad): the module docstring's capacity, m/s^2, with
    ``obstacle_accel`` the bound ``a_o`` (0 for a pair of the arm's own links)."""
    lo, hi = band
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
