"""The world model: the arm plus the scripted obstacles, in a SceneGraph.

One function builds it (:func:`stap_drake.avoidance.world.populate_scene`), for
two users: the visualisation (Meshcat shows the measured arm and the obstacles)
and the clearance queries (SceneGraph signed distances between the arm's and the
obstacles' collision geometry).
The obstacles are free bodies whose poses are set from the scripted source;
nothing in this plant is simulated.
"""

import numpy as np
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, LeafSystem

from stap_drake.avoidance.world import populate_scene
from stap_drake.ports import OBSTACLE_STRIDE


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
