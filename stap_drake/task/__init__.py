"""Task spaces: what the planner tracks, behind one interface.

The one planner (:class:`~stap_drake.planner.StapPlanner`) asks a
:class:`TaskSpace` for everything that depends on the task: the size of the
target ports, the tracked rows, the pose error, the length-unit scaling, the
Jacobian rows and the feed-forward. Two implementations:

- :class:`PlanarTask`: ``(x, y, phi)`` of an arm moving in the world's xy
  plane (N = 3), or ``(x, y)`` without attitude (N = 2);
- :class:`SpatialTask`: ``(x, y, z)`` plus the attitude error, the rotation
  vector of ``R_r R^T`` (N = 6), or ``(x, y, z)`` without attitude (N = 3).

:func:`make_task` picks one for an arm; :func:`is_planar_arm` tells whether
an arm moves in the xy plane.
"""

from stap_drake.task.base import TaskEval, TaskSpace
from stap_drake.task.branches import ATTITUDE_BRANCHES
from stap_drake.task.factory import is_planar_arm, make_task, pose_errors
from stap_drake.task.planar import PlanarTask
from stap_drake.task.rotation import rotation_matrix, rotation_vector
from stap_drake.task.spatial import SpatialTask

__all__ = [
    "ATTITUDE_BRANCHES",
    "PlanarTask",
    "SpatialTask",
    "TaskEval",
    "TaskSpace",
    "is_planar_arm",
    "make_task",
    "pose_errors",
    "rotation_matrix",
    "rotation_vector",
]
