"""Priority by danger and the protective stop of the damper form.

- ranking: where two dampers cannot both hold, the one that reaches its safety
  distance sooner is left less short (its row weighted by that time), not the shortfall
  spread equally (measured: 1.0 / 1.0 short unweighted; 0.0008 / 1.9992 weighted 51:1.5);
- the squeeze: two spheres closing on link 3 of the planar arm from both sides at 1 m/s,
  faster than the link can get out of both their ways. No velocity meets both dampers,
  so the planner commands a protective stop (measured: first at 71 ms): the planned
  joint speed falls to zero at no more than the acceleration limit (measured 19 rad/s^2,
  the limit; an instant hold would be 129 rad/s^2 in one 1 ms period), stays within
  the joint limits and is never NaN;
- one sphere coming to 45 mm of the same link from one side at 0.2 m/s (a conflict the
  arm can resolve: it comes within 16 mm): no stop;
- a sphere spawned inside link 3 (clearance -22 mm): its rows are within the safety
  distance and demand the escape, which must go on: no stop, and the arm gets out
  (measured: +1.1 mm at 1.5 s; a stop on the slack of those rows froze the arm in
  contact, -22 mm to the end).
"""

import numpy as np
import pytest

from stap_drake.avoidance.limits.contact import DANGER_MAX_WEIGHT, danger_weight
from stap_drake.experiments.headon import link_middle
from stap_drake.hardware import make_controller_plant
from stap_drake.numerics.escape import _damper_qp
from stap_drake.scenario import load_scenario
from stap_drake.simulate import run_scenario

#: Middle of link 3 and its normal in the plane at q0 below (planar forward kinematics).
MID = np.array([0.2357, 0.0721])
NORMAL = np.array([-0.1736, 0.9848])


def test_the_sooner_contact_is_honoured_first():
    """One joint, rows ``x >= 1`` and ``-x >= 1`` (no x meets both): weighted by their
    times to contact (10 ms and 1 s), the sooner row is left at most 5 % short."""
    Js, winv, x_nom = np.zeros((1, 1)), np.ones(1), np.zeros(1)
    lo, hi = -np.full(1, 5.0), np.full(1, 5.0)
    D, b = np.array([[1.0], [-1.0]]), np.array([1.0, 1.0])
    x, _, _ = _damper_qp(Js, winv, x_nom, D, b, lo, hi)
    short = b - D @ x
    assert short == pytest.approx([1.0, 1.0], abs=1e-6)  # spread equally
    # 10 ms and 1 s from a 1 mm safety distance at 1 m/s: 1 + 0.5 s / t.
    w = np.array([danger_weight(0.011, 0.001, 1.0), danger_weight(1.001, 0.001, 1.0)])
    assert w == pytest.approx([51.0, 1.5])
    x, _, _ = _damper_qp(Js, winv, x_nom, D * w[:, None], b * w, lo, hi)
    short = b - D @ x
    assert short[0] < 0.05 * short[1]
    assert danger_weight(0.05, 0.001, -0.1) == 1.0  # an opening pair is not ranked up
    # Within the safety distance: the largest weight for a pair closing at 0.2 m/s or
    # more, and continuous across d = d_s and across a closing speed of 0.
    assert danger_weight(0.0, 0.015, 0.2) == DANGER_MAX_WEIGHT
    near = [danger_weight(0.015 + e, 0.015, 0.1) for e in (-1e-9, 0.0, 1e-9)]
    assert max(near) - min(near) < 1e-4
    assert danger_weight(0.0, 0.015, 1e-9) - danger_weight(0.0, 0.015, 0.0) < 1e-5


def _ob(name, a, b, t1):
    return (
        f"{{name: {name}, shape: !Sphere {{radius_m: 0.01}}, motion: !Waypoints {{times_s:"
        f" [0.0, {t1}, 9.0], points: [[{a[0]}, {a[1]}, 0.0], [{b[0]}, {b[1]}, 0.0],"
        f" [{b[0]}, {b[1]}, 0.0]]}}}}"
    )


def _run(obstacles, duration, stop=True):
    text = (
        "{model: planar7, q0_deg: [10, 20, -20, 20, -20, 20, -20], track_attitude: false,"
        f" duration_s: {duration}, target: {{motion: !Static {{position: [0.56, 0.20, 0.0]}}}},"
        f" planner: {{damper_protective_stop: {str(stop).lower()}}},"
        " obstacles: [" + ", ".join(obstacles) + "]}"
    )
    s = load_scenario(scenario_text=text)
    return s, run_scenario(s, None, progress=False, log_period_s=0.001)


def test_a_squeeze_from_both_sides_commands_a_protective_stop():
    s, r = _run(
        [
            _ob("up", MID + 0.2 * NORMAL, MID, 0.2),
            _ob("down", MID - 0.2 * NORMAL, MID, 0.2),
        ],
        0.5,
    )
    log = r["log"]
    stop = log["protective_stop"] > 0.5
    print(f"\nstop at {r['protective_stop_time_s']} s, share {r['protective_stop_share']:.3f}")
    assert r["protective_stop_time_s"] is not None and r["protective_stop_share"] > 0.0
    assert np.all(np.isfinite(log["q_d"])) and np.all(np.isfinite(log["qdot_d"]))
    plant = make_controller_plant()
    a_max = s.planner.limit_fraction * plant.GetAccelerationUpperLimits()
    q_lo, q_hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    assert np.all(log["q_d"] >= q_lo - 1e-12) and np.all(log["q_d"] <= q_hi + 1e-12)
    speed, dt = np.abs(log["qdot_d"]), np.diff(log["t"])[:, None]
    braking = stop[1:]  # the periods that planned a stop
    fall = (speed[:-1] - speed[1:])[braking] / dt[braking]
    # Toward zero (never faster), at most at the limit (1e-9 rad/s^2: round-off of the
    # integral's update), and braking for real, not already at rest when it began.
    assert np.all(speed[1:][braking] <= speed[:-1][braking] + 1e-12)
    assert np.all(fall <= a_max + 1e-9)
    assert np.max(fall) > 0.5 * np.min(a_max)


def test_a_pair_already_within_its_safety_distance_escapes_without_a_stop():
    q0 = [-5.0, 5, 5, 10, 10, 20, 20]
    p, _ = link_middle(np.radians(q0), 3)
    text = (
        f"{{model: planar7, q0_deg: {q0}, track_attitude: false, duration_s: 1.5,"
        " planner: {damper_protective_stop: true},"
        " obstacles: [{name: inside, shape: !Sphere {radius_m: 0.01},"
        f" motion: !Static {{position: [{p[0]}, {p[1]}, 0.0]}}}}]}}"
    )
    r = run_scenario(load_scenario(scenario_text=text), None, progress=False)
    d = r["log"]["clearance_true_m"]
    print(f"\nclearance {d[0] * 1e3:.1f} mm at the start, {d[-1] * 1e3:.2f} mm at the end")
    assert d[0] < -0.02  # spawned inside link 3 (radius 12 mm, sphere 10 mm)
    assert r["protective_stop_time_s"] is None and r["protective_stop_share"] == 0.0
    assert d[-1] > 0.0  # out


def test_no_conflict_no_stop():
    _, r = _run([_ob("up", MID + 0.2 * NORMAL, MID + 0.045 * NORMAL, 0.8)], 1.0)
    print(f"\nmin clearance {r['min_clearance_m'] * 1e3:.1f} mm")
    assert r["min_clearance_m"] < 0.03  # the damper rows were active
    assert r["protective_stop_time_s"] is None and r["protective_stop_share"] == 0.0


def test_the_stop_is_off_by_default():
    """``damper_protective_stop`` is off unless asked (docs/AVOIDANCE.md): the squeeze
    that commands a stop with it on commands none by default."""
    squeeze = [_ob("up", MID + 0.2 * NORMAL, MID, 0.2), _ob("down", MID - 0.2 * NORMAL, MID, 0.2)]
    text = (
        "{model: planar7, q0_deg: [10, 20, -20, 20, -20, 20, -20], track_attitude: false,"
        " duration_s: 0.5, target: {motion: !Static {position: [0.56, 0.20, 0.0]}},"
        " obstacles: [" + ", ".join(squeeze) + "]}"
    )
    s = load_scenario(scenario_text=text)
    assert s.planner.damper_protective_stop is False
    r = run_scenario(s, None, progress=False, log_period_s=0.001)
    assert r["protective_stop_time_s"] is None and r["protective_stop_share"] == 0.0
    assert np.all(np.isfinite(r["log"]["q_d"]))
