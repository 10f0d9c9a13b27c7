"""Baselines that take the planner's slot: Drake's own differential IK.

The laws ``sta_tanh``, ``sta_sign`` and ``fixed_proportion`` are choices inside
:class:`~stap_drake.planner.StapPlanner`. The baselines are different
systems, built here with the **same port names** as the planner so that
:func:`stap_drake.diagram.build_diagram` can put them in its place and drive
the same hardware interface. Both integrate their velocities open loop (as
Drake recommends), seeded from ``measured_state``, and obey the planner's
joint position, velocity **and** acceleration limits (``limit_fraction`` of
the model's):

``drake_diffik``
    Drake's ``DoDifferentialInverseKinematics`` QP, called every period with
    the previous command velocity, so its own acceleration constraint
    ``a_min <= (v_next - v_prev) / dt <= a_max`` applies (Drake's
    ``DifferentialInverseKinematicsIntegrator`` passes a zero velocity, which
    would cap every step at ``a_max dt``). It asks for the end-effector
    velocity that closes the pose error in one period, scaled down to fit
    the limits, on the task's components (``(x, y[, phi])`` of a planar arm,
    ``(p[, R])`` of a spatial one). No avoidance:
    obstacles are accepted on the ``obstacles`` port and ignored.

``drake_diks``
    Drake's ``DifferentialInverseKinematicsSystem`` (least-squares tracking
    cost, joint-centering cost on the current command, joint velocity limit
    constraint) with its ``CollisionConstraint``: the signed distances from a
    ``SceneGraphCollisionChecker`` whose model holds the arm and every
    obstacle as a body on three prismatic joints (x, y, z), positioned every
    period from the ``obstacles`` port. The ingredients of 1.51.1 hold no
    acceleration constraint, so the QP's velocity passes through the same
    acceleration limit afterwards (a clip that can, when it binds, cost the
    collision constraint some of its margin).

::

    measured_state, status_valid ─> <velocity source> ─v_request─> command_integrator
    target_pose, obstacles ────────┘        ^                         │
                                            └────── q_cmd, v_cmd ─────┘
    command_integrator ─> position_command, velocity_command, diagnostics
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Cylinder as DrakeCylinder
from pydrake.geometry import Sphere as DrakeSphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsParameters,
    DifferentialInverseKinematicsStatus,
    DifferentialInverseKinematicsSystem,
    DoDifferentialInverseKinematics,
)
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import PrismaticJoint, SpatialInertia
from pydrake.planning import (
    DofMask,
    JointLimits,
    RobotDiagramBuilder,
    SceneGraphCollisionChecker,
)
from pydrake.systems.framework import BasicVector, BusValue, Diagram, DiagramBuilder, LeafSystem

from stap_drake.models import add_arm
from stap_drake.numerics.laws import ALL_LAWS, LAWS
from stap_drake.planner import (
    MODE_HOLDING,
    MODE_PLANNING,
    DiagnosticsLayout,
    PlannerParams,
)
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.sources.config import Cylinder
from stap_drake.task import TaskSpace, make_task, rotation_matrix

#: Laws that are separate systems (not a choice inside StapPlanner).
BASELINE_LAWS = tuple(law for law in ALL_LAWS if law not in LAWS)


def _pose_transform(x) -> RigidTransform:
    """``X_WE`` of a task pose: planar ``(x, y, phi)`` or spatial ``(p, rotation vector)``."""
    if len(x) == 6:
        return RigidTransform(RotationMatrix(rotation_matrix(x[3:])), x[:3])
    return RigidTransform(RotationMatrix.MakeZRotation(x[2]), [x[0], x[1], 0.0])


def _limits(plant: MultibodyPlant, params: PlannerParams):
    """Position, velocity and acceleration limits as the planner uses them."""
    v_max = params.limit_fraction * plant.GetVelocityUpperLimits()
    a_max = params.limit_fraction * plant.GetAccelerationUpperLimits()
    if not (np.all(np.isfinite(v_max)) and np.all(np.isfinite(a_max))):
        raise ValueError("the arm model must declare finite velocity and acceleration limits")
    return plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits(), v_max, a_max


class _CommandIntegrator(LeafSystem):
    """Integrates a requested joint velocity within the planner's limits.

    Every period: ``v = clip(v_request, v_prev - a_max dt, v_prev + a_max dt)``,
    then ``|v| <= v_max`` and ``q + v dt`` inside the position limits
    (approached at no more than the deceleration allows). An invalid status
    or target holds the command at rest, as the planner does.
    """

    def __init__(self, task: TaskSpace, plant, params: PlannerParams, layout):
        super().__init__()
        s = plant.num_positions()
        self._task, self._s, self._dt, self.layout = task, s, params.period_s, layout
        self._q_lo, self._q_hi, self._v_max, self._a_max = _limits(plant, params)
        self._measured = self.DeclareVectorInputPort("measured_state", 2 * s)
        self._target = self.DeclareVectorInputPort("target_pose", task.target_size)
        self._status = self.DeclareVectorInputPort("status_valid", 1)
        self._request = self.DeclareVectorInputPort("v_request", s)
        self._q = self.DeclareDiscreteState(s)
        self._v = self.DeclareDiscreteState(s)
        self._mode = self.DeclareDiscreteState(1)
        self.DeclareStateOutputPort("position_command", self._q)
        self.DeclareStateOutputPort("velocity_command", self._v)
        self.DeclareVectorOutputPort("diagnostics", layout.size, self._calc_diagnostics)
        self.DeclareInitializationDiscreteUpdateEvent(self._seed)
        self.DeclarePeriodicDiscreteUpdateEvent(params.period_s, 0.0, self._update)

    def _valid(self, context) -> bool:
        return bool(self._status.Eval(context)[0] >= 0.5) and bool(
            np.all(np.isfinite(self._target.Eval(context)))
            and np.all(np.isfinite(self._measured.Eval(context)))
        )

    def _seed(self, context, state):
        q = np.clip(self._measured.Eval(context)[: self._s], self._q_lo, self._q_hi)
        state.get_mutable_vector(self._q).SetFromVector(q)
        state.get_mutable_vector(self._v).SetFromVector(np.zeros(self._s))
        state.get_mutable_vector(self._mode).SetFromVector([MODE_PLANNING])

    def _update(self, context, state):
        q = context.get_discrete_state(self._q).get_value()
        v_prev = context.get_discrete_state(self._v).get_value()
        if not self._valid(context):
            state.get_mutable_vector(self._v).SetFromVector(np.zeros(self._s))
            state.get_mutable_vector(self._mode).SetFromVector([MODE_HOLDING])
            return
        v = np.asarray(self._request.Eval(context), dtype=float)
        if not np.all(np.isfinite(v)):
            v = np.zeros(self._s)
        dt = self._dt
        v = np.clip(v, v_prev - self._a_max * dt, v_prev + self._a_max * dt)
        # Position limits: the velocity that still stops at the limit.
        room_hi = np.maximum(self._q_hi - q, 0.0)
        room_lo = np.maximum(q - self._q_lo, 0.0)
        v_hi = np.minimum(self._v_max, np.sqrt(2.0 * self._a_max * room_hi))
        v_lo = -np.minimum(self._v_max, np.sqrt(2.0 * self._a_max * room_lo))
        v = np.clip(v, v_lo, v_hi)
        state.get_mutable_vector(self._v).SetFromVector(v)
        state.get_mutable_vector(self._q).SetFromVector(np.clip(q + v * dt, self._q_lo, self._q_hi))
        state.get_mutable_vector(self._mode).SetFromVector([MODE_PLANNING])

    def _calc_diagnostics(self, context, output: BasicVector):
        L = self.layout
        d = np.zeros(L.size)
        q = self._measured.Eval(context)[: self._s]
        task = self._task
        e_pos, e_att = task.error_norms(task.full_error(self._target.Eval(context), task.pose(q)))
        valid = self._valid(context)
        d[L.slices["position_error_m"]] = e_pos
        d[L.slices["attitude_error_rad"]] = e_att
        d[L.slices["clearance_m"]] = -1.0
        d[L.slices["mode"]] = MODE_PLANNING if valid else MODE_HOLDING
        d[L.slices["fault"]] = 0.0 if valid else 1.0
        output.SetFromVector(d)


class _DiffIkVelocity(LeafSystem):
    """``DoDifferentialInverseKinematics`` on the command (open loop), with accel limits."""

    def __init__(self, task: TaskSpace, plant, params: PlannerParams):
        super().__init__()
        s = plant.num_positions()
        self._task, self._dt = task, params.period_s
        q_lo, q_hi, v_max, a_max = _limits(plant, params)
        self._a_max = a_max
        ik = DifferentialInverseKinematicsParameters(s, s)
        ik.set_time_step(params.period_s)
        ik.set_joint_position_limits((q_lo, q_hi))
        ik.set_joint_velocity_limits((-v_max, v_max))
        ik.set_joint_acceleration_limits((-a_max, a_max))
        # The requested velocity closes the whole error in one step, so the QP scales
        # it far below 1 while the error is large; that is not being stuck.
        ik.set_maximum_scaling_to_report_stuck(0.0)
        self._ik = ik
        self._target = self.DeclareVectorInputPort("target_pose", task.target_size)
        self._q = self.DeclareVectorInputPort("q_cmd", s)
        self._v = self.DeclareVectorInputPort("v_cmd", s)
        self.DeclareVectorOutputPort("v_request", s, self._calc)

    def _calc(self, context, output: BasicVector):
        q, v_prev = self._q.Eval(context), self._v.Eval(context)
        x_r = self._target.Eval(context)
        if not np.all(np.isfinite(x_r)):
            output.SetFromVector(np.zeros_like(q))
            return
        task = self._task
        x, J = task.pose_and_jacobian(q)
        V = task.full_error(x_r, x)[task.rows] / self._dt
        result = DoDifferentialInverseKinematics(q, v_prev, V, J[task.rows], self._ik)
        if result.status == DifferentialInverseKinematicsStatus.kSolutionFound:
            output.SetFromVector(result.joint_velocities)
        else:
            # No feasible step in the error's direction: brake within the limits.
            output.SetFromVector(
                v_prev - np.clip(v_prev, -self._a_max * self._dt, self._a_max * self._dt)
            )


def make_collision_model(scenario, obstacles):
    """A RobotDiagram with the arm and each obstacle as a body on x, y, z prismatic joints.

    Args:
        scenario: supplies ``model``.
        obstacles: the scenario's obstacle specs (their shapes).

    Returns:
        ``(robot_diagram, arm_instance)``.
    """
    builder = RobotDiagramBuilder(time_step=0.0)
    plant = builder.plant()
    arm = add_arm(plant, scenario.model)
    for o in obstacles:
        instance = plant.AddModelInstance(f"obstacle_{o.name}")
        parent = plant.world_body()
        tiny = SpatialInertia.SolidSphereWithMass(1e-3, 1e-3)
        for axis, name in zip(np.eye(3), "xyz", strict=True):
            child = (
                plant.AddRigidBody(
                    o.name, instance, SpatialInertia.SolidSphereWithMass(1.0, o.shape.radius_m)
                )
                if name == "z"
                else plant.AddRigidBody(f"{o.name}_{name}", instance, tiny)
            )
            plant.AddJoint(
                PrismaticJoint(
                    f"{o.name}_{name}",
                    parent.body_frame(),
                    child.body_frame(),
                    axis,
                )
            )
            parent = child
        shape = (
            DrakeCylinder(o.shape.radius_m, o.shape.length_m)
            if isinstance(o.shape, Cylinder)
            else DrakeSphere(o.shape.radius_m)
        )
        plant.RegisterCollisionGeometry(
            parent, RigidTransform(), shape, o.name, CoulombFriction(0.5, 0.5)
        )
    plant.Finalize()
    return builder.Build(), arm


class _DiksInputs(LeafSystem):
    """The command and the obstacle rows as the checker plant's q; the target as a pose bus."""

    def __init__(self, plant, arm, s: int, obstacle_names, ee_name: str, target_size: int):
        super().__init__()
        self._plant = plant
        num_obstacles = len(obstacle_names)
        self._n_obs = num_obstacles
        self._ee_name = ee_name
        self._q = self.DeclareVectorInputPort("q_cmd", s)
        self._obs = self.DeclareVectorInputPort("obstacles", OBSTACLE_STRIDE * num_obstacles)
        self._target = self.DeclareVectorInputPort("target_pose", target_size)
        self._arm_index = plant.GetPositionsFromArray(
            arm, np.arange(plant.num_positions(), dtype=float)
        ).astype(int)
        # Position index of obstacle i's x, y, z joints (made by make_collision_model).
        self._obs_index = np.array(
            [
                [plant.GetJointByName(f"{name}_{axis}").position_start() for axis in "xyz"]
                for name in obstacle_names
            ],
            dtype=int,
        ).reshape(-1, 3)
        self.DeclareVectorOutputPort("full_positions", plant.num_positions(), self._calc_q)
        self.DeclareAbstractOutputPort(
            "desired_poses", lambda: AbstractValue.Make(BusValue()), self._calc_pose
        )

    def _calc_q(self, context, output: BasicVector):
        q = np.zeros(self._plant.num_positions())
        q[self._arm_index] = self._q.Eval(context)
        if self._n_obs:
            rows = np.asarray(self._obs.Eval(context)).reshape(-1, OBSTACLE_STRIDE)
            q[self._obs_index] = rows[:, :3]
        output.SetFromVector(q)

    def _calc_pose(self, context, output):
        x = self._target.Eval(context)
        if not np.all(np.isfinite(x)):
            x = np.zeros_like(x)
        bus = BusValue()
        bus.Set(self._ee_name, AbstractValue.Make(_pose_transform(x)))
        output.set_value(bus)


class BaselinePlanner(Diagram):
    """A Drake differential-IK baseline in the planner's slot.

    .. pydrake_system::

        name: planner
        input_ports:
        - measured_state
        - target_pose
        - target_velocity
        - obstacles
        - status_valid
        output_ports:
        - position_command
        - velocity_command
        - diagnostics

    ``target_velocity`` is accepted and unused (and ``obstacles`` too by
    ``drake_diffik``). In ``diagnostics`` only the errors, ``mode`` and
    ``fault`` are filled (the rest is zero; ``clearance_m`` is -1, "not
    computed").

    Args:
        law: ``drake_diffik`` or ``drake_diks``.
        plant: a finalized plant of the arm alone.
        params: planner parameters (``period_s``, ``limit_fraction`` and, for
            ``drake_diks``, ``d_m_m`` as the collision influence distance).
        scenario: the scenario (``drake_diks`` reads its model and obstacles).
        num_obstacles: number of obstacles on the ``obstacles`` input.
        track_attitude: track ``phi`` as well as ``(x, y)``.
        ee_frame: name of the end-effector frame.
    """

    def __init__(
        self,
        law: str,
        plant: MultibodyPlant,
        params: PlannerParams,
        *,
        scenario=None,
        num_obstacles: int = 0,
        track_attitude: bool = True,
        ee_frame: str = "ee",
    ):
        super().__init__()
        s = plant.num_positions()
        self._s = s
        task_out = make_task(plant, ee_frame, track_attitude=track_attitude)
        self.task = task_out
        n = task_out.target_size
        self.layout = DiagnosticsLayout(s, n)
        builder = DiagramBuilder()
        integrator = builder.AddNamedSystem(
            "command_integrator",
            _CommandIntegrator(task_out, plant, params, self.layout),
        )
        q_cmd = integrator.GetOutputPort("position_command")
        v_cmd = integrator.GetOutputPort("velocity_command")
        used_obstacles = False
        if law == "drake_diffik":
            source = builder.AddNamedSystem(
                "diffik_velocity",
                _DiffIkVelocity(
                    make_task(plant, ee_frame, track_attitude=track_attitude), plant, params
                ),
            )
            builder.Connect(q_cmd, source.GetInputPort("q_cmd"))
            builder.Connect(v_cmd, source.GetInputPort("v_cmd"))
            builder.Connect(source.GetOutputPort("v_request"), integrator.GetInputPort("v_request"))
            target_sinks = [source.GetInputPort("target_pose")]
        elif law == "drake_diks":
            source, inputs = self._add_diks(
                builder, plant, params, scenario, num_obstacles, track_attitude, ee_frame
            )
            builder.Connect(q_cmd, inputs.GetInputPort("q_cmd"))
            builder.Connect(
                source.GetOutputPort("commanded_velocity"), integrator.GetInputPort("v_request")
            )
            target_sinks = [inputs.GetInputPort("target_pose")]
            used_obstacles = True
        else:
            raise ValueError(f"planner.law: {law!r} is not one of {BASELINE_LAWS}")
        builder.ExportInput(integrator.GetInputPort("measured_state"), "measured_state")
        builder.ExportInput(integrator.GetInputPort("target_pose"), "target_pose")
        for port in target_sinks:
            builder.ConnectInput("target_pose", port)
        builder.ExportInput(integrator.GetInputPort("status_valid"), "status_valid")
        sink = builder.AddNamedSystem(
            "unused_inputs",
            _Sink([n] + ([] if used_obstacles else [OBSTACLE_STRIDE * num_obstacles])),
        )
        builder.ExportInput(sink.get_input_port(0), "target_velocity")
        if used_obstacles:
            builder.ExportInput(inputs.GetInputPort("obstacles"), "obstacles")
        else:
            builder.ExportInput(sink.get_input_port(1), "obstacles")
        builder.ExportOutput(q_cmd, "position_command")
        builder.ExportOutput(v_cmd, "velocity_command")
        builder.ExportOutput(integrator.GetOutputPort("diagnostics"), "diagnostics")
        builder.BuildInto(self)
        self.set_name("planner")

    def _add_diks(self, builder, plant, params, scenario, num_obstacles, track_attitude, ee_frame):
        if scenario is None:
            raise ValueError("drake_diks needs the scenario (its model and obstacles)")
        obstacles = list(scenario.obstacles)[:num_obstacles]
        model, arm = make_collision_model(scenario, obstacles)
        # Keep the model alive as long as this diagram (the checker refers to it).
        checker = SceneGraphCollisionChecker(
            model=model, robot_model_instances=[arm], edge_step_size=0.01
        )
        cplant = checker.plant()
        arm_bodies = [cplant.get_body(i) for i in cplant.GetBodyIndices(arm)]
        # Only arm-obstacle clearance is constrained (as the planner avoids): no
        # arm-arm pairs, whose capsules touch at the joints.
        for a in arm_bodies:
            for b in arm_bodies:
                if a.index() < b.index():
                    checker.SetCollisionFilteredBetween(a.index(), b.index(), True)
        self._checker = checker
        active = DofMask.MakeFromModel(cplant, arm)
        q_lo, q_hi, v_max, a_max = _limits(plant, params)
        ee_name = cplant.GetFrameByName(ee_frame, arm).scoped_name().to_string()
        att = 1.0 if track_attitude else 0.0
        # V = [w; v]: planar (w_z, v_x, v_y), spatial all of it (v only without attitude).
        if self.task.target_size == 6:
            mask = np.array([att, att, att, 1.0, 1.0, 1.0])
        else:
            mask = np.array([0.0, 0.0, att, 1.0, 1.0, 0.0])
        Diks = DifferentialInverseKinematicsSystem
        recipe = Diks.Recipe()
        recipe.AddIngredient(
            Diks.LeastSquaresCost(
                Diks.LeastSquaresCost.Config(
                    cartesian_qp_weight=100.0, cartesian_axis_masks={ee_name: mask}
                )
            )
        )
        recipe.AddIngredient(
            Diks.JointCenteringCost(
                Diks.JointCenteringCost.Config(
                    posture_gain=0.0, cartesian_axis_masks={ee_name: mask}
                )
            )
        )
        limits = JointLimits(q_lo, q_hi, -v_max, v_max, -a_max, a_max)
        recipe.AddIngredient(
            Diks.JointVelocityLimitConstraint(
                Diks.JointVelocityLimitConstraint.Config(min_margin=0.0, influence_margin=0.05),
                limits,
            )
        )
        recipe.AddIngredient(
            Diks.CollisionConstraint(
                Diks.CollisionConstraint.Config(
                    safety_distance=0.0, influence_distance=params.d_m_m
                )
            )
        )
        diks = builder.AddNamedSystem(
            "diks",
            Diks(
                recipe=recipe,
                task_frame=cplant.world_frame().scoped_name().to_string(),
                collision_checker=checker,
                active_dof=active,
                time_step=params.period_s,
                K_VX=1.0,
                Vd_TG_limit=SpatialVelocity(np.full(3, 1e3), np.full(3, 1e3)),
            ),
        )
        inputs = builder.AddNamedSystem(
            "diks_inputs",
            _DiksInputs(
                cplant,
                arm,
                plant.num_positions(),
                [o.name for o in obstacles],
                ee_name,
                self.task.target_size,
            ),
        )
        builder.Connect(inputs.GetOutputPort("full_positions"), diks.GetInputPort("position"))
        builder.Connect(
            inputs.GetOutputPort("full_positions"), diks.GetInputPort("nominal_posture")
        )
        builder.Connect(
            inputs.GetOutputPort("desired_poses"), diks.GetInputPort("desired_cartesian_poses")
        )
        return diks, inputs

    def num_joints(self) -> int:
        return self._s


class DrakeDiffIkPlanner(BaselinePlanner):
    """``drake_diffik``: :class:`BaselinePlanner` with ``DoDifferentialInverseKinematics``.

    Args:
        plant, params: as for :class:`BaselinePlanner`.
        **kwargs: its keyword arguments.
    """

    def __init__(self, plant: MultibodyPlant, params: PlannerParams, **kwargs):
        super().__init__("drake_diffik", plant, params, **kwargs)


class DrakeDiksPlanner(BaselinePlanner):
    """``drake_diks``: :class:`BaselinePlanner` with ``DifferentialInverseKinematicsSystem``.

    Args:
        plant, params: as for :class:`BaselinePlanner`.
        **kwargs: its keyword arguments (``scenario`` is needed).
    """

    def __init__(self, plant: MultibodyPlant, params: PlannerParams, **kwargs):
        super().__init__("drake_diks", plant, params, **kwargs)


class _Sink(LeafSystem):
    """Vector inputs that are read by nothing."""

    def __init__(self, sizes):
        super().__init__()
        for i, n in enumerate(sizes):
            self.DeclareVectorInputPort(f"u{i}", n)


def make_baseline_planner(
    law: str,
    plant: MultibodyPlant,
    params: PlannerParams,
    *,
    scenario=None,
    num_obstacles: int = 0,
    track_attitude: bool = True,
    ee_frame: str = "ee",
):
    """The system for a baseline ``law`` (one of :data:`BASELINE_LAWS`).

    Args:
        law: the law name.
        plant: a finalized plant of the arm alone.
        params: planner parameters.
        scenario: the scenario (``drake_diks`` needs its model and obstacles).
        num_obstacles: number of obstacles on the ``obstacles`` input.
        track_attitude: whether the attitude is tracked.
        ee_frame: name of the end-effector frame.

    Returns:
        A system with StapPlanner's port names and a ``layout`` attribute.

    Raises:
        ValueError: ``law`` is not a baseline.
    """
    if law not in BASELINE_LAWS:
        raise ValueError(f"planner.law: {law!r} is not one of {BASELINE_LAWS}")
    cls = DrakeDiffIkPlanner if law == "drake_diffik" else DrakeDiksPlanner
    return cls(
        plant,
        params,
        scenario=scenario,
        num_obstacles=num_obstacles,
        track_attitude=track_attitude,
        ee_frame=ee_frame,
    )
