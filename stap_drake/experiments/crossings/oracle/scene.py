"""The oracle's world: the arm and the obstacles in SceneGraph, at a configuration and a time.

One plant holds the arm (welded, as the planner's clearance model has it) and one
free body per obstacle, posed from the obstacle's known motion at the queried time.
Distances are SceneGraph's signed distances between the arm's and the obstacles'
collision geometry, pair by pair, with their gradients in the arm's joints.

The bounds the proofs and the dense check rest on (:meth:`OracleScene.rho`): a
point of body ``b`` moves at most ``rho[b, j] |dq_j|`` when joint ``j`` turns by
``dq_j``, where ``rho[b, j]`` bounds the point's distance from joint ``j``'s axis
along the chain (frame offsets and the geometry's bounding sphere, by the triangle
inequality). Signed distance is 1-Lipschitz in such displacements.
"""

from __future__ import annotations

import numpy as np
from pydrake.geometry import CollisionFilterDeclaration, GeometrySet, Role
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import DiagramBuilder

from stap_drake.avoidance.bounds import arm_bounding_radius, bounding_radius
from stap_drake.avoidance.world import arm_indices, populate_scene
from stap_drake.sources.motion import MotionFn


class OracleScene:
    """The arm and the moving obstacles of a scenario, queried at ``(q, t)``.

    Args:
        scenario: the crossing (its ``model`` and ``obstacles``; every obstacle's
            motion is known in advance).
    """

    def __init__(self, scenario):
        builder = DiagramBuilder()
        plant, sg = AddMultibodyPlantSceneGraph(builder, 0.0)
        self.arm, self._bodies = populate_scene(plant, scenario.model, scenario.obstacles)
        plant.Finalize()
        self._diagram = builder.Build()
        self._ctx = self._diagram.CreateDefaultContext()
        self.plant = plant
        self._pctx = plant.GetMyMutableContextFromRoot(self._ctx)
        sg_ctx = sg.GetMyMutableContextFromRoot(self._ctx)
        ins = sg.model_inspector()
        arm_ids, obs_ids = [], []
        for gid in ins.GetGeometryIds(GeometrySet(ins.GetAllGeometryIds()), Role.kProximity):
            body = plant.GetBodyFromFrameId(ins.GetFrameId(gid))
            (arm_ids if body.model_instance() == self.arm else obs_ids).append(gid)
        manager = sg.collision_filter_manager(sg_ctx)
        manager.Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(arm_ids)))
        manager.Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(obs_ids)))
        self._ins = ins
        self.arm_ids = arm_ids
        self._obs_of = {}
        for i, body in enumerate(self._bodies):
            for gid in ins.GetGeometries(
                plant.GetBodyFrameIdOrThrow(body.index()), Role.kProximity
            ):
                self._obs_of[gid] = i
        self.obs_ids = [g for g in obs_ids if g in self._obs_of]
        #: One entry per (arm geometry, obstacle geometry) pair, in this order.
        self.pairs = [(a, b) for a in arm_ids for b in self.obs_ids]
        self._pair_index = {p: k for k, p in enumerate(self.pairs)}
        self._body_of = {g: plant.GetBodyFromFrameId(ins.GetFrameId(g)) for g in arm_ids}
        self._X_BG = {g: ins.GetPoseInFrame(g) for g in arm_ids}
        self._q_idx = np.array(arm_indices(plant, self.arm, "positions"), dtype=int)
        self._v_idx = np.array(arm_indices(plant, self.arm, "velocities"), dtype=int)
        self.n = len(self._q_idx)
        self._motions = [MotionFn(o.motion) for o in scenario.obstacles]
        self._ee = plant.GetFrameByName(scenario.ee_frame, self.arm)
        self._query = None
        self._chain_bounds()

    # -- configuration ---------------------------------------------------------------

    def obstacle_positions(self, t: float) -> np.ndarray:
        """Every obstacle's centre at time ``t`` (k x 3, m)."""
        return np.array([np.asarray(m(float(t))[0], dtype=float)[:3] for m in self._motions])

    def obstacle_velocities(self, t: float) -> np.ndarray:
        """Every obstacle's velocity at time ``t`` (k x 3, m/s)."""
        return np.array([np.asarray(m(float(t))[1], dtype=float)[:3] for m in self._motions])

    def obstacle_speed(self, t: float) -> float:
        """The fastest obstacle's speed at ``t``, m/s."""
        v = [np.linalg.norm(np.asarray(m(float(t))[1], dtype=float)[:3]) for m in self._motions]
        return float(max(v)) if v else 0.0

    def _set(self, q, t) -> None:
        x = self.plant.GetPositions(self._pctx)
        x[self._q_idx] = q
        self.plant.SetPositions(self._pctx, x)
        for body, p in zip(self._bodies, self.obstacle_positions(t), strict=True):
            self.plant.SetFreeBodyPose(self._pctx, body, RigidTransform(p))

    def _qo(self):
        if self._query is None:
            self._query = self.plant.get_geometry_query_input_port().Eval(self._pctx)
        return self._query

    # -- distances -------------------------------------------------------------------

    def min_clearance(self, q, t) -> float:
        """The smallest signed distance arm-obstacles at ``(q, t)``, m."""
        self._set(q, t)
        pairs = self._qo().ComputeSignedDistancePairwiseClosestPoints(np.inf)
        return float(min((p.distance for p in pairs), default=np.inf))

    def pair_distances(self, q, t, cap: float, gradient: bool = True):
        """Per pair of :attr:`pairs`: ``min(d, cap)`` and its gradient in ``q``.

        A pair beyond ``cap`` gets ``cap`` and a zero gradient (the capped distance is
        continuous in ``q``).

        Returns:
            ``(d (P,), G (P x n) or None)``.
        """
        self._set(q, t)
        d = np.full(len(self.pairs), float(cap))
        G = np.zeros((len(self.pairs), self.n)) if gradient else None
        for r in self._qo().ComputeSignedDistancePairwiseClosestPoints(float(cap)):
            if r.id_A in self._body_of:
                ga, gb, p_GA, n_away = r.id_A, r.id_B, r.p_ACa, np.asarray(r.nhat_BA_W)
            else:
                ga, gb, p_GA, n_away = r.id_B, r.id_A, r.p_BCb, -np.asarray(r.nhat_BA_W)
            k = self._pair_index[(ga, gb)]
            d[k] = min(float(r.distance), cap)
            if gradient and r.distance < cap:
                G[k] = n_away @ self._jacobian(ga, p_GA)
        return d, G

    def closest(self, q, t):
        """The closest arm-obstacle pair at ``(q, t)``: ``(distance, arm body name,
        unit normal from the obstacle to the arm, 3 x n Jacobian of the arm's witness
        point, obstacle index)``."""
        self._set(q, t)
        r = min(
            self._qo().ComputeSignedDistancePairwiseClosestPoints(np.inf),
            key=lambda p: p.distance,
        )
        if r.id_A in self._body_of:
            ga, gb, p_GA, n_away = r.id_A, r.id_B, r.p_ACa, np.asarray(r.nhat_BA_W)
        else:
            ga, gb, p_GA, n_away = r.id_B, r.id_A, r.p_BCb, -np.asarray(r.nhat_BA_W)
        return (
            float(r.distance),
            self._body_of[ga].name(),
            n_away,
            self._jacobian(ga, p_GA),
            self._obs_of[gb],
        )

    def _jacobian(self, ga, p_GA):
        world = self.plant.world_frame()
        return self.plant.CalcJacobianTranslationalVelocity(
            self._pctx,
            JacobianWrtVariable.kV,
            self._body_of[ga].body_frame(),
            self._X_BG[ga].multiply(np.asarray(p_GA)),
            world,
            world,
        )[:, self._v_idx]

    def ee_point(self, q):
        """The end-effector frame's origin at ``q`` and its 3 x n Jacobian (world)."""
        x = self.plant.GetPositions(self._pctx)
        x[self._q_idx] = q
        self.plant.SetPositions(self._pctx, x)
        world = self.plant.world_frame()
        p = self.plant.CalcPointsPositions(self._pctx, self._ee, np.zeros(3), world).ravel()
        J = self.plant.CalcJacobianTranslationalVelocity(
            self._pctx, JacobianWrtVariable.kV, self._ee, np.zeros(3), world, world
        )[:, self._v_idx]
        return p, J

    def geometry_distance(self, gid, q, t) -> float:
        """The smallest signed distance between arm geometry ``gid`` and the obstacles, m."""
        self._set(q, t)
        qo = self._qo()
        return float(
            min(qo.ComputeSignedDistancePairClosestPoints(gid, b).distance for b in self.obs_ids)
        )

    # -- bounds ----------------------------------------------------------------------

    def _chain_bounds(self) -> None:
        """``self.rho`` (arm bodies x n) and each arm geometry's inboard joints."""
        plant = self.plant
        joint_of_child, q_of_joint = {}, {}
        for ji in plant.GetJointIndices(self.arm):
            joint = plant.get_joint(ji)
            joint_of_child[joint.child_body().index()] = joint
            if joint.num_positions() == 1:
                q_of_joint[joint.index()] = int(
                    np.flatnonzero(self._q_idx == joint.position_start())[0]
                )
        world = plant.world_body().index()
        #: geometry id -> list of the arm's joint coordinates that move it (base first).
        self.inboard = {}
        #: geometry id -> (n,) bound on |dp| / |dq_j| of its points (0: joint j does not move it).
        self.rho_geometry = {}
        for g, body in self._body_of.items():
            X = self._X_BG[g]
            reach = float(np.linalg.norm(X.translation())) + bounding_radius(self._ins.GetShape(g))
            rho = np.zeros(self.n)
            joints = []
            b = body.index()
            while b != world and b in joint_of_child:
                joint = joint_of_child[b]
                reach += np.linalg.norm(
                    joint.frame_on_child().GetFixedPoseInBodyFrame().translation()
                )
                if joint.index() in q_of_joint:
                    j = q_of_joint[joint.index()]
                    rho[j] = reach
                    joints.append(j)
                reach += np.linalg.norm(
                    joint.frame_on_parent().GetFixedPoseInBodyFrame().translation()
                )
                b = joint.parent_body().index()
            self.inboard[g] = sorted(joints)
            self.rho_geometry[g] = rho
        #: (n,): bound on any arm point's |dp| / |dq_j|.
        self.rho = np.max(np.array(list(self.rho_geometry.values())), axis=0)

    def body_name(self, gid) -> str:
        """The name of the arm body holding geometry ``gid``."""
        return self._body_of[gid].name()

    def arm_radius(self) -> float:
        """A sphere about the world origin that holds the arm in any configuration, m."""
        return arm_bounding_radius(self.plant, self.arm, self.arm_ids, self._ins)
