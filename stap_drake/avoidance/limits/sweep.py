"""The sweep dampers: rows that clear each obstacle's path ahead of it before it gets
there (docs/AVOIDANCE.md).
"""

import math

import numpy as np

from stap_drake.avoidance.directions import anchors_side
from stap_drake.ports import OBSTACLE_STRIDE

#: The time before the obstacle's arrival by which a shape is to be clear of its path
#: (s), the shortest time a row plans with (s), the weight of the rows against the
#: contact dampers, the slowest obstacle that gets them (m/s) and the least lever a
#: point needs along the side to get one (m/rad).
SWEEP_LEAD_S = 0.1
SWEEP_MIN_S = 0.05
SWEEP_ROW_WEIGHT = 0.3
SWEEP_MIN_SPEED_M_S = 1e-3
SWEEP_MIN_LEVER_M = 1e-3


def sweep_dampers(model, space, p, q, obstacles_rows, anchors):
    """The sweep dampers: rows ``(G, h)`` of ``G qdot >= h`` that clear each obstacle's
    path ahead of it before it gets there.

    Per obstacle moving at ``v`` from ``c``: the path ahead is the ray
    ``c + v t``, ``0 < t <= damper_sweep_horizon_s``, and an arm shape is in its way
    where its axis comes within ``R = r_o + r_link + d_s`` of the ray's line
    (``d_s = damper_safety_m``). It leaves the path on the side of the line
    where the chain's anchors (its welded root and the end effector) are: with
    ``L = I - v^ v^T``, ``s = normalize(L(p_0 - c)/|L(p_0 - c)| + L(p_E - c)/|L(p_E -
    c)|)`` (:func:`stap_drake.avoidance.directions.anchors_side`; no rows
    where the anchors lie on both sides, ``|a| < 0.2``). For the planar arm this side
    is forced: the obstacle cannot carry a cut of the chain past itself, so every cut
    ahead of it must
    vanish, and a loop of the chain across its path can only be drawn back towards
    the anchors. In 3-D it is the side that untangles the chain from the path
    without winding it round (the straight chain from root to end effector passes
    there). The shape's axis end with the lower side coordinate ``y = s . (p - c) -
    r_link`` (its surface) gets the row

        s^T J_p qdot >= (R' - y) / max(t_a - SWEEP_LEAD_S, SWEEP_MIN_S),

    ``R' = r_o + d_s``, ``t_a`` the time the obstacle's centre needs to reach the
    nearest point of the shape's axis inside the tube, along its path: the shape
    is clear of the path ``SWEEP_LEAD_S`` before then.
    A shape the obstacle is already at (less than ``R`` ahead along the path) has
    no row: crossing the path there would mean crossing the obstacle, and its
    contact dampers hold it. The rows are scaled by ``SWEEP_ROW_WEIGHT``: where
    they cannot be met, their slack costs ``SWEEP_ROW_WEIGHT^2`` of a contact
    damper's. A point that moves less than ``SWEEP_MIN_LEVER_M`` per radian along
    ``s`` (on a joint axis near the root) gets none.

    Args:
        model: the clearance model.
        space: the arm's directions (:class:`.space.ArmSpace`).
        p: the planner parameters.
        q, obstacles_rows: joint positions (rad) and one row per obstacle.
        anchors: a callable giving the chain's anchors ``(p_base, p_ee)`` (world).
    """
    B, P, unit = space.B, space.P, space.unit
    rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
    moving = [row for row in rows if np.linalg.norm(P @ row[3:6]) >= SWEEP_MIN_SPEED_M_S]
    if not moving:
        return [], []
    segments = model.arm_segments(q, obstacles_rows)
    ends = anchors()
    G, h = [], []
    for row in moving:
        for _, side, J_p, rate in sweep_rows(
            segments, row, ends, P, p.damper_safety_m, p.damper_sweep_horizon_s
        ):
            G.append(SWEEP_ROW_WEIGHT * (B.T @ side) @ (B.T @ J_p) / unit)
            h.append(SWEEP_ROW_WEIGHT * rate / unit)
    return G, h


def sweep_rows(segments, row, anchors, P, d_s, horizon) -> list:
    """The sweep dampers of one obstacle (:func:`sweep_dampers`, unweighted, m).

    Args:
        segments: the arm's shapes, ``(p_W (2 x 3), J_W (2 x 3 x s), radius)`` each
            (:meth:`ClearanceModel.arm_segments`).
        row: the obstacle, ``[p_WO (3), v_WO (3), radius]``.
        anchors: the chain's root and end effector positions (world).
        P: projector onto the directions the arm moves its points in.
        d_s: the safety distance (m); horizon: how far ahead (s).

    Returns:
        ``(shape index, s, J_p, rate)`` per row ``s^T J_p qdot >= rate`` (m/s).
    """
    c, v, r_o = row[:3], P @ row[3:6], row[6]
    speed = float(np.linalg.norm(v))
    if speed < SWEEP_MIN_SPEED_M_S:
        return []
    vh = v / speed
    L = P - np.outer(vh, vh)
    a = anchors_side(L, [anchor - c for anchor in anchors])
    if np.linalg.norm(a) < 0.2:
        return []  # the anchors on both sides: no side is free for the task
    side = a / np.linalg.norm(a)
    out = []
    for i, (ends, J, r_l) in enumerate(segments):
        # The axis' points within R of the line, and where they are along it.
        R = r_o + r_l + d_s
        t_in = _segment_in_tube(ends, c, vh, L, R)
        if t_in is None:
            continue
        sigma = (ends[0] + np.outer(t_in, ends[1] - ends[0]) - c) @ vh
        if sigma.min() < R or sigma.min() > speed * horizon:
            continue  # at the obstacle (its contact dampers hold it) or beyond
        y = (ends - c) @ side - r_l  # the shape's side coordinates (surface)
        k = int(np.argmin(y))
        if y[k] >= r_o + d_s or np.linalg.norm(side @ J[k]) < SWEEP_MIN_LEVER_M:
            continue
        t_go = max(float(sigma.min()) / speed - SWEEP_LEAD_S, SWEEP_MIN_S)
        out.append((i, side, J[k], (r_o + d_s - y[k]) / t_go))
    return out


def _segment_in_tube(ends, c, vh, L, R):
    """The parameters ``[t0, t1]`` (within [0, 1]) of the segment ``ends[0] -> ends[1]``
    whose points are within ``R`` of the line ``c + v^ t`` (``L = I - v^ v^T``, possibly
    also projected onto the arm's directions); None if none are."""
    p0 = L @ (ends[0] - c)
    dp = L @ (ends[1] - ends[0])
    A, Bq, C = float(dp @ dp), float(p0 @ dp), float(p0 @ p0) - R * R
    if A < 1e-18:
        return np.array([0.0, 1.0]) if C < 0.0 else None
    disc = Bq * Bq - A * C
    if disc < 0.0:
        return None
    root = math.sqrt(disc)
    t0, t1 = max((-Bq - root) / A, 0.0), min((-Bq + root) / A, 1.0)
    return np.array([t0, t1]) if t0 <= t1 else None
