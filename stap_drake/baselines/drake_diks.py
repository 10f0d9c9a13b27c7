"""``drake_diks``: Drake's ``DifferentialInverseKinematicsSystem`` with a collision constraint."""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import Cylinder as DrakeCylinder
from pydrake.geometry import Sphere as DrakeSphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import DifferentialInverseKinematicsSystem
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.plant import CoulombFriction
from pydrake.multibody.tree import PrismaticJoint, SpatialInertia
from pydrake.planning import (
    DofMask,
    JointLimits,
    RobotDiagramBuilder,
    SceneGraphCollisionChecker,
)
from pydrake.systems.framework import BasicVector, BusValue, LeafSystem

from stap_drake.baselines.common import ModelBaselinePlanner, planner_limits
from stap_drake.models import add_arm
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.sources.config import Cylinder
from stap_drake.task import rotation_matrix


def _pose_transform(x) -> RigidTransform:
    """``X_WE`` of a task pose: planar ``(x, y, phi)`` or spatial ``(p, rotation vector)``."""
    if len(x) == 6:
        return RigidTransform(RotationMatrix(rotation_matrix(x[3:])), x[:3])
    return RigidTransform(RotationMatrix.MakeZRotation(x[2]), [x[0], x[1], 0.0])


def make_collision_model(model: str, obstacles):
    """A RobotDiagram with the arm and each obstacle as a body on x, y, z prismatic joints.

    Args:
        model: the arm model (see :func:`stap_drake.models.add_arm`).
        obstacles: the scenario's obstacle specs (their shapes).

    Returns:
        ``(robot_diagram, arm_instance)``.
    """
    builder = RobotDiagramBuilder(time_step=0.0)
    plant = builder.plant()
    arm = add_arm(plant, model)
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


class DrakeDiksPlanner(ModelBaselinePlanner):
    """``drake_diks``: :class:`ModelBaselinePlanner` with ``DifferentialInverseKinematicsSystem``.

    Args:
        plant, params: as for :class:`BaselinePlanner`.
        model: the arm model, for the collision checker's own plant.
        obstacles: the obstacle specs (their names and shapes; the first
            ``num_obstacles`` are on the ``obstacles`` input).
        **kwargs: the keyword arguments of :class:`BaselinePlanner`.
    """

    def _add_velocity_source(self, builder, plant, params, *, q_cmd, v_cmd, v_request):
        obstacles = self._obstacles_on_input()
        model, arm = make_collision_model(self._model, obstacles)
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
        q_lo, q_hi, v_max, a_max = planner_limits(plant, params)
        ee_name = cplant.GetFrameByName(self._ee_frame, arm).scoped_name().to_string()
        att = 1.0 if self._track_attitude else 0.0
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
        builder.Connect(q_cmd, inputs.GetInputPort("q_cmd"))
        builder.Connect(diks.GetOutputPort("commanded_velocity"), v_request)
        return inputs.GetInputPort("target_pose"), inputs.GetInputPort("obstacles")
