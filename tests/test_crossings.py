"""A seeded family of 20 obstacle crossings, with avoidance on and off.

Safety property with its counter-check: with the default parameters no
crossing collides (SceneGraph signed distance >= 0 at every 2 ms sample);
with avoidance switched off the same family collides in most cases, which
shows the collision check can fail. Commands stay finite and within limits.
"""

import numpy as np
import pytest

from stap_drake.crossings import make_crossings, run_crossings
from stap_drake.hardware import make_controller_plant

N = 20


@pytest.fixture(scope="module")
def family():
    return make_crossings(N, seed=0)


@pytest.fixture(scope="module")
def rows_on(family):
    return run_crossings(family, avoidance=True)


@pytest.fixture(scope="module")
def rows_off(family):
    return run_crossings(family, avoidance=False)


def test_family_is_seeded_and_varied(family):
    again = make_crossings(N, seed=0)
    assert [s.obstacles[0].motion for s in again] == [s.obstacles[0].motion for s in family]
    v = np.array([s.obstacles[0].motion.velocity[:2] for s in family])
    speeds = np.linalg.norm(v, axis=1)
    assert speeds.max() <= 0.10 + 1e-12 and speeds.min() >= 0.03 - 1e-12
    # Obstacles come from many directions (both sides of the arm).
    angles = np.arctan2(v[:, 1], v[:, 0])
    assert np.ptp(angles) > np.pi


def test_no_collision_with_avoidance(rows_on):
    collided = [r["index"] for r in rows_on if r["collided"]]
    assert collided == [], f"crossings {collided} collided"
    assert all(r["finite"] for r in rows_on)
    a_max = make_controller_plant().GetAccelerationUpperLimits()[0]
    assert max(r["max_joint_accel_rad_s2"] for r in rows_on) <= a_max


def test_most_collide_without_avoidance(rows_off):
    rate = np.mean([r["collided"] for r in rows_off])
    assert rate >= 0.8, rate


def test_tracking_is_kept_while_no_obstacle_is_near(rows_on):
    # Until the obstacle first comes within d_m the end effector holds its
    # target to 1 mm (the avoidance term is exactly zero there).
    worst = max(r["max_error_before_near_m"] for r in rows_on)
    assert worst < 1e-3, worst


def test_tracking_recovers_in_most_crossings(rows_on):
    # Measured floor, not a target: near contact the robust form trades
    # tracking for clearance, and a head-on obstacle can sweep the arm along
    # (README, "Obstacles"). 9 of 20 end within 5 mm after a 2 s recovery;
    # fewer would mean a regression.
    final = np.array([r["final_tracking_error_m"] for r in rows_on])
    assert np.sum(final < 5e-3) >= 8, np.round(final * 1e3, 1)
