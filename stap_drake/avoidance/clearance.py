"""The clearance model: signed distances between the arm's and the obstacles' collision
geometry, from SceneGraph's queries or, where they apply, the compiled closed forms of
:mod:`stap_drake.avoidance.spheres` (:mod:`stap_drake.avoidance.query`)."""

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import CollisionFilterDeclaration, GeometrySet, Role
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import DiagramBuilder

from stap_drake.avoidance.bounds import arm_bounding_radius, bounding_radius, widening
from stap_drake.avoidance.pairs import PairQueries
from stap_drake.avoidance.query import SphereQuery
from stap_drake.avoidance.world import arm_indices, arm_shapes, populate_scene
from stap_drake.ports import OBSTACLE_STRIDE


@dataclass
class ClosestPoint:
    """Closest arm point to one obstacle."""

    distance: float
    p_WA: np.ndarray  # witness point on the arm, world
    p_WB: np.ndarray  # witness point on the obstacle, world
    body_index: object  # arm body holding p_WA
    p_BA: np.ndarray  # the point in that body's frame
    n_away_W: np.ndarray  # unit normal from the obstacle towards the arm, world
    axis_W: np.ndarray  # the link's x axis (along the link), world
    #: 3 x s Jacobian of p_WA w.r.t. the arm joints, when the query computed it.
    J_W: np.ndarray | None = None


class ClearanceModel(PairQueries):
    """Signed distances between the arm's and the obstacles' collision geometry.

    Owns a small diagram (a plant with the arm and one free body per
    obstacle, and its SceneGraph) and a scratch context that is written
    before every query; the query object is evaluated once and reused (it
    reads the context's current poses at every query).

    Culling (:meth:`closest_points`): every geometry has a bounding sphere.
    For an arm geometry A and an obstacle geometry B with centres ``c`` and
    radii ``r``, ``|c_A - c_B| - r_A - r_B`` is a lower bound and
    ``|c_A - c_B|`` an upper bound of their signed distance (the centre of
    each supported shape lies inside it). A pair is queried only when its
    lower bound is within the query's ``max_distance`` and below the
    smallest upper bound of its obstacle (it could be the obstacle's closest
    pair); obstacles with no such pair are never queried. The result is
    that of the full query (``closest_points_full``; tests/test_clearance.py).
    Every pair rather than the closest per obstacle, and the arm's own pairs:
    :class:`stap_drake.avoidance.pairs.PairQueries`.

    Args:
        model: the arm's model name (``Scenario.model``).
        obstacles: the obstacle specs (``Scenario.obstacles``): names and shapes.
        ee_frame: the arm's end-effector frame (the end of its serial chain).
        backend: ``planner.backend``; "reference" always asks SceneGraph (numpy).
        bound_boxes: the compiled query bounds an arm's boxes by cylinders (the
            planner's avoidance); False for exact distances (what a run reports).
    """

    _point_type = ClosestPoint

    def __init__(
        self,
        model: str,
        obstacles,
        ee_frame: str = "ee",
        backend: str = "compiled",
        bound_boxes: bool = True,
    ):
        #: The compiled query takes an arm's box as its bounding cylinder (a lower bound on
        #: the distance, :func:`~stap_drake.avoidance.world.capsule_of`); False keeps a
        #: box exact, on SceneGraph (a model with a box then has no compiled query).
        self.bound_boxes = bool(bound_boxes)
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        self.arm, self._bodies = populate_scene(plant, model, obstacles)
        #: Each obstacle geometry's radius (m): a row's larger radius widens it.
        self._nominal_r = np.array([o.shape.radius_m for o in obstacles], dtype=float)
        plant.Finalize()
        self._diagram = builder.Build()
        self._context = self._diagram.CreateDefaultContext()
        self.plant = plant
        self._plant_context = plant.GetMyMutableContextFromRoot(self._context)
        sg_context = scene_graph.GetMyMutableContextFromRoot(self._context)
        inspector = scene_graph.model_inspector()
        arm_ids, obs_ids = [], []
        for gid in inspector.GetGeometryIds(
            GeometrySet(inspector.GetAllGeometryIds()), Role.kProximity
        ):
            body = plant.GetBodyFromFrameId(inspector.GetFrameId(gid))
            (arm_ids if body.model_instance() == self.arm else obs_ids).append(gid)
        self._arm_ids = set(arm_ids)
        # Only arm-obstacle pairs matter: filter arm-arm and obstacle-obstacle.
        manager = scene_graph.collision_filter_manager(sg_context)
        manager.Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(arm_ids)))
        manager.Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(obs_ids)))
        self._obs_index = {}
        for i, body in enumerate(self._bodies):
            for gid in inspector.GetGeometries(
                plant.GetBodyFrameIdOrThrow(body.index()), Role.kProximity
            ):
                self._obs_index[gid] = i
        self._inspector = inspector
        self.num_obstacles = len(self._bodies)
        # Model-only lookups, cached: geometry id -> (body, X_BG).
        self._geometry_body = {
            gid: (
                plant.GetBodyFromFrameId(inspector.GetFrameId(gid)),
                inspector.GetPoseInFrame(gid),
            )
            for gid in arm_ids + obs_ids
        }
        # Velocity indices of the arm's joints in the full (arm + obstacles) plant.
        self._arm_v = list(arm_indices(plant, self.arm, "velocities"))
        self._init_culling(arm_ids, obs_ids)
        #: The compiled query (:class:`SphereQuery`), or None where it does not apply
        #: (``backend: reference``: SceneGraph and numpy).
        self._compiled = (
            SphereQuery.build(self, arm_ids, obs_ids, ee_frame) if backend == "compiled" else None
        )
        # The configuration of the last query, when the compiled query left the
        # scratch context unwritten (frame_origin_in_world writes it on demand).
        self._pending = None
        self._segments = None  # arm_segments' shapes, listed on first use
        self._segments_at = None  # (q, arm_segments(q)) of the last call
        self._segment_order = None  # segment_arrays' query indices and radii
        self._self_index = None  # (pair ids, their indices in the compiled query)

    def closest_arrays(self, q_arm, obstacles_rows, max_distance):
        """The compiled query's arrays ``(d, g, p_A, p_B, n, J, x_B, p_BA, rows)`` (see
        :func:`stap_drake.avoidance.spheres.sphere_clearance`), or None without a
        compiled query. The context is written only when a caller needs it."""
        if self._compiled is None:
            return None
        arrays = self._compiled.closest(q_arm, obstacles_rows, max_distance)
        self._pending = (np.array(q_arm, dtype=float), arrays[-1].copy())
        return arrays

    def _closest_points_compiled(self, q_arm, obstacles_rows, max_distance) -> list:
        """:meth:`closest_points_full` in closed form (:mod:`stap_drake.avoidance.spheres`)."""
        d, g, pA, pB, n, J, xB, pBA, _ = self.closest_arrays(q_arm, obstacles_rows, max_distance)
        return [
            None
            if g[i] < 0
            else ClosestPoint(
                float(d[i]),
                pA[i],
                pB[i],
                self._compiled.geo_bodies[g[i]],
                pBA[i],
                n[i],
                xB[i],
                J[i],
            )
            for i in range(self.num_obstacles)
        ]

    def _init_culling(self, arm_ids, obs_ids) -> None:
        """Index arrays for one-call configuration, bounding spheres, id lookups."""
        plant, ctx = self.plant, self._plant_context
        self._q_full = plant.GetPositions(ctx).copy()
        self._arm_q = np.array(arm_indices(plant, self.arm, "positions"), dtype=int)
        # A free body's positions are [quaternion (4), p_WB (3)]; obstacles never rotate.
        self._fast_set = all(b.is_floating_base_body() for b in self._bodies)
        self._obs_q = np.array(
            [b.floating_positions_start() + 4 for b in self._bodies] if self._fast_set else [],
            dtype=int,
        )
        for i in self._obs_q:
            self._q_full[i - 4 : i] = [1.0, 0.0, 0.0, 0.0]
        # The arm's bounding sphere (about the world origin, any configuration).
        self._arm_radius = arm_bounding_radius(plant, self.arm, arm_ids, self._inspector)
        # Obstacle geometries: obstacle index, offset from the body origin, radius.
        self._cull_obs_i = np.array([self._obs_index[g] for g in obs_ids], dtype=int)
        self._cull_obs_c = np.array(
            [self._geometry_body[g][1].translation() for g in obs_ids]
        ).reshape(-1, 3)
        self._cull_obs_r = np.array([bounding_radius(self._inspector.GetShape(g)) for g in obs_ids])
        # Per geometry id: (is_arm, obstacle index or arm rank); ties go to the first
        # arm geometry in model order.
        self._id_info = {g: (True, k) for k, g in enumerate(arm_ids)}
        self._id_info.update({g: (False, self._obs_index[g]) for g in obs_ids})
        # Witness geometry in numpy: geometry id -> (R_BG, p_BG).
        self._X_BG = {
            g: (X.rotation().matrix(), X.translation()) for g, (_, X) in self._geometry_body.items()
        }
        self._query = None

    def set_configuration(self, q_arm, obstacles_rows) -> None:
        """Writes the arm's joints and the obstacles' positions (one plant call)."""
        self._pending = None
        if not self._fast_set:
            self.plant.SetPositions(self._plant_context, self.arm, q_arm)
            for body, row in zip(self._bodies, obstacles_rows, strict=True):
                self.plant.SetFreeBodyPose(self._plant_context, body, RigidTransform(row[:3]))
            return
        q = self._q_full
        q[self._arm_q] = q_arm
        rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
        for k in range(3):
            q[self._obs_q + k] = rows[:, k]
        self.plant.SetPositions(self._plant_context, q)

    def _query_object(self):
        """SceneGraph's query object, evaluated once: it reads the current poses."""
        if self._query is None:
            self._query = self.plant.get_geometry_query_input_port().Eval(self._plant_context)
        return self._query

    def widening(self, obstacles_rows) -> np.ndarray:
        """:func:`~stap_drake.avoidance.bounds.widening` of this model's obstacles."""
        rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
        return widening(rows, self._nominal_r)

    def reachable(self, obstacles_rows, max_distance) -> np.ndarray:
        """Per obstacle: may any of its geometry be within ``max_distance`` of the arm?

        The bound: the arm lies in a sphere of radius ``R`` about the world
        origin whatever its configuration, each obstacle geometry in a sphere
        about its centre; an obstacle whose spheres are all farther than
        ``max_distance`` from the arm's cannot hold a pair within it.
        """
        rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
        c = rows[self._cull_obs_i, :3] + self._cull_obs_c
        grown = self.widening(rows)[self._cull_obs_i]
        lower = np.linalg.norm(c, axis=1) - self._cull_obs_r - grown - self._arm_radius
        out = np.zeros(self.num_obstacles, dtype=bool)
        out[self._cull_obs_i[~(lower > max_distance)]] = True
        return out

    def closest_points(self, q_arm, obstacles_rows, max_distance=np.inf) -> list:
        """Per obstacle, the closest arm point (or None beyond ``max_distance``).

        Obstacles out of the arm's reach (:meth:`reachable`) are not queried;
        with none in reach SceneGraph is not asked at all. The result equals
        :meth:`closest_points_full`.
        """
        if not self.reachable(obstacles_rows, max_distance).any():
            return [None] * self.num_obstacles
        if self._compiled is not None:
            return self._closest_points_compiled(q_arm, obstacles_rows, max_distance)
        return self.closest_points_full(q_arm, obstacles_rows, max_distance)

    def closest_points_full(self, q_arm, obstacles_rows, max_distance=np.inf) -> list:
        """:meth:`closest_points` from SceneGraph's pairwise query, without the reach test."""
        self.set_configuration(q_arm, obstacles_rows)
        grown = self.widening(obstacles_rows)
        pairs = self._query_object().ComputeSignedDistancePairwiseClosestPoints(
            max_distance + float(grown.max(initial=0.0))
        )
        # First the winner per obstacle from ids and distances only (cheap),
        # then the witness geometry for the winners alone.
        winner: list = [None] * self.num_obstacles
        key: list = [None] * self.num_obstacles
        info = self._id_info
        for pair in pairs:
            arm_a, k_a = info[pair.id_A]
            rank, i = (k_a, info[pair.id_B][1]) if arm_a else (info[pair.id_B][1], k_a)
            k = (pair.distance, rank)
            if key[i] is None or k < key[i]:
                winner[i], key[i] = pair, k
        best = self._witnesses(winner, obstacles_rows)
        return [None if p is None or p.distance > max_distance else p for p in best]

    def _witnesses(self, winner, obstacles_rows) -> list:
        rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
        grown = self.widening(rows)
        best: list[ClosestPoint | None] = [None] * self.num_obstacles
        for i, pair in enumerate(winner):
            if pair is None:
                continue
            # nhat_BA_W points out of B towards A, also in penetration.
            id_A, id_B = pair.id_A, pair.id_B
            if self._id_info[id_A][0]:
                id_arm, id_obs, p_GA, p_GB = id_A, id_B, pair.p_ACa, pair.p_BCb
                n_away = np.array(pair.nhat_BA_W)
            else:
                id_arm, id_obs, p_GA, p_GB = id_B, id_A, pair.p_BCb, pair.p_ACa
                n_away = -np.array(pair.nhat_BA_W)
            body = self._geometry_body[id_arm][0]
            R_BG, p_BG = self._X_BG[id_arm]
            p_BA = R_BG @ p_GA + p_BG
            X_WB = body.EvalPoseInWorld(self._plant_context)
            R_WB = X_WB.rotation().matrix()
            R_OG, p_OG = self._X_BG[id_obs]
            if self._fast_set:  # the obstacle's pose is its row: p_WO, no rotation
                p_WB = R_OG @ p_GB + p_OG + rows[i, :3]
            else:
                p_WB = (
                    self._bodies[i]
                    .EvalPoseInWorld(self._plant_context)
                    .multiply(R_OG @ p_GB + p_OG)
                )
            best[i] = ClosestPoint(
                float(pair.distance) - grown[i],
                R_WB @ p_BA + X_WB.translation(),
                p_WB + grown[i] * n_away,
                body.index(),
                p_BA,
                n_away,
                R_WB[:, 0],
            )
        return best

    def min_distance(self, q_arm, obstacles_rows) -> float:
        """Smallest signed distance arm-obstacles (inf without obstacles)."""
        pts = self.closest_points(q_arm, obstacles_rows)
        ds = [p.distance for p in pts if p is not None]
        return min(ds) if ds else np.inf

    def arm_segments(self, q_arm, obstacles_rows) -> list:
        """The arm's collision shapes as swept spheres (for the sweep dampers).

        Every capsule, cylinder (as the capsule through its end circles' centres) and
        sphere (a capsule of length 0) of a moving arm body.

        Returns:
            One ``(p_W (2 x 3), J_W (2 x 3 x s), radius)`` per shape: the world
            positions of the axis' two ends, their translational Jacobians w.r.t. the
            arm joints and the radius (m).
        """
        q_arm = np.asarray(q_arm, dtype=float)
        if self._segments_at is not None and np.array_equal(self._segments_at[0], q_arm):
            return self._segments_at[1]  # the arm's shapes depend on its joints alone
        if self._compiled is not None and self._compiled.geo_ids:
            p, J = self._compiled.segments(q_arm)
            out = [(p[k], J[k], radius) for k, radius in zip(*self.segment_order(), strict=True)]
            self._segments_at = (q_arm.copy(), out)
            return out
        self.set_configuration(q_arm, obstacles_rows)
        out = []
        world = self.plant.world_frame()
        for body, ends, radius, _ in self._shapes():
            p = self.plant.CalcPointsPositions(self._plant_context, body.body_frame(), ends, world)
            Jv = self.plant.CalcJacobianTranslationalVelocity(
                self._plant_context, JacobianWrtVariable.kV, body.body_frame(), ends, world, world
            )[:, self._arm_v]
            out.append((p.T, Jv.reshape(2, 3, -1), radius))
        self._segments_at = (q_arm.copy(), out)
        return out

    def segment_arrays(self, q_arm, obstacles_rows):
        """:meth:`arm_segments` as arrays ``(p (k x 2 x 3), J (k x 2 x 3 x s), radii (k))``,
        in the same order."""
        q_arm = np.asarray(q_arm, dtype=float)
        if self._compiled is not None and self._compiled.geo_ids:
            order, radii = self.segment_order()
            p, J = self._compiled.segments(q_arm)
            return p[order], J[order], radii
        segments = self.arm_segments(q_arm, obstacles_rows)
        s = len(self._arm_v)
        k = len(segments)
        return (
            np.array([seg[0] for seg in segments], dtype=float).reshape(k, 2, 3),
            np.array([seg[1] for seg in segments], dtype=float).reshape(k, 2, 3, s),
            np.array([seg[2] for seg in segments], dtype=float),
        )

    def segment_order(self):
        """The shapes of :meth:`arm_segments` in the compiled query: ``(index in the
        query's order (k), radius (k, m))``."""
        if self._segment_order is None:
            rank = {g: k for k, g in enumerate(self._compiled.geo_ids)}
            shapes = self._shapes()
            self._segment_order = (
                np.array([rank[gid] for *_, gid in shapes], dtype=np.int64),
                np.array([radius for _, _, radius, _ in shapes], dtype=float),
            )
        return self._segment_order

    def _shapes(self) -> list:
        """The arm's shapes of :meth:`arm_segments`, listed on first use."""
        if self._segments is None:
            self._segments = arm_shapes(self._arm_ids, self._geometry_body, self._inspector)
        return self._segments

    def frame_origin_in_world(self, frame) -> np.ndarray:
        """World position of ``frame``'s origin at the configuration of the last query."""
        if self._pending is not None:
            self.set_configuration(*self._pending)
        return frame.CalcPoseInWorld(self._plant_context).translation()

    def point_jacobian(self, cp: ClosestPoint) -> np.ndarray:
        """3 x s translational Jacobian of the arm point ``cp`` w.r.t. the arm joints.

        Uses the configuration of the last query.
        """
        if cp.J_W is not None:
            return cp.J_W
        if self._pending is not None:
            self.set_configuration(*self._pending)
        body = self.plant.get_body(cp.body_index)
        Jv = self.plant.CalcJacobianTranslationalVelocity(
            self._plant_context,
            JacobianWrtVariable.kV,
            body.body_frame(),
            cp.p_BA,
            self.plant.world_frame(),
            self.plant.world_frame(),
        )
        return Jv[:, self._arm_v]
