"""Task-space kinematics of an arm, through its task space (:mod:`stap_drake.task`).

The planner never writes its own trigonometry: the end-effector pose and the
Jacobian come from Drake's MultibodyPlant (``CalcJacobianSpatialVelocity`` on
the end-effector frame). :class:`ArmKinematics` is the convenience face of the
arm's :class:`~stap_drake.task.TaskSpace` (picked by
:func:`~stap_drake.task.make_task`), for callers that want poses, Jacobians
and points of an arm without building a planner:

- planar arm (every joint axis world z): ``x = (p_WE_x, p_WE_y, phi)``,
  ``phi`` the rotation of the end-effector frame about world z (N = 3);
- spatial arm: ``x = (p_WE, rotation vector of R_WE)`` (N = 6), Jacobian
  rows ``[v; w]``.

:func:`pose_error` is the task's error for either width.
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import MultibodyPlant

from stap_drake.task import make_task
from stap_drake.task.rotation import rotation_matrix, rotation_vector, wrap_angle

__all__ = ["ArmKinematics", "pose_error", "wrap_angle"]


class ArmKinematics:
    """End-effector pose, Jacobian and points of an arm, from its task space.

    Args:
        plant: a finalized plant of the arm alone.
        ee_frame: name of the end-effector frame.

    Attributes:
        task: the arm's task space (a ``PlanarTask`` or a ``SpatialTask``, attitude
            tracked).
        task_dim: entries of a pose (3 planar, 6 spatial).
        num_joints: joints of the arm.
    """

    def __init__(self, plant: MultibodyPlant, ee_frame: str = "ee"):
        self.plant = plant
        self.task = make_task(plant, ee_frame)
        self.task_dim = self.task.target_size
        self.num_joints = plant.num_positions()

    def ee_position(self, q) -> np.ndarray:
        """Position ``p_WE`` of the end effector in the world frame, m."""
        return self.task.ee_position(q)

    def pose(self, q) -> np.ndarray:
        """End-effector pose in task coordinates (``task_dim``), m and rad."""
        return self.task.pose(q)

    def pose_and_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Pose (``task_dim``) and its ``task_dim x s`` Jacobian rows ``d x / d q``
        (planar ``(v_x, v_y, w_z)``; spatial ``[v; w]``)."""
        return self.task.pose_and_jacobian(q)

    def positions_of_points(self, q, frame_names, p_FQ_list) -> np.ndarray:
        """World positions of points fixed in named frames (rows), metres."""
        return self.task.points_in_world(q, frame_names, p_FQ_list)


def pose_error(x_r, x) -> np.ndarray:
    """The task's pose error of ``x`` from ``x_r``: planar ``(x, y, phi)`` (3) with the
    attitude wrapped to (-pi, pi], or spatial ``(p, rotation vector)`` (6) with the
    attitude error the rotation vector of ``R_r R^T`` (never a difference of angles).
    """
    x_r = np.asarray(x_r, dtype=float)
    x = np.asarray(x, dtype=float)
    if x_r.shape != x.shape or x.shape not in ((3,), (6,)):
        raise ValueError(f"pose_error: expected two 3- or 6-vectors, got {x_r.shape}, {x.shape}")
    e = x_r - x
    if x.shape == (3,):
        e[2] = wrap_angle(e[2])
    else:
        e[3:] = rotation_vector(rotation_matrix(x_r[3:]) @ rotation_matrix(x[3:]).T)
    return e
