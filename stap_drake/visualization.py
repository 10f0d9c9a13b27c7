"""Meshcat: the arm, the obstacles, the target pose and the end-effector trail.

Meshcat is always passed in, never created here. Everything drawn is added
before a recording starts and then moved by transforms (and ``visible``
properties), so a saved recording replays the whole run.
"""

import numpy as np
from pydrake.geometry import Cylinder, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from stap_drake.task import TaskSpace, rotation_matrix

TARGET_PATH = "/stap/target"
TRAIL_PATH = "/stap/trail"


def add_triad(meshcat: Meshcat, path: str, length=0.04, radius=0.002, opacity=1.0):
    """Adds an x (red) / y (green) / z (blue) triad at ``path``."""
    for axis, rgba, R in (
        ("x", Rgba(1, 0, 0, opacity), RotationMatrix.MakeYRotation(np.pi / 2)),
        ("y", Rgba(0, 1, 0, opacity), RotationMatrix.MakeXRotation(-np.pi / 2)),
        ("z", Rgba(0, 0, 1, opacity), RotationMatrix()),
    ):
        X = RigidTransform(R, R.matrix() @ [0, 0, length / 2])
        meshcat.SetTransform(f"{path}/{axis}", X)
        meshcat.SetObject(f"{path}/{axis}", Cylinder(radius, length), rgba)


class TargetAndTrail(LeafSystem):
    """Draws the target pose and a growing end-effector trail in Meshcat.

    .. pydrake_system::

        name: TargetAndTrail
        input_ports:
        - target_pose
        - arm_positions

    The trail is ``trail_points`` small spheres created hidden at start; each
    is placed and shown at its time, so recordings replay it growing. The
    target pose is planar ``(x, y, phi)`` or spatial ``(p, rotation vector)``
    as ``task`` says; the trail is the end effector's 3-D path.

    Args:
        meshcat: where to draw.
        task: the planner's task space (its pose of the end effector).
        duration_s: run length, to spread the trail points over.
        trail_points: number of trail points.
        period_s: publish period.
    """

    def __init__(
        self,
        meshcat: Meshcat,
        task: TaskSpace,
        *,
        duration_s: float,
        trail_points: int = 150,
        period_s: float = 1.0 / 30.0,
    ):
        super().__init__()
        self._meshcat = meshcat
        self._task = task
        self._pose = self.DeclareVectorInputPort("target_pose", task.target_size)
        self._q = self.DeclareVectorInputPort("arm_positions", task.plant.num_positions())
        self._n = trail_points
        self._trail_dt = duration_s / max(trail_points, 1)
        add_triad(meshcat, TARGET_PATH, length=0.05, radius=0.003)
        meshcat.SetObject(f"{TARGET_PATH}/ball", Sphere(0.008), Rgba(1.0, 0.8, 0.0, 0.9))
        for k in range(trail_points):
            path = f"{TRAIL_PATH}/{k}"
            meshcat.SetObject(path, Sphere(0.003), Rgba(0.1, 0.6, 1.0, 0.9))
            meshcat.SetProperty(path, "visible", False)
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)
        self.DeclareInitializationPublishEvent(self._hide_trail)

    def _hide_trail(self, context):
        # Runs after StartRecording, so the recording starts with the trail hidden.
        for k in range(self._n):
            self._meshcat.SetProperty(f"{TRAIL_PATH}/{k}", "visible", False, context.get_time())
        self._publish(context)

    def _publish(self, context):
        t = context.get_time()
        x = self._pose.Eval(context)
        if self._task.target_size == 6:
            X_WT = RigidTransform(RotationMatrix(rotation_matrix(x[3:])), x[:3])
        else:
            X_WT = RigidTransform(RotationMatrix.MakeZRotation(x[2]), [x[0], x[1], 0.0])
        self._meshcat.SetTransform(TARGET_PATH, X_WT, t)
        k = int(np.floor(t / self._trail_dt + 1e-9))
        if 0 <= k < self._n and abs(t - k * self._trail_dt) < 0.5 / 30.0 + 1e-9:
            p = self._task.pose(self._q.Eval(context))
            p_WE = p[:3] if self._task.target_size == 6 else [p[0], p[1], 0.0]
            path = f"{TRAIL_PATH}/{k}"
            self._meshcat.SetTransform(path, RigidTransform(p_WE), t)
            self._meshcat.SetProperty(path, "visible", True, t)
