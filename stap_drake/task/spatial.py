"""The spatial task: position ``(x, y, z)`` and attitude of the end effector (N = 6).

Coordinates ``x = (p_WE, r_WE)``: the position in m and the rotation vector
``theta k`` of ``R_WE`` in rad (the paper's equivalent angle-axis about the
base). The attitude error is the rotation vector of ``R_r R^T`` in the world
frame (well defined up to 180 deg, see :func:`rotation_vector`); it is never a
difference of rotation vectors. Its rate is ``w_r - w_WE`` near the target,
so the feed-forward is the target's angular velocity ``w_r``: the target
velocity is ``[v_WT (3), w_WT (3)]``.

Drake's spatial Jacobian is ``[w; v]`` (angular first); the task's rows are
``[v; w]`` (position first): rows (3, 4, 5, 0, 1, 2). Without attitude the
task is ``(x, y, z)`` (N = 3).

Units: the position rows are scaled to ``task_length_unit_m`` (mm by
default) and the attitude rows stay in rad, as in the planar case: an error
of 1 mm and one of 1 rad weigh the same in ``alpha``. Over the iiwa's reach
(about 1 m) a 0.01 rad attitude error moves the tool tip by several mm, so
both rows sit on comparable scales.
"""

import numpy as np

from stap_drake.task.base import TaskEval, TaskSpace
from stap_drake.task.rotation import rotation_matrix, rotation_vector


class SpatialTask(TaskSpace):
    """``x = (p_WE, rotation vector of R_WE)``; error ``(p_r - p, log(R_r R^T))``."""

    name = "spatial"
    target_size = 6
    position_size = 3

    def _rows_of(self):
        return (3, 4, 5, 0, 1, 2)

    def pose_from_transform(self, R, p) -> np.ndarray:
        return np.concatenate([p, rotation_vector(R)])

    def full_error(self, x_r, x) -> np.ndarray:
        x_r = np.asarray(x_r, dtype=float)
        x = np.asarray(x, dtype=float)
        e = np.empty(6)
        e[:3] = x_r[:3] - x[:3]
        e[3:] = rotation_vector(rotation_matrix(x_r[3:]) @ rotation_matrix(x[3:]).T)
        return e

    _last_r = None
    _R_r = None

    def _target_rotation(self, x_r) -> np.ndarray:
        """``R_r`` of the target's rotation vector (the last one is kept: a held
        attitude is converted once)."""
        r = (float(x_r[3]), float(x_r[4]), float(x_r[5]))
        if r != self._last_r:
            self._last_r, self._R_r = r, rotation_matrix(r)
        return self._R_r

    def evaluate(self, q, x_r, xdot_r) -> TaskEval:
        # As the base class, without the round trip of R through a rotation vector.
        R, p, J = self._kinematics(q)
        e_full = np.empty(6)
        e_full[:3] = np.asarray(x_r[:3], dtype=float) - p
        e_full[3:] = rotation_vector(self._target_rotation(x_r) @ R.T)
        rows = self.rows
        return TaskEval(
            e_full[rows],
            J[rows],
            np.asarray(xdot_r, dtype=float)[rows],
            self.S,
            float(np.linalg.norm(e_full[:3])),
            float(np.linalg.norm(e_full[3:])),
        )


def spatial_errors(target, ee):
    """Position and attitude error norms of logged spatial poses (T, 6)."""
    pos = np.linalg.norm(target[:, :3] - ee[:, :3], axis=1)
    att = np.array(
        [
            np.linalg.norm(rotation_vector(rotation_matrix(a) @ rotation_matrix(b).T))
            for a, b in zip(target[:, 3:], ee[:, 3:], strict=True)
        ]
    )
    return pos, att
