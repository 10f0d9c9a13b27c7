"""The camera perception diagram: truth -> rendered frames -> detector/filter -> estimates.

::

    truth (scripted source) --target_pose, obstacles--> scene_positions --> scene_poses
    arm_positions ----------------------------------^          |
    camera_scene_graph (RenderEngineVtk) <---------------------+
    camera (RgbdSensor) --color_image (+ depth_image)--> tracker (VisionTracker) --> estimates

The scripted source is still there, as the world's truth: it places the
object and the obstacles the camera renders, and the run's metrics (tracking
error, clearance) are measured against it. The planner sees only the
tracker's estimates.

Planar task: a colour camera looking down (the depth image is not used).
Spatial task: the same RgbdSensor as an RGB-D camera outside the workspace;
the tracker reads its colour and depth images.
"""

import numpy as np
from pydrake.geometry import (
    ClippingRange,
    ColorRenderCamera,
    DepthRange,
    DepthRenderCamera,
    MakeRenderEngineVtk,
    RenderCameraCore,
    RenderEngineVtkParams,
    SceneGraph,
)
from pydrake.math import RigidTransform
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.rendering import MultibodyPositionToGeometryPose
from pydrake.systems.sensors import CameraInfo, RgbdSensor

from stap_drake.perception.config import DEPTH_RANGE_M, camera_view
from stap_drake.perception.detector import Detector, Pinhole, camera_pose
from stap_drake.perception.scene import PerceptionScene, PerceptionScenePositions, is_spatial
from stap_drake.perception.tracker import VisionTracker
from stap_drake.sources.scripted import make_scripted_source

RENDERER = "vtk"
#: Near and far clipping planes of the colour and depth cameras (m).
NEAR_M, FAR_M = DEPTH_RANGE_M


def camera_info(camera) -> CameraInfo:
    """Drake's intrinsics for the scenario's camera."""
    return CameraInfo(int(camera.width_px), int(camera.height_px), float(camera.fov_y_rad))


def make_pinhole(camera, *, spatial: bool = False) -> Pinhole:
    """Intrinsics and pose of the scenario's camera (the task's default view where left out)."""
    X_WC = camera_pose(*camera_view(camera, spatial=spatial))
    return Pinhole.from_camera_info(camera_info(camera), X_WC)


class CameraPerception(Diagram):
    """A camera, a detector and a filter with the scripted source's port names.

    .. pydrake_system::

        name: perception
        input_ports:
        - arm_positions
        output_ports:
        - target_pose
        - target_velocity
        - obstacles
        - perception_status
        - detections
        - truth.target_pose
        - truth.target_velocity
        - truth.obstacles
        - camera.color_image

    Args:
        camera: the ``Camera`` config.
        target, obstacles: the ``TargetSpec`` and ``ObstacleSpec`` list (the
            scripted truth the camera sees).
        controller_plant: the arm alone.
        model: the arm's model (rendered, too).
        ee_frame: the end-effector frame.
        track_attitude: whether the planar target's attitude is tracked.
    """

    def __init__(
        self,
        camera,
        target,
        obstacles,
        controller_plant,
        *,
        model: str,
        ee_frame: str,
        track_attitude: bool,
    ):
        super().__init__()
        cam = camera
        s = controller_plant.num_positions()
        builder = DiagramBuilder()
        truth = builder.AddNamedSystem("truth", make_scripted_source(target, obstacles))
        scene_graph = builder.AddNamedSystem("camera_scene_graph", SceneGraph())
        scene_graph.AddRenderer(RENDERER, MakeRenderEngineVtk(RenderEngineVtkParams()))
        scene = PerceptionScene(cam, model, target, obstacles, scene_graph)
        positions = builder.AddNamedSystem("scene_positions", PerceptionScenePositions(scene, s))
        to_pose = builder.AddNamedSystem(
            "scene_poses", MultibodyPositionToGeometryPose(scene.plant)
        )
        builder.Connect(truth.GetOutputPort("target_pose"), positions.GetInputPort("target_pose"))
        builder.Connect(truth.GetOutputPort("obstacles"), positions.GetInputPort("obstacles"))
        builder.Connect(positions.get_output_port(), to_pose.get_input_port())
        builder.Connect(
            to_pose.get_output_port(),
            scene_graph.get_source_pose_port(scene.plant.get_source_id()),
        )
        spatial = is_spatial(target)
        self.pinhole = make_pinhole(cam, spatial=spatial)
        core = RenderCameraCore(
            RENDERER, camera_info(cam), ClippingRange(NEAR_M, FAR_M), RigidTransform()
        )
        sensor = builder.AddNamedSystem(
            "camera",
            RgbdSensor(
                scene_graph.world_frame_id(),
                self.pinhole.X_WC,
                ColorRenderCamera(core, False),
                DepthRenderCamera(core, DepthRange(NEAR_M, FAR_M)),
            ),
        )
        builder.Connect(scene_graph.get_query_output_port(), sensor.query_object_input_port())
        detector = Detector(
            cam,
            self.pinhole,
            [o.shape.radius_m for o in obstacles],
            track_attitude=track_attitude,
            spatial=spatial,
        )
        tracker = builder.AddNamedSystem(
            "tracker",
            VisionTracker(
                cam,
                target,
                obstacles,
                detector,
                controller_plant,
                ee_frame=ee_frame,
                track_attitude=track_attitude,
            ),
        )
        builder.Connect(sensor.color_image_output_port(), tracker.GetInputPort("color_image"))
        if spatial:
            builder.Connect(
                sensor.depth_image_32F_output_port(), tracker.GetInputPort("depth_image")
            )
        builder.ExportInput(positions.GetInputPort("arm_positions"), "arm_positions")
        builder.ConnectInput("arm_positions", tracker.GetInputPort("arm_positions"))
        for name in (
            "target_pose",
            "target_velocity",
            "obstacles",
            "perception_status",
            "detections",
        ):
            builder.ExportOutput(tracker.GetOutputPort(name), name)
        for name in ("target_pose", "target_velocity", "obstacles"):
            builder.ExportOutput(truth.GetOutputPort(name), f"truth.{name}")
        builder.ExportOutput(sensor.color_image_output_port(), "camera.color_image")
        builder.BuildInto(self)
        self.set_name("perception")
        self.tracker = tracker
        self.camera = sensor
        self.scene = scene
        self.num_obstacles = len(obstacles)

    def frame_counts(self, root_context) -> dict:
        """Frames and detections so far (see :meth:`VisionTracker.frame_counts`)."""
        return self.tracker.frame_counts(root_context)


def frustum_corners(camera, depth_m: float, *, spatial: bool = False) -> np.ndarray:
    """World corners (4, 3) of the image's frustum at ``depth_m`` along the optical axis."""
    ph = make_pinhole(camera, spatial=spatial)
    w, h = int(camera.width_px), int(camera.height_px)
    out = []
    for u, v in ((-0.5, -0.5), (w - 0.5, -0.5), (w - 0.5, h - 0.5), (-0.5, h - 0.5)):
        d_C = np.array([(u - ph.cx) / ph.fx, (v - ph.cy) / ph.fy, 1.0]) * depth_m
        out.append(ph.X_WC @ d_C)
    return np.array(out)
