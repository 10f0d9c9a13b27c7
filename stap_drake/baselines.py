"""Baselines that take the planner's slot: Drake's own differential IK.

The laws ``sta_tanh``, ``sta_sign`` and ``fixed_proportion`` are choices inside
:class:`~stap_drake.planner.StapPlanner`. ``drake_diffik`` is a different
system, built here with the **same port names** as the planner so that
:func:`stap_drake.diagram.build_diagram` can put it in the planner's place and
drive the same hardware interface:

::

    target_pose, status_valid ──> desired_pose ──X_WE_desired──> diffik_integrator
    measured_state ─────────────────────────────robot_state────────┘   │ joint_positions
                                                                       v
    measured_state, target_pose ──────────────> diffik_output ──> position_command,
                                                                  velocity_command, diagnostics

``diffik_integrator`` is Drake's ``DifferentialInverseKinematicsIntegrator``
(open-loop integration of the QP's velocities, seeded from ``robot_state`` at
initialization, as Drake recommends). It asks each step for the end-effector
velocity that would close the pose error in one time step and scales it down
to the joint velocity limits (``limit_fraction`` of the model's, as the
planner uses), tracking the task's components: ``(x, y[, phi])`` of a planar
arm, ``(p[, R])`` of a spatial one.
Obstacles are accepted on the ``obstacles`` port and ignored: this baseline
has no avoidance.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsIntegrator,
    DifferentialInverseKinematicsParameters,
)
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem

from stap_drake.laws import ALL_LAWS, LAWS
from stap_drake.planner import (
    MODE_HOLDING,
    MODE_PLANNING,
    OBSTACLE_STRIDE,
    DiagnosticsLayout,
    PlannerParams,
)
from stap_drake.task import TaskSpace, make_task, rotation_matrix

#: Laws that are separate systems (not a choice inside StapPlanner).
BASELINE_LAWS = tuple(law for law in ALL_LAWS if law not in LAWS)


def _pose_transform(x, target_size: int) -> RigidTransform:
    """``X_WE`` of a task pose: planar ``(x, y, phi)`` or spatial ``(p, rotation vector)``."""
    if target_size == 6:
        return RigidTransform(RotationMatrix(rotation_matrix(x[3:])), x[:3])
    return RigidTransform(RotationMatrix.MakeZRotation(x[2]), [x[0], x[1], 0.0])


class _DesiredPose(LeafSystem):
    """``target_pose`` -> ``X_WE_desired``; holds the command when invalid."""

    def __init__(self, task: TaskSpace, s: int):
        super().__init__()
        self._task = task
        self._target = self.DeclareVectorInputPort("target_pose", task.target_size)
        self._status = self.DeclareVectorInputPort("status_valid", 1)
        self._q_cmd = self.DeclareVectorInputPort("q_cmd", s)
        self.DeclareAbstractOutputPort(
            "X_WE_desired", lambda: AbstractValue.Make(RigidTransform()), self._calc
        )

    def _calc(self, context, output):
        x_r = self._target.Eval(context)
        ok = self._status.Eval(context)[0] >= 0.5 and np.all(np.isfinite(x_r))
        # Invalid status or target: ask for the pose of the current command (hold).
        x = x_r if ok else self._task.pose(self._q_cmd.Eval(context))
        output.set_value(_pose_transform(x, self._task.target_size))


class _DiffIkOutput(LeafSystem):
    """Velocity command (finite difference of the position command) and diagnostics."""

    def __init__(self, task: TaskSpace, s: int, period_s: float, layout: DiagnosticsLayout):
        super().__init__()
        self._task, self._s, self._dt, self.layout = task, s, period_s, layout
        self._measured = self.DeclareVectorInputPort("measured_state", 2 * s)
        self._target = self.DeclareVectorInputPort("target_pose", task.target_size)
        self._status = self.DeclareVectorInputPort("status_valid", 1)
        self._q_cmd = self.DeclareVectorInputPort("q_cmd", s)
        # The command of the previous step, to difference against.
        self._q_prev = self.DeclareDiscreteState(s)
        self.DeclareInitializationDiscreteUpdateEvent(self._seed)
        self.DeclarePeriodicDiscreteUpdateEvent(period_s, 0.0, self._update)
        self.DeclareVectorOutputPort("velocity_command", s, self._calc_velocity)
        self.DeclareVectorOutputPort("diagnostics", layout.size, self._calc_diagnostics)

    def _seed(self, context, discrete_state):
        discrete_state.set_value(self._q_measured(context))

    def _update(self, context, discrete_state):
        discrete_state.set_value(self._q_cmd.Eval(context))

    def _q_measured(self, context):
        return self._measured.Eval(context)[: self._s]

    def _calc_velocity(self, context, output: BasicVector):
        q_prev = context.get_discrete_state(self._q_prev).get_value()
        output.SetFromVector((self._q_cmd.Eval(context) - q_prev) / self._dt)

    def _calc_diagnostics(self, context, output: BasicVector):
        L = self.layout
        d = np.zeros(L.size)
        valid = self._status.Eval(context)[0] >= 0.5
        task = self._task
        e = task.full_error(self._target.Eval(context), task.pose(self._q_measured(context)))
        e_pos, e_att = task.error_norms(e)
        d[L.slices["position_error_m"]] = e_pos
        d[L.slices["attitude_error_rad"]] = e_att
        d[L.slices["clearance_m"]] = -1.0
        d[L.slices["mode"]] = MODE_PLANNING if valid else MODE_HOLDING
        d[L.slices["fault"]] = 0.0 if valid else 1.0
        output.SetFromVector(d)


class DrakeDiffIkPlanner(Diagram):
    """Drake's differential IK in the planner's slot.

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

    ``target_velocity`` and ``obstacles`` are accepted and unused. In
    ``diagnostics`` only the errors, ``mode`` and ``fault`` are filled (the
    rest is zero; ``clearance_m`` is -1, "not computed").

    Args:
        plant: a finalized plant of the arm alone.
        params: planner parameters (``period_s`` and ``limit_fraction`` are used).
        num_obstacles: number of obstacles on the ``obstacles`` input.
        track_attitude: track ``phi`` as well as ``(x, y)``.
        ee_frame: name of the end-effector frame.
    """

    def __init__(
        self,
        plant: MultibodyPlant,
        params: PlannerParams,
        *,
        num_obstacles: int = 0,
        track_attitude: bool = True,
        ee_frame: str = "ee",
    ):
        super().__init__()
        s = plant.num_positions()
        self._s = s
        # Each subsystem gets its own kinematics workspace (scratch context).
        task_pose, task_out = (
            make_task(plant, ee_frame, track_attitude=track_attitude) for _ in range(2)
        )
        self.task = task_out
        n = task_out.target_size
        self.layout = DiagnosticsLayout(s, n)

        ik = DifferentialInverseKinematicsParameters(s, s)
        ik.set_time_step(params.period_s)
        ik.set_joint_position_limits(
            (plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits())
        )
        v_max = params.limit_fraction * plant.GetVelocityUpperLimits()
        ik.set_joint_velocity_limits((-v_max, v_max))
        # V = [w; v]: the planar task is (w_z, v_x, v_y); w_z only with the attitude.
        # The spatial task is all of V (v only without the attitude).
        if n == 6:
            ik.set_end_effector_velocity_flag([track_attitude] * 3 + [True] * 3)
        else:
            ik.set_end_effector_velocity_flag([False, False, track_attitude, True, True, False])
        # The requested velocity closes the whole error in one step, so the QP scales it
        # far below 1 (about 1e-3) while the error is large; that is not being stuck.
        ik.set_maximum_scaling_to_report_stuck(0.0)

        builder = DiagramBuilder()
        integrator = builder.AddNamedSystem(
            "diffik_integrator",
            DifferentialInverseKinematicsIntegrator(
                plant, plant.GetFrameByName(ee_frame), params.period_s, ik
            ),
        )
        desired = builder.AddNamedSystem("desired_pose", _DesiredPose(task_pose, s))
        out = builder.AddNamedSystem(
            "diffik_output", _DiffIkOutput(task_out, s, params.period_s, self.layout)
        )
        q_cmd = integrator.GetOutputPort("joint_positions")
        builder.Connect(
            desired.GetOutputPort("X_WE_desired"), integrator.GetInputPort("X_AE_desired")
        )
        builder.Connect(q_cmd, desired.GetInputPort("q_cmd"))
        builder.Connect(q_cmd, out.GetInputPort("q_cmd"))

        builder.ExportInput(integrator.GetInputPort("robot_state"), "measured_state")
        builder.ConnectInput("measured_state", out.GetInputPort("measured_state"))
        builder.ExportInput(desired.GetInputPort("target_pose"), "target_pose")
        builder.ConnectInput("target_pose", out.GetInputPort("target_pose"))
        builder.ExportInput(desired.GetInputPort("status_valid"), "status_valid")
        builder.ConnectInput("status_valid", out.GetInputPort("status_valid"))
        # Unused inputs, exported so that the port set matches StapPlanner's.
        sink = builder.AddNamedSystem("unused_inputs", _Sink([n, OBSTACLE_STRIDE * num_obstacles]))
        builder.ExportInput(sink.get_input_port(0), "target_velocity")
        builder.ExportInput(sink.get_input_port(1), "obstacles")

        builder.ExportOutput(q_cmd, "position_command")
        builder.ExportOutput(out.GetOutputPort("velocity_command"), "velocity_command")
        builder.ExportOutput(out.GetOutputPort("diagnostics"), "diagnostics")
        builder.BuildInto(self)
        self.set_name("planner")

    def num_joints(self) -> int:
        return self._s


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
    num_obstacles: int = 0,
    track_attitude: bool = True,
    ee_frame: str = "ee",
):
    """The system for a baseline ``law`` (one of :data:`BASELINE_LAWS`).

    Args:
        law: the law name.
        plant: a finalized plant of the arm alone.
        params: planner parameters.
        num_obstacles: number of obstacles on the ``obstacles`` input.
        track_attitude: whether the attitude is tracked.
        ee_frame: name of the end-effector frame.

    Returns:
        A system with StapPlanner's port names and a ``layout`` attribute.

    Raises:
        ValueError: ``law`` is not a baseline.
    """
    if law == "drake_diffik":
        return DrakeDiffIkPlanner(
            plant,
            params,
            num_obstacles=num_obstacles,
            track_attitude=track_attitude,
            ee_frame=ee_frame,
        )
    raise ValueError(f"planner.law: {law!r} is not one of {BASELINE_LAWS}")
