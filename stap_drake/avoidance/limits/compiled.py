"""The damper form's contact and self-collision rows, compiled end to end.

Where the clearance model has its compiled query (spherical obstacles, an arm of
capsules, cylinders and spheres on a serial chain: :mod:`stap_drake.avoidance.spheres`),
one compiled call per period builds every row the Python path of
:func:`stap_drake.avoidance.limits.space.pair_points`,
:func:`stap_drake.avoidance.limits.contact.closest_dampers` and
:func:`stap_drake.avoidance.limits.selfcollision.self_dampers` builds, with the same
bound (:func:`stap_drake.avoidance.limits.contact.row_bound`, one source for both):

- the joints' acceleration band (:func:`stap_drake.numerics.shaping.acceleration_band`);
- the chain's frames at ``q`` and, for the braking barrier's bias, at ``q -+ h qdot``;
- one row per (obstacle, arm shape) pair within ``damper_influence_m``: its signed
  distance, normal and witness Jacobian, ``g = n^T J`` in the arm's directions, the
  bias ``qdot^T H_d qdot`` by the central difference of that pair's distance;
- one row per watched pair of the arm's own shapes, the same way;
- each row scaled by its danger weight (:func:`stap_drake.avoidance.limits.contact.
  danger_weight`);
- with ``damper_sweep_horizon_s > 0`` and an obstacle moving, the sweep rows of
  :func:`stap_drake.avoidance.limits.sweep.sweep_rows_into` after them, on the arm's
  shapes and anchors from the same chain (:func:`sweep_rows_at`).

:func:`period_rows` does all of it from the ports' arrays into the buffers of a
:class:`DamperKernel`, in one call; the planner's compiled period makes that call and
then :func:`stap_drake.planner.period.period_step`, so only reading the ports stays in
Python. ``tests/test_compiled_dampers.py`` checks the rows against the Python path.
"""

from __future__ import annotations

import math

import numpy as np

from stap_drake.avoidance.bounds import widening_into
from stap_drake.avoidance.limits.braking import BIAS_STEP_S
from stap_drake.avoidance.limits.contact import (
    BP_CAPACITY,
    BP_INFLUENCE,
    BP_PERIOD,
    BP_UNIT,
    bound_parameters,
    danger_weight,
    row_bound,
)
from stap_drake.avoidance.limits.sweep import sweep_rows_into
from stap_drake.avoidance.segments import axis_ends, segment_frames, segment_gap
from stap_drake.avoidance.spheres import _geometry_frames, _point_jacobian, _sphere_vs_world
from stap_drake.numerics.jit import njit
from stap_drake.numerics.shaping import acceleration_band
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.task.chain import chain_kinematics


@njit(cache=True)
def _pair_distances(q, A, axis, kind, qidx, geo_k, geo_XMB, geo_XBG, geo_kind, geo_r, geo_h,
                    centres, radii, self_pairs, row_obs, row_pair, count, out):  # fmt: skip
    """The signed distances at ``q`` of the rows' pairs alone (``row_obs[k]``: the
    obstacle, -1 for a self pair; ``row_pair[k]``: the arm shape, or the self pair)."""
    _, _, _, X_WG = _geometry_frames(q, A, axis, kind, qidx, geo_k, geo_XMB, geo_XBG)
    qW, nW, work = np.empty(3), np.empty(3), np.empty((3, 3))
    ends = axis_ends(X_WG, geo_h)
    xa, xb = np.empty(3), np.empty(3)
    for k in range(count):
        i, g = row_obs[k], row_pair[k]
        if i >= 0:
            out[k] = _sphere_vs_world(
                X_WG[g], centres[i], radii[i], geo_kind[g], geo_r[g], geo_h[g], qW, nW, work
            )
        else:
            a, b = self_pairs[g, 0], self_pairs[g, 1]
            out[k] = segment_gap(ends, a, b, xa, xb, nW) - geo_r[a] - geo_r[b]


@njit(cache=True)
def _write_row(Jw, nW, B, unit, count, G_out, nb):
    """The row ``g / unit`` into ``G_out[count]``, ``g = n^T J`` in the arm's directions
    ``B`` (m/rad): ``n^ = B^T n / |B^T n|``, ``J_m = B^T J``;
    writes ``B^T n`` into ``nb`` and returns its norm."""
    r, s = B.shape[1], Jw.shape[1]
    norm = 0.0
    for a in range(r):
        nb[a] = B[0, a] * nW[0] + B[1, a] * nW[1] + B[2, a] * nW[2]
        norm += nb[a] * nb[a]
    norm = max(math.sqrt(norm), 1e-12)
    for j in range(s):
        acc = 0.0
        for a in range(r):
            acc += nb[a] / norm * (B[0, a] * Jw[0, j] + B[1, a] * Jw[1, j] + B[2, a] * Jw[2, j])
        G_out[count, j] = acc / unit
    return norm


@njit(cache=True)
def damper_rows(
    q, qdot, A, axis, kind, qidx, geo_k, geo_XMB, geo_XBG, geo_kind, geo_r, geo_h,
    centres, radii, v_obs, self_pairs, B, q_lo, q_hi, v_max, a_max, shaping_tau, reach, bp,
    order, G_out, h_out, info_out, scalars,
):  # fmt: skip
    """The contact and self-collision rows ``G qdot >= h`` (task units) of one period.

    Writes the rows into ``G_out``, ``h_out`` and, per row, ``info_out = [d, d_s,
    closing speed]`` (m, m, m/s); ``scalars[0]`` the smallest signed distance to an
    obstacle within ``reach`` (m, inf without any). Returns the number of rows: the
    contact rows (per obstacle, its shapes in the order ``order``: by body, as the
    Python path sorts them), then the self-collision rows.
    """
    s = q.shape[0]
    m, G, K = centres.shape[0], geo_k.shape[0], self_pairs.shape[0]
    unit, influence = bp[BP_UNIT], bp[BP_INFLUENCE]
    capacity = bp[BP_CAPACITY] > 0.5
    lo, hi = np.zeros(s), np.zeros(s)
    moving = False
    for j in range(s):
        moving = moving or qdot[j] != 0.0
        if capacity:
            lo[j], hi[j] = acceleration_band(
                q[j], qdot[j], q_lo[j], q_hi[j], v_max[j], a_max[j], shaping_tau, bp[BP_PERIOD]
            )
    a_W, o_W, _, X_WG = _geometry_frames(q, A, axis, kind, qidx, geo_k, geo_XMB, geo_XBG)
    qW, nW, work = np.empty(3), np.empty(3), np.empty((3, 3))
    Jw, Jb = np.empty((3, s)), np.empty((3, s))
    nb = np.empty(B.shape[1])
    cap = m * G + K
    row_obs = np.empty(cap, dtype=np.int64)
    row_pair = np.empty(cap, dtype=np.int64)
    row_nv, row_speed = np.empty(cap), np.empty(cap)
    clearance = np.inf
    count = 0
    # The rows at q: each pair within the influence distance.
    for i in range(m):
        speed = math.sqrt(v_obs[i, 0] ** 2 + v_obs[i, 1] ** 2 + v_obs[i, 2] ** 2)
        for g in order:
            d = _sphere_vs_world(
                X_WG[g], centres[i], radii[i], geo_kind[g], geo_r[g], geo_h[g], qW, nW, work
            )
            if d <= reach:
                clearance = min(clearance, d)
            if not d < influence:
                continue
            Jw[:] = 0.0
            _point_jacobian(geo_k[g], qW, qidx, kind, a_W, o_W, Jw)
            norm = _write_row(Jw, nW, B, unit, count, G_out, nb)
            n_v = 0.0
            for a in range(B.shape[1]):
                n_v += nb[a] / norm * (B[0, a] * v_obs[i, 0] + B[1, a] * v_obs[i, 1]
                                       + B[2, a] * v_obs[i, 2])  # fmt: skip
            row_obs[count], row_pair[count] = i, g
            row_nv[count], row_speed[count] = n_v, speed
            info_out[count, 0] = d
            count += 1
    if K:
        ends = axis_ends(X_WG, geo_h)
        xa, xb = np.empty(3), np.empty(3)
        for k in range(K):
            a, b = self_pairs[k, 0], self_pairs[k, 1]
            d = segment_gap(ends, a, b, xa, xb, nW) - geo_r[a] - geo_r[b]
            if not d < influence:
                continue
            Jw[:] = 0.0
            _point_jacobian(geo_k[a], xa, qidx, kind, a_W, o_W, Jw)
            Jb[:] = 0.0
            _point_jacobian(geo_k[b], xb, qidx, kind, a_W, o_W, Jb)
            Jw -= Jb
            _write_row(Jw, nW, B, unit, count, G_out, nb)
            row_obs[count], row_pair[count] = -1, k
            row_nv[count], row_speed[count] = 0.0, 0.0
            info_out[count, 0] = d
            count += 1
    # The braking barrier's bias: the rows' pair distances at q -+ h qdot.
    bias = np.zeros(count)
    if capacity and moving and count:
        d_minus, d_plus = np.empty(count), np.empty(count)
        _pair_distances(q - BIAS_STEP_S * qdot, A, axis, kind, qidx, geo_k, geo_XMB, geo_XBG,
                        geo_kind, geo_r, geo_h, centres, radii, self_pairs, row_obs, row_pair,
                        count, d_minus)  # fmt: skip
        _pair_distances(q + BIAS_STEP_S * qdot, A, axis, kind, qidx, geo_k, geo_XMB, geo_XBG,
                        geo_kind, geo_r, geo_h, centres, radii, self_pairs, row_obs, row_pair,
                        count, d_plus)  # fmt: skip
        for k in range(count):
            bias[k] = (d_plus[k] - 2.0 * info_out[k, 0] + d_minus[k]) / BIAS_STEP_S**2
    g_row, info = np.empty(s), np.zeros(2)
    for k in range(count):
        for j in range(s):
            g_row[j] = G_out[k, j] * unit
        h = row_bound(info_out[k, 0], row_nv[k], row_speed[k], g_row, qdot, lo, hi, v_max,
                      bias[k], row_obs[k] < 0, bp, info)  # fmt: skip
        # Priority by danger: the row scaled by its weight (the same feasible set; its
        # slack weighs the weight squared).
        wt = danger_weight(info_out[k, 0], info[0], info[1])
        for j in range(s):
            G_out[k, j] *= wt
        h_out[k] = wt * h / unit
        info_out[k, 1], info_out[k, 2] = info[0], info[1]
    scalars[0] = clearance
    return count


@njit(cache=True)
def sweep_rows_at(q, A, axis, kind, qidx, T_E, geo_k, geo_XMB, geo_XBG, geo_h, seg_order,
                  seg_r, rows, p_base, P, B, unit, d_s, horizon, v_std, G_out, h_out):  # fmt: skip
    """The sweep rows at ``q`` into ``G_out``, ``h_out`` (task units); returns their number
    (:meth:`DamperKernel.rows` calls it only while an obstacle moves).

    :func:`~stap_drake.avoidance.limits.sweep.sweep_rows_into` on the arm's shapes
    (their axis ends and Jacobians, :func:`~stap_drake.avoidance.segments.segment_frames`,
    in the order ``seg_order`` of ``ClearanceModel.arm_segments``, radii ``seg_r``) and
    the chain's anchors (its welded root ``p_base`` and the end effector at ``q``).
    """
    G, s = geo_k.shape[0], q.shape[0]
    p_all, J_all = np.empty((G, 2, 3)), np.empty((G, 2, 3, s))
    segment_frames(q, A, axis, kind, qidx, geo_k, geo_XMB, geo_XBG, geo_h, p_all, J_all)
    k = seg_order.shape[0]
    seg_p, seg_J = np.empty((k, 2, 3)), np.empty((k, 2, 3, s))
    for i in range(k):
        seg_p[i] = p_all[seg_order[i]]
        seg_J[i] = J_all[seg_order[i]]
    X_WE, J6 = np.empty((4, 4)), np.empty((6, s))
    chain_kinematics(q, A, axis, kind, qidx, T_E, X_WE, J6)
    anchors = np.empty((2, 3))
    anchors[0] = p_base
    anchors[1] = X_WE[:3, 3]
    return sweep_rows_into(seg_p, seg_J, seg_r, rows, anchors, P, B, unit, d_s, horizon,
                           v_std, G_out, h_out)  # fmt: skip


@njit(cache=True)
def period_rows(
    q, qdot, obstacles, offsets, base_radii, A, axis, kind, qidx, T_E, geo_k, geo_XMB,
    geo_XBG, geo_kind, geo_r, geo_h, self_pairs, B, P, q_lo, q_hi, v_max, a_max,
    shaping_tau, reach, bp, order, sweep_on, seg_order, seg_r, p_base, d_s, horizon, v_std,
    centres, radii, G_out, h_out, info_out, margin_out, scalars,
):  # fmt: skip
    """Every damper row of one period from the ``obstacles`` port's vector: the
    obstacles' sphere centres (``offsets`` from their rows' positions) and radii (the
    geometry's ``base_radii`` grown by :func:`~stap_drake.avoidance.bounds.widening`),
    :func:`damper_rows` and, with ``sweep_on`` and an obstacle moving,
    :func:`sweep_rows_at` after them (their ``info`` NaN: no pair's), and per row its
    margin ``d - d_s`` into ``margin_out`` (m; NaN for a sweep row).

    Returns the number of rows, or -1 (nothing written) where ``q`` or ``qdot`` is not
    finite; ``scalars[0]`` is the smallest signed distance within ``reach``. The
    planner's compiled period calls it directly (one call, no array allocated outside
    it); :meth:`DamperKernel.rows` is the same call.
    """
    for j in range(q.shape[0]):
        if not (math.isfinite(q[j]) and math.isfinite(qdot[j])):
            return -1
    rows = obstacles.reshape((-1, OBSTACLE_STRIDE))
    widening_into(rows, base_radii, radii)
    moving = False
    for i in range(rows.shape[0]):
        for a in range(3):
            centres[i, a] = rows[i, a] + offsets[i, a]
            moving = moving or rows[i, 3 + a] != 0.0
        radii[i] += base_radii[i]
    count = damper_rows(q, qdot, A, axis, kind, qidx, geo_k, geo_XMB, geo_XBG, geo_kind,
                        geo_r, geo_h, centres, radii, rows[:, 3:6], self_pairs, B, q_lo,
                        q_hi, v_max, a_max, shaping_tau, reach, bp, order, G_out, h_out,
                        info_out, scalars)  # fmt: skip
    if sweep_on and moving:
        n = sweep_rows_at(q, A, axis, kind, qidx, T_E, geo_k, geo_XMB, geo_XBG, geo_h,
                          seg_order, seg_r, rows, p_base, P, B, bp[BP_UNIT], d_s, horizon,
                          v_std, G_out[count:], h_out[count:])  # fmt: skip
        info_out[count : count + n] = np.nan
        count += n
    for k in range(count):
        margin_out[k] = info_out[k, 0] - info_out[k, 1]
    return count


class DamperKernel:
    """:func:`period_rows` with its constant arguments and its buffers, for one avoidance.

    Args:
        query: the clearance model's compiled query (:class:`..query.SphereQuery`).
        p: the planner parameters.
        space: the arm's directions (:class:`.space.ArmSpace`).
        limits: ``(q_lo, q_hi, v_max, a_max)`` the planner respects.
        reach: how far the clearance diagnostic looks (m).
    """

    def __init__(self, query, p, space, limits, reach):
        self._query = query
        bp = bound_parameters(p, space.unit)
        if p.damper_brake != "capacity":
            bp[BP_CAPACITY] = 0.0
        bodies = [int(b) for b in query.geo_bodies]
        order = np.array(sorted(range(len(bodies)), key=lambda g: (bodies[g], g)), dtype=np.int64)
        self._s = space.s
        self._self = np.zeros((0, 2), dtype=np.int64)
        m = len(query.radii)
        self._centres, self._radii = np.zeros((m, 3)), np.zeros(m)
        self._scalars = np.zeros(1)
        # period_rows' arguments before and after the self pairs (which watch() sets)
        # and the sweep's (which sweep() sets; off until then).
        self._head = (
            np.ascontiguousarray(query.offsets, dtype=float).reshape(-1, 3),
            np.ascontiguousarray(query.radii, dtype=float),
            *query.chain,
            np.ascontiguousarray(query.T_E, dtype=float),
            *query.geometry,
        )
        self._middle = (
            np.ascontiguousarray(space.B, dtype=float),
            np.ascontiguousarray(space.P, dtype=float),
            *(np.ascontiguousarray(x, dtype=float) for x in limits),
            float(p.limit_shaping_tau_s),
            float(reach),
            bp,
            order,
        )
        self._sweep = (False, np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(3), 0.0, 0.0, 0.0)
        self._sweep_capacity = 0
        self._resize()

    def _resize(self):
        rows = len(self._query.radii) * len(self._query.geo_bodies) + len(self._self)
        rows += self._sweep_capacity
        self.G = np.zeros((rows, self._s))
        self.h = np.zeros(rows)
        self.info = np.zeros((rows, 3))
        self.margin = np.zeros(rows)
        self._buffers = (
            self._centres,
            self._radii,
            self.G,
            self.h,
            self.info,
            self.margin,
            self._scalars,
        )

    def watch(self, pair_ids):
        """The self pairs (geometry ids, :func:`..selfcollision.self_pairs`) to watch."""
        rank = {g: k for k, g in enumerate(self._query.geo_ids)}
        self._self = np.array([[rank[a], rank[b]] for a, b in pair_ids], dtype=np.int64)
        self._self = self._self.reshape(-1, 2)
        self._resize()

    def sweep(self, p, p_base, shape_order, shape_radii):
        """Adds the sweep rows (:func:`sweep_rows_at`) after the contact and self rows.

        Args:
            p: the planner parameters (``damper_safety_m``, ``damper_sweep_horizon_s``,
                ``damper_obstacle_velocity_std_m_s``).
            p_base: the chain's welded root in the world (m).
            shape_order, shape_radii: the arm's shapes as ``ClearanceModel.arm_segments``
                lists them: their index in the query's order, and their radii (m).
        """
        self._sweep = (
            True,
            np.ascontiguousarray(shape_order, dtype=np.int64),
            np.ascontiguousarray(shape_radii, dtype=float),
            np.ascontiguousarray(p_base, dtype=float),
            float(p.damper_safety_m),
            float(p.damper_sweep_horizon_s),
            float(p.damper_obstacle_velocity_std_m_s),
        )
        self._sweep_capacity = max(len(self._query.radii) * len(shape_order), 1)
        self._resize()

    def period(self, q, qdot, obstacles) -> int:
        """:func:`period_rows` at the measured state: the number of rows, which are the
        first ones of :attr:`G`, :attr:`h`, :attr:`info` and :attr:`margin` (rewritten by
        every call), or -1 for a non-finite state; :attr:`clearance` the smallest signed
        distance.

        Args:
            q, qdot: the measured joint positions and velocities (contiguous float arrays).
            obstacles: the ``obstacles`` port's vector (contiguous, one row per obstacle).
        """
        return period_rows(
            q, qdot, obstacles, *self._head, self._self, *self._middle, *self._sweep,
            *self._buffers,
        )  # fmt: skip

    @property
    def clearance(self) -> float:
        """The smallest signed distance to an obstacle within reach at the last
        :meth:`period` (m; inf without any)."""
        return float(self._scalars[0])

    def rows(self, q, qdot, obstacles_rows):
        """``(G, h, info, clearance)`` at the measured state: :meth:`period` on any array
        shapes (views of the kernel's buffers, valid until the next call)."""
        count = self.period(
            np.ascontiguousarray(q, dtype=float),
            np.ascontiguousarray(qdot, dtype=float),
            np.ascontiguousarray(obstacles_rows, dtype=float).reshape(-1),
        )
        if count < 0:
            raise ValueError("damper rows: the joint positions or velocities are not finite")
        return self.G[:count], self.h[:count], self.info[:count], self.clearance
