"""The factory that picks an arm's task space, and the error norms of logged poses."""

from __future__ import annotations

import numpy as np
from pydrake.multibody.plant import MultibodyPlant

from stap_drake.task.base import TaskSpace
from stap_drake.task.branches import ATTITUDE_BRANCHES
from stap_drake.task.planar import PlanarTask, planar_errors
from stap_drake.task.spatial import SpatialTask, spatial_errors


def is_planar_arm(plant: MultibodyPlant) -> bool:
    """True when every joint axis of the arm is the world z axis (an xy-plane arm)."""
    ctx = plant.CreateDefaultContext()
    for j in plant.GetJointIndices():
        joint = plant.get_joint(j)
        if joint.num_velocities() == 0:
            continue
        if joint.type_name() != "revolute":
            return False
        X_WF = joint.frame_on_child().CalcPoseInWorld(ctx)
        axis_W = X_WF.rotation().matrix() @ np.asarray(joint.revolute_axis())
        if abs(abs(axis_W[2]) - 1.0) > 1e-9:
            return False
    return True


def make_task(
    plant: MultibodyPlant,
    ee_frame: str = "ee",
    *,
    track_attitude: bool = True,
    task_length_unit_m: float = 1e-3,
    attitude_branch: str = "shortest",
    period_s: float = 1e-3,
) -> TaskSpace:
    """The task space of an arm: planar for an xy-plane arm, spatial otherwise.

    Args:
        plant: a finalized plant of the arm alone.
        ee_frame: name of the end-effector frame.
        track_attitude: whether the attitude rows are tracked.
        task_length_unit_m: see :class:`TaskSpace`.
        attitude_branch: the spatial task's attitude branch, ``shortest``,
            ``limit_aware``, ``joint_wrap`` or ``joint_flip``
            (:mod:`stap_drake.task.spatial`); the planar task's wrapped angle has no
            other branch, and it is checked but unused there.
        period_s: the planner period, s (the ``joint_wrap`` spin is integrated at it).

    Returns:
        A :class:`PlanarTask` or a :class:`SpatialTask`.
    """
    if attitude_branch not in ATTITUDE_BRANCHES:
        raise ValueError(f"attitude_branch: {attitude_branch!r} is not one of {ATTITUDE_BRANCHES}")
    kwargs = dict(track_attitude=track_attitude, task_length_unit_m=task_length_unit_m)
    if is_planar_arm(plant):
        return PlanarTask(plant, ee_frame, **kwargs)
    return SpatialTask(
        plant, ee_frame, attitude_branch=attitude_branch, period_s=period_s, **kwargs
    )


def pose_errors(target, ee) -> tuple[np.ndarray, np.ndarray]:
    """Position and attitude error norms of logged poses (T, 3) or (T, 6).

    The width says the task: 3 columns are planar ``(x, y, phi)``, 6 are
    spatial ``(x, y, z, rotation vector)``.

    Args:
        target: target poses, one row per sample.
        ee: end-effector poses, same shape.

    Returns:
        ``(pos_err, att_err)``, each (T,), m and rad.
    """
    target, ee = np.asarray(target, dtype=float), np.asarray(ee, dtype=float)
    if target.shape[1] == 6:
        return spatial_errors(target, ee)
    return planar_errors(target, ee)
