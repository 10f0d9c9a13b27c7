"""Task-space kinematics of the arm, evaluated by Drake's MultibodyPlant.

The planner never writes its own trigonometry: the end-effector pose and the
Jacobian come from ``MultibodyPlant.CalcJacobianSpatialVelocity`` on the
end-effector frame, so any URDF with a planar chain works.

Planar task (N = 3): ``x = (p_WE_x, p_WE_y, phi)`` where ``phi`` is the
rotation of the end-effector frame about the world z axis.
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

#: Rows of the spatial Jacobian ``[w; v]`` used by the planar task (x, y, phi).
_PLANAR_ROWS = (3, 4, 2)


def wrap_angle(a):
    """Wraps an angle (or array of angles) to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


class ArmKinematics:
    """End-effector pose and Jacobian of a planar arm from a MultibodyPlant.

    Holds a scratch plant context: it is a workspace that is always written
    (``SetPositions``) before it is read, never state.

    Args:
        plant: a finalized plant holding the arm (and possibly other bodies).
        ee_frame: name of the end-effector frame.
        instance: model instance of the arm, if the plant holds several.
    """

    task_dim = 3

    def __init__(self, plant: MultibodyPlant, ee_frame: str = "ee", instance=None):
        self.plant = plant
        self._context = plant.CreateDefaultContext()
        self._frame_E = (
            plant.GetFrameByName(ee_frame)
            if instance is None
            else plant.GetFrameByName(ee_frame, instance)
        )
        self._world = plant.world_frame()
        self.num_joints = (
            plant.num_positions() if instance is None else (plant.num_positions(instance))
        )
        self._instance = instance
        # Model-only constants, allocated once (the Jacobian is asked for every period).
        self._planar_rows = np.array(_PLANAR_ROWS)
        self._p_EoEo = np.zeros(3)

    def _set(self, q):
        if self._instance is None:
            self.plant.SetPositions(self._context, q)
        else:
            self.plant.SetPositions(self._context, self._instance, q)

    def ee_position(self, q) -> np.ndarray:
        """Position ``p_WE`` of the end effector in the world frame, m."""
        self._set(q)
        return self._frame_E.CalcPoseInWorld(self._context).translation().copy()

    def pose(self, q) -> np.ndarray:
        """Planar pose ``(x, y, phi)`` of the end effector, in m and rad."""
        self._set(q)
        X_WE = self._frame_E.CalcPoseInWorld(self._context)
        R = X_WE.rotation().matrix()
        p = X_WE.translation()
        return np.array([p[0], p[1], np.arctan2(R[1, 0], R[0, 0])])

    def pose_and_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Planar pose and its 3 x s Jacobian ``J = d(x, y, phi)/dq``."""
        self._set(q)
        X_WE = self._frame_E.CalcPoseInWorld(self._context)
        J6 = self.plant.CalcJacobianSpatialVelocity(
            self._context,
            JacobianWrtVariable.kQDot,
            self._frame_E,
            self._p_EoEo,
            self._world,
            self._world,
        )
        if self._instance is not None:
            J6 = self.plant.GetVelocitiesFromArray(self._instance, J6.T).T
        R = X_WE.rotation().matrix()
        p = X_WE.translation()
        x = np.array([p[0], p[1], np.arctan2(R[1, 0], R[0, 0])])
        return x, J6[self._planar_rows]

    def positions_of_points(self, q, frame_names, p_FQ_list) -> np.ndarray:
        """World positions of points fixed in named frames (rows), metres."""
        self._set(q)
        out = []
        for name, p_FQ in zip(frame_names, p_FQ_list, strict=True):
            X_WF = self.plant.GetFrameByName(name).CalcPoseInWorld(self._context)
            out.append(X_WF.multiply(np.asarray(p_FQ, dtype=float)))
        return np.array(out)


def pose_error(x_r, x) -> np.ndarray:
    """Pose error ``x_r - x`` with the attitude part wrapped to (-pi, pi]."""
    e = np.asarray(x_r, dtype=float) - np.asarray(x, dtype=float)
    e[2] = wrap_angle(e[2])
    return e
