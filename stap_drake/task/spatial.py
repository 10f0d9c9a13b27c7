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

Joint flip (``attitude_branch: joint_flip``: the joint wrap, and where no single
wrap clears the prediction, a flip). Diagnosed on the ten looked-at seed pairs of
``tests/test_spatial_convergence.py``: most failures left by the wrap end with *two*
joints at their limits (5 and 7, 3 and 5, 1 and 3), the position converged and
0.1-1.8 rad of attitude error left, the arm at rest. Those pairs are the outer joints
of the iiwa's three spherical triples (shoulder 1-2-3, elbow 3-4-5, wrist 5-6-7: the
outer axes meet the middle one in a point and are parallel where it is at zero), and
a triple has a second configuration of the same pose, the *flip*
``(q_a -+ pi, -q_b, q_c -+ pi)`` (:func:`flip_configuration`; each outer joint turns
towards the middle of its range): measured, from the pinned end states of 11 such
failures, the flip with the most margin converged in 10 (2.4-7.9 s). It is a move
between two branches of the inverse kinematics through the triple's singularity
(``q_b = 0``), which no local step makes. ``joint_flip`` makes it as the wrap does,
as tracking: where the prediction ``q_b`` leaves the limits by more than
``BRANCH_MARGIN_RAD``, no wrap clears it, the arm is at rest (every joint slower
than ``FLIP_REST_SPEED_RAD_S``: a constrained minimum, not the approach, during
which the prediction fails in passing) and a triple has a blocked joint, a flip
``q_f`` inside the limits and the same prediction from ``q_f`` inside them
(:func:`start_flip`), the joints are taken along ``q(s) = q_0 + s (q_f - q_0)``,
``s`` on the wrap's trapezoid from 0 to 1 (at most ``WRAP_SPEED_FRACTION`` and
``WRAP_ACCEL_FRACTION`` of each turning joint's limits): the target is moved by what
that path does to the end effector, ``X_v = X(q(s)) X(q_0)^-1 X_r`` (the real target at
both ends), with that motion's twist as feed-forward, and the path's joint velocity
with a pull towards it goes to the null space (``v_ref``, :func:`flip_target`): the
task alone would leave the joints near their limits, which the weights hold, where
they are. The triples are found on the model (:func:`flip_triples`: the flip checked
to keep the pose); the task state adds the flip's rate and ``q_0``:
``[code, psi, psi_dot, last_code, speed, accel, q_0]``, flip codes ``FLIP_CODE_0 + k``.
"""

import numpy as np

from stap_drake.task.base import TaskEval, TaskSpace
from stap_drake.task.rotation import rotation_matrix, rotation_vector

#: Values of ``attitude_branch`` (see the module docstring).
ATTITUDE_BRANCHES = ("shortest", "limit_aware", "joint_wrap", "joint_flip")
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
#: ``joint_flip``: the task state is the wrap's, then ``[speed, accel]`` of the flip's
#: progress (1/s, 1/s^2) and the configuration ``q_0`` (s) where the flip started.
FLIP_STATE_EXTRA = 2
#: ``joint_flip``: the first flip code (flip triple k has code ``FLIP_CODE_0 + k``; the
#: wrap codes are +-1, +-2).
FLIP_CODE_0 = 3
#: Seeded configurations on which :func:`flip_triples` checks a flip's invariance, and
#: the tolerance of the check (m and rad; the flip is exact, so round-off).
FLIP_CHECK_SAMPLES = 5
#: ``joint_flip`` starts only on an arm at rest: every joint slower than this (rad/s).
#: The flip answers a constrained minimum, where the arm has stopped with the error
#: left; while the arm still moves (measured: 0.4-2.2 rad/s where the prediction
#: fails in passing during the approach) the prediction is a linear step taken far
#: from where the arm will stop.
FLIP_REST_SPEED_RAD_S = 0.05
#: ``joint_flip``: gain of the path's feedback in the null space, 1/s (Table 2's
#: ``eta_p / eta_d``, the task's own ratio of position to velocity gain).
FLIP_PATH_GAIN = 1.0
FLIP_CHECK_TOL = 1e-9


def flip_configuration(q, triple, q_mid):
    """``q`` with the spherical triple ``(a, b, c)`` flipped: ``q_a -+ pi, -q_b, q_c -+ pi``.

    Each outer joint turns by pi towards the middle of its range ``q_mid`` (``-pi``
    above it, ``+pi`` below), the middle joint changes sign.
    """
    f = np.array(q, dtype=float)
    a, b, c = (int(i) for i in triple)
    for j in (a, c):
        f[j] = q[j] - np.pi if q[j] > q_mid[j] else q[j] + np.pi
    f[b] = -q[b]
    return f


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
    from stap_drake.task.chain import KIND_REVOLUTE, chain_kinematics, serial_chain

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


def at_rest(qdot) -> bool:
    """``joint_flip``: the arm has stopped, every joint slower than ``FLIP_REST_SPEED_RAD_S``
    (None: no velocity given, taken as at rest)."""
    return qdot is None or float(np.max(np.abs(qdot))) < FLIP_REST_SPEED_RAD_S


def _limit_margin(q, q_lo, q_hi) -> float:
    """The smallest distance of ``q`` from its limits, rad (negative: outside)."""
    return float(np.min(np.minimum(q - q_lo, q_hi - q)))


def _prediction(J, e):
    """The branch prediction's damped least-squares step ``J^T (J J^T + lambda_p^2 I)^-1 e``."""
    return J.T @ np.linalg.solve(J @ J.T + BRANCH_PREDICTION_LAMBDA_SQ * np.eye(len(e)), e)


def start_flip(q, e_full, q_lo, q_hi, state, flip, kin) -> int:
    """``joint_flip``: the flip to start (its code, 0: none), its rate into ``state``.

    Called where the prediction ``q_b`` leaves the limits by more than
    ``BRANCH_MARGIN_RAD`` and no single wrap clears it. A triple qualifies when one
    of its joints is blocked (within ``WRAP_NEAR_LIMIT_RAD`` of a limit), its flip
    ``q_f`` of ``q`` is inside the limits, and the same prediction taken from ``q_f``
    (the same pose, so the same error) stays inside them; of those, the one whose
    ``q_f`` is farthest from the limits. A finished flip is not offered again at once
    (it would undo itself).
    """
    triples, v_lim, a_lim, q_mid = flip
    best, best_margin = 0, 0.0
    for k in range(triples.shape[0]):
        code = FLIP_CODE_0 + k
        if code == int(state[3]):
            continue
        t = triples[k]
        if _limit_margin(q[t], q_lo[t], q_hi[t]) > WRAP_NEAR_LIMIT_RAD:
            continue
        q_f = flip_configuration(q, t, q_mid)
        margin = _limit_margin(q_f, q_lo, q_hi)
        if margin <= best_margin:
            continue
        J_f = kin(q_f)[2]
        if limit_violation(q_f + _prediction(J_f, e_full), q_lo, q_hi) > 0.0:
            continue
        best, best_margin = code, margin
    if best:
        t = triples[best - FLIP_CODE_0]
        dq = np.abs(flip_configuration(q, t, q_mid) - q)[t]
        moving = dq > 0.0
        state[4] = np.min(WRAP_SPEED_FRACTION * v_lim[t][moving] / dq[moving])
        state[5] = np.min(WRAP_ACCEL_FRACTION * a_lim[t][moving] / dq[moving])
        state[6:] = q
    return best


def flip_target(R, p, R_r, p_r, xdot_r, e_full, state, flip, kin, h, q, v_ref) -> None:
    """``joint_flip``: one period of a running flip (module docstring), in place.

    The joint path ``q(s) = q_0 + s (q_f - q_0)`` (``q_f`` the flip of ``q_0``) moves the
    end effector by ``D(s) = X(q(s)) X(q_0)^-1``, and ``D(0) = D(1) = I``; the virtual
    target is ``X_v = D(s) X_r``, ``s`` on the wrap's trapezoid from 0 to 1 (speed and
    acceleration in ``state[4:6]``), its twist ``J(q(s)) s_dot (q_f - q_0)`` plus the
    target's own, carried along. The task alone leaves the motion along its null space
    to the weights (which hold the joints near a limit, the ones the flip turns): the
    path's own velocity and a pull towards it, ``v_ref = s_dot (q_f - q_0) + k (q(s) -
    q)`` (``k = FLIP_PATH_GAIN``), go to the null space (``v_ref``, written), so that
    ``J* J qdot + (I - J* J) qdot`` follows the path.
    """
    triples, _, _, q_mid = flip
    code = int(state[0])
    speed, accel = state[4], state[5]
    psi_dot = min(state[2] + accel * h, speed, np.sqrt(2.0 * accel * max(1.0 - state[1], 0.0)))
    psi = state[1] + psi_dot * h
    if psi >= 1.0:
        state[:4] = 0.0, 0.0, 0.0, code
        return
    state[1], state[2] = psi, psi_dot
    q_0 = state[6:]
    dq = flip_configuration(q_0, triples[code - FLIP_CODE_0], q_mid) - q_0
    R_0, p_0, _ = kin(q_0)
    q_s = q_0 + psi * dq
    R_s, p_s, J_s = kin(q_s)
    v_ref[:] = psi_dot * dq + FLIP_PATH_GAIN * (q_s - q)
    R_D = R_s @ R_0.T
    p_v = p_s + R_D @ (p_r - p_0)
    R_v = R_D @ R_r
    twist = J_s @ (psi_dot * dq)  # [v; w] of the path's end effector
    w_v = twist[3:] + R_D @ xdot_r[3:]
    v_v = twist[:3] + np.cross(twist[3:], p_v - p_s) + R_D @ xdot_r[:3]
    xdot_r[:3], xdot_r[3:] = v_v, w_v
    e_full[:3] = p_v - p
    e_full[3:] = rotation_vector(R_v @ R.T)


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


def joint_wrap(
    R,
    p,
    R_r,
    p_r,
    xdot_r,
    e_full,
    J,
    q,
    q_lo,
    q_hi,
    state,
    wrap,
    h,
    flip=None,
    kin=None,
    qdot=None,
    v_ref=None,
) -> None:
    """The ``joint_wrap`` step of one period (module docstring), in place.

    Args:
        R, p: the end effector's rotation and position.
        R_r, p_r: the target's.
        xdot_r: the target's twist ``[v; w]`` (6,); replaced by the virtual target's.
        e_full: the whole pose error of the real target (6,); replaced by the
            virtual target's.
        J: task-ordered Jacobian rows ``[v; w]`` (6, s).
        q, q_lo, q_hi: measured joints and their limits (s,).
        state: ``[code, psi, psi_dot, last_code]`` (and, with ``flip``, the flip's
            rate and ``q_0``), updated.
        wrap: :func:`wrap_joints` of the arm.
        h: the planner period, s.
        flip: ``attitude_branch: joint_flip``: ``(triples, v_lim, a_lim, q_mid)``
            (:func:`flip_triples`, the model's speed and acceleration limits, the
            middle of the ranges); None: ``joint_wrap`` alone.
        kin: ``q -> (R, p, J)`` (J task-ordered ``[v; w]``), for ``flip``.
        qdot: measured joint velocities (s,), for ``flip`` (None: taken as at rest).
        v_ref: (s,) output for ``flip``, the null-space velocity of a running flip
            (left as it is otherwise: zeros from the caller).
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
            if code == 0 and flip is not None and at_rest(qdot):
                code = start_flip(q, e_full, q_lo, q_hi, state, flip, kin)
                if code:
                    state[0], state[1], state[2] = code, 0.0, 0.0
        if code == 0:
            return
        if code < FLIP_CODE_0:
            # Start where the arm is: joint j at q_j = q_b,j + n psi_0 (the prediction's
            # end point is psi = 0 of the orbit).
            j = int(idx[abs(code) - 1])
            psi_0 = (1.0 if code > 0 else -1.0) * (q[j] - q_b[j])
            state[0], state[1], state[2] = code, min(max(psi_0, 0.0), 2.0 * np.pi), 0.0
    if code >= FLIP_CODE_0:
        flip_target(R, p, R_r, p_r, xdot_r, e_full, state, flip, kin, h, q, v_ref)
        return
    slot, n = abs(code) - 1, (1.0 if code > 0 else -1.0)
    speed, accel = rate[slot]
    # Trapezoidal profile of psi from 0 to 2 pi (braking curve psi_dot^2 = 2 a d).
    d = 2.0 * np.pi - state[1]
    psi_dot = min(state[2] + accel * h, speed, np.sqrt(2.0 * accel * d))
    psi = state[1] + psi_dot * h
    if psi >= 2.0 * np.pi:
        state[:4] = 0.0, 0.0, 0.0, code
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
        if self.joint_flip:
            self.flip = (
                flip_triples(self.plant, self.frame_name),
                self.plant.GetVelocityUpperLimits(),
                self.plant.GetAccelerationUpperLimits(),
                0.5 * (self._q_lo + self._q_hi),
            )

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
                self.flip,
                self._path_kinematics if self.joint_flip else None,
                qdot,
                v_ref,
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
