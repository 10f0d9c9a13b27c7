"""``stap-drake crossings`` on a user's own arm, as a new user brings it.

The arm is tests/test_own_arm.py's generated 7-joint URDF (boxes and cylinders, no
``<transmission>``, end-effector link ``tool``). Its family is drawn from its own
chain: a start posture from its joint ranges and Jacobian, lines through its own
links there. Seed 3100 is fresh (not a tuning seed).
"""

import json

import numpy as np
import pytest
from test_own_arm import own_arm_urdf

from stap_drake import cli
from stap_drake.experiments.crossings import geometry as G
from stap_drake.experiments.crossings.families import START_Q_DEG_IIWA14, make_crossings
from stap_drake.hardware import make_controller_plant
from stap_drake.kinematics import ArmKinematics

SEED = 3100


@pytest.fixture(scope="module")
def arm(tmp_path_factory):
    path = tmp_path_factory.mktemp("own_arm") / "my_arm.urdf"
    path.write_text(own_arm_urdf())
    return path


def _line_to_segment(start, u, a, b) -> float:
    """Distance from the line through ``start`` along unit ``u`` to the segment ``ab``
    (exact: the distance to the line is the norm of an affine function along ab)."""
    L = np.eye(3) - np.outer(u, u)
    r0, w = L @ (a - start), L @ (b - a)
    s = float(np.clip(-np.dot(r0, w) / max(np.dot(w, w), 1e-300), 0.0, 1.0))
    return float(np.linalg.norm(r0 + s * w))


def test_the_lines_cross_the_arms_own_links_at_its_own_start(arm):
    """Every obstacle's line goes through a crossable link of the arm's chain at the
    start posture (within 1e-9 m, round-off: the line is drawn through a point of
    the segment), and the posture is the chain's own (inside the joint limits), not
    a shipped arm's."""
    scenarios = make_crossings(4, SEED, model=str(arm), ee_frame="tool")
    plant = make_controller_plant(str(arm))
    kin = ArmKinematics(plant, "tool")
    q0_deg = scenarios[0].q0_deg
    assert q0_deg != list(START_Q_DEG_IIWA14)
    q0 = np.radians(q0_deg)
    links = G._link_segments(plant, kin, q0, "tool")
    chain = G.chain_points(plant, kin, q0, "tool")
    assert np.allclose(chain[-1], kin.positions_of_points(q0, ["tool"], [np.zeros(3)])[0])
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    assert np.all((lo <= q0) & (q0 <= hi))
    for s in scenarios:
        assert s.ee_frame == "tool" and s.q0_deg == q0_deg
        m = s.obstacles[0].motion
        start, v = np.asarray(m.start), np.asarray(m.velocity)
        u = v / np.linalg.norm(v)
        gaps = [_line_to_segment(start, u, a, b) for a, b in links]
        assert min(gaps) < 1e-9, gaps


def _campaign(arm, out, avoidance: str, capsys) -> list[dict]:
    """Two crossings of 3 s (the obstacle, 0.08-0.1 m/s, reaches its link at 1.6-2 s)."""
    argv = [
        "crossings", "--model", str(arm), "--ee-frame", "tool", "--n", "2",
        "--seed", str(SEED), "--speed", "0.08", "0.1", "--jobs", "1",
        "--override", f"{{duration_s: 3.0, planner: {{avoidance: {avoidance}}}}}",
        "--out", str(out), "--oracle", "off",
    ]  # fmt: skip
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err and "error" not in err.lower()
    doc = json.loads((out / "crossings.json").read_text())
    assert doc["failures"] == [] and doc["family"]["ee_frame"] == "tool"
    assert (out / "crossings.md").is_file() and (out / "crossings.png").is_file()
    rows = doc["rows"]["sta_tanh"]
    assert len(rows) == 2
    return rows


def test_crossings_command_runs_a_users_arm(arm, tmp_path, capsys):
    """With the campaign's avoidance no crossing collides; the same crossings without
    avoidance run into the arm (measured: -49.8 and -46.5 mm), so they could fail."""
    on = _campaign(arm, tmp_path / "on", "true", capsys)
    assert all(not r["collided"] and r["min_clearance_m"] > 0.0 for r in on), on
    assert all(r["finite"] for r in on)
    off = _campaign(arm, tmp_path / "off", "false", capsys)
    assert all(r["collided"] and r["min_clearance_m"] < 0.0 for r in off), off
