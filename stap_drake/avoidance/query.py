"""The clearance model's compiled query: the closed forms of :mod:`.spheres` on the
arm's serial chain, with the arrays they need built once from the model."""

import numpy as np
from pydrake.geometry import Capsule, Cylinder, Sphere

from stap_drake.avoidance import segments, spheres
from stap_drake.avoidance.bounds import widening
from stap_drake.avoidance.world import capsule_of
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.task.chain import serial_chain


class SphereQuery:
    """The arrays of :func:`.spheres.sphere_clearance` for one clearance model.

    Build it with :meth:`build`, which returns None where the closed forms do not
    apply (an obstacle that is not one sphere, an arm shape other than capsule,
    cylinder, sphere or box, a box where the model does not bound boxes, or an arm
    without a serial chain). A box is its bounding cylinder
    (:func:`~stap_drake.avoidance.world.capsule_of`).
    """

    def __init__(
        self, chain, geometry, offsets, radii, geo_bodies, num_joints, geo_ids=(), T_E=None
    ):
        self.chain = chain
        #: The end-effector frame's pose in the last joint's frame (the chain's end).
        self.T_E = np.eye(4) if T_E is None else np.ascontiguousarray(T_E, dtype=float)
        #: The arm geometry ids, in the query's order.
        self.geo_ids = list(geo_ids)
        self.geometry = geometry
        self.offsets = offsets
        self.radii = radii
        self._grown_radii = np.empty_like(radii)
        #: The arm body (index) of each arm geometry, in the query's order.
        self.geo_bodies = geo_bodies
        self._s = num_joints

    @classmethod
    def build(cls, model, arm_ids, obs_ids, ee_frame: str = "ee"):
        """The query of ``model`` (a :class:`.clearance.ClearanceModel` being built), or
        None where the closed forms do not apply."""
        plant, inspector = model.plant, model._inspector
        chain = serial_chain(plant, ee_frame)
        if chain is None:
            return None
        local = {int(full): k for k, full in enumerate(model._arm_q)}
        if any(int(i) not in local for i in chain.qidx):
            return None
        qidx = np.array([local[int(i)] for i in chain.qidx], dtype=np.int64)
        kinds = {Sphere: spheres.GEOM_SPHERE, Capsule: spheres.GEOM_CAPSULE}
        kinds[Cylinder] = spheres.GEOM_CYLINDER
        geo = []
        for gid in arm_ids:
            body, X_BG = model._geometry_body[gid]
            shape = inspector.GetShape(gid)
            entry = chain.bodies.get(int(body.index()))
            capsule = capsule_of(shape, X_BG, model.bound_boxes)
            if entry is None or capsule is None:
                return None
            k, X_MB = entry
            X_BC, half, radius = capsule
            kind = kinds.get(type(shape), spheres.GEOM_CYLINDER)  # a box: its bounding cylinder
            geo.append((k, X_MB, X_BC.GetAsMatrix4(), kind, radius, half))
        per_obstacle = {}
        for gid in obs_ids:
            shape = inspector.GetShape(gid)
            i = model._obs_index[gid]
            if not isinstance(shape, Sphere) or i in per_obstacle or not model._fast_set:
                return None
            per_obstacle[i] = (model._geometry_body[gid][1].translation(), shape.radius())
        if sorted(per_obstacle) != list(range(model.num_obstacles)):
            return None
        order = list(range(model.num_obstacles))
        return cls(
            chain=(chain.A, chain.axis, chain.kind, qidx),
            geometry=(
                np.array([g[0] for g in geo], dtype=np.int64),
                np.ascontiguousarray([g[1] for g in geo], dtype=float),
                np.ascontiguousarray([g[2] for g in geo], dtype=float),
                np.array([g[3] for g in geo], dtype=np.int64),
                np.array([g[4] for g in geo], dtype=float),
                np.array([g[5] for g in geo], dtype=float),
            ),
            offsets=np.array([per_obstacle[i][0] for i in order]).reshape(-1, 3),
            radii=np.array([per_obstacle[i][1] for i in order], dtype=float),
            geo_bodies=[model._geometry_body[g][0].index() for g in arm_ids],
            num_joints=len(model._arm_q),
            geo_ids=list(arm_ids),
            T_E=chain.T_E,
        )

    def _centres(self, rows):
        return np.ascontiguousarray(rows[:, :3] + self.offsets)

    def radii_of(self, rows):
        """The obstacles' sphere radii for ``rows``: the geometry's grown by
        :func:`~stap_drake.avoidance.bounds.widening` (a perception source's widened
        estimate). One buffer, rewritten by every call (the control-rate path
        allocates nothing)."""
        out = widening(rows, self.radii, out=self._grown_radii)
        out += self.radii
        return out

    def closest(self, q_arm, obstacles_rows, max_distance):
        """Per obstacle the closest arm geometry: ``(d, g, p_A, p_B, n, J, x_B, p_BA, rows)``
        (:func:`.spheres.sphere_clearance`; ``rows`` the obstacles' rows as an array)."""
        rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
        m, s = len(self.radii), self._s
        d = np.empty(m)
        g = np.empty(m, dtype=np.int64)
        pA, pB, n, xB, pBA = (np.empty((m, 3)) for _ in range(5))
        J = np.empty((m, 3, s))
        spheres.sphere_clearance(
            np.ascontiguousarray(q_arm, dtype=float),
            *self.chain,
            *self.geometry,
            self._centres(rows),
            self.radii_of(rows),
            float(max_distance),
            d,
            g,
            pA,
            pB,
            n,
            J,
            xB,
            pBA,
        )
        return d, g, pA, pB, n, J, xB, pBA, rows

    def pairs(self, q_arm, obstacles_rows, max_distance):
        """Every (obstacle, arm geometry) pair: ``(d, p_A, n, J)`` of shapes ``(m, G)``,
        ``(m, G, 3)``, ``(m, G, 3)``, ``(m, G, 3, s)`` (:func:`.spheres.sphere_pairs`;
        ``d`` is inf beyond ``max_distance``)."""
        rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
        m, G, s = len(self.radii), len(self.geo_bodies), self._s
        d = np.empty((m, G))
        pA, n = np.empty((m, G, 3)), np.empty((m, G, 3))
        J = np.empty((m, G, 3, s))
        spheres.sphere_pairs(
            np.ascontiguousarray(q_arm, dtype=float),
            *self.chain,
            *self.geometry,
            self._centres(rows),
            self.radii_of(rows),
            float(max_distance),
            d,
            pA,
            n,
            J,
        )
        return d, pA, n, J

    def self_pairs(self, q_arm, pairs, max_distance):
        """Per pair of arm geometry indices (rows of ``pairs``, the query's order):
        ``(d, n, J)`` (:func:`.segments.self_clearance`)."""
        k, s = len(pairs), self._s
        d, n, J = np.empty(k), np.empty((k, 3)), np.empty((k, 3, s))
        A, axis, kind, qidx = self.chain
        geo_k, geo_XMB, geo_XBG, _, geo_r, geo_h = self.geometry
        segments.self_clearance(
            np.ascontiguousarray(q_arm, dtype=float), A, axis, kind, qidx, geo_k, geo_XMB,
            geo_XBG, geo_r, geo_h, pairs, float(max_distance), d, n, J,
        )  # fmt: skip
        return d, n, J

    def segments(self, q_arm):
        """Every arm shape's axis ends and their Jacobians, ``(p (G x 2 x 3), J (G x 2 x 3
        x s))`` in the query's order (:func:`.segments.segment_frames`)."""
        G, s = len(self.geo_bodies), self._s
        p, J = np.empty((G, 2, 3)), np.empty((G, 2, 3, s))
        A, axis, kind, qidx = self.chain
        geo_k, geo_XMB, geo_XBG, _, _, geo_h = self.geometry
        segments.segment_frames(
            np.ascontiguousarray(q_arm, dtype=float), A, axis, kind, qidx, geo_k, geo_XMB,
            geo_XBG, geo_h, p, J,
        )  # fmt: skip
        return p, J
