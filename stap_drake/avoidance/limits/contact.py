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
#: Priority by danger: a contact row whose time to contact ``t_c = d / closing speed`` is
#: under this (s) is scaled by ``DANGER_HORIZON_S / t_c`` (at most ``DANGER_MAX_WEIGHT``).
#: Scaling a row ``G qdot >= h`` by ``w > 0`` leaves its feasible set as it was, and
#: weighs its slack ``w^2`` times in the damper QP: where not every damper can hold,
#: the soonest contact is honoured first, not the shortfall spread equally.
DANGER_HORIZON_S = 0.5
DANGER_MAX_WEIGHT = 100.0


def danger_weight(d, closing) -> float:
    """A contact row's weight (>= 1) from its distance ``d`` (m) and closing speed (m/s;
    positive approaching): ``DANGER_HORIZON_S / t_c`` with ``t_c = max(d, 0) / closing``,
    clipped to ``[1, DANGER_MAX_WEIGHT]``; 1 for a pair that does not close."""
    if not closing > 0.0:
        return 1.0
    t_c = max(d, 0.0) / closing
    if t_c * DANGER_MAX_WEIGHT <= DANGER_HORIZON_S:
        return DANGER_MAX_WEIGHT
    return min(max(DANGER_HORIZON_S / t_c, 1.0), DANGER_MAX_WEIGHT)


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

    Returns:
        ``(G, h)``: lists of rows (s, task units/rad) and bounds (task units/s).
    """
    B, unit = space.B, space.unit
    capacity_mode = p.damper_brake == "capacity" and band is not None and qdot is not None
    G, h = [], []
    for pt in points:
        g = pt.n_hat @ pt.J_m  # m/rad
        v_W = pt.row[3:6]
        v_n = float(pt.n_hat @ (B.T @ v_W))  # the obstacle's speed along n^ (m/s)
        # Priority by danger (rows scaled by their time to contact at the arm's speed).
        wt = 1.0 if qdot is None else danger_weight(pt.cp.distance, v_n - float(g @ qdot))
        G.append(wt * g / unit)
        if not capacity_mode:
            h.append(wt * damper_bound(pt.cp.distance, pt.n_hat, v_W, B, p) / unit)
            continue
        v_o = float(np.linalg.norm(v_W))
        d_s = braking.safety_distance(v_o, -float(g @ qdot), p)
        a_bar = braking.capacity(g, band, pt.bias, p, p.damper_obstacle_accel_m_s2)
        allowance = braking.braking_allowance(pt.cp.distance - d_s, a_bar, p, DAMPER_BRAKE_TAU_S)
        h.append(wt * (v_n - allowance) / unit)
    return G, h
