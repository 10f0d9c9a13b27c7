"""The sweep dampers: rows that clear each obstacle's path ahead of it before it gets
there (docs/AVOIDANCE.md).
"""

import math

import numpy as np

from stap_drake.numerics.jit import njit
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
#: With an uncertain velocity (``damper_obstacle_velocity_std_m_s`` = sigma_v > 0): the
#: widths of the fades, in standard deviations of what they fade on; the speeds a path
#: fades in over (from ``SWEEP_MIN_SPEED_M_S + SWEEP_SPEED_SIGMAS[0] sigma_v`` to ``+
#: [1] sigma_v``: below, the path's direction is not known); and the width of the
#: anchors' side fade in ``|a|`` (from 0.2).
SWEEP_FADE_SIGMAS = 2.0
SWEEP_SPEED_SIGMAS = (2.0, 4.0)
_SPEED_FADE_FROM, _SPEED_FADE_TO = SWEEP_SPEED_SIGMAS
SWEEP_SIDE_FADE = 0.3
#: A faded row of weight ``w`` (the product of its fades, in [0, 1]) is scaled by
#: ``SWEEP_ROW_WEIGHT w^SWEEP_FADE_EXPONENT``: its slack costs ``w^8`` of a full row's,
#: so it is soft (its slack cheaper than moving the end effector) below w ~ 0.2 and
#: as hard as a full row above w ~ 0.5.
SWEEP_FADE_EXPONENT = 4


def sweep_dampers(model, space, p, q, obstacles_rows, anchors):
    """The sweep dampers: rows ``(G, h)`` of ``G qdot >= h`` that clear each obstacle's
    path ahead of it before it gets there.

    Per obstacle moving at ``v`` from ``c``: the path ahead is the ray
    ``c + v t``, ``0 < t <= damper_sweep_horizon_s``, and an arm shape is in its way
    where its axis comes within ``R = r_o + r_link + d_s`` of the ray's line
    (``d_s = damper_safety_m``). It leaves the path on the side of the line
    where the chain's anchors (its welded root and the end effector) are: with
    ``L = I - v^ v^T``, ``s = normalize(L(p_0 - c)/|L(p_0 - c)| + L(p_E - c)/|L(p_E -
    c)|)`` (in :func:`_obstacle_rows`; no rows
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

    An uncertain velocity (``sigma_v = damper_obstacle_velocity_std_m_s > 0``, an
    estimate's) makes each of those choices uncertain; each then fades instead of
    switching (:func:`sweep_rows`), so the rows are continuous in the obstacle's
    velocity and position: a row of weight ``w`` is scaled by ``SWEEP_ROW_WEIGHT
    w^SWEEP_FADE_EXPONENT``, so its slack's cost fades with it (the QP's rows are
    hard only through that cost) and at ``w = 0`` it is absent.

    Args:
        model: the clearance model.
        space: the arm's directions (:class:`.space.ArmSpace`).
        p: the planner parameters.
        q, obstacles_rows: joint positions (rad) and one row per obstacle.
        anchors: a callable giving the chain's anchors ``(p_base, p_ee)`` (world).
    """
    rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
    if not _any_moving(rows, space.P):
        return [], []
    segments = model.segment_arrays(q, obstacles_rows)
    G_out, h_out = sweep_buffers(rows.shape[0], segments[0].shape[0], space.s)
    p_base, p_ee = anchors()
    count = sweep_rows_into(
        *segments, rows, np.array([p_base, p_ee], dtype=float), space.P, space.B, space.unit,
        p.damper_safety_m, p.damper_sweep_horizon_s, p.damper_obstacle_velocity_std_m_s,
        G_out, h_out,
    )  # fmt: skip
    return list(G_out[:count]), list(h_out[:count])


def sweep_buffers(num_obstacles, num_shapes, s):
    """Buffers ``(G, h)`` for :func:`sweep_rows_into`: at most one row per obstacle and
    shape."""
    k = max(num_obstacles * num_shapes, 1)
    return np.zeros((k, s)), np.zeros(k)


def _any_moving(rows, P) -> bool:
    v = rows[:, 3:6] @ P
    return bool(np.any(np.einsum("ij,ij->i", v, v) >= SWEEP_MIN_SPEED_M_S**2))


@njit(cache=True)
def sweep_rows_into(seg_p, seg_J, seg_r, rows, anchors, P, B, unit, d_s, horizon, v_std,
                    G_out, h_out):  # fmt: skip
    """:func:`sweep_dampers` on arrays (compiled): the arm's shapes ``seg_p`` (k x 2 x 3,
    their axis ends), ``seg_J`` (k x 2 x 3 x s, the ends' Jacobians), ``seg_r`` (radii),
    the obstacles' ``rows`` and the chain's ``anchors`` (2 x 3); writes the weighted rows
    (task units) into ``G_out``, ``h_out`` and returns their number."""
    k_max = seg_p.shape[0]
    s = seg_J.shape[3]
    idx = np.empty(k_max, dtype=np.int64)
    side = np.empty((k_max, 3))
    J_p = np.empty((k_max, 3, s))
    rate, w = np.empty(k_max), np.empty(k_max)
    count = 0
    for i in range(rows.shape[0]):
        n = _obstacle_rows(seg_p, seg_J, seg_r, rows[i], anchors, P, d_s, horizon, v_std,
                           idx, side, J_p, rate, w)  # fmt: skip
        for k in range(n):
            scale = SWEEP_ROW_WEIGHT * w[k] ** SWEEP_FADE_EXPONENT
            # (B^T side) . (B^T J_p) = side^T P J_p
            for j in range(s):
                acc = 0.0
                for a in range(3):
                    pa = 0.0
                    for b in range(3):
                        pa += side[k, b] * P[b, a]
                    acc += pa * J_p[k, a, j]
                G_out[count, j] = scale * acc / unit
            h_out[count] = scale * rate[k] / unit
            count += 1
    return count


def sweep_rows(segments, row, anchors, P, d_s, horizon, v_std=0.0) -> list:
    """The sweep dampers of one obstacle (:func:`sweep_dampers`, unweighted, m).

    With ``v_std = 0`` (a known velocity) every test is a switch, as in
    :func:`sweep_dampers`. With ``v_std > 0`` the path's direction is known to
    ``sigma_t = v_std / |v|`` (rad), so its line at ``t`` ahead is known to ``b = 2
    v_std t`` across (2 sigma): a shape's row fades in (smoothstep) over ``b`` beyond
    each margin it is tested on (the tube ``R``, the clearance ``R'``) and over ``2
    v_std T_h`` before the horizon, and at least ``R`` ahead it fades in over ``b``;
    an anchor within ``2 sigma_t |x . v^|`` of the line counts for its distance over
    that (the side turns with the anchor instead of flipping); the side's weight fades
    in over ``0.2 <= |a| <= 0.2 + SWEEP_SIDE_FADE``, the lever's over ``SWEEP_MIN_LEVER_M``,
    the path's over the speeds ``SWEEP_SPEED_SIGMAS`` times ``v_std`` above
    ``SWEEP_MIN_SPEED_M_S`` (a slower path's direction is not known); and the
    shape's two axis ends share the row, weighted ``exp(-(y - y_min) / b)``, instead
    of the lower one taking it. The row's weight ``w`` is the product of the fades
    (:func:`sweep_dampers` scales the row with it).

    Args:
        segments: the arm's shapes, ``(p_W (2 x 3), J_W (2 x 3 x s), radius)`` each
            (:meth:`ClearanceModel.arm_segments`).
        row: the obstacle, ``[p_WO (3), v_WO (3), radius]``.
        anchors: the chain's root and end effector positions (world).
        P: projector onto the directions the arm moves its points in.
        d_s: the safety distance (m); horizon: how far ahead (s).
        v_std: the velocity's standard deviation per axis (m/s; 0: known).

    Returns:
        ``(shape index, s, J_p, rate, w)`` per row ``s^T J_p qdot >= rate`` (m/s) of
        weight ``w`` in (0, 1] (1 wherever ``v_std = 0``).
    """
    s = segments[0][1].shape[-1] if segments else 0
    k = len(segments)
    seg_p = np.array([seg[0] for seg in segments], dtype=float).reshape(k, 2, 3)
    seg_J = np.array([seg[1] for seg in segments], dtype=float).reshape(k, 2, 3, s)
    seg_r = np.array([seg[2] for seg in segments], dtype=float)
    idx = np.empty(k, dtype=np.int64)
    side, J_p = np.empty((k, 3)), np.empty((k, 3, s))
    rate, w = np.empty(k), np.empty(k)
    n = _obstacle_rows(
        seg_p, seg_J, seg_r, np.asarray(row, dtype=float), np.array(anchors, dtype=float),
        np.asarray(P, dtype=float), d_s, horizon, v_std, idx, side, J_p, rate, w,
    )  # fmt: skip
    return [
        (int(idx[j]), side[j].copy(), J_p[j].copy(), float(rate[j]), float(w[j])) for j in range(n)
    ]


@njit(cache=True)
def _obstacle_rows(seg_p, seg_J, seg_r, row, anchors, P, d_s, horizon, v_std, out_idx,
                   out_side, out_J, out_rate, out_w):  # fmt: skip
    """:func:`sweep_rows` on arrays (compiled): writes the rows' shape index, side,
    Jacobian ``J_p`` (3 x s), rate (m/s) and weight; returns their number."""
    c = row[:3]
    v = np.empty(3)
    for a in range(3):
        v[a] = P[a, 0] * row[3] + P[a, 1] * row[4] + P[a, 2] * row[5]
    r_o = row[6]
    speed = math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)
    uncertain = v_std > 0.0
    fade = SWEEP_FADE_SIGMAS * v_std  # the 2-sigma spread of the path per second ahead
    w_path = _fade(
        speed - SWEEP_MIN_SPEED_M_S - _SPEED_FADE_FROM * v_std,
        (_SPEED_FADE_TO - _SPEED_FADE_FROM) * v_std,
    )
    if speed < SWEEP_MIN_SPEED_M_S or w_path <= 0.0:
        return 0
    vh = v / speed
    L = P - np.outer(vh, vh)
    # The anchors' side: sum_i L x_i / max(|L x_i|, w_i), with w_i the width of an
    # uncertain direction there (an anchor within it counts for its distance).
    a = np.zeros(3)
    for k in range(anchors.shape[0]):
        x = anchors[k] - c
        lx = L @ x
        n = math.sqrt(lx @ lx)
        if n > 1e-9:
            a += lx / max(n, fade / speed * abs(x @ vh))
    a_norm = math.sqrt(a @ a)
    w_side = _fade(a_norm - 0.2, SWEEP_SIDE_FADE if uncertain else 0.0)
    if a_norm < 0.2 or w_side <= 0.0:
        return 0  # the anchors on both sides: no side is free for the task
    side = a / a_norm
    w_path *= w_side
    s = seg_J.shape[3]
    J_row = np.empty((3, s))
    count = 0
    for i in range(seg_p.shape[0]):
        ends = seg_p[i]
        r_l = seg_r[i]
        # The axis' points within R (and the spread at the horizon) of the line, and
        # where they are along it.
        R = r_o + r_l + d_s
        found, t0, t1 = _tube(ends, c, L, R + fade * horizon)
        if not found:
            continue
        e0 = (ends[0] - c) @ vh
        de = (ends[1] - ends[0]) @ vh
        s_min = min(e0 + t0 * de, e0 + t1 * de)
        reach = speed * horizon
        if s_min < R or s_min > reach:
            continue  # at the obstacle (its contact dampers hold it) or beyond
        b = fade * s_min / speed  # the path's 2-sigma spread across, there
        w = w_path * _fade(s_min - R, b) * _fade(reach - s_min, fade * horizon)
        w *= _fade(R + b - _line_distance(ends, c, L), b)
        # The shape's side coordinates (surface); the lower axis end's row, or (b > 0)
        # both ends' weighted by exp(-(y - y_min) / b).
        y0 = (ends[0] - c) @ side - r_l
        y1 = (ends[1] - c) @ side - r_l
        y_min = min(y0, y1)
        if b <= 0.0:
            w0 = 1.0 if y0 <= y1 else 0.0
        else:
            e_0, e_1 = math.exp(-(y0 - y_min) / b), math.exp(-(y1 - y_min) / b)
            w0 = e_0 / (e_0 + e_1)
        y_row = w0 * y0 + (1.0 - w0) * y1
        lever_sq = 0.0
        for j in range(s):
            acc = 0.0
            for q in range(3):
                J_row[q, j] = w0 * seg_J[i, 0, q, j] + (1.0 - w0) * seg_J[i, 1, q, j]
                acc += side[q] * J_row[q, j]
            lever_sq += acc * acc
        lever = math.sqrt(lever_sq)
        if y_row >= r_o + d_s + b or lever < SWEEP_MIN_LEVER_M:
            continue
        w *= _fade(r_o + d_s + b - y_row, b)
        w *= _fade(lever - SWEEP_MIN_LEVER_M, SWEEP_MIN_LEVER_M if uncertain else 0.0)
        if w <= 0.0:
            continue
        t_go = max(s_min / speed - SWEEP_LEAD_S, SWEEP_MIN_S)
        out_idx[count] = i
        out_side[count] = side
        out_J[count] = J_row
        out_rate[count] = (r_o + d_s - y_row) / t_go
        out_w[count] = w
        count += 1
    return count


@njit(cache=True)
def _fade(x, width):
    """0 for ``x < 0``, 1 for ``x >= width``, smoothstep between (a step at 0 where
    ``width`` is 0)."""
    if width <= 0.0:
        return 1.0 if x >= 0.0 else 0.0
    u = min(max(x / width, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


@njit(cache=True)
def _line_distance(ends, c, L):
    """The least distance of the segment ``ends[0] -> ends[1]`` to the line through
    ``c`` (``L`` its across projector)."""
    p0 = L @ (ends[0] - c)
    dp = L @ (ends[1] - ends[0])
    A = dp @ dp
    t = 0.0 if A < 1e-18 else min(max(-(p0 @ dp) / A, 0.0), 1.0)
    x = p0 + t * dp
    return math.sqrt(x @ x)


@njit(cache=True)
def _tube(ends, c, L, R):
    """``(found, t0, t1)``: the parameters (within [0, 1]) of the segment ``ends[0] ->
    ends[1]`` whose points are within ``R`` of the line through ``c`` (``L`` its across
    projector, possibly also projected onto the arm's directions)."""
    p0 = L @ (ends[0] - c)
    dp = L @ (ends[1] - ends[0])
    A, Bq, C = dp @ dp, p0 @ dp, p0 @ p0 - R * R
    if A < 1e-18:
        return C < 0.0, 0.0, 1.0
    disc = Bq * Bq - A * C
    if disc < 0.0:
        return False, 0.0, 0.0
    root = math.sqrt(disc)
    t0, t1 = max((-Bq - root) / A, 0.0), min((-Bq + root) / A, 1.0)
    return t0 <= t1, t0, t1


def _segment_in_tube(ends, c, vh, L, R):
    """The parameters ``[t0, t1]`` (within [0, 1]) of the segment ``ends[0] -> ends[1]``
    whose points are within ``R`` of the line ``c + v^ t`` (``L = I - v^ v^T``, possibly
    also projected onto the arm's directions); None if none are."""
    found, t0, t1 = _tube(
        np.asarray(ends, dtype=float), np.asarray(c, dtype=float), np.asarray(L, dtype=float), R
    )
    return np.array([t0, t1]) if found else None
