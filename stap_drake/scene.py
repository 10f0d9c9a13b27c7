"""The world model: the arm plus the scripted obstacles, in a SceneGraph.

One function builds it, for two users: the visualisation (Meshcat shows the
measured arm and the obstacles) and the clearance queries (SceneGraph
signed distances between the arm's and the obstacles' collision geometry).
The obstacles are free bodies whose poses are set from the scripted source;
nothing in this plant is simulated.
"""

import numpy as np
from pydrake.geometry import Capsule as DrakeCapsule
from pydrake.geometry import Cylinder as DrakeCylinder
from pydrake.geometry import SceneGraph
from pydrake.geometry import Sphere as DrakeSphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import BasicVector, LeafSystem

from stap_drake.models import add_arm
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.sources.config import Capsule, Cylinder

OBSTACLE_RGBA = np.array([0.85, 0.25, 0.2, 0.8])


def obstacle_geometry(spec):
    """The Drake shape of an obstacle's ``shape`` field and its pose in the obstacle's body.

    Args:
        spec: a scenario ``Sphere``, ``Cylinder`` (axis world z) or ``Capsule``
            (axis ``spec.axis``).

    Returns:
        ``(shape, X_BG)``: a ``pydrake.geometry`` shape and a ``RigidTransform`` (the
        body never rotates, so ``X_BG`` fixes the axis in the world).
    """
    if isinstance(spec, Capsule):
        axis = np.asarray(spec.axis, dtype=float)
        R = RotationMatrix.MakeFromOneVector(axis / np.linalg.norm(axis), 2)
        return DrakeCapsule(spec.radius_m, spec.length_m), RigidTransform(R, np.zeros(3))
    if isinstance(spec, Cylinder):
        return DrakeCylinder(spec.radius_m, spec.length_m), RigidTransform()
    return DrakeSphere(spec.radius_m), RigidTransform()


def populate_scene(plant: MultibodyPlant, model: str, obstacles):
    """Adds the arm (welded) and one free body per obstacle to ``plant``.

    Args:
        plant: the plant to add to (not yet finalized).
        model: the arm's model (see :func:`stap_drake.models.add_arm`).
        obstacles: the ``ObstacleSpec`` list (names and shapes).

    Returns:
        ``(arm_instance, obstacle_bodies)``.
    """
    arm = add_arm(plant, model)
    bodies = []
    for o in obstacles:
        instance = plant.AddModelInstance(f"obstacle_{o.name}")
        body = plant.AddRigidBody(
            o.name, instance, SpatialInertia.SolidSphereWithMass(1.0, o.shape.radius_m)
        )
        shape, X_BG = obstacle_geometry(o.shape)
        plant.RegisterVisualGeometry(body, X_BG, shape, o.name, OBSTACLE_RGBA)
        plant.RegisterCollisionGeometry(body, X_BG, shape, o.name, CoulombFriction(0.5, 0.5))
        bodies.append(body)
    return arm, bodies


class SceneModel:
    """Plant + SceneGraph holding the arm and one free body per obstacle.

    The plant is registered with ``scene_graph`` but is not itself a system
    of any diagram: poses reach SceneGraph through
    ``MultibodyPositionToGeometryPose`` (visualisation) or a scratch context
    (clearance queries).

    Args:
        model: the arm's model.
        obstacles: the ``ObstacleSpec`` list (their shapes).
        scene_graph: the SceneGraph to register geometry with.
    """

    def __init__(self, model: str, obstacles, scene_graph: SceneGraph):
        plant = MultibodyPlant(0.0)
        plant.RegisterAsSourceForSceneGraph(scene_graph)
        self.arm, self.obstacle_bodies = populate_scene(plant, model, obstacles)
        plant.Finalize()
        self.plant = plant
        self.scene_graph = scene_graph
        self._context = plant.CreateDefaultContext()

    def full_positions(self, q_arm, obstacles_flat) -> np.ndarray:
        """Plant positions for arm joints ``q_arm`` and the obstacle rows."""
        plant, ctx = self.plant, self._context
        plant.SetPositions(ctx, self.arm, q_arm)
        rows = np.asarray(obstacles_flat).reshape(-1, OBSTACLE_STRIDE)
        for body, row in zip(self.obstacle_bodies, rows, strict=True):
            plant.SetFreeBodyPose(ctx, body, RigidTransform(row[:3]))
        return plant.GetPositions(ctx)


class ScenePositions(LeafSystem):
    """Muxes measured arm joints and obstacle states into the scene plant's q.

    .. pydrake_system::

        name: ScenePositions
        input_ports:
        - arm_positions
        - obstacles
        output_ports:
        - scene_positions
    """

    def __init__(self, scene: SceneModel, num_joints: int):
        super().__init__()
        self._scene = scene
        self._q = self.DeclareVectorInputPort("arm_positions", num_joints)
        self._obs = self.DeclareVectorInputPort(
            "obstacles", OBSTACLE_STRIDE * len(scene.obstacle_bodies)
        )
        self.DeclareVectorOutputPort("scene_positions", scene.plant.num_positions(), self._calc)

    def _calc(self, context, output: BasicVector):
        output.SetFromVector(
            self._scene.full_positions(self._q.Eval(context), self._obs.Eval(context))
        )
