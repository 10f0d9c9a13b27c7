"""The planar task ``(x, y, phi)`` of an arm moving in the world's xy plane (N = 3)."""

import numpy as np

from stap_drake.task.base import TaskSpace
from stap_drake.task.rotation import wrap_angle


class PlanarTask(TaskSpace):
    """``x = (p_WE_x, p_WE_y, phi)``, ``phi`` the rotation of the EE frame about world z.

    Rows of Drake's spatial Jacobian ``[w; v]``: ``(v_x, v_y, w_z)`` = (3, 4, 2).
    Without attitude the task is ``(x, y)`` (N = 2). The error's ``phi`` part
    is wrapped to (-pi, pi].
    """

    name = "planar"
    target_size = 3
    position_size = 2

    def _rows_of(self):
        return (3, 4, 2)

    def pose_from_transform(self, R, p) -> np.ndarray:
        return np.array([p[0], p[1], np.arctan2(R[1, 0], R[0, 0])])

    def full_error(self, x_r, x) -> np.ndarray:
        e = np.asarray(x_r, dtype=float) - np.asarray(x, dtype=float)
        e[2] = wrap_angle(e[2])
        return e

    def error_norms(self, e_full) -> tuple[float, float]:
        return float(np.hypot(e_full[0], e_full[1])), float(abs(e_full[2]))


def planar_errors(target, ee):
    """Position and attitude error norms of logged planar poses (T, 3)."""
    pos = np.linalg.norm(target[:, :2] - ee[:, :2], axis=1)
    att = np.abs(wrap_angle(target[:, 2] - ee[:, 2]))
    return pos, att
