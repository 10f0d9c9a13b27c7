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
``q_b`` leaves the limits by more than ``BRANCH_MARGIN_RAD`` (``STALL_MARGIN_RAD``
once the arm is at rest: stopped against a limit short of the target), one *wrap joint*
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

Joint flip (``attitude_branch: joint_flip``: the joint wrap, and where no single wrap
clears the prediction, a flip). Diagnosed on the ten looked-at seed pairs of
``tests/test_spatial_convergence.py``: most failures left by the wrap end with *two*
joints at their limits (5 and 7, 3 and 5, 1 and 3), the position converged and 0.1-1.8
rad of attitude error left, the arm at rest. Those pairs are the outer joints of the
iiwa's three spherical triples (shoulder 1-2-3, elbow 3-4-5, wrist 5-6-7: the outer
axes meet the middle one in a point and are parallel where it is at zero), and a
triple has a second configuration of the same pose, the *flip* ``(q_a -+ pi, -q_b, q_c
-+ pi)`` (:func:`stap_drake.task.branches.flip_configuration`; each outer joint turns
towards the middle of its range): measured, from the pinned end states of 11 such
failures, the flip with the most margin converged in 10 (2.4-7.9 s). It is a move
between two branches of the inverse kinematics through the triple's singularity (``q_b
= 0``), which no local step makes. ``joint_flip`` makes it as the wrap does, as
tracking: where the prediction ``q_b`` leaves the limits by more than
``STALL_MARGIN_RAD``, no wrap clears it, the arm is at rest (every joint slower than
``FLIP_REST_SPEED_RAD_S``: a constrained minimum, not the approach, during which the
prediction fails in passing) and a triple has a blocked joint, a flip ``q_f`` inside
the limits and the same prediction from ``q_f`` inside them
(:func:`stap_drake.task.branches.start_flip`), the joints are taken along ``q(s) = q_0
+ s (q_f - q_0)``, ``s`` on the wrap's trapezoid from 0 to 1 (at most
``WRAP_SPEED_FRACTION`` and ``WRAP_ACCEL_FRACTION`` of each turning joint's limits):
the target is moved by what that path does to the end effector, ``X_v = X(q(s))
X(q_0)^-1 X_r`` (the real target at both ends), with that motion's twist as
feed-forward, and the path's joint velocity with a pull towards it goes to the null
space (``v_ref``, :func:`stap_drake.task.branches.flip_target`): the task alone would
leave the joints near their limits, which the weights hold, where they are. The
triples are found on the model (:func:`flip_triples`: the flip checked to keep the
pose); the task state adds the flip's rate and ``q_0``: ``[code, psi, psi_dot,
last_code, speed, accel, q_0]``, flip codes ``FLIP_CODE_0 + k``.
"""

import numpy as np

from stap_drake.task.base import TaskEval, TaskSpace
from stap_drake.task.branches import (
    ATTITUDE_BRANCHES,
    FLIP_CHECK_SAMPLES,
    FLIP_CHECK_TOL,
    FLIP_STATE_EXTRA,
    WRAP_STATE_SIZE,
    choose_attitude_branch,
    flip_configuration,
)
from stap_drake.task.chain import KIND_REVOLUTE, chain_kinematics, serial_chain
from stap_drake.task.rotation import rotation_matrix, rotation_vector
from stap_drake.task.wrap import joint_wrap, wrap_joints

#: The chain arrays ``(A, axis, kind, qidx, T_E)`` handed to :func:`joint_wrap` where
#: the arm has no flip (no serial chain, or ``joint_wrap`` alone): never read.
_NO_CHAIN = (
    np.zeros((0, 4, 4)),
    np.zeros((0, 3)),
    np.zeros(0, dtype=np.int64),
    np.zeros(0, dtype=np.int64),
    np.eye(4),
)
#: The flip arguments of :func:`joint_wrap` without ``joint_flip``: no triples.
_NO_FLIP_TRIPLES = np.zeros((0, 3), dtype=np.int64)


def flip_triples(plant, ee_frame: str) -> np.ndarray:
    """The arm's spherical triples: three successive revolute joints ``(a, b, c)``
    whose flip (:func:`flip_configuration`) leaves the end-effector pose unchanged.

    For three revolute joints whose axes meet in one point, the outer two parallel
    where the middle one is at zero and the middle one perpendicular to them (the
    iiwa's shoulder 1-2-3, elbow 3-4-5 and wrist 5-6-7),
    ``R_a(q_a + pi) R_b(-q_b) R_c(q_c + pi) = R_a(q_a) R_b(q_b) R_c(q_c)``
    (``R_a(pi) R_b(-q_b) R_a(pi) = R_b(q_b)``, a half turn about an axis that is
    perpendicular to ``b``'s reverses it), and the joints after the triple see the
    same frame: the flip is a different configuration of the same pose. Rather than
    reading the geometry off the model, each candidate is checked on
    ``FLIP_CHECK_SAMPLES`` seeded configurations (pose equal to ``FLIP_CHECK_TOL``).

    Returns:
        ``(K, 3)`` int64, the triples' indices in q (K = 0: none, or no serial chain).
    """
    chain = serial_chain(plant, ee_frame)
    none = np.zeros((0, 3), dtype=np.int64)
    if chain is None:
        return none
    s = plant.num_positions()
    q_mid = np.zeros(s)
    rng = np.random.default_rng(0)
    X, Xf, J6 = np.empty((4, 4)), np.empty((4, 4)), np.empty((6, s))
    found = []
    for k in range(len(chain.kind) - 2):
        if np.any(chain.kind[k : k + 3] != KIND_REVOLUTE):
            continue
        triple = chain.qidx[k : k + 3]
        ok = True
        for _ in range(FLIP_CHECK_SAMPLES):
            q = rng.uniform(-np.pi, np.pi, s)
            qf = flip_configuration(q, triple, q_mid)
            chain_kinematics(q, chain.A, chain.axis, chain.kind, chain.qidx, chain.T_E, X, J6)
            chain_kinematics(qf, chain.A, chain.axis, chain.kind, chain.qidx, chain.T_E, Xf, J6)
            if np.max(np.abs(X - Xf)) > FLIP_CHECK_TOL:
                ok = False
                break
        if ok:
            found.append(triple)
    return np.array(found, dtype=np.int64).reshape(-1, 3)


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
        self.joint_wrap = attitude_branch in ("joint_wrap", "joint_flip") and self.track_attitude
        self.joint_flip = attitude_branch == "joint_flip" and self.track_attitude
        self.attitude_branch = attitude_branch
        self.period_s = float(period_s)
        s = self.plant.num_positions()
        self.state_size = 3 if self.limit_aware else (WRAP_STATE_SIZE if self.joint_wrap else 0)
        if self.joint_flip:
            self.state_size += FLIP_STATE_EXTRA + s
        #: :func:`wrap_joints` of the arm (no wrap joint where ``joint_wrap`` is off).
        self.wrap = wrap_joints(self.plant, self.frame_name) if self.joint_wrap else None
        self._q_lo = self.plant.GetPositionLowerLimits()
        self._q_hi = self.plant.GetPositionUpperLimits()
        #: ``joint_flip``: ``(triples, v_lim, a_lim, q_mid)`` (see :func:`joint_wrap`).
        self.flip = None
        self._chain = _NO_CHAIN
        if self.joint_flip:
            self.flip = (
                flip_triples(self.plant, self.frame_name),
                self.plant.GetVelocityUpperLimits(),
                self.plant.GetAccelerationUpperLimits(),
                0.5 * (self._q_lo + self._q_hi),
            )
            chain = serial_chain(self.plant, self.frame_name)
            if chain is not None:
                self._chain = (chain.A, chain.axis, chain.kind, chain.qidx, chain.T_E)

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

    def evaluate(self, q, x_r, xdot_r, state=None, qdot=None) -> TaskEval:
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
        v_ref = np.zeros(len(q)) if self.joint_flip else None
        if self.limit_aware:
            choose_attitude_branch(e_full, J, q, self._q_lo, self._q_hi, state)
        elif self.joint_wrap:
            X_WE = np.eye(4)
            X_WE[:3, :3], X_WE[:3, 3] = R, p
            x_v = np.empty(6)
            x_v[:3] = p_r
            x_v[3:] = x_r[3:]
            s = len(q)
            flip = self.flip or (_NO_FLIP_TRIPLES, np.ones(s), np.ones(s), np.zeros(s))
            joint_wrap(
                X_WE,
                R_r,
                x_v,
                xdot,
                e_full,
                J,
                np.asarray(q, dtype=float),
                self._q_lo,
                self._q_hi,
                state,
                *self.wrap,
                self.period_s,
                *flip,
                *self._chain,
                np.zeros(s) if qdot is None else np.asarray(qdot, dtype=float),
                np.zeros(s) if v_ref is None else v_ref,
            )
        rows = self.rows
        return TaskEval(e_full[rows], J[rows], xdot[rows], self.S, e_pos, e_att, v_ref)

    def _path_kinematics(self, q):
        """``(R, p, J)`` of ``q`` (copies: the flip asks for two configurations)."""
        R, p, J = self._kinematics(q)
        return np.array(R), np.array(p), np.array(J)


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
