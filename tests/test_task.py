"""Task spaces: planar and spatial behind one interface; rotation vectors; spatial targets."""

import numpy as np
import pytest

from stap_drake.hardware import make_controller_plant
from stap_drake.kinematics import ArmKinematics, pose_error
from stap_drake.scenario import ScenarioError, load_scenario
from stap_drake.sources.config import Circle, ConstantVelocity, Static, Waypoints
from stap_drake.sources.motion import MotionFn
from stap_drake.task import (
    PlanarTask,
    SpatialTask,
    make_task,
    pose_errors,
    rotation_matrix,
    rotation_vector,
)

IIWA_LIM = np.radians([170, 120, 170, 120, 170, 120, 175])


@pytest.fixture(scope="module")
def iiwa_task():
    return make_task(make_controller_plant("iiwa14"))


@pytest.fixture(scope="module")
def planar_task():
    return make_task(make_controller_plant("planar7"))


def _random_rotvecs(n, seed, max_angle=np.pi):
    rng = np.random.default_rng(seed)
    k = rng.normal(size=(n, 3))
    k /= np.linalg.norm(k, axis=1, keepdims=True)
    return k * rng.uniform(0.0, max_angle, size=(n, 1))


def test_make_task_picks_planar_and_spatial(planar_task, iiwa_task):
    assert isinstance(planar_task, PlanarTask) and planar_task.target_size == 3
    assert isinstance(iiwa_task, SpatialTask) and iiwa_task.target_size == 6
    np.testing.assert_array_equal(iiwa_task.S, [1e3, 1e3, 1e3, 1.0, 1.0, 1.0])
    pos_only = make_task(make_controller_plant("iiwa14"), track_attitude=False)
    assert pos_only.num_rows == 3


def test_planar_task_is_the_old_planar_kinematics_bit_for_bit(planar_task):
    """The planar numbers stay as they were: same pose, Jacobian rows and error (exactly)."""
    kin = ArmKinematics(make_controller_plant("planar7"))
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(-2.9, 2.9, 7)
        x_r = np.array([0.249, 0.279, rng.uniform(-3, 3)])
        x_old, J_old = kin.pose_and_jacobian(q)
        x_new, J_new = planar_task.pose_and_jacobian(q)
        np.testing.assert_array_equal(x_old, x_new)
        np.testing.assert_array_equal(J_old, J_new)
        ev = planar_task.evaluate(q, x_r, np.zeros(3))
        np.testing.assert_array_equal(ev.e, pose_error(x_r, x_old))


def test_rotation_vector_round_trip_up_to_180_deg():
    """log(exp(r)) = r for angles in [0, pi) to 1e-9 (rounding of the trigonometry)."""
    for r in _random_rotvecs(500, 1, max_angle=np.pi - 1e-6):
        np.testing.assert_allclose(rotation_vector(rotation_matrix(r)), r, atol=1e-9)


@pytest.mark.parametrize(
    "axis", [[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -2, 3], [-1, -1, -1]]
)
def test_rotation_vector_at_and_near_180_deg_is_consistent(axis):
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    # Exactly pi: either sign is the same rotation; the returned one is a valid
    # rotation vector of it, of angle pi, chosen by a fixed rule (same R, same answer).
    R = rotation_matrix(np.pi * k)
    r = rotation_vector(R)
    assert abs(np.linalg.norm(r) - np.pi) < 1e-9
    np.testing.assert_allclose(rotation_matrix(r), R, atol=1e-9)
    np.testing.assert_array_equal(r, rotation_vector(R.copy()))
    # Just below pi the axis keeps its sign (no flip), to 1e-6.
    for eps in (1e-2, 1e-4, 1e-7):
        np.testing.assert_allclose(
            rotation_vector(rotation_matrix((np.pi - eps) * k)), (np.pi - eps) * k, atol=1e-6
        )


def test_spatial_attitude_error_is_world_frame_rotation_vector(iiwa_task):
    """e_R = log(R_r R^T): applying exp(e_R) to R (on the left) gives R_r."""
    rng = np.random.default_rng(5)
    for _ in range(10):
        q = rng.uniform(-0.8 * IIWA_LIM, 0.8 * IIWA_LIM)
        x = iiwa_task.pose(q)
        x_r = np.concatenate([x[:3] + rng.normal(scale=0.1, size=3), _random_rotvecs(1, _)[0]])
        ev = iiwa_task.evaluate(q, x_r, np.zeros(6))
        np.testing.assert_allclose(ev.e[:3], x_r[:3] - x[:3], atol=1e-12)
        R_r = rotation_matrix(ev.e[3:]) @ rotation_matrix(x[3:])
        np.testing.assert_allclose(R_r, rotation_matrix(x_r[3:]), atol=1e-9)
        assert ev.e_att <= np.pi + 1e-12


def test_spatial_jacobian_rows_are_position_first_and_match_finite_differences(iiwa_task):
    """Rows [v; w]: dp/dq, and the angular velocity from R(q + h) R(q)^T; tol 1e-6 (h = 1e-6)."""
    rng = np.random.default_rng(9)
    h = 1e-6
    for _ in range(5):
        q = rng.uniform(-0.8 * IIWA_LIM, 0.8 * IIWA_LIM)
        x, J = iiwa_task.pose_and_jacobian(q)
        R0 = rotation_matrix(x[3:])
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            xp, xm = iiwa_task.pose(q + dq), iiwa_task.pose(q - dq)
            np.testing.assert_allclose(J[:3, i], (xp[:3] - xm[:3]) / (2 * h), atol=1e-6)
            w = (
                rotation_vector(rotation_matrix(xp[3:]) @ R0.T)
                - rotation_vector(rotation_matrix(xm[3:]) @ R0.T)
            ) / (2 * h)
            np.testing.assert_allclose(J[3:, i], w, atol=1e-6)


def test_attitude_error_rate_is_target_minus_ee_angular_velocity(iiwa_task):
    """Near the target, d e_R / dt = w_r - w_E: the feed-forward is the angular velocity."""
    rng = np.random.default_rng(2)
    q = rng.uniform(-0.5 * IIWA_LIM, 0.5 * IIWA_LIM)
    qdot = rng.normal(scale=0.3, size=7)
    x, J = iiwa_task.pose_and_jacobian(q)
    w_r = np.array([0.2, -0.1, 0.3])
    dt = 1e-6
    x_r0 = x.copy()
    x_r1 = x.copy()
    x_r1[3:] = rotation_vector(rotation_matrix(w_r * dt) @ rotation_matrix(x[3:]))
    e0 = iiwa_task.evaluate(q, x_r0, np.zeros(6)).e
    e1 = iiwa_task.evaluate(q + qdot * dt, x_r1, np.zeros(6)).e
    # 1e-5: first-order difference over dt = 1e-6 of a smooth function.
    np.testing.assert_allclose((e1 - e0)[3:] / dt, w_r - J[3:] @ qdot, atol=1e-5)


def _check_angular_velocity(fn, times):
    """The motion's w matches R(t + h) R(t)^T = exp(w h), to 1e-5 (h = 1e-6)."""
    h = 1e-6
    for t in times:
        p, v = fn(t)
        p2, _ = fn(t + h)
        w_fd = rotation_vector(rotation_matrix(p2[3:]) @ rotation_matrix(p[3:]).T) / h
        np.testing.assert_allclose(v[3:], w_fd, atol=1e-5)
        np.testing.assert_allclose(v[:3], (p2[:3] - p[:3]) / h, atol=1e-5)


def test_spatial_constant_velocity_and_waypoints_have_consistent_angular_velocity():
    cv = MotionFn(
        ConstantVelocity(start=[0.5, 0, 0.6, 0, 3.0, 0], velocity=[0, 0.01, 0, 0.1, 0, 0.2])
    )
    _check_angular_velocity(cv, [0.1, 1.3, 7.7])
    wp = MotionFn(
        Waypoints(
            times_s=[0, 2, 5],
            points=[
                [0.5, 0, 0.6, 0, 3.1, 0],
                [0.4, 0.2, 0.7, 0.5, 2.5, 0],
                [0.5, -0.1, 0.5, 0, 2.9, 0.3],
            ],
            start_time_s=1.0,
        )
    )
    _check_angular_velocity(wp, [1.5, 2.9, 3.4, 5.0])
    # The attitude goes along the geodesic: at the middle of a segment (u = 1/2, s = 1/2)
    # it is halfway between the waypoints.
    R0, R1 = rotation_matrix([0, 3.1, 0]), rotation_matrix([0.5, 2.5, 0])
    half = rotation_matrix(0.5 * rotation_vector(R1 @ R0.T)) @ R0
    np.testing.assert_allclose(rotation_matrix(wp(2.0)[0][3:]), half, atol=1e-12)
    # Static and circle hold the attitude.
    st = MotionFn(Static([0.5, 0, 0.6, 0, 3.1416, 0]))
    assert np.all(st(3.0)[1] == 0)
    ci = MotionFn(
        Circle(center=[0.5, 0, 0.6, 0.1, 3.0, 0], radius_m=0.1, period_s=4, normal=[1, 0, 0])
    )
    p, v = ci(2.5)
    np.testing.assert_allclose(p[3:], [0.1, 3.0, 0], atol=1e-12)
    assert abs(p[0] - 0.5) < 1e-12 and abs(np.linalg.norm(p[1:3] - [0, 0.6]) - 0.1) < 1e-12
    _check_angular_velocity(ci, [0.5, 2.5])


def test_pose_errors_of_logs_use_the_width():
    tgt = np.array([[0.5, 0.1, 0.6, 0, np.pi, 0]])
    ee = np.array([[0.5, 0.1, 0.6, 0, -np.pi, 0]])  # the same rotation, written the other way
    pos, att = pose_errors(tgt, ee)
    assert pos[0] == 0 and att[0] < 1e-9
    pos, att = pose_errors(np.array([[0.0, 0.0, 3.1]]), np.array([[0.003, 0.004, -3.1]]))
    assert abs(pos[0] - 0.005) < 1e-15 and abs(att[0] - (2 * np.pi - 6.2)) < 1e-12


def test_spatial_target_from_scenario_text():
    s = load_scenario(
        scenario_text="{model: iiwa14, q0_deg: [0, 30, 0, -60, 0, 60, 0], target: {motion: "
        "!Static {position: [0.5, 0.1, 0.6, 0.0, 3.1416, 0.0]}}}"
    )
    assert len(s.target.motion.position) == 6
    with pytest.raises(ScenarioError, match=r"target.motion.position: expected 6 numbers, got 3"):
        load_scenario(scenario_text="{model: iiwa14, q0_deg: [0, 30, 0, -60, 0, 60, 0]}")


@pytest.mark.parametrize("model, rows", [("planar7", (3, 4, 2)), ("iiwa14", (3, 4, 5, 0, 1, 2))])
def test_arm_kinematics_goes_through_the_task_space(model, rows):
    """``ArmKinematics`` (used by crossings and tests) is the arm's task space, planar or
    spatial: pose, Jacobian rows and points match Drake's frame pose and spatial Jacobian
    computed here directly (to 1e-12: the same Drake calls, in another order), and
    ``pose_error`` is the task's error for either width."""
    from pydrake.multibody.tree import JacobianWrtVariable

    plant = make_controller_plant(model)
    kin = ArmKinematics(plant)
    task = make_task(plant)
    assert kin.task_dim == task.target_size == (3 if model == "planar7" else 6)
    ctx = plant.CreateDefaultContext()
    frame = plant.GetFrameByName("ee")
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    rng = np.random.default_rng(11)
    for _ in range(10):
        q = rng.uniform(0.9 * lo, 0.9 * hi)
        plant.SetPositions(ctx, q)
        X = frame.CalcPoseInWorld(ctx)
        R, p = X.rotation().matrix(), X.translation()
        J6 = plant.CalcJacobianSpatialVelocity(
            ctx,
            JacobianWrtVariable.kQDot,
            frame,
            np.zeros(3),
            plant.world_frame(),
            plant.world_frame(),
        )
        if model == "planar7":
            x_direct = np.array([p[0], p[1], np.arctan2(R[1, 0], R[0, 0])])
        else:
            x_direct = np.concatenate([p, rotation_vector(R)])
        x, J = kin.pose_and_jacobian(q)
        np.testing.assert_allclose(x, x_direct, atol=1e-12)
        np.testing.assert_allclose(J, J6[list(rows)], atol=1e-12)
        np.testing.assert_allclose(kin.pose(q), x_direct, atol=1e-12)
        np.testing.assert_allclose(kin.ee_position(q), p, atol=1e-12)
        np.testing.assert_allclose(
            kin.positions_of_points(q, ["ee"], [[0.0, 0.0, 0.1]])[0],
            X.multiply([0, 0, 0.1]),
            atol=1e-12,
        )
        x_r = task.pose(rng.uniform(0.9 * lo, 0.9 * hi))
        np.testing.assert_array_equal(pose_error(x_r, x), task.full_error(x_r, x))


def test_pose_error_refuses_mixed_widths():
    with pytest.raises(ValueError, match="3- or 6-vectors"):
        pose_error(np.zeros(3), np.zeros(6))


def _flange_case(q7_now_deg, q7_target_deg):
    """An iiwa configuration and a target that differ only in the flange joint (joint 7)."""
    q = np.radians([5.0, 35.0, -5.0, -110.0, 5.0, -40.0, q7_now_deg])
    q_t = q.copy()
    q_t[6] = np.radians(q7_target_deg)
    return q, q_t


def test_limit_aware_branch_turns_the_flange_the_long_way_and_lets_go_at_pi():
    """A pure flange rotation, where the branch prediction is exact.

    Joint 7 at +160 deg, its target -100 deg (inside the +-175 deg range): the
    rotation is +100 deg about the flange axis ``a`` (the short way, into the
    limit: 160 + 100 = 260 deg) or -260 deg (the long way, to -100 deg).
    ``shortest`` tracks +100 deg; ``limit_aware`` tracks -260 deg and latches
    ``-a``; following it the choice holds, and once less than 180 deg is left
    (joint 7 below +80 deg: the short way now) the latch lets go and the short
    vector is the same motion continued. The reported attitude
    error is the short angle throughout. Tolerance 1e-9 rad (rounding of the
    rotation maps).
    """
    plant = make_controller_plant("iiwa14")
    short = make_task(plant)
    aware = make_task(plant, attitude_branch="limit_aware")
    assert short.state_size == 0 and aware.state_size == 3
    q, q_t = _flange_case(160.0, -100.0)
    x_r = short.pose(q_t)
    a = short.pose_and_jacobian(q)[1][3:, 6]  # joint 7's axis in the world frame
    theta = np.radians(100.0)
    np.testing.assert_allclose(short.evaluate(q, x_r, np.zeros(6)).e[3:], theta * a, atol=1e-9)
    latch = np.zeros(3)
    ev = aware.evaluate(q, x_r, np.zeros(6), latch)
    np.testing.assert_allclose(ev.e[3:], -(2 * np.pi - theta) * a, atol=1e-9)
    np.testing.assert_allclose(latch, -a, atol=1e-9)
    assert ev.e_att == pytest.approx(theta, abs=1e-9)
    # Along the long way (joint 7 turning down), still long, and still latched.
    for q7 in (150.0, 120.0, 90.0):
        q, _ = _flange_case(q7, -100.0)
        ev = aware.evaluate(q, x_r, np.zeros(6), latch)
        left = np.radians(q7 + 100.0)
        np.testing.assert_allclose(ev.e[3:], -left * a, atol=1e-9)
        assert np.any(latch)
        assert ev.e_att == pytest.approx(min(left, 2 * np.pi - left), abs=1e-9)
    # 160 deg left, then 60: the short vector is that motion; the latch has let go.
    for q7 in (60.0, -40.0):
        q, _ = _flange_case(q7, -100.0)
        ev = aware.evaluate(q, x_r, np.zeros(6), latch)
        np.testing.assert_allclose(ev.e[3:], -np.radians(q7 + 100.0) * a, atol=1e-9)
        assert not np.any(latch)


def test_limit_aware_branch_keeps_the_short_way_where_it_is_free_or_both_are_blocked():
    plant = make_controller_plant("iiwa14")
    aware = make_task(plant, attitude_branch="limit_aware")
    for now, target in ((0.0, 100.0), (-20.0, 150.0), (174.0, 170.0)):
        # Free: 0 -> 100 and -20 -> 150 (170 deg, still inside); near the limit but
        # only 4 deg: the short end point stays inside.
        q, q_t = _flange_case(now, target)
        latch = np.zeros(3)
        ev = aware.evaluate(q, aware.pose(q_t), np.zeros(6), latch)
        assert not np.any(latch), (now, target)
        assert np.linalg.norm(ev.e[3:]) == pytest.approx(np.radians(abs(target - now)), abs=1e-9)


def test_attitude_branch_is_validated():
    plant = make_controller_plant("iiwa14")
    with pytest.raises(ValueError, match="attitude_branch"):
        make_task(plant, attitude_branch="longest")
    with pytest.raises(ScenarioError, match="planner.attitude_branch"):
        load_scenario(
            "diagrams/iiwa_static.yaml", scenario_text="{planner: {attitude_branch: longest}}"
        )


def test_joint_wrap_winds_the_flange_the_other_way_as_a_moving_target():
    """``joint_wrap`` on a pure flange rotation.

    Joint 7 at +170 deg (blocked: 5 deg from its limit), its target at -100 deg: the
    short way (+90 deg about the flange axis ``a``) ends past the +175 deg limit;
    360 deg less is inside. The wrap starts (code -2: the last joint, n = -1) and
    moves the target about ``a`` by ``-psi``: the virtual target is the arm with
    joint 7 at ``260 deg - psi`` (so the error is ``(90 deg - psi) a``), from
    ``psi_0`` (the prediction's start, in (0, 90 deg]) to 360 deg, and the
    feed-forward is the spin
    ``-psi_dot a``. An arm that follows with joint 7 alone keeps the error at one
    period's spin; at ``psi = 2 pi`` the state is idle again (last code -2), joint 7
    at -100 deg. The reported error is the real target's throughout. Tolerance
    1e-9 (rotation maps' rounding).
    """
    from stap_drake.task.branches import WRAP_SPEED_FRACTION

    plant = make_controller_plant("iiwa14")
    short = make_task(plant)
    wrap = make_task(plant, attitude_branch="joint_wrap", period_s=1e-3)
    assert wrap.state_size == 4 and list(wrap.wrap[0]) == [0, 6]
    q, q_t = _flange_case(170.0, -100.0)
    x_r = short.pose(q_t)
    a = short.pose_and_jacobian(q)[1][3:, 6]
    state = np.zeros(4)
    ev = wrap.evaluate(q, x_r, np.zeros(6), state)
    assert state[0] == -2 and state[3] == 0
    assert 0.0 < state[1] <= np.radians(90.0)
    assert ev.e_att == pytest.approx(np.radians(90.0), abs=1e-9)  # the real error
    psi_dot = state[2]
    assert psi_dot > 0
    np.testing.assert_allclose(ev.e[:3], 0.0, atol=1e-9)
    np.testing.assert_allclose(ev.e[3:], (np.radians(90.0) - state[1]) * a, atol=1e-9)
    np.testing.assert_allclose(ev.xdot_r[3:], -psi_dot * a, atol=1e-9)
    # Follow it with the flange alone: the error stays one period's spin.
    speed = WRAP_SPEED_FRACTION * plant.GetVelocityUpperLimits()[6]
    steps = 0
    while state[0] != 0:
        psi_prev = state[1]
        q[6] = np.radians(260.0) - psi_prev
        ev = wrap.evaluate(q, x_r, np.zeros(6), state)
        steps += 1
        assert ev.e_att == pytest.approx(short.evaluate(q, x_r, np.zeros(6)).e_att, abs=1e-9)
        if state[0] != 0:
            assert state[2] <= speed + 1e-12
            np.testing.assert_allclose(ev.e[3:], -(state[1] - psi_prev) * a, atol=1e-9)
    assert state[3] == -2 and np.degrees(q[6]) == pytest.approx(-100.0, abs=0.2)
    # At most 270 deg at 75 % of 135 deg/s, with the ramps: about 3 s.
    assert 2.0 < steps * 1e-3 < 3.5
    ev = wrap.evaluate(q, x_r, np.zeros(6), state)
    assert state[0] == 0 and ev.e_att < np.radians(0.2)


def test_joint_wrap_stays_idle_where_the_short_way_is_free_and_never_undoes_a_wrap():
    plant = make_controller_plant("iiwa14")
    wrap = make_task(plant, attitude_branch="joint_wrap")
    # Free (0 -> 100, -20 -> 150 and 174 -> 170 deg); and 150 -> -100 deg, whose short
    # way (+110 deg) leaves the limit, but joint 7 is 25 deg from it: not blocked yet.
    for now, target in ((0.0, 100.0), (-20.0, 150.0), (174.0, 170.0), (150.0, -100.0)):
        q, q_t = _flange_case(now, target)
        state = np.zeros(4)
        wrap.evaluate(q, wrap.pose(q_t), np.zeros(6), state)
        assert not np.any(state), (now, target)
    # The wrap that would turn joint 7 back (+2 after a -2) is not offered again.
    q, q_t = _flange_case(-170.0, 100.0)
    state = np.array([0.0, 0.0, 0.0, -2.0])
    wrap.evaluate(q, wrap.pose(q_t), np.zeros(6), state)
    assert list(state) == [0.0, 0.0, 0.0, -2.0]
    state[3] = 0.0
    wrap.evaluate(q, wrap.pose(q_t), np.zeros(6), state)
    assert state[0] == 2.0
    # Position only (track_attitude: false): no wrap, no state.
    assert make_task(plant, attitude_branch="joint_wrap", track_attitude=False).state_size == 0


def test_joint_wrap_turns_the_base_about_the_world_axis():
    """The first joint's orbit: the target turned about the base axis (world z on the
    iiwa). Joint 1 at +160 deg, its target at -150 deg (the rest unchanged): the short
    way ends at 210 deg, past +170; wrap code -1. The virtual target is the arm's pose
    with joint 1 at ``210 deg - psi`` (1e-9 m and rad), its twist the spin about z."""
    plant = make_controller_plant("iiwa14")
    wrap = make_task(plant, attitude_branch="joint_wrap")
    q = np.radians([160.0, 30.0, 0.0, -60.0, 0.0, 30.0, 0.0])
    q_t = q.copy()
    q_t[0] = np.radians(-150.0)
    state = np.zeros(4)
    ev = wrap.evaluate(q, wrap.pose(q_t), np.zeros(6), state)
    assert state[0] == -1 and 0.0 < state[1] < np.radians(50.0)
    q_v = q.copy()
    q_v[0] = np.radians(210.0) - state[1]
    p_v, p = wrap.ee_position(q_v), wrap.ee_position(q)
    np.testing.assert_allclose(ev.e[:3], p_v - p, atol=1e-9)
    np.testing.assert_allclose(ev.e[3:], [0.0, 0.0, q_v[0] - q[0]], atol=1e-9)
    w_spin = np.array([0.0, 0.0, -state[2]])
    np.testing.assert_allclose(ev.xdot_r[3:], w_spin, atol=1e-9)
    np.testing.assert_allclose(ev.xdot_r[:3], np.cross(w_spin, p_v), atol=1e-9)
