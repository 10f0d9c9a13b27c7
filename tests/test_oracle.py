"""The avoidability oracle on two crossings built for it (iiwa14, the arm held still
until the contact, so the log is the arm at rest and the obstacles' known lines).

- Unavoidable: a sphere that runs through the welded base link (across the base's
  axis at 5 cm height). No joint moves link 0, so the verdict is ``False`` with that
  reason.
- Easy: a slow sphere (0.03 m/s) that crosses link 4 of the resting arm: one second
  before the contact the arm has ample time to move out of its way, so the verdict is
  ``True``, with a motion the certified dense check passed.

The counter-checks: the certified check rejects the logged rest motion (it collides),
and the reachable-box proof finds nothing to prove on the easy crossing.
"""

import numpy as np
import pytest

from stap_drake.experiments.crossings.families import START_Q_DEG_IIWA14
from stap_drake.experiments.crossings.oracle import (
    KNOT_S,
    OracleScene,
    gone_time,
    judge,
    limits_of,
    reach_box,
)
from stap_drake.experiments.crossings.oracle.proof import prove_unavoidable
from stap_drake.experiments.crossings.oracle.search import Motion, certify
from stap_drake.scenario import Scenario
from stap_drake.sources.config import ConstantVelocity, ObstacleSpec, Sphere


def _crossing(start, velocity, duration_s):
    s = Scenario()
    s.model = "iiwa14"
    s.q0_deg = list(START_Q_DEG_IIWA14)
    s.duration_s = duration_s
    s.obstacles = [
        ObstacleSpec(name="crossing", shape=Sphere(0.01), motion=ConstantVelocity(start, velocity))
    ]
    return s


def _rest_log(s, dt=0.005):
    """The log of an arm that stays at its start posture (SceneGraph clearance)."""
    scene = OracleScene(s)
    q0 = np.radians(s.q0_deg)
    t = np.arange(0.0, s.duration_s, dt)
    d = np.array([scene.min_clearance(q0, ti) for ti in t])
    target = np.r_[scene.ee_point(q0)[0], np.zeros(3)]  # held where it starts
    return {"t": t, "q": np.tile(q0, (len(t), 1)), "qdot": np.zeros((len(t), 7)),
            "clearance_true_m": d, "target_pose": np.tile(target, (len(t), 1))}  # fmt: skip


@pytest.fixture(scope="module")
def easy():
    from stap_drake.hardware import make_controller_plant
    from stap_drake.kinematics import ArmKinematics

    kin = ArmKinematics(make_controller_plant("iiwa14"))
    p = kin.positions_of_points(np.radians(START_Q_DEG_IIWA14), ["iiwa_link_4"], [[0, 0, 0]])[0]
    d = np.array([0.0, 1.0, 0.0])
    s = _crossing(list(p - 0.3 * d), list(0.03 * d), 20.0)
    return s, _rest_log(s)


def test_an_obstacle_through_the_welded_base_is_unavoidable():
    s = _crossing([-0.5, 0.0, 0.05], [0.1, 0.0, 0.0], 8.0)
    log = _rest_log(s)
    assert log["clearance_true_m"].min() < 0.0  # it does collide
    v = judge(s, log)
    assert v["avoidable"] is False, v
    assert "iiwa_link_0" in v["reason"] and "no joint moves" in v["reason"]


def test_a_slow_obstacle_a_small_motion_avoids_is_avoidable(easy):
    s, log = easy
    assert log["clearance_true_m"].min() < -0.01  # the resting arm collides
    v = judge(s, log)
    assert v["avoidable"] is True, v
    # Certified positive (the dense check's sphere tracing), not just at the samples.
    assert v["min_clearance_m"] > 0.0
    assert v["contact"]["body"].startswith("iiwa_link_")
    # The polished motion's tracking loss is reported (a figure, not a pass mark).
    assert 0.0 <= v["ee_deviation_m"] < 1.0


def test_the_dense_check_rejects_the_colliding_rest_motion(easy):
    """Counter-check: the same certificate fails on the motion that collides."""
    s, log = easy
    scene = OracleScene(s)
    limits = limits_of(s)
    q0 = np.radians(s.q0_deg)
    N = 40
    rest = Motion(0.0, KNOT_S, np.tile(q0, (N + 1, 1)), np.zeros((N + 1, 7)), np.zeros((N, 7)))
    ok, worst, t_fail = certify(scene, rest, limits, gone_time(s, scene))
    # Sphere tracing stalls where the clearance reaches 0 (steps d / L shrink to nothing).
    assert not ok and t_fail is not None and worst < 1e-4
    # ... and the proof has nothing to prove on the easy crossing.
    t_c = float(log["t"][np.argmax(log["clearance_true_m"] < 0.0)])
    assert prove_unavoidable(scene, limits, t_c - 1.0, q0, np.zeros(7), t_c + 1.0) is None


def test_reach_box_is_what_the_limits_reach():
    """Exact figures (tolerance 1e-12, float rounding): from 1 rad/s with |a| <= 2 and
    |v| <= 2, after 1 s joint 1 can be 0.5 + 1.25 = 1.75 rad ahead (0.5 s accelerating,
    0.5 s at 2 rad/s) and 1 - 1 = 0 behind, clipped to the limits [-1.5, 1.5]."""
    from stap_drake.experiments.crossings.oracle import Limits

    lim = Limits(np.array([-1.5]), np.array([1.5]), np.array([2.0]), np.array([2.0]))
    lo, hi = reach_box([0.0], [1.0], lim, 1.0)
    assert hi[0] == pytest.approx(1.5, abs=1e-12)  # 1.75 ahead, clipped at the limit
    assert lo[0] == pytest.approx(0.0, abs=1e-12)  # braking: 1 - 1 = 0 at most behind
    lo, hi = reach_box([0.0], [1.0], lim, 0.25)
    assert hi[0] == pytest.approx(0.25 + 0.0625, abs=1e-12)
    assert lo[0] == pytest.approx(0.25 - 0.0625, abs=1e-12)


def test_the_campaign_table_counts_the_verdicts():
    """summarize_rows counts the collisions by verdict; the table's cell names them."""
    from stap_drake.experiments.crossings.report import markdown, summarize_rows

    base = {
        "collided": True, "min_clearance_m": -0.01, "max_tracking_error_m": 0.01,
        "recovery_time_s": 0.0, "accel_total_variation": 1.0, "max_joint_accel_rad_s2": 1.0,
        "step_time_s": 1e-3, "finite": True, "recovered": False, "error_after_recovery_m": 0.02,
    }  # fmt: skip
    rows = [{**base, "avoidable": v} for v in (True, False, "unknown", "unknown")]
    rows.append({**base, "collided": False, "avoidable": None})
    s = summarize_rows(rows)
    assert (s["collisions"], s["avoidable_collisions"], s["unavoidable_collisions"]) == (4, 1, 1)
    assert (s["unknown_collisions"], s["unjudged_collisions"]) == (2, 0)
    assert "| 4 (1 avoidable, 1 unavoidable, 2 unknown) |" in markdown({"sta_tanh": s}, "t")


def test_a_line_through_link_1_beside_the_axis_is_unavoidable():
    """Joint 1 only spins link 1 (a capsule of radius 75 mm on its axis): a 10 mm sphere
    passing 70 mm from the axis at 30 cm height meets it at every joint-1 angle. The
    proof is the reachable-box one (branch and bound over joint 1), not the base's;
    at 90 mm from the axis the resting arm is clear and nothing is proved."""
    s = _crossing([-0.5, 0.07, 0.3], [0.1, 0.0, 0.0], 8.0)
    scene, limits, q0 = OracleScene(s), limits_of(s), np.radians(START_Q_DEG_IIWA14)
    reason = prove_unavoidable(scene, limits, 4.0, q0, np.zeros(7), 6.0)
    assert reason is not None and "joint(s) 1 " in reason and "iiwa_link_1" in reason
    s = _crossing([-0.5, 0.09, 0.3], [0.1, 0.0, 0.0], 8.0)
    assert prove_unavoidable(OracleScene(s), limits, 4.0, q0, np.zeros(7), 6.0) is None


def test_a_verdict_is_shared_only_by_runs_that_left_the_arm_alike(tmp_path):
    """row_fields with a cache folder judges a crossing and logged motion once: a second
    law with the same log gets the stored verdict (``shared``); a log whose arm moved
    by 1 mrad more than the key's rounding (1e-5 rad) is judged again."""
    import dataclasses

    from stap_drake.experiments.crossings.oracle import row_fields, verdict_key

    s = _crossing([-0.5, 0.0, 0.05], [0.1, 0.0, 0.0], 8.0)
    log = _rest_log(s)
    first = row_fields(s, log, True, tmp_path)
    assert first["avoidable"] is False and "shared" not in first["oracle"]
    other_law = dataclasses.replace(s, planner=dataclasses.replace(s.planner, law="neo"))
    again = row_fields(other_law, log, True, tmp_path)
    assert again["oracle"]["shared"] is True
    assert again["oracle"]["reason"] == first["oracle"]["reason"]
    moved = {**log, "q": log["q"] + 1e-3}
    assert verdict_key(s, moved) != verdict_key(s, log)
    assert "shared" not in row_fields(s, moved, True, tmp_path)["oracle"]
    assert len(list(tmp_path.glob("*.json"))) == 2
    # No collision, no verdict and nothing stored.
    assert row_fields(s, log, False, tmp_path) == {"avoidable": None, "oracle": None}
