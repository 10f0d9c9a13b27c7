"""The passing form's swapped priority and the crossing family's pocket rule.

Tolerances: the inverses are damped least squares, so "exact" relations hold
to the damping's share: ``J_obs T_o`` to ``lambda^2 / sigma^2`` of the escape
rows (lambda^2 = 3 mm^2 against sigma^2 >= 1e3 mm^2 here: < 1e-2), and
``Js T_o = I`` to ``ESCAPE_NULL_DAMPING^2`` times the ratio of the task's mean
to its smallest squared singular value in the escape's null space (< 0.05 for
the generic configurations drawn).
"""

import compiled
import numpy as np
import oracle
import pytest

from stap_drake.experiments.crossings.families import START_Q_DEG, make_crossings
from stap_drake.experiments.crossings.geometry import _chain_points, _ray_crossings
from stap_drake.hardware import make_controller_plant
from stap_drake.kinematics import ArmKinematics
from stap_drake.numerics import params
from stap_drake.numerics.backend import plan_core


def _arm(seed):
    rng = np.random.default_rng(seed)
    Js = rng.normal(0, 300.0, (2, 7))  # mm per rad
    J_obs = rng.normal(0, 200.0, (2, 7))
    return rng, Js, J_obs


@pytest.mark.parametrize("seed", range(5))
def test_task_inverse_inside_the_escape_null_space(seed):
    _, Js, J_obs = _arm(seed)
    T_o = compiled.escape_null_task_inverse(J_obs, Js, 3.0, 3.0)
    # The task motion does not move the close points ...
    assert np.abs(J_obs @ T_o).max() <= 1e-2 * np.abs(J_obs).max() * np.abs(T_o).max() * 7
    # ... and still reaches the task (7 joints: 2 escape rows, 2 task rows).
    assert np.allclose(Js @ T_o, np.eye(2), atol=0.05)


def _core_args(seed, gamma):
    rng, Js, J_obs = _arm(seed)
    s = 7
    S = np.full(2, 1.0)  # the Jacobian is already in task units
    q = rng.uniform(-1, 1, s)
    args = (
        rng.normal(0, 5.0, 2),  # e
        Js,
        np.zeros(2),
        S,
        q,
        rng.normal(0, 0.1, s),
        np.zeros(s),
        np.zeros(s),
        q.copy(),
        np.full(s, -3.0),
        np.full(s, 3.0),
        np.full(s, 3.0),
        np.full(s, 20.0),
        J_obs,
        rng.normal(0, 5000.0, 2),  # k_o x escape speed near contact, mm/s
        gamma,
    )
    from stap_drake.planner import PlannerParams

    # The Euclidean bound: this test is about the priority's blend, and with
    # the speed box the null space delivers more of this escape (priority 0.22, not > 0.3).
    p = PlannerParams(avoidance_form="passing", lambda_sq=3.0, passing_speed_bound="ball")
    assert p.passing_escape == "trust_region"
    gains, flags = params.pack_params(p, p.resolved(), params.AVOID_PASSING, 2)
    return args + (gains, flags), p


@pytest.mark.parametrize("seed", range(3))
def test_priority_keeps_the_task_until_contact_is_imminent(seed):
    args, p = _core_args(seed, 1.0)
    alpha, beta, _, v, *_ = plan_core(*args)
    qdot = args[5]
    n = p.eta_d * (v - qdot)
    Js, J_obs, q = args[1], args[13], args[4]
    W = oracle.joint_limit_weights(q, args[9], args[10])
    J_star = oracle.dls_inverse(Js, p.lambda_sq, W)

    def priority_and_urgency(gamma):
        _, prio, urgency = compiled.passing_velocity(
            J_obs,
            args[14],
            p.lambda_sq,
            Js,  # the escape in the null space of Js (damped as J*)
            p.lambda_sq,
            gamma,
            p.passing_max_speed_rad_s,
            W,
            True,  # the trust-region escape, the default (p.passing_escape)
        )
        return prio, urgency

    prio, urgency = priority_and_urgency(1.0)
    assert urgency == 0.0 and prio > 0.3
    # Priority without urgency: the task's inverse blends from J* to T_o (the task
    # kept in the escape's null space), it is not scaled down.
    T_o = oracle.escape_null_task_inverse(J_obs, Js, p.lambda_sq, p.lambda_sq, W)
    want = n + ((1 - prio) * J_star + prio * T_o) @ (alpha - Js @ n)
    assert np.allclose(beta, want, atol=1e-9 * max(1, np.abs(beta).max()))
    # Urgency 1 (gamma = 2): no T_o; the task keeps only the share 1 - priority.
    args2, _ = _core_args(seed, 2.0)
    _, beta2, _, v2, *_ = plan_core(*args2)
    prio2, urgency2 = priority_and_urgency(2.0)
    assert urgency2 == 1.0 and prio2 == prio
    n2 = p.eta_d * (v2 - qdot)
    want2 = n2 + (1 - prio2) * J_star @ (alpha - Js @ n2)
    assert np.allclose(beta2, want2, atol=1e-9 * max(1, np.abs(beta2).max()))


def test_pocket_rule():
    # A chain from (0, 0) to (2, 0) that dips below the x axis between x = 0.5 and 1.5.
    chain = np.array([[0, 0.5], [0.5, -0.5], [1.5, -0.5], [2.0, 0.5]])
    # On the line y = 0 moving +x: from x = -1 the path ahead cuts it twice (avoidable),
    # from x = 1 (inside the pocket) once.
    assert _ray_crossings(chain, np.array([-1.0, 0.0]), np.array([1.0, 0.0])) == 2
    assert _ray_crossings(chain, np.array([1.0, 0.0]), np.array([1.0, 0.0])) == 1
    assert _ray_crossings(chain, np.array([3.0, 0.0]), np.array([1.0, 0.0])) == 0


def test_family_has_no_pocket_starts():
    kin = ArmKinematics(make_controller_plant())
    chain = _chain_points(kin, np.radians(START_Q_DEG))
    for s in make_crossings(30, seed=3, speed_range=(0.03, 0.2)):
        for o in s.obstacles:
            start, velocity = np.asarray(o.motion.start), np.asarray(o.motion.velocity)
            assert _ray_crossings(chain, start[:2], velocity[:2]) % 2 == 0


# ------------------------------------------------------- trust-region escape (round 4)
def _two_close_points(seed):
    """Rows of two close points in the task's null space: four rows, one weak direction
    (singular values 400, 250, 120 and 2 mm/rad), and a demand near contact (mm/s)."""
    rng = np.random.default_rng(seed)
    U, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    V, _ = np.linalg.qr(rng.normal(size=(7, 4)))
    sv = np.array([400.0, 250.0, 120.0, 2.0])
    return rng, U @ np.diag(sv) @ V.T, rng.normal(0, 3000.0, 4), U, sv, V


@pytest.mark.parametrize("seed", range(5))
def test_trust_region_step_is_the_closest_step_within_the_bound(seed):
    rng, A, x, U, sv, V = _two_close_points(seed)
    lam, vmax = 0.01, 3.0
    v = compiled.trust_region_step(A, x, lam, vmax)
    v0 = oracle.dls_inverse(A, lam) @ x
    t = vmax * np.tanh(np.linalg.norm(v0) / vmax)
    # Its norm is the bounded one (bisection to round-off: 1e-12 relative).
    assert abs(np.linalg.norm(v) - t) <= 1e-12 * t
    # It is a Levenberg-Marquardt step: V diag(sv / (sv^2 + m)) U^T x, one m > lambda^2
    # for every singular direction (1e-6: the bisection's and the SVD's round-off).
    y = V.T @ v
    assert np.linalg.norm(v - V @ y) <= 1e-9 * t
    m = sv * (U.T @ x) / y - sv**2
    assert np.allclose(m, m[0], rtol=1e-6) and m[0] > lam
    # No step of that norm comes closer to the demand: not round 3's scaled step ...
    scaled = v0 * (t / np.linalg.norm(v0))
    best = np.linalg.norm(A @ v - x)
    assert best < np.linalg.norm(A @ scaled - x)
    # ... nor random ones (the minimiser on the sphere |v| = t; 1e-9 relative slack).
    for _ in range(200):
        w = rng.normal(size=7)
        assert np.linalg.norm(A @ (w * (t / np.linalg.norm(w))) - x) >= best * (1 - 1e-9)
    # What it is for: the close points move along the demand 5x faster or more
    # (measured 9-65x on these draws): the scaled step spends the bound on the weak
    # direction.
    along = lambda step: float((A @ step) @ x) / np.linalg.norm(x)  # noqa: E731
    assert along(v) >= 5.0 * along(scaled), (along(v), along(scaled))


def test_trust_region_step_within_the_bound_is_the_dls_step():
    # A demand far inside the bound: mu ~ 0, the step is the DLS solution up to the
    # tanh bound's own shrinkage (|v0| tanh(|v0| / vmax) vmax / |v0|, 1e-4 here).
    _, A, x, *_ = _two_close_points(0)
    x = x * 1e-5
    v0 = oracle.dls_inverse(A, 0.01) @ x
    v = compiled.trust_region_step(A, x, 0.01, 3.0)
    assert np.linalg.norm(v - v0) <= 2e-4 * np.linalg.norm(v0)


#: Round 4's escape bound and metric (before round 5's speed box and normal metric).
ROUND4 = "passing_speed_bound: ball, passing_normal_weight: 1"


def _tuning_crossing(escape, seed=400, index=1, extra=""):
    """A two-obstacle tuning crossing, 0.03-0.2 m/s (default: seed 400 #1, 0.158 m/s;
    docs/AVOIDANCE.md, round 4), run until both obstacles have left (no recovery phase)."""
    import dataclasses

    from stap_drake.experiments.crossings.runs import run_crossings
    from stap_drake.scenario import override_scenario

    s = make_crossings(index + 1, seed=seed, speed_range=(0.03, 0.2), obstacles=2)[index]
    extra = f", {extra}" if extra else ""
    s = override_scenario(
        s,
        f"{{planner: {{avoidance_form: passing, passing_escape: {escape}{extra}}}}}",
        where="test",
    )
    s = dataclasses.replace(s, duration_s=s.duration_s - 3.0)
    return run_crossings([s], log_period_s=0.005)[0]


def test_two_obstacles_pass_with_the_trust_region_escape():
    # Measured: 31.9 mm clearance with the trust region (round 4); 2 mm is the floor.
    row = _tuning_crossing("trust_region")
    assert not row["collided"] and row["min_clearance_m"] >= 2e-3, row["min_clearance_m"]


def test_the_same_crossing_collides_with_the_scaled_escape():
    # The counter-check with the feature off (round 3's escape, round 4's bound and
    # metric): -22 mm measured.
    row = _tuning_crossing("scaled", extra=ROUND4)
    assert row["collided"], row["min_clearance_m"]


# ------------------------------------ speed box and normal metric (round 5)
@pytest.mark.parametrize("seed", range(5))
def test_box_bounded_step_keeps_every_joint_in_its_box(seed):
    rng, A, x, *_ = _two_close_points(seed)
    vmax = 3.0
    box = rng.uniform(1.5, vmax, 7)  # per joint: min(vmax, the planner's limit)
    v = compiled.trust_region_step(A, x, 0.01, vmax, box=box)
    v0 = oracle.dls_inverse(A, 0.01) @ x
    t = vmax * np.tanh(compiled.bound_norm(v0, vmax, box) / vmax)
    # The most loaded joint is at its share t / vmax of the box (bisection: 1e-9).
    assert abs(compiled.bound_norm(v, vmax, box) - t) <= 1e-9 * t
    assert np.all(np.abs(v) <= box * (t / vmax) * (1 + 1e-9))
    # Still a Levenberg-Marquardt step (one mu for every singular direction).
    U, sv, Vt = np.linalg.svd(A, full_matrices=False)
    m = sv * (U.T @ x) / (Vt @ v) - sv**2
    assert np.allclose(m, m[0], rtol=1e-6)
    # The planar arm's case, every joint's box vmax: the ball of radius vmax is the box's
    # inscribed ball, so with seven joints sharing the escape the box step has the larger
    # speed (measured 1.24-2.09x here) and comes closer to the demand.
    full = np.full(7, vmax)
    v = compiled.trust_region_step(A, x, 0.01, vmax, box=full)
    ball = compiled.trust_region_step(A, x, 0.01, vmax)
    assert np.linalg.norm(v) >= 1.2 * np.linalg.norm(ball), (v, ball)
    assert np.linalg.norm(A @ v - x) < np.linalg.norm(A @ ball - x)


def test_normal_metric_keeps_a_point_from_moving_into_its_obstacle():
    # One close point whose rows (the task held) move it well along one direction only
    # (400 mm/rad, 120 degrees from the normal n) and hardly across it (5 mm/rad); the
    # escape is lateral, 66 degrees from n (as at 612 #5, round 5's diagnosis).
    from stap_drake.avoidance.directions import escape_metric

    n, lateral = np.array([1.0, 0.0]), np.array([0.0, 1.0])
    e = 0.4 * n + np.sqrt(1 - 0.4**2) * lateral
    strong, weak = np.array([-0.5, np.sqrt(3) / 2]), np.array([np.sqrt(3) / 2, 0.5])
    V, _ = np.linalg.qr(np.random.default_rng(0).normal(size=(7, 2)))
    A = np.column_stack([strong, weak]) @ np.diag([400.0, 5.0]) @ V.T
    x = 20.0 * 150.0 * e  # k_o at its bound times the escape speed, mm/s

    def normal_speed(weight):
        R = escape_metric(n, weight)
        v = compiled.trust_region_step(R @ A, R @ x, 3.0, 3.0)
        return float((A @ v) @ n)  # mm/s, > 0: away from the obstacle

    # Euclidean metric (rounds 2-4): the closest step moves the point into the
    # obstacle (measured -599 mm/s); with the normal weighted 3x it moves away (+486).
    assert normal_speed(1.0) < -100.0
    assert normal_speed(3.0) > 100.0
    R = escape_metric(n, 3.0)
    assert np.allclose(R @ n, 3.0 * n) and np.allclose(R @ lateral, lateral)


def test_two_obstacles_pass_with_the_speed_box_and_normal_metric():
    # Tuning crossing 614 #10 (two obstacles on adjacent links from opposite sides,
    # 0.156 m/s; round 5's diagnosis): measured 31.6 mm clearance with round 5's
    # defaults, -19.5 mm with round 4's bound and metric (the counter-check).
    row = _tuning_crossing("trust_region", seed=614, index=10)
    assert not row["collided"] and row["min_clearance_m"] >= 2e-3, row["min_clearance_m"]
    row = _tuning_crossing("trust_region", seed=614, index=10, extra=ROUND4)
    assert row["collided"], row["min_clearance_m"]
