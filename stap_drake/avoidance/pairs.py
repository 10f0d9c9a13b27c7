"""The clearance model's pairwise queries: every (obstacle, arm shape) pair, and the
pairs of the arm's own shapes (:class:`PairQueries`, a part of
:class:`stap_drake.avoidance.clearance.ClearanceModel`)."""

import numpy as np

from stap_drake.avoidance.limits.selfcollision import pair_geometry
from stap_drake.ports import OBSTACLE_STRIDE


class PairQueries:
    """Pairwise queries of a :class:`~stap_drake.avoidance.clearance.ClearanceModel`
    (which owns the plant, SceneGraph's query and the compiled query they use, and sets
    ``_point_type`` to its closest-point class)."""

    def pair_points(self, q_arm, obstacles_rows, max_distance) -> list:
        """Every (obstacle, arm geometry) pair within ``max_distance``: one
        ``(obstacle index, ClosestPoint)`` each, in obstacle then geometry order.

        Where :meth:`closest_points` keeps only the pair closest to each obstacle, this
        keeps them all, so that rows built on them (one per pair) stay continuous where
        the closest pair changes (an obstacle in the crook between two links); the order
        is the obstacle's, then the arm body's (model order). The
        compiled query gives each point's Jacobian (``J_W``; ``p_BA`` and ``axis_W``
        are then None); SceneGraph's gives the body point for :meth:`point_jacobian`.
        """
        if not self.reachable(obstacles_rows, max_distance).any():
            return []
        if self._compiled is not None:
            d, pA, n, J = self._compiled.pairs(q_arm, obstacles_rows, max_distance)
            self._pending = (
                np.array(q_arm, dtype=float),
                np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE).copy(),
            )
            rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
            bodies, radii = self._compiled.geo_bodies, self._compiled.radii_of(rows)
            out = []
            found = zip(*np.nonzero(np.isfinite(d)), strict=True)
            for i, g in sorted(found, key=lambda e: (e[0], int(bodies[e[1]]), e[1])):
                p_WB = rows[i, :3] + self._compiled.offsets[i] + radii[i] * n[i, g]
                out.append(
                    (int(i), self._point_type(float(d[i, g]), pA[i, g], p_WB, bodies[g], None,
                                          n[i, g], None, J[i, g]))
                )  # fmt: skip
            return out
        self.set_configuration(q_arm, obstacles_rows)
        grown = self.widening(obstacles_rows)
        pairs = self._query_object().ComputeSignedDistancePairwiseClosestPoints(
            max_distance + float(grown.max(initial=0.0))
        )
        keyed = []
        for pair in pairs:
            arm_a, i = self._id_info[pair.id_A][0], self._obs_index.get(pair.id_B)
            id_arm = pair.id_A if arm_a else pair.id_B
            i = i if arm_a else self._obs_index[pair.id_A]
            body = int(self._geometry_body[id_arm][0].index())
            keyed.append(((i, body, id_arm.get_value()), pair))
        keyed.sort(key=lambda e: e[0])
        out = [(k[0], self._witness(pair, obstacles_rows, k[0])) for k, pair in keyed]
        return [(i, cp) for i, cp in out if cp.distance <= max_distance]

    def _witness(self, pair, obstacles_rows, i):
        """The :class:`ClosestPoint` of one SceneGraph pair of obstacle ``i``."""
        return self._witnesses([None] * i + [pair], obstacles_rows)[i]

    def self_pair_ids(self) -> list:
        """The pairs ``(id_a, id_b)`` of the arm's capsules, cylinders and spheres that may
        collide with each other: on different bodies, and not filtered by SceneGraph's
        collision filters (MultibodyPlant filters the bodies a joint connects: the
        adjacent links). In model order."""
        shapes = self._shapes()
        out = []
        for a in range(len(shapes)):
            for b in range(a + 1, len(shapes)):
                if shapes[a][0].index() == shapes[b][0].index():
                    continue
                if self._inspector.CollisionFiltered(shapes[a][3], shapes[b][3]):
                    continue
                out.append((shapes[a][3], shapes[b][3]))
        return out

    def self_clearance(self, q_arm, pair_ids, max_distance=np.inf):
        """Per pair of :meth:`self_pair_ids`: ``(d, n, J)``, the signed distance between
        the two shapes (m), the unit normal from the second to the first (world) and the
        3 x s Jacobian ``J_a - J_b`` of their closest material points (zero beyond
        ``max_distance``); compiled on the serial chain where the clearance model has
        its compiled query, else from :meth:`arm_segments`."""
        if not pair_ids:
            s = len(self._arm_v)
            return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3, s))
        if self._compiled is not None and self._compiled.geo_ids:
            key = tuple(pair_ids)
            if self._self_index is None or self._self_index[0] != key:
                rank = {g: k for k, g in enumerate(self._compiled.geo_ids)}
                pairs = np.array([[rank[a], rank[b]] for a, b in key], dtype=np.int64)
                self._self_index = (key, pairs)  # the query's indices of the pairs
            return self._compiled.self_pairs(q_arm, self._self_index[1], max_distance)
        index = {shape[3]: k for k, shape in enumerate(self._shapes())}
        segments = self.arm_segments(q_arm, np.zeros((self.num_obstacles, OBSTACLE_STRIDE)))
        out = [pair_geometry(segments[index[a]], segments[index[b]]) for a, b in pair_ids]
        return (
            np.array([o[0] for o in out]),
            np.array([o[1] for o in out]),
            np.array([o[2] for o in out]),
        )
