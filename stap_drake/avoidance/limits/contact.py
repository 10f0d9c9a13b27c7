"""The contact dampers: a velocity damper per close point.

A damper (Faverjon & Tournassoud) is the row ``G = n^T J_o`` and the bound
``h = n^T xdot_obs - allowance(d)`` of ``G qdot >= h``: the separation rate
``d' = n^T (J_o qdot - xdot_obs)`` of the point ``d`` from the obstacle is at least
``-allowance(d)``, negative inside the safety distance (the point must move away).
"""

import math

import numpy as np

from stap_drake.avoidance.limits import braking

#: Braking damper profile: inside this time (s) at the allowed speed from ``damper_safety_m``
#: the allowance is linear in the distance (the braking curve's slope is unbounded there).
DAMPER_BRAKE_TAU_S = 0.05
#: Priority by danger (:func:`danger_weight`): the horizon (s), the largest weight, and
#: the least distance to the safety distance a time to reach it is taken from (m).
DANGER_HORIZON_S = 0.5
DANGER_MAX_WEIGHT = 100.0
DANGER_MIN_GAP_M = 1e-3


def danger_weight(d, d_s, closing) -> float:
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
    return min(p.damper_safety_m, p.damper_safety_min_m + p.damper_safety_time_s * speed)


def damper_bound(d, n_hat, v_W, B, p) -> float:
    """A contact damper's bound ``n^ . v_o - damper_allowance(d, d_s(|v_o|))`` (m/s): its
    row ``n^ . (J qdot) >= bound`` keeps the separation rate of a point ``d`` from an
    obstacle moving at ``v_W`` (world) at least ``-allowance`` (``n^`` in the arm's
    directions ``B``, pointing away from the obstacle)."""
    d_s = contact_safety(float(np.linalg.norm(v_W)), p)
    return float(n_hat @ (B.T @ v_W)) - damper_allowance(d, p, d_s)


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
    if x <= 0.0:
        return x / DAMPER_BRAKE_TAU_S
    return min(math.sqrt(2.0 * p.damper_brake_m_s2 * x), x / DAMPER_BRAKE_TAU_S)


def closest_dampers(points, space, p, band=None, qdot=None):
    """The contact dampers of the close points.

    One row per close point (:func:`..space.pair_points`: one per close link-obstacle
    pair): its damper. With ``damper_brake: capacity`` and the joints' acceleration
    band (``band``, :func:`.braking.joint_band`) and velocities, the allowance is the
    braking barrier of :mod:`.braking` (the arm's capacity along the normal, the
    safety distance growing with both sides' closing speed); otherwise the constant
    ``damper_brake_m_s2`` profile of :func:`damper_allowance`.

    Each row is scaled by its :func:`danger_weight` (with ``qdot``).

    Returns:
        ``(G, h, (d, d_s, closing))``: lists of rows (s, task units/rad) and bounds (task
        units/s), and per row the pair's distance, safety distance (m) and closing speed
        (m/s).
    """
    B, unit = space.B, space.unit
    capacity_mode = p.damper_brake == "capacity" and band is not None and qdot is not None
    G, h, info = [], [], ([], [], [])
    for pt in points:
        g = pt.n_hat @ pt.J_m  # m/rad
        v_W = pt.row[3:6]
        v_n = float(pt.n_hat @ (B.T @ v_W))  # the obstacle's speed along n^ (m/s)
        v_o = float(np.linalg.norm(v_W))
        closing = v_n - (0.0 if qdot is None else float(g @ qdot))
        if capacity_mode:
            d_s = braking.safety_distance(v_o, -float(g @ qdot), p)
            a_bar = braking.capacity(g, band, pt.bias, p, p.damper_obstacle_accel_m_s2)
            allowance = braking.braking_allowance(
                pt.cp.distance - d_s, a_bar, p, DAMPER_BRAKE_TAU_S
            )
        else:
            d_s = contact_safety(v_o, p)
            allowance = damper_allowance(pt.cp.distance, p, d_s)
        wt = danger_weight(pt.cp.distance, d_s, closing)
        G.append(wt * g / unit)
        h.append(wt * (v_n - allowance) / unit)
        for column, value in zip(info, (pt.cp.distance, d_s, closing), strict=True):
            column.append(value)
    return G, h, info
