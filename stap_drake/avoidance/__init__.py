"""Obstacle avoidance (eq. 3) with clearance from SceneGraph distance queries.

For every obstacle, SceneGraph gives the signed distance ``d`` between the
obstacle's collision geometry and the closest collision geometry of the arm,
with the witness point ``x_o`` on the arm. The plant gives the translational
Jacobian ``J_o`` of that point on its link. The push is eq. 3:

``v = k_o J_o* xdot_o``,  ``k_o = (d_m / d)^2 - 1`` for ``d < d_m``,

with ``xdot_o`` pointing from the obstacle to the arm and
``||xdot_o|| = max(escape_speed_factor ||xdot_obs||, min_escape_speed)``,
which is larger than the obstacle's speed as eq. 3 asks.

Everything is 3-D: witness points, normals, the 3 x s point Jacobians and
the obstacles' velocities. The escape direction is projected onto the
directions the arm can move its points in (an orthonormal basis ``B`` of
them: the plane z = 0 for the planar arm, R^3 for a spatial one), and the
numeric core gets ``B^T J_o`` and ``B^T xdot_o``: r = 2 rows per close point
for the planar arm, 3 for a spatial one, with no planar special case.

Several obstacles: the literal form sums the pushes of eq. 3 (each acting on
its own closest point); the robust form solves for all close points at once
with one stacked DLS inverse, so one push cannot drive another link into its
obstacle. The planner projects ``v`` into the task's null space.

``avoidance_form: literal`` uses eq. 3 as printed: ``k_o`` grows without bound
(inf at contact). ``robust`` (default) bounds ``k_o`` smoothly by
``max_avoidance_gain``, bounds ``||v||`` smoothly by
``max_avoidance_speed_rad_s`` and reports a *priority* ``gamma`` in [0, 1]
that rises from 0 at ``d = d_m / 2`` to 1 at contact: the planner then
blends from null-space avoidance (the paper) to avoidance over tracking,
since a null-space push alone cannot stop an obstacle that crosses the
end-effector's path.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.geometry import (
    Box,
    Capsule,
    CollisionFilterDeclaration,
    Cylinder,
    Ellipsoid,
    GeometrySet,
    Role,
    Sphere,
)
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import DiagramBuilder

from stap_drake import core, laws
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.scenario import Scenario
from stap_drake.scene import populate_scene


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


class ClearanceModel:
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

    Args:
        scenario: supplies the arm model and the obstacle shapes.
    """

    def __init__(self, scenario: Scenario):
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        self.arm, self._bodies = populate_scene(plant, scenario)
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
        self._arm_v = [
            j
            for ji in plant.GetJointIndices(self.arm)
            for j in range(
                plant.get_joint(ji).velocity_start(),
                plant.get_joint(ji).velocity_start() + plant.get_joint(ji).num_velocities(),
            )
        ]
        self._init_culling(arm_ids, obs_ids)
        self._compiled = self._compile(arm_ids, obs_ids, scenario)
        # The configuration of the last query, when the compiled query left the
        # scratch context unwritten (frame_origin_in_world writes it on demand).
        self._pending = None
        self._segments = None  # arm_segments' shapes, listed on first use

    def _compile(self, arm_ids, obs_ids, scenario):
        """The arrays of :func:`stap_drake.clearance.sphere_clearance`, or None where
        it does not apply (``planner.backend: reference``, an obstacle that is not one
        sphere, an arm shape other than capsule, cylinder or sphere, or an arm without
        a serial chain)."""
        from stap_drake.avoidance import spheres as clearance
        from stap_drake.task.chain import serial_chain

        if scenario.planner.backend != "compiled":  # the reference: SceneGraph, numpy
            return None
        plant, inspector = self.plant, self._inspector
        chain = serial_chain(plant, getattr(scenario, "ee_frame", "ee"))
        if chain is None:
            return None
        local = {int(full): k for k, full in enumerate(self._arm_q)}
        if any(int(i) not in local for i in chain.qidx):
            return None
        qidx = np.array([local[int(i)] for i in chain.qidx], dtype=np.int64)
        kinds = {Sphere: clearance.GEOM_SPHERE, Capsule: clearance.GEOM_CAPSULE}
        kinds[Cylinder] = clearance.GEOM_CYLINDER
        geo = []
        for gid in arm_ids:
            body, X_BG = self._geometry_body[gid]
            shape = inspector.GetShape(gid)
            entry = chain.bodies.get(int(body.index()))
            if entry is None or type(shape) not in kinds:
                return None
            k, X_MB = entry
            half = 0.0 if isinstance(shape, Sphere) else 0.5 * shape.length()
            geo.append((k, X_MB, X_BG.GetAsMatrix4(), kinds[type(shape)], shape.radius(), half))
        per_obstacle = {}
        for gid in obs_ids:
            shape = inspector.GetShape(gid)
            i = self._obs_index[gid]
            if not isinstance(shape, Sphere) or i in per_obstacle or not self._fast_set:
                return None
            per_obstacle[i] = (self._geometry_body[gid][1].translation(), shape.radius())
        if sorted(per_obstacle) != list(range(self.num_obstacles)):
            return None
        order = list(range(self.num_obstacles))
        self._geo_bodies = [self._geometry_body[g][0].index() for g in arm_ids]
        return dict(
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
        )

    def closest_arrays(self, q_arm, obstacles_rows, max_distance):
        """The compiled query's arrays ``(d, g, p_A, p_B, n, J, x_B, p_BA, rows)`` (see
        :func:`stap_drake.clearance.sphere_clearance`), or None without a compiled
        query. The context is written only when a caller needs it."""
        from stap_drake.avoidance.spheres import sphere_clearance

        c = self._compiled
        if c is None:
            return None
        rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
        m, s = self.num_obstacles, len(self._arm_q)
        d = np.empty(m)
        g = np.empty(m, dtype=np.int64)
        pA, pB, n, xB, pBA = (np.empty((m, 3)) for _ in range(5))
        J = np.empty((m, 3, s))
        sphere_clearance(
            np.ascontiguousarray(q_arm, dtype=float),
            *c["chain"],
            *c["geometry"],
            np.ascontiguousarray(rows[:, :3] + c["offsets"]),
            c["radii"],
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
        self._pending = (np.array(q_arm, dtype=float), rows.copy())
        return d, g, pA, pB, n, J, xB, pBA, rows

    def _closest_points_compiled(self, q_arm, obstacles_rows, max_distance) -> list:
        """:meth:`closest_points_full` in closed form (:mod:`stap_drake.clearance`)."""
        d, g, pA, pB, n, J, xB, pBA, _ = self.closest_arrays(q_arm, obstacles_rows, max_distance)
        return [
            None
            if g[i] < 0
            else ClosestPoint(
                float(d[i]), pA[i], pB[i], self._geo_bodies[g[i]], pBA[i], n[i], xB[i], J[i]
            )
            for i in range(self.num_obstacles)
        ]

    def _init_culling(self, arm_ids, obs_ids) -> None:
        """Index arrays for one-call configuration, bounding spheres, id lookups."""
        plant, ctx = self.plant, self._plant_context
        self._q_full = plant.GetPositions(ctx).copy()
        self._arm_q = np.array(
            [
                j
                for ji in plant.GetJointIndices(self.arm)
                for j in range(
                    plant.get_joint(ji).position_start(),
                    plant.get_joint(ji).position_start() + plant.get_joint(ji).num_positions(),
                )
            ],
            dtype=int,
        )
        # A free body's positions are [quaternion (4), p_WB (3)]; obstacles never rotate.
        self._fast_set = all(b.is_floating_base_body() for b in self._bodies)
        self._obs_q = np.array(
            [b.floating_positions_start() + 4 for b in self._bodies] if self._fast_set else [],
            dtype=int,
        )
        for i in self._obs_q:
            self._q_full[i - 4 : i] = [1.0, 0.0, 0.0, 0.0]
        # The arm's bounding sphere (about the world origin, any configuration).
        self._arm_radius = _arm_bounding_radius(plant, self.arm, arm_ids, self._inspector)
        # Obstacle geometries: obstacle index, offset from the body origin, radius.
        self._cull_obs_i = np.array([self._obs_index[g] for g in obs_ids], dtype=int)
        self._cull_obs_c = np.array(
            [self._geometry_body[g][1].translation() for g in obs_ids]
        ).reshape(-1, 3)
        self._cull_obs_r = np.array(
            [_bounding_radius(self._inspector.GetShape(g)) for g in obs_ids]
        )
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

    def reachable(self, obstacles_rows, max_distance) -> np.ndarray:
        """Per obstacle: may any of its geometry be within ``max_distance`` of the arm?

        The bound: the arm lies in a sphere of radius ``R`` about the world
        origin whatever its configuration, each obstacle geometry in a sphere
        about its centre; an obstacle whose spheres are all farther than
        ``max_distance`` from the arm's cannot hold a pair within it.
        """
        rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
        c = rows[self._cull_obs_i, :3] + self._cull_obs_c
        lower = np.linalg.norm(c, axis=1) - self._cull_obs_r - self._arm_radius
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
        pairs = self._query_object().ComputeSignedDistancePairwiseClosestPoints(max_distance)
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
        return self._witnesses(winner, obstacles_rows)

    def link_points(self, q_arm, obstacles_rows, max_distance) -> list:
        """Per obstacle, the closest point of every arm body within ``max_distance``.

        Round 7's per-link dampers (``damper_pairs: links``): one damper per link and
        obstacle, so the damper set does not change when the closest point moves from
        one link to the next. Compiled in closed form where :meth:`closest_points` is
        (:func:`stap_drake.clearance.sphere_link_clearance`), else from SceneGraph's
        pairwise query (every arm-obstacle pair within ``max_distance``).

        Returns:
            Per obstacle a list of ``(distance, n_away_W, J_W)`` (m, unit normal from
            the obstacle towards the arm, 3 x s Jacobian of the arm witness), one per
            arm body, bodies in model order.
        """
        out: list = [[] for _ in range(self.num_obstacles)]
        if not self.reachable(obstacles_rows, max_distance).any():
            return out
        c = self._compiled
        if c is not None:
            from stap_drake.avoidance.spheres import sphere_link_clearance

            rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
            m, s, G = self.num_obstacles, len(self._arm_q), len(self._geo_bodies)
            d, n, J = np.empty((m, G)), np.empty((m, G, 3)), np.empty((m, G, 3, s))
            sphere_link_clearance(
                np.ascontiguousarray(q_arm, dtype=float), *c["chain"], *c["geometry"],
                np.ascontiguousarray(rows[:, :3] + c["offsets"]), c["radii"],
                float(max_distance), d, n, J,
            )  # fmt: skip
            for i in range(m):
                best: dict = {}
                for g in np.flatnonzero(np.isfinite(d[i])):
                    body = self._geo_bodies[g]
                    if body not in best or d[i, g] < best[body][0]:
                        best[body] = (float(d[i, g]), n[i, g], J[i, g])
                out[i] = [best[b] for b in sorted(best, key=int)]
            return out
        self.set_configuration(q_arm, obstacles_rows)
        pairs = self._query_object().ComputeSignedDistancePairwiseClosestPoints(max_distance)
        winner: dict = {}
        for pair in pairs:
            arm_a = self._id_info[pair.id_A][0]
            i = self._id_info[pair.id_B if arm_a else pair.id_A][1]
            body = self._geometry_body[pair.id_A if arm_a else pair.id_B][0].index()
            if (i, body) not in winner or pair.distance < winner[i, body].distance:
                winner[i, body] = pair
        for (i, _), pair in sorted(winner.items(), key=lambda kv: (kv[0][0], int(kv[0][1]))):
            cp = self._witnesses([pair if j == i else None for j in range(self.num_obstacles)],
                                 obstacles_rows)[i]  # fmt: skip
            out[i].append((cp.distance, cp.n_away_W, self.point_jacobian(cp)))
        return out

    def _witnesses(self, winner, obstacles_rows) -> list:
        rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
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
                float(pair.distance),
                R_WB @ p_BA + X_WB.translation(),
                p_WB,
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
        """The arm's collision shapes as swept spheres (round 8's sweep dampers).

        Every capsule, cylinder (as the capsule through its end circles' centres) and
        sphere (a capsule of length 0) of a moving arm body.

        Returns:
            One ``(p_W (2 x 3), J_W (2 x 3 x s), radius)`` per shape: the world
            positions of the axis' two ends, their translational Jacobians w.r.t. the
            arm joints and the radius (m).
        """
        if self._segments is None:
            self._segments = []
            # In model order (bodies, then geometry ids): the QP sees its rows in a fixed
            # order whatever the set's iteration order.
            for gid in sorted(self._arm_ids, key=lambda g: g.get_value()):
                body, X_BG = self._geometry_body[gid]
                shape = self._inspector.GetShape(gid)
                if isinstance(shape, Capsule | Cylinder):
                    half, radius = 0.5 * shape.length(), shape.radius()
                elif isinstance(shape, Sphere):
                    half, radius = 0.0, shape.radius()
                else:
                    continue
                ends = np.column_stack([X_BG @ [0.0, 0.0, -half], X_BG @ [0.0, 0.0, half]])
                self._segments.append((body, ends, radius))
            self._segments.sort(key=lambda e: int(e[0].index()))
        self.set_configuration(q_arm, obstacles_rows)
        out = []
        world = self.plant.world_frame()
        for body, ends, radius in self._segments:
            p = self.plant.CalcPointsPositions(self._plant_context, body.body_frame(), ends, world)
            Jv = self.plant.CalcJacobianTranslationalVelocity(
                self._plant_context, JacobianWrtVariable.kV, body.body_frame(), ends, world, world
            )[:, self._arm_v]
            out.append((p.T, Jv.reshape(2, 3, -1), radius))
        return out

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


@dataclass
class AvoidanceTerm:
    v: np.ndarray  # joint-space push, rad/s
    k_o: float  # largest gain over obstacles
    clearance: float  # smallest signed distance, m
    priority: float  # gamma in [0, 1] (robust form); 0 in the literal form


@dataclass
class AvoidanceRows:
    """The avoidance data the numeric core takes (see ``stap_drake.core.avoidance_velocity``)."""

    J_obs: np.ndarray  # (r k) x s: stacked Jacobians of the k close points, task units/rad
    xdot_obs: np.ndarray  # r k: stacked gain-weighted escape velocities k_o xdot_o
    k_o: float  # largest gain over obstacles
    clearance: float  # smallest signed distance, m
    #: gamma in [0, 1] (robust form); 0 in the literal form; passing form: in [0, 2],
    #: 1 + urgency where a contact is imminent (see ``core.passing_velocity``); damper
    #: form: the number ``K`` of damper rows at the end of ``J_obs`` (``core.AVOID_DAMPER``).
    priority: float


class Avoidance:
    """Computes eq. 3 for all obstacles; see the module docstring."""

    def __init__(self, scenario: Scenario):
        p = scenario.planner
        self._p = p
        self._model = ClearanceModel(scenario)
        if p.avoidance_form not in AVOIDANCE_FORMS:
            raise ValueError(
                f"planner.avoidance_form: {p.avoidance_form!r} is not one of {AVOIDANCE_FORMS}"
            )
        self._form = p.avoidance_form
        self._robust = p.avoidance_form in ("robust", "passing", "damper")
        self._s = self._model.plant.num_positions(self._model.arm)
        self._unit = p.task_length_unit_m
        # Queries reach out far enough for the clearance diagnostic.
        self._reach = max(4.0 * p.d_m_m, 0.3)
        # Orthonormal basis B (3 x r) of the directions the arm moves its points in;
        # the core gets B^T J_o and B^T xdot_o (r rows per close point).
        self._B = arm_motion_basis(self._model)
        self._P = self._B @ self._B.T
        # The chain's anchors (passing form): its welded root and the end effector.
        plant = self._model.plant
        self._ee_frame = plant.GetFrameByName("ee", self._model.arm)
        root = plant.get_body(plant.GetBodyIndices(self._model.arm)[0])
        self._model.set_configuration(
            np.zeros(self._s), np.zeros((self._model.num_obstacles, OBSTACLE_STRIDE))
        )
        self._p_base = self._model.frame_origin_in_world(root.body_frame())
        #: Robust and literal forms: the rows from the compiled query where it applies
        #: (:mod:`stap_drake.clearance`; same rows as :meth:`_reference_rows`).
        self.compiled_rows = self._model._compiled is not None
        if self.compiled_rows:  # compile (or load) now, not in the first period
            self._B_c, self._P_c = np.ascontiguousarray(self._B), np.ascontiguousarray(self._P)
            self._compiled_rows(
                np.zeros(self._s), np.zeros((self._model.num_obstacles, OBSTACLE_STRIDE))
            )

    @property
    def block_rows(self) -> int:
        """Rows of ``J_obs`` per close point: 2 for the planar arm (z = 0), 3 spatial."""
        return self._B.shape[1]

    @property
    def core_mode(self) -> int:
        """How the numeric core combines the rows (``stap_drake.core.AVOID_*``)."""
        if self._form == "passing":
            return core.AVOID_PASSING
        if self._form == "damper":
            return core.AVOID_DAMPER
        return core.AVOID_STACKED if self._robust else core.AVOID_SUMMED

    def rows(self, q, obstacles_rows, qdot=None) -> AvoidanceRows:
        """The clearance queries of eq. 3: the close points' rows for the numeric core.

        Args:
            q: joint positions, rad.
            obstacles_rows: one row per obstacle, ``[p_WO (3), v_WO (3), radius]``.
            qdot: joint velocities (the ``passing`` form uses the arm points' own
                velocities; zero if None).

        Returns:
            The :class:`AvoidanceRows`.
        """
        if self._form in ("passing", "damper"):
            return self._passing_rows(q, obstacles_rows, qdot, self._form == "damper")
        if self.compiled_rows:
            rows_ = self._compiled_rows(q, obstacles_rows)
            if rows_ is not None:
                return rows_
        return self._reference_rows(q, obstacles_rows)

    def _compiled_rows(self, q, obstacles_rows):
        """:meth:`_reference_rows` on the compiled query (:func:`stap_drake.clearance.
        stacked_rows`); None where it does not apply or an escape needs the reference."""
        from stap_drake.avoidance.spheres import stacked_rows

        model = self._model
        if not model.reachable(obstacles_rows, self._reach).any():
            return AvoidanceRows(np.zeros((0, self._s)), np.zeros(0), 0.0, np.inf, 0.0)
        arrays = model.closest_arrays(q, obstacles_rows, self._reach)
        if arrays is None:
            return None
        d, g, pA, _, n, J, xB, _, rows = arrays
        p, r = self._p, self._B.shape[1]
        J_out = np.empty((r * len(d), self._s))
        x_out = np.empty(r * len(d))
        scalars = np.empty(3)
        count = stacked_rows(
            d, g, pA, n, J, xB, rows, self._B_c, self._P_c, self._unit, p.d_m_m, self._robust,
            p.max_avoidance_gain, p.priority_fraction, p.escape_speed_factor,
            p.min_escape_speed_m_s, J_out, x_out, scalars,
        )  # fmt: skip
        if count < 0:
            return None
        k_max, clearance, priority = (float(v) for v in scalars)
        return AvoidanceRows(J_out[: r * count], x_out[: r * count], k_max, clearance, priority)

    def _reference_rows(self, q, obstacles_rows) -> AvoidanceRows:
        """:meth:`rows` of the robust and literal forms, in numpy on ClosestPoint objects."""
        p = self._p
        k_max, priority = 0.0, 0.0
        points = self._model.closest_points(q, obstacles_rows, self._reach)
        ds = [cp.distance for cp in points if cp is not None]
        clearance = min(ds) if ds else np.inf
        J_rows, xdot_rows = [], []
        for cp, row in zip(points, obstacles_rows, strict=True):
            if cp is None or cp.distance >= p.d_m_m:
                continue
            if self._robust:
                k_lit = (p.d_m_m / max(cp.distance, 1e-9)) ** 2 - 1.0 if cp.distance > 0 else np.inf
                k_o = p.max_avoidance_gain * np.tanh(k_lit / p.max_avoidance_gain)
                priority = max(
                    priority,
                    float(np.clip(1.0 - cp.distance / (p.priority_fraction * p.d_m_m), 0.0, 1.0))
                    ** 2,
                )
            else:
                k_o = laws.avoidance_gain(cp.distance, p.d_m_m)
            speed = max(p.escape_speed_factor * np.linalg.norm(row[3:6]), p.min_escape_speed_m_s)
            xdot_o = self._B.T @ (speed * escape_direction(cp, row, self._P)) / self._unit
            J_rows.append(self._B.T @ self._model.point_jacobian(cp) / self._unit)
            xdot_rows.append(k_o * xdot_o)
            k_max = max(k_max, k_o)
        J_obs = np.vstack(J_rows) if J_rows else np.zeros((0, self._s))
        xdot_obs = np.concatenate(xdot_rows) if xdot_rows else np.zeros(0)
        return AvoidanceRows(J_obs, xdot_obs, float(k_max), float(clearance), float(priority))

    def _passing_rows(self, q, obstacles_rows, qdot, dampers=False) -> AvoidanceRows:
        """Rows of the ``passing`` form (docs/AVOIDANCE.md): let the obstacle pass.

        Per close point: the gain of the robust form on the distance the
        obstacle will have after ``avoidance_horizon_s`` at its closing speed
        (a time-to-contact gain), the direction of :func:`passing_direction`,
        and the priority of the robust form on that distance (the core scales
        it by how much of the escape the task's null space cannot give).

        With ``dampers`` (the ``damper`` form, round 6) every point closer than
        ``damper_influence_m`` also gets a velocity damper (Faverjon & Tournassoud):
        the row ``a = n^T J_o`` and the bound ``b = n^T xdot_obs - xi (d - d_s) /
        (d_i - d_s)`` of ``a qdot >= b``, the separation rate ``d' = n^T (J_o qdot -
        xdot_obs)`` at least ``-xi (d - d_s) / (d_i - d_s)``. The rows are then the
        escape rows (``r`` per point; zero for a point that has a damper and no
        escape, and with ``damper_nominal: none``), followed by one damper row per
        point; the priority is 0 (the QP decides what the task gives up).
        """
        p = self._p
        qdot = np.zeros(self._s) if qdot is None else np.asarray(qdot, dtype=float)
        points = self._model.closest_points(q, obstacles_rows, self._reach)
        ds = [cp.distance for cp in points if cp is not None]
        clearance = min(ds) if ds else np.inf
        B, unit = self._B, self._unit
        p_ee = None
        J_rows, xdot_rows, k_max, priority, urgency = [], [], 0.0, 0.0, 0.0
        a_rows, b_rows = [], []
        for cp, row in zip(points, obstacles_rows, strict=True):
            if cp is None:
                continue
            J_m = B.T @ self._model.point_jacobian(cp)  # m/rad, r x s
            n = B.T @ cp.n_away_W
            n_hat = n / max(np.linalg.norm(n), 1e-12)
            # The obstacle's velocity relative to the arm point, and its closing speed.
            u = B.T @ row[3:6] - J_m @ qdot
            closing = max(0.0, float(u @ n_hat))
            d_eff = cp.distance - closing * p.avoidance_horizon_s
            has_damper = dampers and cp.distance < p.damper_influence_m
            escape = d_eff < p.d_m_m and not (dampers and p.damper_nominal == "none")
            if dampers and (has_damper or escape):
                # One damper row per point that has rows; 0 >= -1 (never binds) without one.
                a_rows.append(n_hat @ J_m / unit if has_damper else np.zeros(self._s))
                b_rows.append(
                    damper_bound(cp.distance, n_hat, row[3:6], B, p) / unit if has_damper else -1.0
                )
            if not escape:
                if has_damper:  # a damper without an escape: zero escape rows
                    J_rows.append(np.zeros((B.shape[1], self._s)))
                    xdot_rows.append(np.zeros(B.shape[1]))
                continue
            k_lit = (p.d_m_m / d_eff) ** 2 - 1.0 if d_eff > 0 else np.inf
            k_o = p.max_avoidance_gain * np.tanh(k_lit / p.max_avoidance_gain)
            if p_ee is None:
                p_ee = self._model.frame_origin_in_world(self._ee_frame)
            e = passing_direction(
                n,
                u,
                [B.T @ (self._p_base - row[:3]), B.T @ (p_ee - row[:3])],
                cp.distance,
                p.d_m_m,
            )
            if e is None:  # the normal points where the arm cannot move
                e = B.T @ escape_direction(cp, row, self._P)
            speed = max(p.escape_speed_factor * np.linalg.norm(row[3:6]), p.min_escape_speed_m_s)
            R = escape_metric(n_hat, p.passing_normal_weight)
            J_rows.append(R @ J_m / unit)
            xdot_rows.append(R @ (k_o * speed * e) / unit)
            priority = max(
                priority,
                float(np.clip(1.0 - d_eff / (p.priority_fraction * p.d_m_m), 0.0, 1.0)) ** 2,
            )
            # Urgency: contact within avoidance_urgency_s at the closing speed
            # (d <= 0: contact now); the escape then takes all the joints.
            if cp.distance <= 0.0:
                urgency = 1.0
            elif closing > 0.0:
                tau = cp.distance / closing
                urgency = max(urgency, float(np.clip(1.0 - tau / p.avoidance_urgency_s, 0, 1)))
            k_max = max(k_max, k_o)
        if dampers:
            if p.damper_pairs == "links":  # round 7: a damper per link and obstacle
                a_rows, b_rows = self._link_dampers(q, obstacles_rows)
            if p.damper_sweep_horizon_s > 0.0:  # round 8: clear the paths ahead
                a_sweep, b_sweep = self._sweep_dampers(q, obstacles_rows)
                a_rows, b_rows = a_rows + a_sweep, b_rows + b_sweep
            J_obs = np.vstack(J_rows + a_rows) if a_rows or J_rows else np.zeros((0, self._s))
            xdot_obs = np.concatenate(xdot_rows + [np.array(b_rows)])
            # The core reads the number of damper rows from the priority slot.
            return AvoidanceRows(J_obs, xdot_obs, float(k_max), float(clearance), len(a_rows))
        J_obs = np.vstack(J_rows) if J_rows else np.zeros((0, self._s))
        xdot_obs = np.concatenate(xdot_rows) if xdot_rows else np.zeros(0)
        # The core reads priority + urgency (in [0, 2]; core.passing_velocity).
        # An imminent contact has full priority.
        priority = 1.0 + urgency if urgency > 0.0 else priority
        return AvoidanceRows(J_obs, xdot_obs, float(k_max), float(clearance), float(priority))

    def _link_dampers(self, q, obstacles_rows):
        """Round 7's damper rows: ``(a_rows, b_rows)``, one per arm body within
        ``damper_influence_m`` of an obstacle (:meth:`ClearanceModel.link_points`), with
        the row and bound of :meth:`_passing_rows`' dampers."""
        p, B, unit = self._p, self._B, self._unit
        a_rows, b_rows = [], []
        links = self._model.link_points(q, obstacles_rows, p.damper_influence_m)
        for pairs, row in zip(links, obstacles_rows, strict=True):
            for d, n_W, J_W in pairs:
                if d >= p.damper_influence_m:
                    continue
                n = B.T @ n_W
                n_hat = n / max(np.linalg.norm(n), 1e-12)
                a_rows.append(n_hat @ (B.T @ J_W) / unit)
                b_rows.append(damper_bound(d, n_hat, row[3:6], B, p) / unit)
        return a_rows, b_rows

    def _sweep_dampers(self, q, obstacles_rows):
        """Round 8's sweep dampers: ``(a_rows, b_rows)`` that clear each obstacle's path
        ahead of it before it gets there (docs/AVOIDANCE.md, "Round 8").

        Per obstacle moving at ``v`` from ``c``: the path ahead is the ray
        ``c + v t``, ``0 < t <= damper_sweep_horizon_s``, and an arm shape is in its way
        where its axis comes within ``R = r_o + r_link + d_s`` of the ray's line
        (``d_s = damper_safety_m``). It leaves the path on the side of the line
        where the chain's anchors (its welded root and the end effector) are: with
        ``L = I - v^ v^T``, ``s = normalize(L(p_0 - c)/|L(p_0 - c)| + L(p_E - c)/|L(p_E -
        c)|)`` (as :func:`passing_direction`; no rows where the anchors lie on both
        sides, ``|a| < 0.2``). For the planar arm this side is forced: the obstacle
        cannot carry a cut of the chain past itself, so every cut ahead of it must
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
        """
        p, B, unit = self._p, self._B, self._unit
        rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
        moving = [row for row in rows if np.linalg.norm(self._P @ row[3:6]) >= SWEEP_MIN_SPEED_M_S]
        if not moving:
            return [], []
        segments = self._model.arm_segments(q, obstacles_rows)
        anchors = (self._p_base, self._model.frame_origin_in_world(self._ee_frame))
        a_rows, b_rows = [], []
        for row in moving:
            for _, side, J_p, rate in sweep_rows(
                segments, row, anchors, self._P, p.damper_safety_m, p.damper_sweep_horizon_s
            ):
                a_rows.append(SWEEP_ROW_WEIGHT * (B.T @ side) @ (B.T @ J_p) / unit)
                b_rows.append(SWEEP_ROW_WEIGHT * rate / unit)
        return a_rows, b_rows

    def compute(
        self, q, obstacles_rows, qdot=None, null_projector=None, weights=None
    ) -> AvoidanceTerm:
        """The joint-space push ``v`` (numpy reference of the core's avoidance solve).

        Robust form: all close points at once (stacked DLS), so one obstacle's
        push cannot drive another link into its own obstacle, as summed pushes
        can; ``||v||`` bounded smoothly. Literal form: eq. 3 per obstacle, summed.
        Passing form: the escape solved for inside the task's null space
        (``null_projector``, identity if None), the rest only with priority.

        Args:
            q, obstacles_rows, qdot: as for :meth:`rows`.
            null_projector: the task's ``I - J* J`` (passing form).
            weights: joint-limit weights (passing form; None: unweighted).

        Returns:
            The :class:`AvoidanceTerm` (its priority as the planner applies it).
        """
        r = self.rows(q, obstacles_rows, qdot)
        if self._form == "damper":  # the escape part (the QP needs the task: core.plan_core)
            m = r.J_obs.shape[0] - core.damper_rows(r.priority, r.J_obs.shape[0])
            r = AvoidanceRows(r.J_obs[:m], r.xdot_obs[:m], r.k_o, r.clearance, 0.0)
        if self._form in ("passing", "damper"):
            N = np.eye(self._s) if null_projector is None else np.asarray(null_projector)
            box = None
            if self._p.passing_speed_bound == "box":
                plant, arm = self._model.plant, self._model.arm
                limits = plant.GetVelocitiesFromArray(arm, plant.GetVelocityUpperLimits())
                box = np.minimum(self._p.passing_max_speed_rad_s, self._p.limit_fraction * limits)
            v, gamma, _ = core.passing_velocity(
                r.J_obs,
                r.xdot_obs,
                self._p.lambda_sq,
                N,
                r.priority,
                self._p.passing_max_speed_rad_s,
                weights,
                self._p.passing_escape == "trust_region",
                box,
            )
            return AvoidanceTerm(v, r.k_o, r.clearance, gamma)
        v = core.avoidance_velocity(
            r.J_obs,
            r.xdot_obs,
            self._p.lambda_sq,
            self.core_mode,
            self.block_rows,
            self._p.max_avoidance_speed_rad_s,
        )
        return AvoidanceTerm(v, r.k_o, r.clearance, r.priority)


#: Earlier rounds of the damper form as overrides of its defaults (round 9; docs/
#: AVOIDANCE.md): round 6 (linear dampers on the reference, the passing escape as the
#: nominal motion, d_s 10 mm), round 7 (round 8 without the sweep dampers) and round 8
#: (a fixed 15 mm safety distance).
ROUND6 = (
    "{planner: {avoidance_form: damper, damper_filter: false, damper_profile: linear, "
    "damper_nominal: passing, damper_safety_m: 0.01, damper_safety_min_m: 0.01, "
    "damper_sweep_horizon_s: 0.0}}"
)
ROUND7 = (
    "{planner: {avoidance_form: damper, damper_safety_min_m: 0.015, damper_sweep_horizon_s: 0.0}}"
)
ROUND8 = "{planner: {avoidance_form: damper, damper_safety_min_m: 0.015}}"

#: The selectable forms (``PlannerParams.avoidance_form``).
AVOIDANCE_FORMS = ("robust", "literal", "passing", "damper")


#: Sweep dampers (round 8, ``Avoidance._sweep_dampers``): the time before the
#: obstacle's arrival by which a shape is to be clear of its path (s), the shortest
#: time a row plans with (s), the weight of the rows against the contact dampers, and
#: the slowest obstacle that gets them (m/s).
SWEEP_LEAD_S = 0.1
SWEEP_MIN_S = 0.05
SWEEP_ROW_WEIGHT = 0.3
SWEEP_MIN_SPEED_M_S = 1e-3
SWEEP_MIN_LEVER_M = 1e-3


def sweep_rows(segments, row, anchors, P, d_s, horizon) -> list:
    """The sweep dampers of one obstacle (``Avoidance._sweep_dampers``, unweighted, m).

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


#: Braking damper profile: inside this time (s) at the allowed speed from ``damper_safety_m``
#: the allowance is linear in the distance (the braking curve's slope is unbounded there).
DAMPER_BRAKE_TAU_S = 0.05


def contact_safety(speed, p) -> float:
    """A contact damper's safety distance (m) against an obstacle moving at ``speed``
    (m/s): ``min(damper_safety_m, damper_safety_min_m + damper_safety_time_s * speed)``.

    The margin is the distance the obstacle covers in ``tau = damper_safety_time_s``
    (the arm's reaction: its joints get to the damper's speed under their acceleration
    limits, and the dampers act on the planned velocity a period late), on top of
    ``d_0``, and never above round 8's fixed ``damper_safety_m``. A slow obstacle is held
    closer, so the postures it traps (fig11: an obstacle in the crook of two links, held
    at ``d_s`` from both) are narrower.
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

    ``damper_profile: linear`` (round 6, Faverjon-Tournassoud): ``xi (d - d_s) / (d_i -
    d_s)`` with ``d_s = damper_safety_m``. ``braking`` (round 7): ``min(sqrt(2 a_b x),
    x / tau)`` with ``x = d - d_s``, ``a_b = damper_brake_m_s2``, ``tau =
    DAMPER_BRAKE_TAU_S`` (``x / tau`` for ``x < 0``): the speed from which a constant
    deceleration ``a_b`` stops the approach at ``d_s``. An obstacle passing at a safe
    distance is not pushed against while it is still far (the linear profile makes every
    link within ``d_i`` run ahead of an obstacle faster than ``xi``); near contact the
    demand is what the arm's acceleration can meet.
    """
    x = d - (p.damper_safety_m if d_s is None else d_s)
    if p.damper_profile == "braking":
        if x <= 0.0:
            return x / DAMPER_BRAKE_TAU_S
        return min(math.sqrt(2.0 * p.damper_brake_m_s2 * x), x / DAMPER_BRAKE_TAU_S)
    return p.damper_speed_m_s * damper_ratio(d, p)


def damper_ratio(d, p) -> float:
    """The velocity damper's share ``(d - d_s) / (d_i - d_s)`` of ``damper_speed_m_s``
    at the distance ``d`` (m): the separation rate the damper allows is at least
    ``-xi`` times it (negative inside ``d_s``: the point must move away)."""
    return (d - p.damper_safety_m) / (p.damper_influence_m - p.damper_safety_m)


def escape_metric(n, weight) -> np.ndarray:
    """The passing form's metric on one close point's escape rows (round 5).

    The escape is the least-squares step ``min |A v - x|^2`` over the stacked
    point rows (within the speed bound). That measures an error along the
    contact normal ``n`` and one across it alike, but they are not alike: along
    ``n`` the error decides whether the point approaches the obstacle, across it
    only how fast the obstacle passes. Where a point's rows move it well in one
    direction only (the task held, a short lever to the base) the closest step to a
    lateral escape ``x`` can move the point *into* the obstacle (measured: 100-240
    mm/s towards it at 55 mm on tuning crossing 612 #5, which then collided). The
    metric ``|R (A v - x)|^2`` with

        ``R = I + (weight - 1) n n^T``

    costs an error along ``n`` ``weight^2`` times one across it; the planner
    applies ``R`` to the point's rows and demand (``R A``, ``R x``), so the core's
    solve is unchanged. ``weight = 1`` is rounds 2-4.

    Args:
        n: unit contact normal (motion-space coordinates, r).
        weight: ``passing_normal_weight`` (>= 1).

    Returns:
        ``R`` (r x r, symmetric, eigenvalues ``weight`` along ``n`` and 1 across).
    """
    return np.eye(len(n)) + (float(weight) - 1.0) * np.outer(n, n)


def anchors_side(L, anchors) -> np.ndarray:
    """``sum_i L x_i / |L x_i|`` over the anchors' offsets ``x_i`` from the obstacle
    (``L``: the projector across its path): points to the side of the path where the
    chain's root and end effector are; short (below 0.2 for two anchors) where they
    lie on both sides. An anchor on the path adds nothing."""
    a = np.zeros(L.shape[0])
    for x in anchors:
        lx = L @ x
        if np.linalg.norm(lx) > 1e-9:
            a += lx / np.linalg.norm(lx)
    return a


def passing_direction(n, u, anchors, d, d_m, min_speed=1e-3):
    """Escape direction that lets the obstacle pass (``passing`` form), or None.

    Across the relative velocity ``u`` (the obstacle's, relative to the arm
    point), towards the side of the obstacle's path where the chain's anchors
    (its root and its end effector) are: the chain can be cleared from the
    path on that side without moving the anchors. Blended with the contact
    normal by how head-on the obstacle comes, and back to the normal near
    contact (``d < d_m / 4``).

    Args:
        n: contact normal, obstacle to arm (motion-space coordinates).
        u: obstacle velocity relative to the arm point (same coordinates), m/s.
        anchors: anchor positions minus the obstacle centre.
        d: signed distance, m.
        d_m: critical distance, m.
        min_speed: below this relative speed the normal is used.

    Returns:
        A unit vector, or None if the normal has no part the arm can move along.
    """
    nn = np.linalg.norm(n)
    if nn < 0.3:
        return None
    n = n / nn
    su = np.linalg.norm(u)
    if su < min_speed:
        return n
    uh = u / su
    L = np.eye(len(u)) - np.outer(uh, uh)
    side = L @ anchors_side(L, anchors)
    if np.linalg.norm(side) < 0.2:
        # Anchors on both sides of the path: the normal's side across it.
        side = L @ n if np.linalg.norm(L @ n) > 0.1 else n
    side = side / np.linalg.norm(side)
    head = max(0.0, float(uh @ n))  # 1: the obstacle comes straight at the point
    near = float(np.clip(d / (0.25 * d_m), 0.0, 1.0))
    w = head * near
    e = w * side + (1.0 - w) * n
    ne = np.linalg.norm(e)
    return e / ne if ne > 0.1 else n


def motion_projector(J: np.ndarray, rtol: float = 1e-6) -> np.ndarray:
    """3 x 3 orthogonal projector onto the range of a translational Jacobian ``J`` (3 x k).

    Args:
        J: translational Jacobian(s), stacked side by side (any length unit).
        rtol: singular values below ``rtol`` times the largest count as zero.

    Returns:
        ``U_r U_r^T`` with ``U_r`` the left singular vectors of the kept values.
    """
    U, sv, _ = np.linalg.svd(np.asarray(J, dtype=float), full_matrices=False)
    if sv.size == 0 or sv[0] <= 0.0:
        return np.zeros((3, 3))
    U_r = U[:, sv > rtol * sv[0]]
    return U_r @ U_r.T


def arm_motion_basis(model: ClearanceModel, seed: int = 0) -> np.ndarray:
    """Orthonormal basis (3 x r) of the directions the arm moves its points in.

    The range of the translational Jacobians of every arm body's origin (side
    by side) at a random configuration inside the joint limits (generic, so
    not singular): the plane z = 0 for the planar arm (r = 2), all of R^3 for
    a spatial one. A range spanned by coordinate axes gets those axes exactly
    (so the planar arm's maths is its x, y rows, without round-off).

    Args:
        model: the clearance model (its plant holds the arm).
        seed: seed of the configuration.

    Returns:
        The 3 x r basis ``B``; ``B B^T`` projects onto the range.
    """
    plant, arm = model.plant, model.arm
    lo = np.maximum(plant.GetPositionsFromArray(arm, plant.GetPositionLowerLimits()), -np.pi)
    hi = np.minimum(plant.GetPositionsFromArray(arm, plant.GetPositionUpperLimits()), np.pi)
    q = np.random.default_rng(seed).uniform(0.9 * lo + 0.1 * hi, 0.1 * lo + 0.9 * hi)
    model.set_configuration(q, np.zeros((model.num_obstacles, OBSTACLE_STRIDE)))
    blocks = [
        model.point_jacobian(ClosestPoint(0.0, None, None, index, np.zeros(3), None, None))
        for index in plant.GetBodyIndices(arm)
    ]
    P = motion_projector(np.hstack(blocks))
    rank = int(round(np.trace(P)))
    axes = [i for i in range(3) if abs(P[i, i] - 1.0) < 1e-9]
    if len(axes) == rank and np.allclose(
        P, np.diag([float(i in axes) for i in range(3)]), atol=1e-9
    ):
        return np.eye(3)[:, axes]
    U, _, _ = np.linalg.svd(P)
    return U[:, :rank]


def escape_direction(cp: ClosestPoint, row, P: np.ndarray) -> np.ndarray:
    """Unit 3-D direction that takes the arm point away from the obstacle.

    Normally the contact normal ``n`` (obstacle -> arm) projected onto the
    directions the arm moves in (``P``, from :func:`arm_motion_basis`; for
    the planar arm the normal's in-plane part). When that projection is
    small (the normal points where the arm cannot go: an obstacle above the
    planar arm, or centred on a link's axis), the push is perpendicular to
    the link inside those directions, on the obstacle's far side, or else
    opposite to the obstacle's velocity. The DLS inverse of the point's
    Jacobian then finds the joint motion that comes closest to it.

    Args:
        cp: the closest point.
        row: the obstacle's row ``[p_WO (3), v_WO (3), radius]``.
        P: 3 x 3 projector onto the directions the arm can move in.

    Returns:
        A unit 3-vector in world coordinates (zero only if ``P`` is zero).
    """
    n = P @ cp.n_away_W
    if np.linalg.norm(n) > 0.3:
        return n / np.linalg.norm(n)
    a = cp.axis_W / max(np.linalg.norm(cp.axis_W), 1e-12)
    # Movable directions perpendicular to the link.
    Q = P @ (np.eye(3) - np.outer(a, a))
    side = Q @ (cp.p_WA - row[:3])
    if np.linalg.norm(side) > 1e-6:
        return side / np.linalg.norm(side)
    w = Q @ row[3:6]
    if np.linalg.norm(w) > 1e-12:
        return -w / np.linalg.norm(w)
    U, sv, _ = np.linalg.svd(Q)
    return U[:, 0] if sv[0] > 1e-9 else np.zeros(3)


def _bounding_radius(shape) -> float:
    """Radius of a sphere about the geometry's origin that holds ``shape`` (inf: unknown)."""
    if isinstance(shape, Sphere):
        return shape.radius()
    if isinstance(shape, Capsule):
        return 0.5 * shape.length() + shape.radius()
    if isinstance(shape, Cylinder):
        return float(np.hypot(0.5 * shape.length(), shape.radius()))
    if isinstance(shape, Box):
        return 0.5 * float(np.linalg.norm([shape.width(), shape.depth(), shape.height()]))
    if isinstance(shape, Ellipsoid):
        return max(shape.a(), shape.b(), shape.c())
    return np.inf


def _arm_bounding_radius(plant, arm, arm_ids, inspector) -> float:
    """Radius of a sphere about the world origin holding the arm's geometry in any configuration.

    Along the chain from the world to a body, each revolute or weld joint
    keeps the child's origin within ``|p_PF| + |p_CM|`` (its frames' offsets)
    of the parent's: the sum over the chain plus the geometry's own sphere
    bounds every point. Any other joint type (or a floating arm): inf.
    """
    joint_of_child = {}
    for ji in plant.GetJointIndices(arm):
        joint = plant.get_joint(ji)
        if joint.type_name() not in ("revolute", "weld"):
            return np.inf
        joint_of_child[joint.child_body().index()] = joint
    world = plant.world_body().index()

    def reach(body_index) -> float:
        total = 0.0
        while body_index != world:
            joint = joint_of_child.get(body_index)
            if joint is None:
                return np.inf
            total += np.linalg.norm(joint.frame_on_parent().GetFixedPoseInBodyFrame().translation())
            total += np.linalg.norm(joint.frame_on_child().GetFixedPoseInBodyFrame().translation())
            body_index = joint.parent_body().index()
        return total

    radius = 0.0
    for gid in arm_ids:
        body = plant.GetBodyFromFrameId(inspector.GetFrameId(gid))
        X_BG = inspector.GetPoseInFrame(gid)
        radius = max(
            radius,
            reach(body.index())
            + np.linalg.norm(X_BG.translation())
            + _bounding_radius(inspector.GetShape(gid)),
        )
    return float(radius)


def make_avoidance(scenario: Scenario):
    """The avoidance term for the scenario's obstacles, or None (none/off)."""
    if not scenario.obstacles or not scenario.planner.avoidance:
        return None
    return Avoidance(scenario)


def obstacle_rows(flat) -> np.ndarray:
    """The ``obstacles`` port vector as one row per obstacle."""
    return np.asarray(flat, dtype=float).reshape(-1, OBSTACLE_STRIDE)
