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

Joint wrap (``attitude_branch: joint_wrap``). Diagnosed on the looked-at
seeds (``tests/test_spatial_convergence.py``): in most failures of
``limit_aware`` the position converges and the flange joint ends at its
limit with 0.2-0.6 rad of attitude error about an axis that is *not* the
flange's. That end state is a constrained minimum of the error with the
flange held: the other six joints' Jacobian has lost rank there (measured:
smallest singular value 0 on 510/520 case 8) and the residual lies in the
lost direction, so no choice of rotation vector about ``k`` (short or long)
gets out. What does: every revolute joint is 2 pi periodic in the forward
kinematics, so ``q_b + 2 pi n e_j`` reaches the same pose as the predicted
end point ``q_b`` (the damped least-squares step above, of the short error);
unbounded Newton from those end states lands on the flange 2 pi past the
other side, all joints inside their limits. ``joint_wrap`` tests that: when
``q_b`` leaves the limits by more than ``BRANCH_MARGIN_RAD``, one *wrap joint*
``j`` is blocked (within ``WRAP_NEAR_LIMIT_RAD`` of the limit ``q_b,j``
crosses) and wrapping it by ``2 pi n`` (n = +-1) puts every joint inside, it winds
joint ``j`` the other way round, as a tracking problem: the target is moved
along the orbit joint ``j`` alone would give it,

    X_v(psi) = X_r T_j(n psi)  (last joint: its axis is fixed in the EE frame)
    X_v(psi) = T_j(n psi) X_r  (first joint: its axis is fixed in the world)

with ``T_j(phi)`` the rotation by ``phi`` about joint ``j``'s axis line, and
``psi`` going to 2 pi on a trapezoidal profile (speed
``WRAP_SPEED_FRACTION``, acceleration ``WRAP_ACCEL_FRACTION`` of the joint's
model limits). An arm that tracks ``X_v`` with the other joints still has
``q_j = q_j* + n psi``; at ``psi = 2 pi`` ``X_v = X_r`` again and the joint has
gone round the other way. The error is the short rotation vector of the
moving ``X_v`` (small while it is tracked) and the feed-forward is ``X_v``'s
twist (the spin added to the target's own), so nothing but a moving target
is asked of the method. The spin starts where the arm is, at ``psi_0 = n (q_j -
q_b,j)`` (clipped to [0, 2 pi]): the orbit's ``psi = 0`` is the predicted end
point. Only the first and the last joint are wrap joints
(their axis lines are fixed in a frame the target is given in); a finished
wrap is never undone (the reverse wrap of the same joint is not offered
again). The reported errors stay those of the real target. Task state
``[code, psi, psi_dot, last_code]``: ``code = n (slot + 1)``, slot 0 the first
joint, 1 the last, 0 idle.
"""

import numpy as np

from stap_drake.task.base import TaskEval, TaskSpace
from stap_drake.task.rotation import rotation_matrix, rotation_vector

#: Values of ``attitude_branch`` (see the module docstring).
ATTITUDE_BRANCHES = ("shortest", "limit_aware", "joint_wrap")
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


#: ``joint_wrap``: the spin's speed and acceleration, fractions of the wrap joint's model
#: limits (inside the planner's ``limit_fraction``, so that the tracking has headroom).
WRAP_SPEED_FRACTION = 0.75
WRAP_ACCEL_FRACTION = 0.5
#: ``joint_wrap`` starts only for a joint this close to the limit (rad) that the
#: predicted end point crosses: blocked, not merely heading there (the prediction is
#: a linear step, unreliable far from the target).
WRAP_NEAR_LIMIT_RAD = 0.2
#: Entries of the ``joint_wrap`` task state: ``[code, psi, psi_dot, last_code]``.
WRAP_STATE_SIZE = 4


def wrap_joints(plant, ee_frame: str):
    """The wrap joints of an arm: its first and last actuated joints, where revolute.

    Returns:
        ``(idx, axis, point, rate)``: ``idx`` (2,) int, the joint's index in q or -1
        (slot 0: the first joint, its axis line in the world frame; slot 1: the last
        joint, its axis line in the EE frame); ``axis`` and ``point`` (2, 3), the
        unit axis and a point of the line; ``rate`` (2, 2), the spin's speed
        (rad/s) and acceleration (rad/s^2).
    """
    from stap_drake.task.chain import KIND_REVOLUTE, serial_chain

    idx = -np.ones(2, dtype=np.int64)
    axis, point, rate = np.zeros((2, 3)), np.zeros((2, 3)), np.ones((2, 2))
    chain = serial_chain(plant, ee_frame)
    if chain is None or len(chain.kind) < 2:
        return idx, axis, point, rate
    v = plant.GetVelocityUpperLimits()
    a = plant.GetAccelerationUpperLimits()
    ends = (0, len(chain.kind) - 1)
    for slot, k in enumerate(ends):
        if chain.kind[k] != KIND_REVOLUTE:
            continue
        if slot == 0:
            A = chain.A[0]
            axis[0], point[0] = A[:3, :3] @ chain.axis[0], A[:3, 3]
        else:
            R, t = chain.T_E[:3, :3], chain.T_E[:3, 3]
            axis[1], point[1] = R.T @ chain.axis[k], -(R.T @ t)
        j = int(chain.qidx[k])
        idx[slot] = j
        rate[slot] = WRAP_SPEED_FRACTION * v[j], WRAP_ACCEL_FRACTION * a[j]
    return idx, axis, point, rate


def joint_wrap(R, p, R_r, p_r, xdot_r, e_full, J, q, q_lo, q_hi, state, wrap, h) -> None:
    """The ``joint_wrap`` step of one period (module docstring), in place.

    Args:
        R, p: the end effector's rotation and position.
        R_r, p_r: the target's.
        xdot_r: the target's twist ``[v; w]`` (6,); replaced by the virtual target's.
        e_full: the whole pose error of the real target (6,); replaced by the
            virtual target's.
        J: task-ordered Jacobian rows ``[v; w]`` (6, s).
        q, q_lo, q_hi: measured joints and their limits (s,).
        state: ``[code, psi, psi_dot, last_code]``, updated.
        wrap: :func:`wrap_joints` of the arm.
        h: the planner period, s.
    """
    idx, axis, point, rate = wrap
    code = int(state[0])
    if code == 0:
        A = J @ J.T + BRANCH_PREDICTION_LAMBDA_SQ * np.eye(6)
        q_b = q + J.T @ np.linalg.solve(A, e_full)
        if limit_violation(q_b, q_lo, q_hi) > BRANCH_MARGIN_RAD:
            for slot in (1, 0):
                j = int(idx[slot])
                if j < 0:
                    continue
                for n in (1, -1):
                    c = n * (slot + 1)
                    if c == -int(state[3]):
                        continue
                    # Blocked: joint j within WRAP_NEAR_LIMIT_RAD of the limit it is
                    # predicted to cross (the lower one for n = +1).
                    gap = q[j] - q_lo[j] if n > 0 else q_hi[j] - q[j]
                    if gap > WRAP_NEAR_LIMIT_RAD:
                        continue
                    q_a = q_b.copy()
                    q_a[j] += 2.0 * np.pi * n
                    if limit_violation(q_a, q_lo, q_hi) <= 0.0:
                        code = c
                        break
                if code:
                    break
        if code == 0:
            return
        # Start where the arm is: joint j at q_j = q_b,j + n psi_0 (the prediction's end
        # point is psi = 0 of the orbit).
        j = int(idx[abs(code) - 1])
        psi_0 = (1.0 if code > 0 else -1.0) * (q[j] - q_b[j])
        state[0], state[1], state[2] = code, min(max(psi_0, 0.0), 2.0 * np.pi), 0.0
    slot, n = abs(code) - 1, (1.0 if code > 0 else -1.0)
    speed, accel = rate[slot]
    # Trapezoidal profile of psi from 0 to 2 pi (braking curve psi_dot^2 = 2 a d).
    d = 2.0 * np.pi - state[1]
    psi_dot = min(state[2] + accel * h, speed, np.sqrt(2.0 * accel * d))
    psi = state[1] + psi_dot * h
    if psi >= 2.0 * np.pi:
        state[:] = 0.0, 0.0, 0.0, code
        return
    state[1], state[2] = psi, psi_dot
    Rot = rotation_matrix(n * psi * axis[slot])
    w_r, v_r = xdot_r[3:].copy(), xdot_r[:3].copy()
    if slot == 1:  # the last joint: its line is fixed in the EE (here: the target's) frame
        R_v = R_r @ Rot
        p_v = p_r + R_r @ (point[1] - Rot @ point[1])
        a_w, c_w = R_r @ axis[1], p_r + R_r @ point[1]
        v_r = v_r + np.cross(w_r, p_v - p_r)
    else:  # the first joint: its line is fixed in the world
        R_v = Rot @ R_r
        p_v = point[0] + Rot @ (p_r - point[0])
        a_w, c_w = axis[0], point[0]
        w_r, v_r = Rot @ w_r, Rot @ v_r
    w_spin = n * psi_dot * a_w
    xdot_r[:3] = v_r + np.cross(w_spin, p_v - c_w)
    xdot_r[3:] = w_r + w_spin
    e_full[:3] = p_v - p
    e_full[3:] = rotation_vector(R_v @ R.T)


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

    def __init__(self, *args, attitude_branch: str = "shortest", period_s: float = 1e-3, **kwargs):
        super().__init__(*args, **kwargs)
        if attitude_branch not in ATTITUDE_BRANCHES:
            raise ValueError(
                f"attitude_branch: {attitude_branch!r} is not one of {ATTITUDE_BRANCHES}"
            )
        #: ``limit_aware`` and ``joint_wrap`` only act where the attitude rows are tracked.
        self.limit_aware = attitude_branch == "limit_aware" and self.track_attitude
        self.joint_wrap = attitude_branch == "joint_wrap" and self.track_attitude
        self.attitude_branch = attitude_branch
        self.period_s = float(period_s)
        self.state_size = 3 if self.limit_aware else (WRAP_STATE_SIZE if self.joint_wrap else 0)
        #: :func:`wrap_joints` of the arm (no wrap joint where ``joint_wrap`` is off).
        self.wrap = wrap_joints(self.plant, self.frame_name) if self.joint_wrap else None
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
        p_r = np.asarray(x_r[:3], dtype=float)
        R_r = self._target_rotation(x_r)
        e_full[:3] = p_r - p
        e_full[3:] = rotation_vector(R_r @ R.T)
        e_pos = float(np.linalg.norm(e_full[:3]))
        e_att = float(np.linalg.norm(e_full[3:]))
        xdot = np.array(xdot_r, dtype=float)
        if self.limit_aware:
            choose_attitude_branch(e_full, J, q, self._q_lo, self._q_hi, state)
        elif self.joint_wrap:
            joint_wrap(
                R,
                p,
                R_r,
                p_r,
                xdot,
                e_full,
                J,
                q,
                self._q_lo,
                self._q_hi,
                state,
                self.wrap,
                self.period_s,
            )
        rows = self.rows
        return TaskEval(e_full[rows], J[rows], xdot[rows], self.S, e_pos, e_att)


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
