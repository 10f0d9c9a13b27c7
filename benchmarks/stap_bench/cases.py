"""The cases the per-step rows time: the planner on a Context with fixed inputs
(fig8's parameters and target, or a generated planar chain with static spheres
beside the arm) and Drake's differential IK on the same arm, state and target."""

from __future__ import annotations

import contextlib
from unittest import mock

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import (
    DifferentialInverseKinematicsParameters,
    DoDifferentialInverseKinematics,
)
from pydrake.multibody.plant import MultibodyPlant

from stap_bench import FIG8
from stap_drake import models
from stap_drake.avoidance import forms as avoidance_module
from stap_drake.avoidance import world as scene_module
from stap_drake.hardware import make_controller_plant
from stap_drake.planner import MODE_PLANNING, StapPlanner
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.scenario import load_scenario
from stap_drake.sources.config import ObstacleSpec, Sphere, Static

#: Total reach of the generated chains (that of planar7), metres.
CHAIN_REACH_M = sum(models.PLANAR7_LINK_LENGTHS_M)


def chain_urdf(num_joints: int) -> str:
    return models.planar_chain_urdf([CHAIN_REACH_M / num_joints] * num_joints)


@contextlib.contextmanager
def arm_model(urdf_text: str | None):
    """Makes the scene (clearance queries) use a generated chain instead of ``scenario.model``.

    The scenario schema names only shipped models; the scaling benchmark
    swaps the arm in for the duration of one construction.
    """
    if urdf_text is None:
        yield
        return

    def add_generated(plant, model="planar7", **_):
        return models.add_arm(plant, urdf_text=urdf_text)

    with mock.patch.object(scene_module, "add_arm", add_generated):
        yield


def controller_plant_for(urdf_text: str | None) -> MultibodyPlant:
    if urdf_text is None:
        return make_controller_plant("planar7")
    plant = MultibodyPlant(0.0)
    models.add_arm(plant, urdf_text=urdf_text)
    plant.Finalize()
    return plant


def start_configuration(num_joints: int) -> np.ndarray:
    """fig8's start for 7 joints; a similar gentle curl for longer chains."""
    if num_joints == 7:
        return np.radians([-1.0, 5, 8, 10, 10, 20, 20])
    return np.full(num_joints, np.radians(92.0 / num_joints))


def obstacles_near_arm(plant, q, count: int) -> list[ObstacleSpec]:
    """``count`` static spheres 50 mm beside points of the arm (inside d_m = 80 mm)."""
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, q)
    n = plant.num_positions()
    specs = []
    for i in range(count):
        k = n - (i * n) // max(count, 1)  # from the tip towards the base
        frame = plant.GetFrameByName(f"link{k}") if k < n else plant.GetFrameByName("ee")
        X_WF = frame.CalcPoseInWorld(ctx)
        side = 1.0 if i % 2 == 0 else -1.0
        p = X_WF.multiply([0.0, side * (0.05 + 0.002 * i), 0.0])
        specs.append(ObstacleSpec(f"obs{i}", Sphere(0.02), Static([p[0], p[1], 0.0])))
    return specs


class PlannerCase:
    """A planner on a Context with fixed inputs (fig8's parameters and target)."""

    def __init__(
        self, num_joints=7, num_obstacles=0, *, generated=False, law="sta_tanh", form="robust"
    ):
        urdf = chain_urdf(num_joints) if generated else None
        self.plant = controller_plant_for(urdf)
        s = self.s = self.plant.num_positions()
        self.q = start_configuration(s)
        scenario = load_scenario(FIG8)
        scenario.model = "planar7"
        scenario.planner.law = law
        # The avoidance form: robust unless asked (the rows measured before the damper
        # form became the default keep measuring what they did).
        scenario.planner.avoidance_form = form
        scenario.q0_deg = list(np.degrees(self.q))
        scenario.obstacles = obstacles_near_arm(self.plant, self.q, num_obstacles)
        with arm_model(urdf):
            self.avoidance = avoidance_module.make_avoidance(
                scenario.planner, scenario.model, scenario.obstacles, scenario.ee_frame
            )
        self.planner = StapPlanner(
            self.plant, scenario.planner, num_obstacles=num_obstacles, avoidance=self.avoidance
        )
        self.context = self.planner.CreateDefaultContext()
        self.qdot = np.full(s, 0.01)
        self.x_r = np.asarray(scenario.target.motion.position, dtype=float)
        self.obstacles = np.concatenate(
            [np.r_[o.motion.position, np.zeros(3), o.shape.radius_m] for o in scenario.obstacles]
            or [np.zeros(0)]
        )
        assert self.obstacles.size == OBSTACLE_STRIDE * num_obstacles
        p = self.planner
        self._measured = p.GetInputPort("measured_state")
        self._measured.FixValue(self.context, np.r_[self.q, self.qdot])
        p.GetInputPort("target_pose").FixValue(self.context, self.x_r)
        p.GetInputPort("target_velocity").FixValue(self.context, np.zeros(3))
        p.GetInputPort("obstacles").FixValue(self.context, self.obstacles)
        p.GetInputPort("status_valid").FixValue(self.context, [1.0])
        p.ExecuteInitializationEvents(self.context)
        # Mid-motion integrals, so that the law does real work.
        self.zw = np.r_[np.full(s, 0.01), np.full(s, 0.002)]
        self.context.SetContinuousState(self.zw)
        self.context.SetDiscreteState(2, np.r_[np.zeros(2 * s), MODE_PLANNING, 0.0])
        self._state = self.context.Clone().get_mutable_state()

    def nudge(self, i: int):
        """Changes the measured state slightly: the planner's cache is invalid."""
        q = self.q + (1e-9 if i % 2 else 0.0)
        self._measured.FixValue(self.context, np.r_[q, self.qdot])

    def step(self):
        """What the simulator asks of the planner in one period: its periodic update and
        the derivatives of [z, w] (the rates the update holds)."""
        self.planner._update(self.context, self._state)
        self.planner.EvalTimeDerivatives(self.context)

    def maths(self):
        """The same maths on numpy arrays, no framework."""
        s, zw = self.s, self.zw
        return self.planner.plan(
            self.q,
            self.qdot,
            self.x_r,
            np.zeros(3),
            zw[:s],
            zw[s:],
            self.q,
            self.obstacles,
        )


class DiffIkCase:
    """Drake's differential IK on the same arm, state and target (planar velocity rows)."""

    def __init__(self, case: PlannerCase, period_s: float = 0.001):
        self.case = case
        plant = self.plant = case.plant
        self.context = plant.CreateDefaultContext()
        self.frame_E = plant.GetFrameByName("ee")
        s = plant.num_positions()
        params = self.params = DifferentialInverseKinematicsParameters(s, s)
        params.set_time_step(period_s)
        # Planar task: angular z, translational x and y.
        params.set_end_effector_velocity_flag([False, False, True, True, True, False])
        params.set_joint_position_limits(
            (plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits())
        )
        v = plant.GetVelocityUpperLimits()
        params.set_joint_velocity_limits((-v, v))
        x, y, phi = case.x_r
        self.X_WE_desired = RigidTransform(RotationMatrix.MakeZRotation(phi), [x, y, 0.0])
        self.gain = 1.0 / 0.05  # the planner's eta_d as a bandwidth, 1/s

    def step(self, i: int = 0):
        plant, ctx = self.plant, self.context
        plant.SetPositions(ctx, self.case.q + (1e-9 if i % 2 else 0.0))
        plant.SetVelocities(ctx, self.case.qdot)
        X_WE = self.frame_E.CalcPoseInWorld(ctx)
        V = np.zeros(6)
        V[3:] = self.gain * (self.X_WE_desired.translation() - X_WE.translation())
        R = self.X_WE_desired.rotation().multiply(X_WE.rotation().inverse())
        V[:3] = self.gain * R.ToAngleAxis().angle() * R.ToAngleAxis().axis()
        return DoDifferentialInverseKinematics(plant, ctx, V, self.frame_E, self.params)
