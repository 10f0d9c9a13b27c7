"""Meshcat: the arm, the obstacles, the target pose and the end-effector trail.

Meshcat is always passed in, never created here. Everything drawn is added
before a recording starts and then moved by transforms (and ``visible``
properties), so a saved recording replays the whole run.
"""

import numpy as np
from pydrake.geometry import Cylinder, Meshcat, Rgba, Sphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.systems.framework import LeafSystem

from stap_drake.kinematics import ArmKinematics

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
    is placed and shown at its time, so recordings replay it growing.
    """

    def __init__(
        self,
        meshcat: Meshcat,
        controller_plant,
        *,
        duration_s: float,
        trail_points: int = 150,
        period_s: float = 1.0 / 30.0,
    ):
        super().__init__()
        self._meshcat = meshcat
        self._kin = ArmKinematics(controller_plant)
        self._pose = self.DeclareVectorInputPort("target_pose", 3)
        self._q = self.DeclareVectorInputPort("arm_positions", controller_plant.num_positions())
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
        x, y, phi = self._pose.Eval(context)
        X_WT = RigidTransform(RotationMatrix.MakeZRotation(phi), [x, y, 0.0])
        self._meshcat.SetTransform(TARGET_PATH, X_WT, t)
        k = int(np.floor(t / self._trail_dt + 1e-9))
        if 0 <= k < self._n and abs(t - k * self._trail_dt) < 0.5 / 30.0 + 1e-9:
            p = self._kin.pose(self._q.Eval(context))
            path = f"{TRAIL_PATH}/{k}"
            self._meshcat.SetTransform(path, RigidTransform([p[0], p[1], 0.0]), t)
            self._meshcat.SetProperty(path, "visible", True, t)
