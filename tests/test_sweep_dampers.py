"""The damper form's sweep dampers (``avoidance.limits.sweep.sweep_rows``).

- ``_segment_in_tube``: the part of a segment within ``R`` of a line, against the
  closed form (exact up to rounding: 1e-12).
- ``sweep_rows`` on made-up shapes with made-up Jacobians (its maths alone, exact):
  a shape across an obstacle's path ahead gets the row that takes it to the anchors'
  side by the obstacle's arrival; none once the obstacle is at it, beyond the
  horizon, for a shape already clear, a static obstacle, or anchors on both sides.
- With an uncertain velocity (``v_std > 0``, a camera's estimate) the rows are
  continuous in the velocity's direction where the truth's switch: an anchor
  crossing the path's line turns the side instead of flipping it, and the row's
  scale fades; a path slower than twice ``v_std`` gets none.
- On the real planar arm (SceneGraph's model of it, Drake's Jacobians): the rows
  reach the QP (the damper count the core reads) only with the feature on.
- Safety with its counter-check: tuning crossing 3640 #10 (two obstacles, 0.15 m/s),
  which the dampers without the sweep rows collide on (-21.9 mm), is cleared with
  them (14.6 mm); the same check fails with the sweep dampers off.
"""

import dataclasses

import numpy as np
import pytest
from fixtures import avoidance

from stap_drake.avoidance.limits.sweep import (
    SWEEP_FADE_EXPONENT,
    SWEEP_LEAD_S,
    SWEEP_MIN_S,
    SWEEP_ROW_WEIGHT,
    _segment_in_tube,
    sweep_dampers,
    sweep_rows,
)
from stap_drake.experiments.crossings.families import make_crossings
from stap_drake.experiments.crossings.runs import run_crossings
from stap_drake.scenario import Scenario, override_scenario
from stap_drake.sources.config import ObstacleSpec, Sphere

PLANE = np.diag([1.0, 1.0, 0.0])
X = np.array([1.0, 0.0, 0.0])


def test_segment_in_tube_matches_the_closed_form():
    L, c = PLANE - np.outer(X, X), np.zeros(3)  # the line: the x axis
    # Across the line from y = -0.3 to y = 0.1: |y| < 0.05 for t in [0.625, 0.875].
    ends = np.array([[0.2, -0.3, 0.0], [0.2, 0.1, 0.0]])
    assert _segment_in_tube(ends, c, X, L, 0.05) == pytest.approx([0.625, 0.875], abs=1e-12)
    # Ending inside: clipped to [0, 1].
    ends = np.array([[0.2, -0.3, 0.0], [0.2, 0.0, 0.0]])
    assert _segment_in_tube(ends, c, X, L, 0.05) == pytest.approx([5 / 6, 1.0], abs=1e-12)
    # Parallel at 0.04 (inside), at 0.06 (outside); a point (a sphere) outside.
    par = np.array([[0.0, 0.04, 0.0], [0.3, 0.04, 0.0]])
    assert _segment_in_tube(par, c, X, L, 0.05) == pytest.approx([0.0, 1.0], abs=1e-12)
    assert _segment_in_tube(par + [0, 0.02, 0], c, X, L, 0.05) is None
    assert _segment_in_tube(np.array([[0.1, 0.2, 0], [0.1, 0.2, 0]]), c, X, L, 0.05) is None


# A planar loop: one shape across the path (the x axis, obstacle at the origin moving
# +x at 0.1 m/s), from below (y = -0.1) to above (y = +0.1), at x = 0.3 m; the anchors
# above (y > 0). End Jacobians: made-up 3 x 2 (two joints), distinct per end.
R_O, R_L, D_S, SPEED, H = 0.01, 0.012, 0.015, 0.1, 4.0
J0 = np.array([[1.0, 0.0], [0.0, 2.0], [0.0, 0.0]])
J1 = np.array([[0.5, 0.0], [0.0, 1.0], [0.0, 0.0]])
ANCHORS = (np.array([0.0, 0.2, 0.0]), np.array([0.6, 0.3, 0.0]))


def _loop(x=0.3, y0=-0.1, y1=0.1):
    return [(np.array([[x, y0, 0.0], [x, y1, 0.0]]), np.stack([J0, J1]), R_L)]


def _obstacle(speed=SPEED, at=0.0):
    return np.array([at, 0.0, 0.0, speed, 0.0, 0.0, R_O])


def test_a_shape_across_the_path_gets_the_row_to_the_anchors_side():
    rows = sweep_rows(_loop(), _obstacle(), ANCHORS, PLANE, D_S, H)
    assert len(rows) == 1
    i, side, J_p, rate, w = rows[0]
    assert w == 1.0  # a known velocity: no fade
    assert i == 0 and side == pytest.approx([0.0, 1.0, 0.0], abs=1e-12)  # the anchors' side
    assert J_p is not None and np.array_equal(J_p, J0)  # the lower end (y = -0.1)
    # Reach y >= r_o + d_s with the surface (y - r_l) SWEEP_LEAD_S before the obstacle's
    # centre gets to the axis' points in the tube (x = 0.3).
    R = R_O + R_L + D_S
    t_go = 0.3 / SPEED - SWEEP_LEAD_S
    assert rate == pytest.approx((R_O + D_S - (-0.1 - R_L)) / t_go, rel=1e-12)
    # Anchors below: the other side and the other end.
    below = tuple(a * [1, -1, 1] for a in ANCHORS)
    _, side, J_p, rate, _ = sweep_rows(_loop(), _obstacle(), below, PLANE, D_S, H)[0]
    assert side == pytest.approx([0.0, -1.0, 0.0], abs=1e-12) and np.array_equal(J_p, J1)
    # Close to arrival (a fast obstacle, 1 mm beyond R) the time to go is floored.
    fast = 1.0
    assert (R + 0.001) / fast - SWEEP_LEAD_S < SWEEP_MIN_S
    near = sweep_rows(_loop(), _obstacle(fast, at=0.3 - R - 0.001), ANCHORS, PLANE, D_S, H)
    assert near[0][3] == pytest.approx((R_O + D_S + 0.1 + R_L) / SWEEP_MIN_S, rel=1e-12)


def test_no_row_at_the_obstacle_beyond_the_horizon_or_when_clear():
    R = R_O + R_L + D_S
    # The obstacle already at the shape (less than R ahead): its contact dampers act.
    assert sweep_rows(_loop(), _obstacle(at=0.3 - R + 0.001), ANCHORS, PLANE, D_S, H) == []
    # Behind the obstacle.
    assert sweep_rows(_loop(), _obstacle(at=0.5), ANCHORS, PLANE, D_S, H) == []
    # Beyond the horizon: 0.3 m ahead at 0.1 m/s is 3 s.
    assert sweep_rows(_loop(), _obstacle(), ANCHORS, PLANE, D_S, 2.9) == []
    assert len(sweep_rows(_loop(), _obstacle(), ANCHORS, PLANE, D_S, 3.1)) == 1
    # Clear of the path on the anchors' side: from y = r_o + d_s + r_l + 1 mm up.
    clear = _loop(y0=R_O + D_S + R_L + 0.001, y1=0.2)
    assert sweep_rows(clear, _obstacle(), ANCHORS, PLANE, D_S, H) == []
    # Inside the tube on the anchors' side, not yet clear: a row.
    assert len(sweep_rows(_loop(y0=0.02, y1=0.2), _obstacle(), ANCHORS, PLANE, D_S, H)) == 1
    # A static obstacle; anchors on both sides of the path.
    assert sweep_rows(_loop(), _obstacle(speed=0.0), ANCHORS, PLANE, D_S, H) == []
    both = (ANCHORS[0], ANCHORS[1] * [1, -1, 1])
    assert sweep_rows(_loop(), _obstacle(), both, PLANE, D_S, H) == []
    # A point that cannot move sideways (a zero Jacobian, the welded root) gets none.
    frozen = [(_loop()[0][0], np.zeros((2, 3, 2)), R_L)]
    assert sweep_rows(frozen, _obstacle(), ANCHORS, PLANE, D_S, H) == []


def _scaled(rows):
    """The rows as the QP gets them (``sweep_dampers``' scale), per shape: ``(G, h)``."""
    out = {}
    for i, side, J_p, rate, w in rows:
        scale = SWEEP_ROW_WEIGHT * w**SWEEP_FADE_EXPONENT
        out[i] = (scale * side @ J_p, scale * rate)
    return out


def _largest_step(v_std, angles, anchors):
    """The largest change of the scaled rows between neighbouring velocity angles."""
    steps, last = [], None
    for a in angles:
        ob = np.array([0.0, 0.0, 0.0, SPEED * np.cos(a), SPEED * np.sin(a), 0.0, R_O])
        rows = _scaled(sweep_rows(_loop(), ob, anchors, PLANE, D_S, H, v_std))
        if last is not None:
            for i in set(rows) | set(last):
                g0, h0 = last.get(i, (np.zeros(2), 0.0))
                g1, h1 = rows.get(i, (np.zeros(2), 0.0))
                steps.append(max(np.abs(g1 - g0).max(), abs(h1 - h0)))
        last = rows
    return max(steps)


def test_an_uncertain_velocity_gives_rows_continuous_in_its_direction():
    # The end effector 0.6 m ahead on the path's line (x axis), the root above it: as
    # the velocity's direction turns by +-0.15 rad, the end effector crosses the line.
    anchors = (np.array([0.0, 0.2, 0.0]), np.array([0.6, 0.0, 0.0]))
    angles = np.linspace(-0.15, 0.15, 1201)  # 0.25 mrad apart
    # Truth: the anchors' side flips at 0 (both sides: no row; one side: the full row),
    # a jump of the row's whole size (measured 0.6 mm/s in h).
    assert _largest_step(0.0, angles, anchors) > 0.3
    # Known to 5 mm/s (0.05 rad at 0.1 m/s): the end effector turns the side while it is
    # within 60 mm (2 sigma) of the line, and the row fades out from 0.05 to 0.08 rad,
    # where the end effector is 30-48 mm across; no step above 1/6 of the truth's
    # (measured 0.014: the whole row over 120 steps).
    assert _largest_step(0.005, angles, anchors) < 0.1
    # A path whose direction is unknown (slower than 2 v_std) has no rows; from 4 v_std
    # they are full (the shape across the path, the anchors on one side).
    assert sweep_rows(_loop(), _obstacle(speed=0.009), ANCHORS, PLANE, D_S, H, 0.005) == []
    rows = sweep_rows(_loop(), _obstacle(speed=0.05, at=0.2), ANCHORS, PLANE, D_S, H, 0.005)
    assert len(rows) == 1 and rows[0][4] == pytest.approx(1.0, abs=1e-12)


def _arm(horizon):
    s = Scenario()
    s.q0_deg = [-45.0, 12.0, 8.0, 25.0, 13.0, 25.0, 35.0]  # fig11's start
    s.obstacles = [ObstacleSpec(name="o", shape=Sphere(0.010))]
    s.planner = dataclasses.replace(
        s.planner, avoidance_form="damper", damper_sweep_horizon_s=horizon
    )
    return avoidance(s), np.radians(s.q0_deg)


def test_on_the_planar_arm_the_rows_reach_the_qp_only_when_on():
    on, q = _arm(1.0)
    off, _ = _arm(0.0)
    # fig11's start is an arc below the chord from the base to the end effector; the
    # line y = -0.15 m cuts it twice (capsules 2 and 4). An obstacle on it at x = 0.1 m
    # moving +x at 0.1 m/s is 0.06-0.14 m (0.6-1.4 s) before capsule 2.
    row = np.array([[0.10, -0.15, 0.0, 0.1, 0.0, 0.0, 0.010]])
    detail = sweep_rows(
        on._model.arm_segments(q, row),
        row[0],
        (on._p_base, on._model.frame_origin_in_world(on._ee_frame)),
        on._P,
        on._p.damper_safety_m,
        1.0,
    )
    assert 2 in [i for i, *_ in detail]  # the crossed capsule has a row
    sweep = len(sweep_dampers(on._model, on._space, on._p, q, row, on._anchors)[0])
    assert sweep == len(detail) > 0
    # The core reads the number of damper rows (num_damper_rows, its priority slot).
    on_rows, off_rows = on.rows(q, row, np.zeros(7)), off.rows(q, row, np.zeros(7))
    assert on_rows.num_damper_rows == off_rows.num_damper_rows + sweep
    assert on_rows.priority == off_rows.priority + sweep
    assert off._p.damper_sweep_horizon_s == 0.0


#: Tuning crossing 3640 #10 (two obstacles, 0.15 m/s; docs/AVOIDANCE.md, the sweep
#: dampers). It replaced 611 #11 when the braking barrier learnt the joints' speed
#: limits: there the barrier alone now collides with the sweep rows too.
HARD_SEED, HARD_INDEX = 3640, 10
#: The campaign's damper form, with and without its sweep rows.
DAMPERS = "{planner: {avoidance_form: damper}}"
DAMPERS_NO_SWEEP = "{planner: {avoidance_form: damper, damper_sweep_horizon_s: 0.0}}"


def _hard(override):
    s = make_crossings(HARD_INDEX + 1, HARD_SEED, speed_range=(0.03, 0.2), obstacles=2)
    s = override_scenario(s[HARD_INDEX], override, where="test")
    s = dataclasses.replace(s, duration_s=s.duration_s - 3.0)  # no recovery phase needed
    return run_crossings([s], log_period_s=0.005)[0]


def test_sweep_dampers_clear_a_crossing_the_contact_dampers_alone_collide_on():
    # Measured in the campaign (tuning family 3640): with the sweep dampers 14.6 mm;
    # without -21.9 mm.
    sweep = _hard(DAMPERS)
    assert not sweep["collided"] and sweep["min_clearance_m"] >= 2e-3, sweep["min_clearance_m"]
    no_sweep = _hard(DAMPERS_NO_SWEEP)
    assert no_sweep["collided"], no_sweep["min_clearance_m"]
