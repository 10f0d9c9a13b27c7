"""What the camera looks at: the arm, the object and the obstacles, in colour.

A plant of its own (never simulated) registered with the perception
SceneGraph, which renders with ``RenderEngineVtk``. The arm's URDF visuals
carry the perception role. Planar task: the object is a flat disc with a
marker bar along its x axis (for the attitude), under the arm's plane.
Spatial task: the object is a sphere just in front of the target point along
the target's z axis (:func:`object_offset`). Each obstacle has its own colour
so the detector can tell them apart without data association.
"""

import numpy as np
from pydrake.geometry import Box, SceneGraph
from pydrake.geometry import Cylinder as DrakeCylinder
from pydrake.geometry import Sphere as DrakeSphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import SpatialInertia
from pydrake.systems.framework import BasicVector, LeafSystem

from stap_drake.models import add_arm
from stap_drake.perception.config import MARKER_RGB, OBJECT_RGB, OBSTACLE_COLOURS
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.sources.config import Cylinder, motion_size
from stap_drake.task.rotation import rotation_matrix

#: Thickness of the object disc and of its marker bar (m).
OBJECT_THICKNESS_M = 0.004
MARKER_THICKNESS_M = 0.001
#: Marker bar along the object's x axis: length, width, centre offset (fractions
#: of the object radius).
MARKER_LENGTH_FRAC = 0.6
MARKER_WIDTH_FRAC = 0.5
MARKER_OFFSET_FRAC = 0.4


def object_top_z(camera) -> float:
    """Planar: height (m) of the object's top face, the plane its pixels are back-projected onto."""
    return -float(camera.object_depth_m)


def is_spatial(target) -> bool:
    """Whether a ``TargetSpec`` is a spatial pose (6 numbers) rather than planar (3)."""
    return motion_size(target.motion) == 6


def object_offset(camera) -> np.ndarray:
    """Spatial: the object sphere's centre in the target's frame (m): along its z axis."""
    return np.array([0.0, 0.0, float(camera.object_depth_m) + float(camera.object_radius_m)])


def object_centre(camera, target_pose) -> np.ndarray:
    """Spatial: world centre of the object sphere for a target pose ``[p, rotation vector]``."""
    x = np.asarray(target_pose, dtype=float)
    return x[:3] + rotation_matrix(x[3:6]) @ object_offset(camera)


class PerceptionScene:
    """Plant of the arm, the object and the obstacles, registered with ``scene_graph``.

    Args:
        camera: the ``Camera`` config (the object's size).
        model: the arm's model.
        target: the ``TargetSpec`` (planar or spatial object).
        obstacles: the ``ObstacleSpec`` list (their shapes).
        scene_graph: the perception SceneGraph.
    """

    def __init__(self, camera, model: str, target, obstacles, scene_graph: SceneGraph):
        cam = camera
        self._cam = cam
        self.spatial = is_spatial(target)
        plant = MultibodyPlant(0.0)
        plant.RegisterAsSourceForSceneGraph(scene_graph)
        self.arm = add_arm(plant, model)
        instance = plant.AddModelInstance("seen_object")
        r = float(cam.object_radius_m)
        self.object_body = plant.AddRigidBody(
            "object", instance, SpatialInertia.SolidSphereWithMass(1.0, r)
        )
        if self.spatial:
            plant.RegisterVisualGeometry(
                self.object_body,
                RigidTransform(),
                DrakeSphere(r),
                "object_sphere",
                np.array([*OBJECT_RGB, 1.0]),
            )
        else:
            self._register_disc(plant, r)
        self.obstacle_bodies = []
        for i, o in enumerate(obstacles):
            inst = plant.AddModelInstance(f"seen_obstacle_{o.name}")
            body = plant.AddRigidBody(
                o.name, inst, SpatialInertia.SolidSphereWithMass(1.0, o.shape.radius_m)
            )
            shape = (
                DrakeCylinder(o.shape.radius_m, o.shape.length_m)
                if isinstance(o.shape, Cylinder)
                else DrakeSphere(o.shape.radius_m)
            )
            plant.RegisterVisualGeometry(
                body, RigidTransform(), shape, o.name, np.array([*OBSTACLE_COLOURS[i], 1.0])
            )
            self.obstacle_bodies.append(body)
        plant.Finalize()
        self.plant = plant
        self._z_top = object_top_z(cam)
        self._context = plant.CreateDefaultContext()

    def _register_disc(self, plant, r):
        """Planar: the disc (body frame at its top face's centre, hanging below) and marker bar."""
        plant.RegisterVisualGeometry(
            self.object_body,
            RigidTransform([0, 0, -OBJECT_THICKNESS_M / 2]),
            DrakeCylinder(r, OBJECT_THICKNESS_M),
            "object_disc",
            np.array([*OBJECT_RGB, 1.0]),
        )
        plant.RegisterVisualGeometry(
            self.object_body,
            RigidTransform([MARKER_OFFSET_FRAC * r, 0, MARKER_THICKNESS_M / 2]),
            Box(MARKER_LENGTH_FRAC * r, MARKER_WIDTH_FRAC * r, MARKER_THICKNESS_M),
            "object_marker",
            np.array([*MARKER_RGB, 1.0]),
        )

    def object_pose(self, target_pose) -> RigidTransform:
        """World pose of the object's body for a target pose (planar 3 or spatial 6 numbers)."""
        if self.spatial:
            return RigidTransform(object_centre(self._cam, target_pose))
        x, y, phi = target_pose
        return RigidTransform(RotationMatrix.MakeZRotation(phi), [x, y, self._z_top])

    def full_positions(self, q_arm, target_pose, obstacles_flat) -> np.ndarray:
        """Plant positions for arm joints, the object's pose and obstacle rows."""
        plant, ctx = self.plant, self._context
        plant.SetPositions(ctx, self.arm, q_arm)
        X_WO = self.object_pose(target_pose)
        plant.SetFreeBodyPose(ctx, self.object_body, X_WO)
        rows = np.asarray(obstacles_flat).reshape(-1, OBSTACLE_STRIDE)
        for body, row in zip(self.obstacle_bodies, rows, strict=True):
            plant.SetFreeBodyPose(ctx, body, RigidTransform(row[:3]))
        return plant.GetPositions(ctx)


class PerceptionScenePositions(LeafSystem):
    """The perception plant's q from the arm joints and the true object and obstacles.

    .. pydrake_system::

        name: PerceptionScenePositions
        input_ports:
        - arm_positions
        - target_pose
        - obstacles
        output_ports:
        - scene_positions
    """

    def __init__(self, scene: PerceptionScene, num_joints: int):
        super().__init__()
        self._scene = scene
        self._q = self.DeclareVectorInputPort("arm_positions", num_joints)
        self._target = self.DeclareVectorInputPort("target_pose", 6 if scene.spatial else 3)
        self._obs = self.DeclareVectorInputPort(
            "obstacles", OBSTACLE_STRIDE * len(scene.obstacle_bodies)
        )
        self.DeclareVectorOutputPort("scene_positions", scene.plant.num_positions(), self._calc)

    def _calc(self, context, output: BasicVector):
        output.SetFromVector(
            self._scene.full_positions(
                self._q.Eval(context), self._target.Eval(context), self._obs.Eval(context)
            )
        )
