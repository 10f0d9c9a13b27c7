"""The passing form's escape rows: let the obstacle pass (docs/AVOIDANCE.md).

Per close point: the gain of the robust form on the distance the obstacle
will have after ``avoidance_horizon_s`` at its closing speed (a time-to-contact
gain), the direction of :func:`stap_drake.avoidance.directions.passing_direction`
(or the escape direction where the normal points where the arm cannot move),
weighted by :func:`stap_drake.avoidance.directions.escape_metric`, and the
priority of the robust form on that distance (the core scales it by how much of
the escape the task's null space cannot give). The damper form uses the same
rows as its nominal motion.
"""

from dataclasses import dataclass, field

import numpy as np

from stap_drake.avoidance.directions import escape_direction, escape_metric, passing_direction
from stap_drake.numerics.escape import _passing_velocity


@dataclass
class EscapeRows:
    """Escape rows ``J_rows`` (r x s blocks) and demands ``xdot_rows`` (r each), with
    their largest gain ``k_o``, distance priority ``gamma`` in [0, 1] and ``urgency``
    in [0, 1] (a contact within ``avoidance_urgency_s``)."""

    J_rows: list = field(default_factory=list)
    xdot_rows: list = field(default_factory=list)
    k_o: float = 0.0
    gamma: float = 0.0
    urgency: float = 0.0


def passing_rows(points, space, p, anchors) -> EscapeRows:
    """The escape rows of the close points (:func:`..space.close_points`).

    A point with a contact damper and no escape gets zero rows (the damper form
    keeps one block per point).

    Args:
        points: the close points.
        space: the arm's directions (:class:`..space.ArmSpace`).
        p: the planner parameters.
        anchors: a callable giving the chain's anchors ``(p_base, p_ee)`` (world),
            asked once, where a point escapes.

    Returns:
        The :class:`EscapeRows`.
    """
    B, unit, s = space.B, space.unit, space.s
    out = EscapeRows()
    ends = None
    for pt in points:
        cp, row = pt.cp, pt.row
        if not pt.escape:
            if pt.has_damper:  # a damper without an escape: zero escape rows
                out.J_rows.append(np.zeros((B.shape[1], s)))
                out.xdot_rows.append(np.zeros(B.shape[1]))
            continue
        d_eff = pt.d_eff
        k_lit = (p.d_m_m / d_eff) ** 2 - 1.0 if d_eff > 0 else np.inf
        k_o = p.max_avoidance_gain * np.tanh(k_lit / p.max_avoidance_gain)
        if ends is None:
            ends = anchors()
        p_base, p_ee = ends
        e = passing_direction(
            pt.n,
            pt.u,
            [B.T @ (p_base - row[:3]), B.T @ (p_ee - row[:3])],
            cp.distance,
            p.d_m_m,
        )
        if e is None:  # the normal points where the arm cannot move
            e = B.T @ escape_direction(cp, row, space.P)
        speed = max(p.escape_speed_factor * np.linalg.norm(row[3:6]), p.min_escape_speed_m_s)
        R = escape_metric(pt.n_hat, p.passing_normal_weight)
        out.J_rows.append(R @ pt.J_m / unit)
        out.xdot_rows.append(R @ (k_o * speed * e) / unit)
        out.gamma = max(
            out.gamma,
            float(np.clip(1.0 - d_eff / (p.priority_fraction * p.d_m_m), 0.0, 1.0)) ** 2,
        )
        # Urgency: contact within avoidance_urgency_s at the closing speed
        # (d <= 0: contact now); the escape then takes all the joints.
        if cp.distance <= 0.0:
            out.urgency = 1.0
        elif pt.closing > 0.0:
            tau = cp.distance / pt.closing
            out.urgency = max(out.urgency, float(np.clip(1.0 - tau / p.avoidance_urgency_s, 0, 1)))
        out.k_o = max(out.k_o, k_o)
    return out


def passing_velocity(r, p, s, model, task=None, weights=None):
    """The escape's joint velocity (rad/s) and its priority, in the task's null space
    (``task``; none: the identity): the numeric core's ``_passing_velocity`` on the
    escape rows ``r`` (an :class:`stap_drake.avoidance.rows.AvoidanceRows`).

    Args:
        r: the escape rows (the damper form's without its damper rows).
        p: the planner parameters.
        s: number of arm joints.
        model: the clearance model (the arm's velocity limits, for the box bound).
        task: ``(Js, lambda_sq)``, the task Jacobian (gain units) and its damping per
            row; None: no task.
        weights: joint-limit weights (None: unweighted).

    Returns:
        ``(v, gamma)``.
    """
    Js, task_lambda_sq = (np.zeros((0, s)), np.zeros(0)) if task is None else task
    ibox = np.empty(0)
    if p.passing_speed_bound == "box":
        plant, arm = model.plant, model.arm
        limits = plant.GetVelocitiesFromArray(arm, plant.GetVelocityUpperLimits())
        box = np.minimum(p.passing_max_speed_rad_s, p.limit_fraction * limits)
        ibox = p.passing_max_speed_rad_s / box
    winv = np.ones(s) if weights is None else 1.0 / np.asarray(weights, float)
    v, gamma, _ = _passing_velocity(
        np.asarray(r.J_obs, float),
        np.asarray(r.xdot_obs, float),
        p.lambda_sq,
        np.asarray(Js, float),
        np.asarray(task_lambda_sq, float),
        winv,
        float(r.priority),
        p.passing_max_speed_rad_s,
        p.passing_escape == "trust_region",
        ibox,
    )
    return v, gamma
