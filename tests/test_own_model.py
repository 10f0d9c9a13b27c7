"""Bring your own arm: a URDF path or a package:// URL, with its own end-effector frame."""

from pathlib import Path

import numpy as np

from stap_drake.models import models_dir, planar_chain_urdf
from stap_drake.scenario import load_scenario
from stap_drake.simulate import run_scenario
from stap_drake.task import pose_errors

IIWA_TEXT = (models_dir() / "iiwa14.urdf").read_text()
START = "q0_deg: [5, 35, -5, -110, 5, -40, 10]"
TARGET = "target: {motion: !Static {position: [0.5, 0.1, 0.6, 0.0, 3.1416, 0.0]}}"


def _own_iiwa(folder: Path) -> Path:
    """The iiwa14 URDF with its flange frame renamed ``tool0``, as a user's file."""
    path = folder / "my_arm.urdf"
    path.write_text(
        IIWA_TEXT.replace('link name="ee"', 'link name="tool0"').replace(
            '<child link="ee"/>', '<child link="tool0"/>'
        )
    )
    return path


def _run(text: str, duration_s: float = 1.0) -> dict:
    s = load_scenario(scenario_text="{" + text + f", duration_s: {duration_s}}}")
    return run_scenario(s, None, progress=False, log_period_s=0.01)


def test_urdf_path_with_its_own_ee_frame_is_driven_like_the_shipped_arm(tmp_path):
    """Same arm, start, target and servos: the user's file gives the same run (to 1e-9 rad).

    (The servo gains are given: a model that is not shipped gets designed ones.)
    """
    own = _own_iiwa(tmp_path)
    servos = "hardware: !SimHardware {kp: 20000.0, kd: 400.0}"
    r_own = _run(f"model: '{own}', ee_frame: tool0, {START}, {TARGET}, {servos}")
    r_shipped = _run(f"model: iiwa14, {START}, {TARGET}, {servos}")
    pos, att = pose_errors(r_own["log"]["target_pose"], r_own["log"]["ee_pose"])
    assert pos[-1] < 0.5 * pos[0] and att[-1] < 0.5 * att[0]  # it moves towards the target
    np.testing.assert_allclose(r_own["log"]["q"], r_shipped["log"]["q"], atol=1e-9)


def test_package_url_found_on_ros_package_path(tmp_path, monkeypatch):
    pkg = tmp_path / "my_arms"
    (pkg / "urdf").mkdir(parents=True)
    _own_iiwa(pkg / "urdf")
    (pkg / "package.xml").write_text(
        '<?xml version="1.0"?><package format="2"><name>my_arms</name><version>0.0.1'
        "</version><description>test arms</description>"
        '<maintainer email="me@example.invalid">me</maintainer><license>BSD</license></package>'
    )
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path))
    r = _run(
        f"model: 'package://my_arms/urdf/my_arm.urdf', ee_frame: tool0, {START}, {TARGET}", 0.2
    )
    assert np.all(np.isfinite(r["log"]["q"])) and r["log"]["target_pose"].shape[1] == 6


def test_a_planar_file_gets_the_planar_task(tmp_path):
    path = tmp_path / "chain3.urdf"
    path.write_text(planar_chain_urdf([0.2, 0.15, 0.1], name="chain3"))
    r = _run(
        f"model: '{path}', q0_deg: [10, 20, 30], "
        "target: {motion: !Static {position: [0.25, 0.2, 1.0]}}",
        0.5,
    )
    assert r["log"]["target_pose"].shape[1] == 3
    pos, _ = pose_errors(r["log"]["target_pose"], r["log"]["ee_pose"])
    assert pos[-1] < pos[0]
