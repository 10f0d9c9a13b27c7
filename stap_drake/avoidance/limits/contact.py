"""The contact dampers: a velocity damper per close point.

A damper (Faverjon & Tournassoud) is the row ``G = n^T J_o`` and the bound
``h = n^T xdot_obs - allowance(d)`` of ``G qdot >= h``: the separation rate
``d' = n^T (J_o qdot - xdot_obs)`` of the point ``d`` from the obstacle is at least
``-allowance(d)``, negative inside the safety distance (the point must move away).
"""

import math

import numpy as np

from stap_drake.avoidance.limits import braking
from stap_drake.numerics.jit import njit

#: Braking damper profile: inside this time (s) at the allowed speed from ``damper_safety_m``
#: the allowance is linear in the distance (the braking curve's slope is unbounded there).
DAMPER_BRAKE_TAU_S = 0.05
#: Priority by danger (:func:`danger_weight`): the horizon (s), the largest weight, and
#: the least distance to the safety distance a time to reach it is taken from (m).
DANGER_HORIZON_S = 0.5
DANGER_MAX_WEIGHT = 100.0
DANGER_MIN_GAP_M = 1e-3


@njit(cache=True)
def danger_weight(d, d_s, closing):
    """A pair row's weight in ``[1, DANGER_MAX_WEIGHT]`` from its distance ``d`` (m), its
    safety distance ``d_s`` (m) and its closing speed (m/s, positive approaching):

        ``min(W, 1 + H max(closing, 0) / max(d - d_s, x_min))``,

    ``H / t`` for the time ``t = (d - d_s) / closing`` the pair takes to reach ``d_s``
    (``H = DANGER_HORIZON_S``, ``W = DANGER_MAX_WEIGHT``, ``x_min = DANGER_MIN_GAP_M``),
    plus 1; 1 for a pair that does not close. Continuous in all three, so that the QP's
    answer is continuous where the weights rank rows against each other. Scaling a row
    ``G qdot >= h`` by ``w > 0`` leaves its feasible set as it was and weighs its slack
    ``w^2`` times: where not every row can hold, the sooner contact is honoured first.
    """
    c = max(closing, 0.0)
    return min(DANGER_MAX_WEIGHT, 1.0 + DANGER_HORIZON_S * c / max(d - d_s, DANGER_MIN_GAP_M))


def contact_safety(speed, p) -> float:
    """A contact damper's safety distance (m) against an obstacle moving at ``speed``
    (m/s): ``min(damper_safety_m, damper_safety_min_m + damper_safety_time_s * speed)``.

    The margin is the distance the obstacle covers in ``tau = damper_safety_time_s``
    (the arm's reaction: its joints get to the damper's speed under their acceleration
    limits, and the dampers act on the planned velocity a period late), on top of
    ``d_0``, and never above ``damper_safety_m`` (the fixed margin it bounds). A slow
    obstacle is held closer, so the postures it traps (fig11: an obstacle in the crook
    of two links, held at ``d_s`` from both) are narrower.
    """
    return braking.safety_core(
        speed, 0.0, 0.0, p.damper_safety_m, p.damper_safety_min_m, p.damper_safety_time_s, 0.0
    )


def damper_allowance(d, p, d_s=None) -> float:
    """The approach speed (m/s) a damper allows at the distance ``d`` (m): the bound is
    ``d' >= -damper_allowance(d)``; negative inside the safety distance ``d_s``
    (``damper_safety_m`` if not given; move away).

    The braking allowance: ``min(sqrt(2 a_b x), x / tau)`` with ``x = d - d_s``,
    ``a_b = damper_brake_m_s2``, ``tau = DAMPER_BRAKE_TAU_S`` (``x / tau`` for ``x < 0``):
    the speed from which a constant deceleration ``a_b`` stops the approach at ``d_s``.
    An obstacle passing at a safe distance is not pushed against while it is still far
    (a linear profile, Faverjon and Tournassoud's, makes every link within ``d_i`` run
    ahead of an obstacle); near contact the demand is what the arm's acceleration can meet.
    """
    x = d - (p.damper_safety_m if d_s is None else d_s)
    return constant_allowance(x, p.damper_brake_m_s2)


@njit(cache=True)
def constant_allowance(x, a_b):
    """:func:`damper_allowance` at ``x = d - d_s`` (m) with ``a_b`` (m/s^2) as a number."""
    if x <= 0.0:
        return x / DAMPER_BRAKE_TAU_S
    return min(math.sqrt(2.0 * a_b * x), x / DAMPER_BRAKE_TAU_S)


#: The entries of the bound parameters (:func:`bound_parameters`, :func:`row_bound`).
(
    BP_SAFETY,
    BP_SAFETY_MIN,
    BP_SAFETY_TIME,
    BP_BRAKE,
    BP_CAPACITY,
    BP_SHARE,
    BP_OBSTACLE_ACCEL,
    BP_PERIOD,
    BP_INFLUENCE,
    BP_UNIT,
    BP_RESPONSE,
    BP_SIZE,
) = range(12)


def bound_parameters(p, unit) -> np.ndarray:
    """The planner parameters :func:`row_bound` reads, as numbers (``unit``: the task's
    length unit, m)."""
    out = np.zeros(BP_SIZE)
    out[BP_SAFETY] = p.damper_safety_m
    out[BP_SAFETY_MIN] = p.damper_safety_min_m
    out[BP_SAFETY_TIME] = p.damper_safety_time_s
    out[BP_BRAKE] = p.damper_brake_m_s2
    out[BP_CAPACITY] = 1.0 if p.damper_brake == "capacity" else 0.0
    out[BP_SHARE] = p.damper_capacity_share
    out[BP_OBSTACLE_ACCEL] = p.damper_obstacle_accel_m_s2
    out[BP_PERIOD] = p.period_s
    out[BP_INFLUENCE] = p.damper_influence_m
    out[BP_UNIT] = unit
    out[BP_RESPONSE] = p.damper_response_time_s
    return out


@njit(cache=True)
def row_bound(d, n_v, speed, g, qdot, lo, hi, v_max, bias, own, bp, info):
    """The bound ``h`` (m/s) of one damper row ``g qdot >= h`` (``g = n^T J``, m/rad).

    With ``damper_brake: capacity`` (``bp[BP_CAPACITY]``) the braking barrier of
    :mod:`.braking`: ``h = n^T v_o - c(d - d_s)``, ``d_s`` growing with both sides'
    approach speeds (the obstacle's also beyond the cap: the arm's response time),
    ``c`` the one-step braking speed of the stop the arm can make along
    ``g`` (the joints' band ``[lo, hi]`` up to their speed limits ``v_max``, less
    ``|bias|`` and the obstacle's acceleration: :func:`.braking.stop_allowance_core`);
    otherwise the constant profile of :func:`damper_allowance` with
    ``d_s`` growing with the obstacle's speed alone. A pair of the arm's own shapes
    (``own``) has the fixed ``damper_safety_m`` and no obstacle: ``n_v = speed = 0``.

    Args:
        d: the pair's signed distance (m).
        n_v: ``n^T v_o``, the obstacle's speed along the normal (obstacle -> arm), m/s.
        speed: ``|v_o|`` (m/s).
        g: the row (m/rad); qdot: the measured joint velocities (rad/s).
        lo, hi: the joints' acceleration band (rad/s^2; read with the capacity only).
        v_max: the joints' speed limits (rad/s; read with the capacity only).
        bias: ``qdot^T H_d qdot`` (m/s^2).
        own: a pair of the arm's own shapes.
        bp: :func:`bound_parameters`.
        info: written: ``[d_s, closing speed]`` (m, m/s; the closing speed
            ``n^T v_o - g qdot``, positive when the pair closes).
    """
    approach = 0.0
    for j in range(g.shape[0]):
        approach -= g[j] * qdot[j]
    info[1] = n_v + approach
    if bp[BP_CAPACITY] > 0.5:
        if own:
            d_s = bp[BP_SAFETY]
            a_o = 0.0
        else:
            d_s = braking.safety_core(
                speed, approach, n_v, bp[BP_SAFETY], bp[BP_SAFETY_MIN], bp[BP_SAFETY_TIME],
                bp[BP_RESPONSE],
            )  # fmt: skip
            a_o = bp[BP_OBSTACLE_ACCEL]
        info[0] = d_s
        return n_v - braking.stop_allowance_core(
            d - d_s, g, lo, hi, qdot, v_max, bias, bp[BP_SHARE], a_o, bp[BP_PERIOD],
            DAMPER_BRAKE_TAU_S,
        )  # fmt: skip
    if own:
        d_s = bp[BP_SAFETY]
    else:
        d_s = braking.safety_core(
            speed, 0.0, 0.0, bp[BP_SAFETY], bp[BP_SAFETY_MIN], bp[BP_SAFETY_TIME], 0.0
        )
    info[0] = d_s
    return n_v - constant_allowance(d - d_s, bp[BP_BRAKE])


def closest_dampers(points, space, p, band=None, qdot=None):
    """The contact dampers of the close points.

    One row per close point (:func:`..space.pair_points`: one per close link-obstacle
    pair): its damper. With ``damper_brake: capacity`` and the joints' acceleration
    band (``band``, :func:`.braking.joint_band`) and velocities, the allowance is the
    braking barrier of :mod:`.braking` (the arm's capacity along the normal, the
    safety distance growing with both sides' closing speed); otherwise the constant
    ``damper_brake_m_s2`` profile of :func:`damper_allowance` (:func:`row_bound`).

    Each row is scaled by its :func:`danger_weight` (with ``qdot``).

    Returns:
        ``(G, h, (d, d_s, closing))``: lists of rows (s, task units/rad) and bounds (task
        units/s), and per row the pair's distance, safety distance (m) and closing speed
        (m/s).
    """
    B = space.B
    rows = RowBuilder(space, p, band, qdot)
    for pt in points:
        v_W = pt.row[3:6]
        n_v = float(pt.n_hat @ (B.T @ v_W))
        rows.add(pt.n_hat @ pt.J_m, pt.cp.distance, n_v, float(np.linalg.norm(v_W)), pt.bias)
    return rows.G, rows.h, rows.info


class RowBuilder:
    """The Python path's damper rows: each row ``g`` (m/rad) with its :func:`row_bound`,
    scaled by its :func:`danger_weight`, and its ``(d, d_s, closing)`` (the compiled
    path, :mod:`.compiled`, does the same in one call).

    Args:
        space: the arm's directions (:class:`.space.ArmSpace`).
        p: the planner parameters.
        band, qdot: the joints' acceleration band and velocities (``damper_brake:
            capacity``); None: the constant profile.
    """

    def __init__(self, space, p, band, qdot):
        self._unit, s = space.unit, space.s
        self._bp = bound_parameters(p, space.unit)
        #: The braking barrier's capacity mode (band and velocities given).
        self.capacity_mode = p.damper_brake == "capacity" and band is not None and qdot is not None
        if not self.capacity_mode:
            self._bp[BP_CAPACITY] = 0.0
        self._lo, self._hi, self._vmax = (
            band if self.capacity_mode else (np.zeros(s), np.zeros(s), np.full(s, np.inf))
        )
        self._qd = np.zeros(s) if qdot is None else np.ascontiguousarray(qdot, dtype=float)
        self._scratch = np.zeros(2)
        self.G, self.h, self.info = [], [], ([], [], [])

    def add(self, g, d, n_v, speed, bias, own=False):
        """One row: ``g`` (m/rad), the pair's distance ``d`` (m), the obstacle's speed
        along the normal and its speed (m/s; 0 for ``own``, a pair of the arm's shapes)
        and the bias (m/s^2)."""
        g = np.ascontiguousarray(g, dtype=float)
        info = self._scratch
        bound = row_bound(
            float(d), n_v, speed, g, self._qd, self._lo, self._hi, self._vmax, float(bias), own,
            self._bp, info,
        )  # fmt: skip
        wt = danger_weight(float(d), info[0], info[1])
        self.G.append(wt * g / self._unit)
        self.h.append(wt * bound / self._unit)
        for column, value in zip(self.info, (d, info[0], info[1]), strict=True):
            column.append(float(value))
