"""Meshcat: what the camera sees, drawn in the 3-D scene.

The camera's frustum down to the arm's plane, the object disc with its
marker, one white dot per detection in the latest delivered frame (hidden
when that item was missed), and one translucent green sphere per obstacle
estimate (scaled up while a missed obstacle's radius grows). Everything is
added at construction, before a recording starts, and then only moved by
transforms and ``visible``/``scale`` properties, so the recording replays it.
"""

import numpy as np
from pydrake.geometry import Box, Cylinder, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from stap_drake.perception.camera import frustum_corners
from stap_drake.perception.config import MARKER_RGB, OBJECT_RGB
from stap_drake.perception.scene import (
    MARKER_LENGTH_FRAC,
    MARKER_OFFSET_FRAC,
    MARKER_WIDTH_FRAC,
    OBJECT_THICKNESS_M,
    object_top_z,
)
from stap_drake.perception.tracker import detections_size
from stap_drake.ports import OBSTACLE_STRIDE

ROOT = "/stap/camera"


class CameraView(LeafSystem):
    """Draws the camera, its detections and the estimates in Meshcat.

    .. pydrake_system::

        name: CameraView
        input_ports:
        - detections
        - obstacles_estimate
        - true_target_pose

    Args:
        meshcat: where to draw.
        camera: the ``Camera`` config.
        obstacles: the ``ObstacleSpec`` list (their radii).
        period_s: drawing period.
    """

    def __init__(self, meshcat: Meshcat, camera, obstacles, *, period_s: float):
        super().__init__()
        cam = camera
        self._meshcat = meshcat
        self._n = len(obstacles)
        self._radii = [float(o.shape.radius_m) for o in obstacles]
        self._z_top = object_top_z(cam)
        self._det = self.DeclareVectorInputPort("detections", detections_size(self._n))
        self._obs = self.DeclareVectorInputPort("obstacles_estimate", OBSTACLE_STRIDE * self._n)
        self._target = self.DeclareVectorInputPort("true_target_pose", 3)
        # Frustum: camera centre to the corners where the view meets z = 0.
        p_C = np.asarray(cam.position_m, dtype=float)
        depth = (
            (p_C[2] - 0.0)
            / max(1e-6, p_C[2] - cam.look_at_m[2])
            * np.linalg.norm(np.subtract(cam.look_at_m, p_C))
        )
        corners = frustum_corners(cam, depth)
        starts = np.column_stack([np.tile(p_C[:, None], 4), corners.T])
        ends = np.column_stack([corners.T, np.roll(corners.T, -1, axis=1)])
        meshcat.SetLineSegments(f"{ROOT}/frustum", starts, ends, 2.0, Rgba(0.2, 0.2, 0.2, 0.8))
        meshcat.SetObject(f"{ROOT}/body", Box(0.05, 0.04, 0.03), Rgba(0.15, 0.15, 0.15, 1.0))
        meshcat.SetTransform(f"{ROOT}/body", RigidTransform(p_C))
        r = float(cam.object_radius_m)
        meshcat.SetObject(
            f"{ROOT}/object/disc",
            Cylinder(r, OBJECT_THICKNESS_M),
            Rgba(*OBJECT_RGB, 1.0),
        )
        meshcat.SetTransform(f"{ROOT}/object/disc", RigidTransform([0, 0, -OBJECT_THICKNESS_M / 2]))
        meshcat.SetObject(
            f"{ROOT}/object/marker",
            Box(MARKER_LENGTH_FRAC * r, MARKER_WIDTH_FRAC * r, 0.001),
            Rgba(*MARKER_RGB, 1.0),
        )
        meshcat.SetTransform(
            f"{ROOT}/object/marker", RigidTransform([MARKER_OFFSET_FRAC * r, 0, 0.0005])
        )
        white = Rgba(1.0, 1.0, 1.0, 1.0)
        meshcat.SetObject(f"{ROOT}/detections/object", Sphere(0.004), white)
        for i in range(self._n):
            meshcat.SetObject(f"{ROOT}/detections/obstacle{i}", Sphere(0.004), white)
            meshcat.SetObject(
                f"{ROOT}/estimates/obstacle{i}", Sphere(self._radii[i]), Rgba(0.1, 0.9, 0.2, 0.35)
            )
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)
        self.DeclareInitializationPublishEvent(self._publish)

    def _publish(self, context):
        t = context.get_time()
        m = self._meshcat
        x, y, phi = self._target.Eval(context)
        m.SetTransform(
            f"{ROOT}/object",
            RigidTransform(RotationMatrix.MakeZRotation(phi), [x, y, self._z_top]),
            t,
        )
        d = self._det.Eval(context)
        self._dot(f"{ROOT}/detections/object", d[0], [d[1], d[2], self._z_top + 0.002], t)
        rows = np.reshape(self._obs.Eval(context), (-1, OBSTACLE_STRIDE))
        for i in range(self._n):
            k = 4 + 3 * i
            self._dot(f"{ROOT}/detections/obstacle{i}", d[k], [d[k + 1], d[k + 2], 0.012], t)
            path = f"{ROOT}/estimates/obstacle{i}"
            m.SetTransform(path, RigidTransform(rows[i, :3]), t)
            m.SetProperty(path, "scale", [rows[i, 6] / self._radii[i]] * 3, t)

    def _dot(self, path, seen, p, t):
        self._meshcat.SetProperty(path, "visible", bool(seen > 0.5), t)
        if seen > 0.5:
            self._meshcat.SetTransform(path, RigidTransform(p), t)


def add_camera_view(
    builder, source, meshcat: Meshcat, camera, target, obstacles, period_s: float
) -> CameraView | None:
    """Adds a :class:`CameraView` fed by a camera ``source``; returns it.

    Planar task only, so far: for a spatial task nothing is drawn (None).
    """
    from stap_drake.perception.scene import is_spatial

    if is_spatial(target):
        return None
    view = builder.AddNamedSystem(
        "camera_view", CameraView(meshcat, camera, obstacles, period_s=period_s)
    )
    builder.Connect(source.GetOutputPort("detections"), view.GetInputPort("detections"))
    builder.Connect(source.GetOutputPort("obstacles"), view.GetInputPort("obstacles_estimate"))
    builder.Connect(
        source.GetOutputPort("truth.target_pose"), view.GetInputPort("true_target_pose")
    )
    return view
