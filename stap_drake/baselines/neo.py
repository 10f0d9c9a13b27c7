"""``neo``: NEO (Haviland & Corke, RA-L 2021), on Drake kinematics, in the planner's slot.

Every period one QP in ``x = [q̇ (s), δ (m)]`` (``m`` the task's tracked rows),
solved with daqp::

    min  ½ q̇ᵀ (λ_q I) q̇ + ½ δᵀ (I / e) δ − ∇m(q)ᵀ q̇
    s.t. J q̇ + δ = ν                                   (end-effector velocity, slack δ)
         nᵢᵀ Jᵢ q̇ ≤ ξ (dᵢ − d_s) / (d_i − d_s) + nᵢᵀ v_obs,i   for every pair dᵢ < d_i
         joint-limit dampers, |q̇| ≤ v_max, |q̇ − q̇_prev| ≤ a_max dt, |δ| ≤ δ_max

``e`` is the error's 1-norm (position m plus attitude rad, floored), ``ν = k e``
the proportional servo velocity, ``m(q) = sqrt(det(J Jᵀ))`` the manipulability
of the tracked rows (its gradient by forward differences). Each collision row
belongs to one pair (arm geometry, obstacle geometry) within ``d_i`` in
SceneGraph's signed-distance query: ``nᵢ`` the unit normal from the arm's
witness point towards the obstacle, ``Jᵢ`` that point's translational Jacobian,
both in the **world** frame (the toolbox example pairs a link-frame Jacobian
with a world normal), ``v_obs,i`` the obstacle's velocity from the ``obstacles``
port. The row is the damper ``ḋ ≥ −ξ (d − d_s)/(d_i − d_s)`` with
``ḋ = nᵀ (v_obs − J q̇)``.

A QP that the acceleration box makes infeasible is solved again with the
collision rows soft (daqp's soft constraints); if that fails too the request
brakes within the acceleration limit. The command integrator of
:class:`~stap_drake.baselines.common.BaselinePlanner` applies the limits again.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from pydrake.geometry import CollisionFilterDeclaration, GeometrySet, Role
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, DiagramBuilder

from stap_drake.avoidance.world import arm_indices, populate_scene
from stap_drake.baselines.common import ModelBaselinePlanner, VelocitySource, planner_limits
from stap_drake.planner import PlannerParams
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.task import TaskSpace

#: daqp's exit flags that mean a solution (1 optimal, 2 soft constraints violated).
_DAQP_OK = (1, 2)
_DAQP_EQUALITY, _DAQP_SOFT = 5, 8


@dataclasses.dataclass(frozen=True)
class NeoGains:
    """NEO's constants, as in the paper and roboticstoolbox-python's example.

    Attributes:
        lambda_q: joint-velocity weight ``λ_q``.
        servo_gain_per_s: ``k`` of ``ν = k e`` (1/s).
        d_i, d_s: collision influence and stopping distances (m).
        xi: collision damper gain ``ξ`` (m/s at ``d = d_i``).
        joint_ps, joint_pi: joint-limit damper stopping and influence margins (rad).
        joint_gain: joint-limit damper gain (rad/s at the influence margin).
        slack_bound: ``|δ|`` bound (task units per second).
        error_floor: lower bound of ``e`` in the slack weight ``1/e`` (keeps the
            Hessian's condition below ``1 / (λ_q error_floor)``).
    """

    lambda_q: float = 0.01
    servo_gain_per_s: float = 5.0
    d_i: float = 0.3
    d_s: float = 0.05
    xi: float = 1.0
    joint_ps: float = 0.05
    joint_pi: float = 0.9
    joint_gain: float = 1.0
    slack_bound: float = 10.0
    error_floor: float = 1e-4

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"neo.{f.name}: must be finite and > 0, got {v}")
        if not self.d_s < self.d_i:
            raise ValueError(f"neo: d_s ({self.d_s}) must be below d_i ({self.d_i})")
        if not self.joint_ps < self.joint_pi:
            raise ValueError(f"neo: joint_ps ({self.joint_ps}) must be below joint_pi")


@dataclasses.dataclass
class DamperPair:
    """One arm-obstacle geometry pair within the influence distance."""

    distance: float
    n_W: np.ndarray  # unit normal from the arm's witness point towards the obstacle
    J_W: np.ndarray  # 3 x s translational Jacobian of the arm's witness point, world
    obstacle: int  # index of the obstacle's row
    ids: tuple  # (arm geometry id, obstacle geometry id)


class NeoScene:
    """The arm and the obstacles in SceneGraph: signed distances per geometry pair.

    Args:
        model: the arm model.
        obstacles: the obstacle specs (names and shapes).
    """

    def __init__(self, model: str, obstacles):
        builder = DiagramBuilder()
        plant, scene_graph = AddMultibodyPlantSceneGraph(builder, 0.0)
        self.arm, self._bodies = populate_scene(plant, model, obstacles)
        plant.Finalize()
        self._diagram = builder.Build()
        self._context = self._diagram.CreateDefaultContext()
        self.plant = plant
        self._pc = plant.GetMyMutableContextFromRoot(self._context)
        inspector = scene_graph.model_inspector()
        arm_ids, self._obs_of = [], {}
        body_obstacle = {b.index(): i for i, b in enumerate(self._bodies)}
        for gid in inspector.GetAllGeometryIds(Role.kProximity):
            body = plant.GetBodyFromFrameId(inspector.GetFrameId(gid))
            if body.model_instance() == self.arm:
                arm_ids.append(gid)
            else:
                self._obs_of[gid] = body_obstacle[body.index()]
        self._arm_ids = set(arm_ids)
        sg_context = scene_graph.GetMyMutableContextFromRoot(self._context)
        manager = scene_graph.collision_filter_manager(sg_context)
        manager.Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(arm_ids)))
        manager.Apply(CollisionFilterDeclaration().ExcludeWithin(GeometrySet(list(self._obs_of))))
        self._body_of = {
            g: (
                plant.GetBodyFromFrameId(inspector.GetFrameId(g)),
                inspector.GetPoseInFrame(g),
            )
            for g in arm_ids
        }
        self._arm_v = list(arm_indices(plant, self.arm, "velocities"))
        self._query = plant.get_geometry_query_input_port()

    def set_configuration(self, q_arm, obstacles_rows) -> None:
        """Writes the arm's joints and the obstacles' positions."""
        self.plant.SetPositions(self._pc, self.arm, np.asarray(q_arm, dtype=float))
        rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
        for body, row in zip(self._bodies, rows, strict=True):
            self.plant.SetFreeBodyPose(self._pc, body, RigidTransform(row[:3]))

    def distances(self, q_arm, obstacles_rows, max_distance=np.inf) -> dict:
        """``{(arm id, obstacle id): signed distance}`` of the pairs within ``max_distance``."""
        self.set_configuration(q_arm, obstacles_rows)
        out = {}
        for p in self._query.Eval(self._pc).ComputeSignedDistancePairwiseClosestPoints(
            max_distance
        ):
            key = (p.id_A, p.id_B) if p.id_A in self._arm_ids else (p.id_B, p.id_A)
            out[key] = float(p.distance)
        return out

    def pairs(self, q_arm, obstacles_rows, max_distance) -> list[DamperPair]:
        """Every pair within ``max_distance``: distance, world normal, world Jacobian."""
        self.set_configuration(q_arm, obstacles_rows)
        world = self.plant.world_frame()
        out = []
        for p in self._query.Eval(self._pc).ComputeSignedDistancePairwiseClosestPoints(
            max_distance
        ):
            # nhat_BA_W points out of B towards A.
            if p.id_A in self._arm_ids:
                g_arm, g_obs, p_G = p.id_A, p.id_B, p.p_ACa
                n_W = -np.asarray(p.nhat_BA_W)
            else:
                g_arm, g_obs, p_G = p.id_B, p.id_A, p.p_BCb
                n_W = np.asarray(p.nhat_BA_W)
            body, X_BG = self._body_of[g_arm]
            J = self.plant.CalcJacobianTranslationalVelocity(
                self._pc,
                JacobianWrtVariable.kV,
                body.body_frame(),
                X_BG.multiply(np.asarray(p_G)),
                world,
                world,
            )[:, self._arm_v]
            out.append(DamperPair(float(p.distance), n_W, J, self._obs_of[g_obs], (g_arm, g_obs)))
        return out


def collision_damper_rows(pairs, obstacles_rows, gains: NeoGains):
    """NEO's collision rows ``A q̇ <= b``: ``nᵀ J q̇ <= ξ (d − d_s)/(d_i − d_s) + nᵀ v_obs``."""
    rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
    if not pairs:
        return np.zeros((0, 0)), np.zeros(0)
    A = np.array([p.n_W @ p.J_W for p in pairs])
    scale = gains.xi / (gains.d_i - gains.d_s)
    b = np.array([scale * (p.distance - gains.d_s) + p.n_W @ rows[p.obstacle, 3:6] for p in pairs])
    return A, b


def joint_damper_bounds(q, q_lo, q_hi, gains: NeoGains):
    """NEO's joint-limit dampers as velocity bounds ``(lo, hi)`` (inf where inactive)."""
    hi = np.full(len(q), np.inf)
    lo = np.full(len(q), -np.inf)
    k = gains.joint_gain / (gains.joint_pi - gains.joint_ps)
    room_hi, room_lo = q_hi - q, q - q_lo
    near_hi, near_lo = room_hi < gains.joint_pi, room_lo < gains.joint_pi
    hi[near_hi] = k * (room_hi[near_hi] - gains.joint_ps)
    lo[near_lo] = -k * (room_lo[near_lo] - gains.joint_ps)
    return lo, hi


def manipulability(J: np.ndarray) -> float:
    """Yoshikawa's manipulability ``sqrt(det(J Jᵀ))``."""
    return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))


def manipulability_gradient(task: TaskSpace, q, h: float = 1e-6) -> np.ndarray:
    """``∇m(q)`` of the tracked rows, by forward differences (step ``h`` rad)."""
    J0 = task.pose_and_jacobian(q)[1][task.rows]
    m0 = manipulability(J0)
    g = np.zeros(len(q))
    for i in range(len(q)):
        dq = np.array(q, dtype=float)
        dq[i] += h
        g[i] = (manipulability(task.pose_and_jacobian(dq)[1][task.rows]) - m0) / h
    return g


def neo_qp_step(task, q, v_prev, x_r, obstacles_rows, pairs, limits, dt, gains: NeoGains):
    """One NEO QP: the requested joint velocity and daqp's exit flag.

    Args:
        task: the task space.
        q, v_prev: command position and the previous command velocity.
        x_r: the target pose.
        obstacles_rows: the ``obstacles`` port.
        pairs: the damper pairs (:meth:`NeoScene.pairs`).
        limits: ``(q_lo, q_hi, v_max, a_max)``.
        dt: the period (s).
        gains: NEO's constants.
    """
    import daqp

    q_lo, q_hi, v_max, a_max = limits
    s = len(q)
    x, J_full = task.pose_and_jacobian(q)
    e_full = task.full_error(x_r, x)
    J = J_full[task.rows]
    m = len(task.rows)
    nu = gains.servo_gain_per_s * e_full[task.rows]
    e = max(float(np.sum(np.abs(e_full[task.rows]))), gains.error_floor)
    H = np.zeros((s + m, s + m))
    H[:s, :s] = gains.lambda_q * np.eye(s)
    H[s:, s:] = np.eye(m) / e
    f = np.zeros(s + m)
    f[:s] = -manipulability_gradient(task, q)
    # Simple bounds: velocity, position (stopping), joint dampers, then the acceleration box.
    d_lo, d_hi = joint_damper_bounds(q, q_lo, q_hi, gains)
    stop_hi = np.sqrt(2.0 * a_max * np.maximum(q_hi - q, 0.0))
    stop_lo = -np.sqrt(2.0 * a_max * np.maximum(q - q_lo, 0.0))
    lo = np.maximum.reduce([-v_max, stop_lo, d_lo])
    hi = np.minimum.reduce([v_max, stop_hi, d_hi])
    box_lo, box_hi = v_prev - a_max * dt, v_prev + a_max * dt
    lo, hi = np.clip(lo, box_lo, box_hi), np.clip(hi, box_lo, box_hi)
    hi = np.maximum(hi, lo)
    A_c, b_c = collision_damper_rows(pairs, obstacles_rows, gains)
    n_c = len(b_c)
    A = np.zeros((m + n_c, s + m))
    A[:m, :s], A[:m, s:] = J, np.eye(m)
    if n_c:
        A[m:, :s] = A_c
    bu = np.concatenate([hi, np.full(m, gains.slack_bound), nu, b_c])
    bl = np.concatenate([lo, np.full(m, -gains.slack_bound), nu, np.full(n_c, -1e30)])
    sense = np.zeros(s + 2 * m + n_c, dtype=np.int32)
    sense[s + m : s + 2 * m] = _DAQP_EQUALITY
    sol, _, flag, _ = daqp.solve(H, f, A, bu, bl, sense)
    if flag not in _DAQP_OK and n_c:
        sense[s + 2 * m :] = _DAQP_SOFT
        sol, _, flag, _ = daqp.solve(H, f, A, bu, bl, sense)
    if flag not in _DAQP_OK or not np.all(np.isfinite(sol)):
        return v_prev - np.clip(v_prev, -a_max * dt, a_max * dt), int(flag)
    return np.asarray(sol[:s], dtype=float), int(flag)


class _NeoVelocity(VelocitySource):
    """NEO's QP on the command (open loop), with the planner's limits."""

    def __init__(self, task: TaskSpace, plant, params: PlannerParams, scene, num_obstacles):
        super().__init__()
        s = plant.num_positions()
        self._task, self._dt, self._scene = task, params.period_s, scene
        self._limits = planner_limits(plant, params)
        self.gains = NeoGains()
        #: Periods whose QP needed its collision rows soft, and whose QP failed.
        self.soft_solves = 0
        self.failed_solves = 0
        self._declare_source_ports(task, s, num_obstacles)

    def _calc(self, context, output: BasicVector):
        q, v_prev, x_r = self._inputs(context)
        rows = np.asarray(self._obs.Eval(context), dtype=float)
        if not (np.all(np.isfinite(x_r)) and np.all(np.isfinite(rows))):
            output.SetFromVector(np.zeros_like(q))
            return
        pairs = self._scene.pairs(q, rows, self.gains.d_i) if rows.size else []
        v, flag = neo_qp_step(
            self._task, q, v_prev, x_r, rows, pairs, self._limits, self._dt, self.gains
        )
        self.soft_solves += int(flag == 2)
        self.failed_solves += int(flag not in _DAQP_OK)
        output.SetFromVector(v)


class NeoPlanner(ModelBaselinePlanner):
    """``neo``: :class:`ModelBaselinePlanner` with NEO's QP.

    Args:
        plant, params: as for :class:`BaselinePlanner`.
        model: the arm model (its collision geometry for SceneGraph).
        obstacles: the obstacle specs (the first ``num_obstacles`` are on the input).
        **kwargs: the keyword arguments of :class:`BaselinePlanner`.
    """

    def _make_velocity_source(self, plant, params, task: TaskSpace):
        self.scene = NeoScene(self._model, self._obstacles_on_input())
        return "neo_velocity", _NeoVelocity(task, plant, params, self.scene, self._num_obstacles)
