"""The damper form's speed-dependent safety distance: a contact damper's safety distance
grows with the obstacle's speed (``avoidance.limits.contact.contact_safety``).

- The closed form: ``min(d_s, d_0 + tau |v_o|)``; ``FIXED_MARGIN`` (tests/fixtures.py) is
  the fixed 15 mm at every speed.
- On the real planar arm: the damper row the QP gets has the braking bound at that
  distance, so a slow obstacle 9 mm from a link may still close in (the shipped form)
  where the fixed margin pushes the link out.
- fig11's tracking goal (RMS at most 5 mm) with its counter-check is in
  tests/test_obstacles.py, the safety campaign in tests/test_crossings_damper.py.
"""

import dataclasses

import numpy as np
import pytest
from fixtures import FIXED_MARGIN, avoidance

from stap_drake.avoidance.forms import obstacle_rows
from stap_drake.avoidance.limits.contact import contact_safety, damper_allowance
from stap_drake.avoidance.limits.space import pair_points
from stap_drake.scenario import Scenario, override_scenario
from stap_drake.sources.config import ObstacleSpec, Sphere

#: The constant braking profile this file checks (``damper_brake: constant``; the
#: capacity barrier: tests/test_braking_barrier.py).
CONSTANT = "{planner: {avoidance_form: damper, damper_brake: constant}}"


def _params(override=None):
    s = Scenario()
    s.obstacles = [ObstacleSpec(name="o", shape=Sphere(0.010))]
    s = override_scenario(s, override or CONSTANT, where="test")
    return s


def test_contact_safety_is_the_obstacles_travel_in_tau_capped_at_the_fixed_margin():
    p = _params().planner
    assert (p.damper_safety_min_m, p.damper_safety_time_s, p.damper_safety_m) == (
        0.001,
        0.15,
        0.015,
    )
    # Exact in double precision up to one rounding of d_0 + tau v (1e-15 m).
    for v, d in ((0.0, 0.001), (0.02, 0.004), (0.05, 0.0085), (0.08, 0.013)):
        assert contact_safety(v, p) == pytest.approx(d, abs=1e-15)
    # From 0.0934 m/s on: the fixed margin's 15 mm.
    assert contact_safety(0.094, p) == pytest.approx(0.015, abs=1e-15)
    assert contact_safety(0.2, p) == contact_safety(1.0, p) == 0.015
    # The fixed margin as an override: 15 mm at every speed.
    fixed = _params(FIXED_MARGIN).planner
    assert all(contact_safety(v, fixed) == 0.015 for v in (0.0, 0.02, 0.2))


def test_a_slow_obstacle_may_close_in_where_the_fixed_margin_pushes_out():
    p = _params().planner
    d, v = 0.010, 0.02  # 10 mm, 20 mm/s (fig11's obstacle 2): d_s 4 mm
    assert damper_allowance(d, p, contact_safety(v, p)) > 0.1  # m/s towards the link
    assert damper_allowance(d, p, 0.015) < 0.0  # fixed margin: away from it


def _arm(override):
    s = _params(override)
    s.q0_deg = [-45.0, 12.0, 8.0, 25.0, 13.0, 25.0, 35.0]  # fig11's start
    s.planner = dataclasses.replace(s.planner, damper_sweep_horizon_s=0.0)  # contact rows only
    return avoidance(s), np.radians(s.q0_deg)


@pytest.mark.parametrize("speed", [0.02, 0.08, 0.2])
def test_the_qp_gets_the_braking_bound_at_the_speeds_safety_distance(speed):
    """On the planar arm (MultibodyPlant + the compiled closest points): the damper row's
    bound is ``(n . v_o - allowance(d, d_s(|v_o|))) / unit`` with the closest point's own
    distance and normal; the fixed margin's row differs only by its 15 mm. Tolerance 1e-9 of the
    bound (the same arithmetic; the normal is a unit vector from the closed form)."""
    on, q = _arm(None)
    fixed, _ = _arm(FIXED_MARGIN[:-2] + ", damper_brake: constant}}")
    on._model.closest_points(q, obstacle_rows([0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.01]), 0.3)
    ee = on._model.frame_origin_in_world(on._ee_frame)  # at q (the query set the context)
    # An obstacle 9 mm from the arm, beside the end effector, closing along +y.
    for dx in np.linspace(0.02, 0.06, 401):
        row = obstacle_rows(np.r_[ee + [dx, 0.0, 0.0], 0.0, speed, 0.0, 0.010])
        cp = on._model.closest_points(q, row, on._reach)[0]
        if cp is not None and abs(cp.distance - 0.009) < 2.5e-4:
            break
    else:
        pytest.fail("no obstacle position 9 mm from the arm")
    rows, rows_fixed = on.rows(q, row, np.zeros(7)), fixed.rows(q, row, np.zeros(7))
    # One contact row per close link-obstacle pair, first (the self-collision rows of the
    # links' own pairs follow); the closest pair's is checked.
    points, _ = pair_points(on._model, on._space, on._p, q, row, on._reach)
    assert rows.priority == rows_fixed.priority >= len(points) >= 2
    k = int(np.argmin([pt.cp.distance for pt in points]))
    assert points[k].cp.distance == cp.distance
    n = on._B.T @ cp.n_away_W
    n_hat = n / np.linalg.norm(n)
    v_n = float(n_hat @ (on._B.T @ row[0, 3:6]))
    d_s = contact_safety(speed, on._p)
    for got, ds in ((rows.xdot_obs[k], d_s), (rows_fixed.xdot_obs[k], 0.015)):
        want = (v_n - damper_allowance(cp.distance, on._p, ds)) / on._unit
        assert got == pytest.approx(want, rel=1e-9, abs=1e-12)
    np.testing.assert_allclose(rows.J_obs[k], rows_fixed.J_obs[k], rtol=0, atol=0)
    # Slower than 0.14 m/s the speed-dependent bound is looser (the point may approach more).
    if speed < 0.14:
        assert rows.xdot_obs[k] < rows_fixed.xdot_obs[k]
    else:
        assert rows.xdot_obs[k] == rows_fixed.xdot_obs[k]
