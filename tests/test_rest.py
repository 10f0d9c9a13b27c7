"""The arm comes to rest at a static target: |qdot| < 0.01 rad/s within 3 s of the arrival.

``diagrams/iiwa_static.yaml``'s planner as shipped: its gradient projection (0.3 rad/s at
a limit) settles, faded with the task error (``joint_centering_settles``, on by
default), so it finishes with the task. Without the fade
(``joint_centering_settles: false``) it creeps along the self-motion at 0.05-0.15 /s
for tens of seconds after the arrival. The constrained Newton step to the centre of
the joint ranges (``joint_centering_rate_per_s: 2.0``, at most 0.6 rad/s,
``linalg._joint_centering_step``, ``NEWTON``) is the opt-in alternative that also
finishes. The family is :func:`stap_drake.experiments.rest.rest_family` (tuning seeds
3000-3019 were used to choose both; docs/SPATIAL.md has the fresh tables).
"""

import numpy as np
import pytest

from stap_drake.experiments.rest import REST_SPEED_RAD_S, REST_WITHIN_S, rest_family, run_case
from stap_drake.hardware import make_controller_plant
from stap_drake.numerics.linalg import _joint_centering_step, _joint_centering_velocity
from stap_drake.task import make_task

#: Tuning seeds whose case crept on after the arrival with the gradient projection
#: (3004: 0.59 rad of drift, still at 0.07 rad/s 6 s after it; 3006: 0.60 rad, 0.07
#: rad/s) and one that did not (3009).
SEEDS = (3004, 3006, 3009)
NEWTON = "{joint_centering_rate_per_s: 2.0, joint_centering_speed_rad_s: 0.6}"


def _self_motion(step, q, horizon_s: float, dt: float = 0.01):
    """Integrates ``qdot = step(Js, q)`` (a null-space term alone, the task held by it);
    returns the first time every joint is below ``REST_SPEED_RAD_S`` (None: not within
    ``horizon_s``) and the largest task-space motion on the way (mm)."""
    plant = make_controller_plant("iiwa14")
    task = make_task(plant)
    S = np.r_[np.full(3, 1e3), np.ones(3)]  # mm and rad, as the planner scales the rows
    x0 = task.pose(q)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    moved = 0.0
    for k in range(int(round(horizon_s / dt))):
        _, J = task.pose_and_jacobian(q)
        v = step(S[:, None] * J, q, lo, hi)
        if np.max(np.abs(v)) < REST_SPEED_RAD_S:
            return k * dt, moved
        q = q + dt * v
        moved = max(moved, float(1e3 * np.linalg.norm(task.pose(q)[:3] - x0[:3])))
    return None, moved


def test_newton_centering_settles_where_the_gradient_projection_creeps():
    """On the law alone, from the arrival pose of tuning case 3004 with the gradient
    projection (the arm's null-space motion, the task held): the Newton step (2 /s,
    0.6 rad/s) is below 0.01 rad/s within 4 s (measured 3.3 s: 1.2 rad to go, the first
    2 s at the speed bound), the gradient projection not within 12 s (it takes 22 s in
    the closed loop); both keep the end effector within 3 mm (the integration's
    first-order drift along the curved self-motion, dt = 10 ms)."""
    q = np.array([-1.732, -1.181, 0.509, 0.288, -1.484, 1.062, -1.838])

    def newton(Js, q, lo, hi):
        return _joint_centering_step(Js, np.ones(7), q, lo, hi, 2.0, 0.6)

    def gradient(Js, q, lo, hi):
        return _joint_centering_velocity(Js, np.ones(7), q, lo, hi, 0.3)

    t_rest, moved = _self_motion(newton, q, 12.0)
    assert t_rest is not None and t_rest <= 4.0 and moved < 3.0, (t_rest, moved)
    t_rest, moved = _self_motion(gradient, q, 12.0)
    assert t_rest is None and moved < 3.0, (t_rest, moved)


def test_newton_centering_is_bounded_and_invisible_to_the_task():
    """``Js v ~ 0`` and no joint above the speed bound, on random configurations: the task
    motion is below 1e-4 of what the same joint speed could cause, ``|Js| |v|`` (what
    is left is ``CENTERING_EPS`` = 1e-6 against the smallest eigenvalue of ``Js D^-1
    Js^T``; measured up to 1.3e-6)."""
    plant = make_controller_plant("iiwa14")
    task = make_task(plant)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    S = np.r_[np.full(3, 1e3), np.ones(3)]
    for q in np.random.default_rng(5).uniform(0.9 * lo, 0.9 * hi, size=(50, 7)):
        _, J = task.pose_and_jacobian(q)
        Js = S[:, None] * J
        v = _joint_centering_step(Js, np.ones(7), q, lo, hi, 2.0, 0.6)
        assert np.max(np.abs(v)) <= 0.6 + 1e-12
        assert np.linalg.norm(Js @ v) <= 1e-4 * np.linalg.norm(Js, 2) * np.linalg.norm(v) + 1e-12


@pytest.fixture(scope="module")
def cases():
    return rest_family(SEEDS)


#: The shipped planner (settling gradient projection) and the opt-in Newton centering.
SETTLING_FORMS = (None, NEWTON)


@pytest.mark.parametrize("planner_text", SETTLING_FORMS, ids=["settling_gradient", "newton"])
def test_family_comes_to_rest_within_3_s_of_arrival(cases, planner_text):
    """At rest within 3 s of the arrival and less than 0.05 rad of drift after it. Measured:
    at rest at the arrival on all three with either form, drift 0.005-0.007 rad (settling
    gradient) and 0.006-0.009 rad (Newton). Without the fade, below: 0.59 and 0.80 rad,
    still at 0.07-0.10 rad/s 6 s after the arrival."""
    for seed, (q0, x) in zip(SEEDS, cases, strict=True):
        r = run_case(q0, x, planner_text)
        assert r["arrival_s"] is not None, (seed, r)
        assert r["rest_after_s"] is not None and r["rest_after_s"] <= REST_WITHIN_S, (seed, r)
        assert r["drift_rad"] < 0.05, (seed, r)


def test_without_the_fade_the_same_family_creeps(cases):
    """The check above fails with the fade switched off on the two creeping cases: still
    moving 3 s after the arrival (``rest_after_s`` over 3 s, or None)."""
    creeping = 0
    for q0, x in cases[:2]:
        r = run_case(q0, x, "{joint_centering_settles: false}")
        creeping += r["rest_after_s"] is None or r["rest_after_s"] > REST_WITHIN_S
    assert creeping == 2


def test_an_arm_stopped_against_one_limit_flips_and_arrives():
    """Rest case 3795 (fresh when first run, looked at since): the approach ends with
    joint 1 at 169.9 deg of its 170, 2 mm and 0.12 rad short, at rest. The target's
    configuration is the shoulder triple's other branch (joint 1 at 4 deg), which no
    local step reaches. The damped step's prediction leaves the limits by only 0.026
    rad there, under ``BRANCH_MARGIN_RAD`` (0.1), so before ``STALL_MARGIN_RAD`` the
    flip never started and the run ended at 25 s without an arrival (measured on
    0a14d18). Now the flip starts at rest: measured, arrival at 13.3 s, at rest at
    once, 0.001 rad of drift. The bar, 20 s, is the run's length less the 6 s the
    experiment runs on after an arrival, with room for a slower flip."""
    ((q0, x),) = rest_family([3795])
    r = run_case(q0, x)
    assert r["arrival_s"] is not None and r["arrival_s"] < 20.0, r
    assert r["rest_after_s"] is not None and r["rest_after_s"] <= REST_WITHIN_S, r
