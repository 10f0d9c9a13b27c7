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

Attitude branch (``attitude_branch``). ``R_r R^T`` has two rotation vectors
that turn the flange the two ways round about one axis: the short one
``e_s = theta k`` (``theta`` in [0, pi], what :func:`rotation_vector`
returns) and the long one ``e_l = -(2 pi - theta) k``. ``shortest`` (the
issue's form, the default) always tracks ``e_s``. A local method that
follows ``e_s`` can run a joint into its limit (on the iiwa: the flange
joint, +-175 deg) where the rest of the arm cannot supply the rotation,
although the target, reached the other way round, is inside the limits.
``limit_aware`` predicts where each branch takes the joints, with the
damped least-squares step of the whole pose error from the current
Jacobian,

    q_b = q + J^T (J J^T + lambda_p^2 I)^-1 [p_r - p; e_b],   b in {s, l},

and its violation ``v_b = max_j max(q_b,j - q_hi,j, q_lo,j - q_b,j, 0)``.
It switches to the long branch only when the short one's end point leaves
the limits by more than ``BRANCH_MARGIN_RAD`` and the long one's stays
inside them (``v_s > m`` and ``v_l = 0``), and then *latches* the long
branch's axis ``k_L = -k``: a stateless choice slides on its switching
surface (following ``e_l`` pushes ``v_l`` up to 0, following ``e_s`` pushes
it down again; measured on tuning runs: 8 to 142 switches a run). The latch lets go when

- the long branch has become the short one: following ``e_l`` the short
  angle ``theta`` grows to pi, where the rotation vector's axis flips to
  ``-k``; from then on ``e_s`` points along ``k_L`` (``k . k_L > 0``) and is
  the same motion continued (without this test the latch would turn the
  flange back the other way at pi);
- or the long branch's end point has left the limits by more than the
  margin (``v_l > m``: a hysteresis band of ``m`` against the switch-on test
  ``v_l = 0``).

For a pure flange rotation (``k`` along the flange joint's axis, which moves
nothing else) the prediction is exact and ``q_b`` does not move along the
path (``q_7 + theta`` is constant while ``theta`` shrinks), so the choice is
made once. The latch ``k_L`` (3; zeros: none) is the planner's discrete
state (:attr:`TaskSpace.state_size`); the reported attitude error stays the
short angle ``theta`` (the geodesic distance) on either branch.
"""

import numpy as np

from stap_drake.task.base import TaskEval, TaskSpace
from stap_drake.task.rotation import rotation_matrix, rotation_vector

#: Values of ``attitude_branch`` (see the module docstring).
ATTITUDE_BRANCHES = ("shortest", "limit_aware")
#: Damping ``lambda_p^2`` of the branch prediction's least-squares step, in SI units
#: squared (m^2 on the position rows, rad^2 on the attitude rows: for an arm of about
#: 1 m reach both are about unit-free). Bounds the predicted step near a singularity
#: (by ``1 / (2 lambda_p)`` ~ 16 rad per unit of error) without changing it elsewhere.
BRANCH_PREDICTION_LAMBDA_SQ = 1e-3
#: Margin ``m`` of the branch choice, rad: the short branch must leave the limits by
#: more than this to switch, and the long one must leave them by more than this to
#: let the latch go.
BRANCH_MARGIN_RAD = 0.1
#: Below this short angle (rad) the axis is undefined: short branch, latch released.
_BRANCH_MIN_ANGLE = 1e-6


def limit_violation(q, q_lo, q_hi) -> float:
    """How far ``q`` lies outside ``[q_lo, q_hi]``: its largest excess, rad (0: inside)."""
    return float(np.max(np.maximum(np.maximum(q - q_hi, q_lo - q), 0.0)))


def choose_attitude_branch(e_full, J, q, q_lo, q_hi, latch) -> None:
    """The limit-aware attitude branch (module docstring), in place.

    Args:
        e_full: the whole pose error ``[p_r - p; theta k]`` (6,), its attitude part
            the short rotation vector; replaced by the long one where chosen.
        J: the task-ordered Jacobian rows ``[v; w]`` (6, s), SI units.
        q: measured joint positions (s,).
        q_lo, q_hi: joint limits (s,).
        latch: ``k_L`` (3,), the latched long branch's axis or zeros; updated.
    """
    theta = float(np.linalg.norm(e_full[3:]))
    if theta <= _BRANCH_MIN_ANGLE:
        latch[:] = 0.0
        return
    k = e_full[3:] / theta
    e_long = e_full.copy()
    e_long[3:] = -(2.0 * np.pi - theta) * k
    A = J @ J.T + BRANCH_PREDICTION_LAMBDA_SQ * np.eye(len(e_full))
    v_s = limit_violation(q + J.T @ np.linalg.solve(A, e_full), q_lo, q_hi)
    v_l = limit_violation(q + J.T @ np.linalg.solve(A, e_long), q_lo, q_hi)
    if np.any(latch):
        if float(k @ latch) > 0.0 or v_l > BRANCH_MARGIN_RAD:
            latch[:] = 0.0
    elif v_s > BRANCH_MARGIN_RAD and v_l <= 0.0:
        latch[:] = -k
    if np.any(latch):
        e_full[3:] = e_long[3:]


class SpatialTask(TaskSpace):
    """``x = (p_WE, rotation vector of R_WE)``; error ``(p_r - p, log(R_r R^T))``."""

    name = "spatial"
    target_size = 6
    position_size = 3

    def __init__(self, *args, attitude_branch: str = "shortest", **kwargs):
        super().__init__(*args, **kwargs)
        if attitude_branch not in ATTITUDE_BRANCHES:
            raise ValueError(
                f"attitude_branch: {attitude_branch!r} is not one of {ATTITUDE_BRANCHES}"
            )
        #: ``limit_aware`` only acts where the attitude rows are tracked.
        self.limit_aware = attitude_branch == "limit_aware" and self.track_attitude
        self.attitude_branch = attitude_branch
        self.state_size = 3 if self.limit_aware else 0
        self._q_lo = self.plant.GetPositionLowerLimits()
        self._q_hi = self.plant.GetPositionUpperLimits()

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

    def evaluate(self, q, x_r, xdot_r, state=None) -> TaskEval:
        # As the base class, without the round trip of R through a rotation vector.
        R, p, J = self._kinematics(q)
        e_full = np.empty(6)
        e_full[:3] = np.asarray(x_r[:3], dtype=float) - p
        e_full[3:] = rotation_vector(self._target_rotation(x_r) @ R.T)
        e_pos = float(np.linalg.norm(e_full[:3]))
        e_att = float(np.linalg.norm(e_full[3:]))
        if self.limit_aware:
            choose_attitude_branch(e_full, J, q, self._q_lo, self._q_hi, state)
        rows = self.rows
        return TaskEval(
            e_full[rows], J[rows], np.asarray(xdot_r, dtype=float)[rows], self.S, e_pos, e_att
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
