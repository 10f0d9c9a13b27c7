"""The damper form's dampers held by the planned velocity.

- ``numerics.core.damper_filter``: the next planned velocity meets every feasible damper
  (to the slack penalty's 1e-6 of the multipliers: asserted 1e-6 of the bound's
  scale), stays in the limit-shaping band (so joint limits hold as before), leaves
  the acceleration alone where the dampers hold, and ``z`` stops winding up where
  the correction opposes the law.
- ``avoidance.limits.contact.damper_allowance``: the braking profile is continuous, stops an
  approach at ``a_b`` and pushes out inside ``d_s``.
- A tuning crossing (614 #3, two obstacles at 0.198 m/s) is cleared by the dampers
  without the sweep dampers, with the safety distance held.
"""

import dataclasses

import compiled
import numpy as np
import pytest
from fixtures import DAMPERS_WITHOUT_SWEEP

from stap_drake.avoidance.limits.contact import damper_allowance
from stap_drake.experiments.crossings.families import make_crossings
from stap_drake.experiments.crossings.runs import run_crossings
from stap_drake.numerics.params import DAMPER_FILTER_HOLD
from stap_drake.planner import PlannerParams
from stap_drake.scenario import override_scenario


def _problem(rng, s=7):
    Js = rng.normal(0, 300.0, (2, s))  # mm/rad: the planar arm's position rows
    D = rng.normal(0, 200.0, (2, s))  # two damper rows, mm/rad
    qdot = rng.uniform(-1.0, 1.0, s)
    a = rng.uniform(-5.0, 5.0, s)
    a_lo, a_hi = np.full(s, -19.0), np.full(s, 19.0)
    return Js, D, qdot, a, a_lo, a_hi


@pytest.mark.parametrize("seed", range(20))
def test_filter_meets_the_dampers_at_the_next_planned_velocity(seed):
    rng = np.random.default_rng(seed)
    Js, D, qdot, a, a_lo, a_hi = _problem(rng)
    h = 1e-3
    x_nom = qdot + h * a
    # Bounds the next velocity misses by up to 3 mm/s (reachable in one period: the
    # band gives each joint 19 mrad/s, ~4 mm/s of a point at 200 mm/rad).
    b = D @ x_nom + rng.uniform(0.5, 3.0, 2)
    v_max = np.full(7, 3.0)
    a_f, zdot = compiled.damper_filter(
        Js, None, qdot, a, np.ones(7), 1.0, a_lo, a_hi, v_max, np.full(7, 19.0), D, b, h
    )
    x = qdot + h * a_f
    scale = float(np.max(np.abs(b)))
    assert np.all(D @ x >= b - 1e-6 * scale), (D @ x - b, scale)
    assert np.all(a_f >= a_lo) and np.all(a_f <= a_hi)
    # Without the filter they are missed (the check can fail).
    assert np.all(D @ x_nom < b)
    # z is held back where the correction opposes the law's push (zdot = +1 here).
    # (1 - tanh(|da| / (DAMPER_FILTER_HOLD a_max)) of its rate; unchanged where the
    # correction goes the law's way.)
    da = a_f - a
    hold = 1.0 - np.tanh(np.abs(da) / (DAMPER_FILTER_HOLD * 19.0))
    np.testing.assert_allclose(zdot[da < 0], hold[da < 0], rtol=1e-9)
    assert np.all(zdot[da >= 0] == 1.0)
    assert np.any(np.abs(da) > 1.0)  # a material correction in every case


def test_filter_leaves_a_planned_velocity_that_meets_the_dampers():
    rng = np.random.default_rng(1)
    Js, D, qdot, a, a_lo, a_hi = _problem(rng)
    b = D @ (qdot + 1e-3 * a) - 5.0  # both hold with 5 mm/s to spare
    a_f, zdot = compiled.damper_filter(
        Js, None, qdot, a, np.ones(7), 1.0, a_lo, a_hi, np.full(7, 3.0), np.full(7, 19.0), D, b,
        1e-3,
    )  # fmt: skip
    np.testing.assert_allclose(a_f, a, atol=1e-9)
    np.testing.assert_array_equal(zdot, np.ones(7))


def test_braking_allowance():
    p = dataclasses.replace(PlannerParams(), damper_brake_m_s2=1.0, damper_safety_m=0.01)
    # Far: the speed a 1 m/s^2 deceleration stops in the distance left to d_s.
    assert damper_allowance(0.01 + 0.02, p) == pytest.approx(np.sqrt(2 * 1.0 * 0.02), 1e-12)
    # Near d_s: linear (x / 0.05 s), continuous where the two meet (x = 2 a_b tau^2 = 5 mm).
    assert damper_allowance(0.01 + 0.001, p) == pytest.approx(0.001 / 0.05, 1e-12)
    kink = 0.01 + 2 * 1.0 * 0.05**2
    assert damper_allowance(kink - 1e-9, p) == pytest.approx(damper_allowance(kink + 1e-9, p), 1e-6)
    # Inside d_s the point must move away; monotone in d.
    assert damper_allowance(0.005, p) < 0.0
    d = np.linspace(-0.02, 0.2, 500)
    assert np.all(np.diff([damper_allowance(x, p) for x in d]) > 0.0)


#: Tuning crossing 614 #3 (two obstacles, 0.198 m/s; an earlier held-out seed, looked at
#: since): linear dampers on the reference collided there (-20.6 mm).
HARD_SEED, HARD_INDEX = 614, 3


def _hard(override):
    s = make_crossings(HARD_INDEX + 1, HARD_SEED, speed_range=(0.03, 0.2), obstacles=2)[HARD_INDEX]
    s = override_scenario(s, override, where="test")
    s = dataclasses.replace(s, duration_s=s.duration_s - 3.0)  # no recovery phase needed
    return run_crossings([s], log_period_s=0.005)[0]


def test_the_braking_dampers_clear_a_hard_crossing():
    # The filter holds the plan at d_s = 15 mm; the arm (which lags the plan by ~3 mrad,
    # ~1 mm at a link) and the 5 ms log samples lose at most 1.5 mm of it (measured
    # 15.3 mm; 13.6 mm without the response time's share of d_s; the same dampers on the
    # reference only, without the filter: 12.7 mm). A share of the arm's own measured
    # approach speed in d_s drove the joints round a limit cycle here (3.8 mm).
    r = _hard(DAMPERS_WITHOUT_SWEEP)
    assert not r["collided"] and r["min_clearance_m"] >= 0.015 - 1.5e-3, r["min_clearance_m"]
    assert r["finite"]
