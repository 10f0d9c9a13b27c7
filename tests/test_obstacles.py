"""Obstacle avoidance: SceneGraph clearance, eq. 3, safety of the commands.

Tolerances: SceneGraph's sphere-capsule distance is closed form, so it must
match the hand computation to 1e-9 m (we allow 1e-7 m for the witness
points' round-off through three frame transforms); finite-difference
Jacobians are compared to 1e-6 (central differences, h = 1e-6 rad, truncation
error O(h^2) times link lengths below 1 m).
"""

import dataclasses
from pathlib import Path

import numpy as np
import oracle
import pytest
from fixtures import avoidance, clearance_model

from stap_drake.avoidance.forms import obstacle_rows
from stap_drake.hardware import make_controller_plant
from stap_drake.kinematics import ArmKinematics
from stap_drake.models import LINK_RADIUS_M, PLANAR7_LINK_LENGTHS_M
from stap_drake.numerics import laws
from stap_drake.scenario import Scenario
from stap_drake.simulate import run_scenario
from stap_drake.sources.config import ObstacleSpec, Sphere, Static

R_OBS = 0.01


def _scenario_with(points, **planner):
    s = Scenario()
    s.obstacles = [
        ObstacleSpec(name=f"o{i}", shape=Sphere(R_OBS), motion=Static(list(p)))
        for i, p in enumerate(points)
    ]
    s.planner = dataclasses.replace(s.planner, **planner)
    return s


def _joint_points(q):
    """Hand FK: base, every joint and the tip of the chain (x, y)."""
    c = np.cumsum(q)
    steps = np.c_[np.cos(c), np.sin(c)] * np.asarray(PLANAR7_LINK_LENGTHS_M)[:, None]
    return np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])


def _hand_clearance(q, p_obs):
    """Sphere (centre p_obs, radius R_OBS) to the link capsules, by hand."""
    pts = _joint_points(q)
    best = np.inf
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        ab = b - a
        s = np.clip(np.dot(p_obs - a, ab) / np.dot(ab, ab), 0.0, 1.0)
        best = min(best, np.linalg.norm(p_obs - (a + s * ab)) - LINK_RADIUS_M - R_OBS)
    return best


@pytest.mark.parametrize("seed", range(4))
def test_clearance_matches_hand_computation(seed):
    rng = np.random.default_rng(seed)
    q = rng.uniform(-1.2, 1.2, 7)
    p = rng.uniform([-0.2, -0.2], [0.5, 0.5])
    model = clearance_model(_scenario_with([[p[0], p[1], 0.0]]))
    rows = obstacle_rows([p[0], p[1], 0.0, 0, 0, 0, R_OBS])
    assert model.min_distance(q, rows) == pytest.approx(_hand_clearance(q, p), abs=1e-9)
    (cp,) = model.closest_points(q, rows)
    # The witness points lie on the surfaces: |p_WB - p_obs| = R_OBS.
    assert np.linalg.norm(cp.p_WB[:2] - p) == pytest.approx(R_OBS, abs=1e-7)
    assert np.linalg.norm(cp.p_WA - cp.p_WB) == pytest.approx(abs(cp.distance), abs=1e-7)


def test_point_jacobian_matches_finite_differences():
    q = np.radians([-5.0, 5, 5, 10, 10, 20, 20])
    model = clearance_model(_scenario_with([[0.3, 0.1, 0.0]]))
    rows = obstacle_rows([0.3, 0.1, 0.0, 0, 0, 0, R_OBS])
    (cp,) = model.closest_points(q, rows)
    J = model.point_jacobian(cp)
    kin = ArmKinematics(make_controller_plant())
    name = model.plant.get_body(cp.body_index).name()
    h = 1e-6
    J_fd = np.zeros((3, 7))
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        up = kin.positions_of_points(q + dq, [name], [cp.p_BA])[0]
        down = kin.positions_of_points(q - dq, [name], [cp.p_BA])[0]
        J_fd[:, i] = (up - down) / (2 * h)
    np.testing.assert_allclose(J, J_fd, atol=1e-6)


def test_avoidance_is_invisible_to_the_end_effector_at_lambda_zero():
    """Proposition of the paper: with lambda = 0 the null-space push moves no EE."""
    q = np.radians([-5.0, 5, 5, 10, 10, 20, 20])
    s = _scenario_with([[0.25, 0.05, 0.0]], avoidance_form="robust")  # eq. 3's push
    term = avoidance(s).compute(q, obstacle_rows([0.25, 0.05, 0.0, 0, 0, 0, R_OBS]))
    assert np.linalg.norm(term.v) > 0.1  # the obstacle is inside d_m: a real push
    _, J = ArmKinematics(make_controller_plant()).pose_and_jacobian(q)
    Js = np.diag([1e3, 1e3, 1.0]) @ J
    J_star = oracle.dls_inverse(Js, 0.0, oracle.joint_limit_weights(q, -2.96, 2.96))
    null_push = term.v - J_star @ (Js @ term.v)
    # Relative to the push itself, the EE velocity it causes is round-off.
    assert np.linalg.norm(Js @ null_push) < 1e-9 * np.linalg.norm(Js @ term.v) + 1e-12
    # ... while with lambda > 0 the projector is only approximate (and the test can fail).
    J_star_d = oracle.dls_inverse(Js, 3.0)
    leak = Js @ (term.v - J_star_d @ (Js @ term.v))
    assert np.linalg.norm(leak) > 1e3 * np.linalg.norm(Js @ null_push)


def test_literal_gain_is_unbounded_and_robust_gain_is_not():
    d_m = 0.08
    assert laws.avoidance_gain(0.0, d_m) > 1e15  # eq. 3 as printed: infinite at contact
    q = np.radians([-5.0, 5, 5, 10, 10, 20, 20])
    p = _joint_points(q)[3] + np.array([0.0, 0.005])  # penetrating joint 3
    row = obstacle_rows([p[0], p[1], 0.0, 0, 0, 0, R_OBS])
    robust = avoidance(_scenario_with([[p[0], p[1], 0.0]])).compute(q, row)
    assert robust.clearance < 0
    assert np.all(np.isfinite(robust.v)) and np.linalg.norm(robust.v) <= 1.5 + 1e-9
    literal = avoidance(_scenario_with([[p[0], p[1], 0.0]], avoidance_form="literal"))
    term = literal.compute(q, row)
    assert term.k_o > 1e3  # the literal gain explodes near contact


@pytest.fixture(scope="module")
def touching_run():
    """An obstacle spawned inside link 3: the commands stay finite and in limits."""
    q = np.radians([-5.0, 5, 5, 10, 10, 20, 20])
    p = _joint_points(q)[2] + 0.5 * (_joint_points(q)[3] - _joint_points(q)[2])
    s = _scenario_with([[p[0], p[1], 0.0]])
    s.q0_deg = [-5.0, 5, 5, 10, 10, 20, 20]
    s.duration_s = 1.5
    return s, run_scenario(s, None, progress=False)


def test_obstacle_spawned_touching_gives_finite_limited_commands(touching_run):
    s, r = touching_run
    log = r["log"]
    plant = make_controller_plant()
    for key in ("q_d", "qdot_d", "u", "beta"):
        assert np.all(np.isfinite(log[key])), key
    # Strictly inside the limits: the last-resort clip returns exactly a limit, so
    # "strictly inside" means limit shaping kept the commands there, not the clip.
    assert np.all(log["q_d"] < plant.GetPositionUpperLimits())
    assert np.all(log["q_d"] > plant.GetPositionLowerLimits())
    assert (
        np.max(np.abs(log["qdot_d"])) < s.planner.limit_fraction * plant.GetVelocityUpperLimits()[0]
    )
    # And every logged step of q_d is qdot_d dT (the clip never held q_d back; 1e-12 rad
    # for the rounding of one addition; the log samples every planner period).
    dT = np.diff(log["t"])
    assert np.allclose(dT, s.planner.period_s, atol=1e-9)
    step = np.diff(log["q_d"], axis=0) - log["qdot_d"][1:] * dT[:, None]
    assert np.max(np.abs(step)) <= 1e-12
    # Planned accelerations are shaped, never stepped past the model's limit.
    assert r["max_joint_accel_rad_s2"] <= plant.GetAccelerationUpperLimits()[0]
    # And the arm does get out: the clearance ends positive.
    assert log["clearance_true_m"][-1] > 0


_FIG11_RUN = """
import json, sys
from stap_drake.scenario import load_scenario
from stap_drake.simulate import run_scenario
s = load_scenario("diagrams/fig11.yaml", scenario_text=sys.argv[1] or None)
r = run_scenario(s, None, progress=False, log_period_s=0.002)
r.pop("log")
print(json.dumps(r, default=float))
"""


@pytest.fixture(scope="module")
def fig11_runs():
    # Each run in a fresh interpreter, as a user's `stap-drake simulate` runs it: fig11
    # is sensitive to the last bit (which way the arm dodges can flip on a rounding
    # difference), and what earlier tests left in this process (which numba
    # specializations exist, SceneGraph's warm-started distance queries) must not
    # choose the branch. Run alone, the result is the same every time.
    import json
    import subprocess
    import sys

    from fixtures import FIXED_MARGIN

    out = {}
    runs = (
        ("on", ""),
        ("off", "{planner: {avoidance: false}}"),
        ("fixed_margin", FIXED_MARGIN),  # a fixed 15 mm safety distance (docs/AVOIDANCE.md)
        ("robust", "{planner: {avoidance_form: robust}}"),  # what fig11 shipped with
    )
    cwd = Path(__file__).resolve().parent.parent
    for pair in (runs[:2], runs[2:]):  # two at a time (CI has two cores)
        procs = [
            (name, subprocess.Popen([sys.executable, "-c", _FIG11_RUN, text], cwd=cwd,
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
            for name, text in pair
        ]  # fmt: skip
        for name, proc in procs:
            stdout, stderr = proc.communicate()
            assert proc.returncode == 0, (name, stderr[-2000:])
            out[name] = json.loads(stdout.strip().splitlines()[-1])
    return out


@pytest.mark.parametrize("form", ["on", "robust"])
def test_fig11_is_collision_free_and_tracks(fig11_runs, form):
    r = fig11_runs[form]
    assert r["collided"] is False and r["min_clearance_m"] > 0.0
    # The obstacles push the end effector off the moving object while they pass (the
    # damper form: 15 mm at most; robust: 0.11-0.25 m depending on the rounding branch,
    # README "Obstacles"), and it is back on it once they have gone: 5 mm at the end.
    assert r["tracking_max_error_m"] < (0.03 if form == "on" else 0.3)
    assert r["final_position_error_m"] < 5e-3
    plant = make_controller_plant()
    assert r["max_joint_accel_rad_s2"] <= plant.GetAccelerationUpperLimits()[0]
    # Strictly inside the planner's 0.95 share: the clip would return exactly that.
    assert r["max_planned_joint_speed_rad_s"] < 0.95 * plant.GetVelocityUpperLimits()[0]


def test_fig11_tracking_rms_is_within_5_mm(fig11_runs):
    """fig11's tracking goal, at most 5 mm (the RMS in the window from the first arrival
    within 10 mm, docs/AVOIDANCE.md): measured 4.48 mm with the damper form as shipped.
    The same check fails with a fixed 15 mm safety distance (10.25 mm: obstacle
    2 is held 15 mm from links 3 and 4 in their crook, a posture from which the end
    effector cannot follow) and with the robust form (37.9 mm)."""
    assert fig11_runs["on"]["tracking_rms_error_m"] <= 5e-3
    assert fig11_runs["fixed_margin"]["tracking_rms_error_m"] > 5e-3
    assert fig11_runs["robust"]["tracking_rms_error_m"] > 5e-3
    assert fig11_runs["fixed_margin"]["collided"] is False


@pytest.mark.xfail(
    strict=True,
    reason="paper Fig. 12 (mm-level error throughout) not met: the damper form is "
    "pushed up to 15 mm off the moving object while obstacle 2 passes links 3 and 4",
)
def test_fig11_tracks_within_5_mm_while_the_obstacles_pass(fig11_runs):
    # Strict: once avoidance keeps the task while dodging, this passes and the
    # marker has to go.
    assert fig11_runs["on"]["tracking_max_error_m"] < 5e-3


def test_fig11_collides_without_avoidance(fig11_runs):
    # The same check fails when the safety feature is off: the obstacles are
    # scripted to cut through where the links are.
    r = fig11_runs["off"]
    assert r["collided"] is True and r["min_clearance_m"] < -0.01


def test_escape_is_3d_and_projected_onto_what_the_arm_can_move():
    """The planar arm is the 3-D case z = 0: an obstacle above a link still pushes in-plane."""
    from stap_drake.avoidance.directions import arm_motion_basis, escape_direction

    q = np.radians([-5.0, 5, 5, 10, 10, 20, 20])
    mid = 0.5 * (_joint_points(q)[3] + _joint_points(q)[4])
    # Centre 30 mm above link 4 and 5 mm to one side: the normal is mostly +z.
    side = np.array([-np.sin(np.sum(q[:4])), np.cos(np.sum(q[:4]))])
    p = np.r_[mid + 0.005 * side, 0.03]
    model = clearance_model(_scenario_with([p]))
    row = obstacle_rows([*p, 0, 0, 0, R_OBS])[0]
    (cp,) = model.closest_points(q, row[None])
    assert abs(cp.n_away_W[2]) > 0.9  # the obstacle is above the link
    # The planar arm moves its points in z = 0 only (the z rows of its Jacobians are zero).
    B = arm_motion_basis(model)
    np.testing.assert_array_equal(B, np.eye(3)[:, :2])
    P = B @ B.T
    e = escape_direction(cp, row, P)
    assert np.linalg.norm(e) == pytest.approx(1.0, abs=1e-12) and abs(e[2]) < 1e-9
    # In-plane, perpendicular to the link and away from the obstacle's side.
    assert np.dot(e[:2], -side) == pytest.approx(1.0, abs=1e-6)
    # The avoidance term (eq. 3's push, the robust form) is finite and non-zero.
    term = avoidance(_scenario_with([p], avoidance_form="robust")).compute(q, row[None])
    assert np.all(np.isfinite(term.v)) and np.linalg.norm(term.v) > 0.0
