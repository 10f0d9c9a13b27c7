"""``drake_diffik``: Drake's ``DoDifferentialInverseKinematics`` in the planner's slot."""

import numpy as np
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsParameters,
    DifferentialInverseKinematicsStatus,
    DoDifferentialInverseKinematics,
)
from pydrake.systems.framework import BasicVector

from stap_drake.baselines.common import BaselinePlanner, VelocitySource, planner_limits
from stap_drake.planner import PlannerParams
from stap_drake.task import TaskSpace


class _DiffIkVelocity(VelocitySource):
    """``DoDifferentialInverseKinematics`` on the command (open loop), with accel limits."""

    def __init__(self, task: TaskSpace, plant, params: PlannerParams):
        super().__init__()
        s = plant.num_positions()
        self._task, self._dt = task, params.period_s
        q_lo, q_hi, v_max, a_max = planner_limits(plant, params)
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
        self._declare_source_ports(task, s)

    def _calc(self, context, output: BasicVector):
        q, v_prev, x_r = self._inputs(context)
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


class DrakeDiffIkPlanner(BaselinePlanner):
    """``drake_diffik``: :class:`BaselinePlanner` with ``DoDifferentialInverseKinematics``.

    It takes the arguments of :class:`BaselinePlanner`.
    """

    def _make_velocity_source(self, plant, params, task: TaskSpace):
        return "diffik_velocity", _DiffIkVelocity(task, plant, params)
