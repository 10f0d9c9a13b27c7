"""summary.json and log.npz hold exactly the keys docs/SCENARIOS.md documents.

The docs' tables say, per key, in which runs it is written (`when`: `always`, or
conditions joined by `, ` that must all hold); a short planar run with obstacles
and a static target, a short spatial one with a moving target and attitude, and
a short planar and spatial camera run each must write those keys and no others,
and the log's arrays must have the documented second dimension. (The LCM rows are
not checked here: such a run needs an arm-driver process on a real bus.)
"""

import json
import re
from pathlib import Path

import numpy as np
import pytest

DOCS = Path(__file__).resolve().parents[1] / "docs" / "SCENARIOS.md"
SUMMARY_HEADER = "| key | unit | when | meaning |"
LOG_HEADER = "| key | shape | when | what |"
CONDITIONS = {
    "static target",
    "moving target",
    "attitude tracked",
    "obstacles",
    "camera",
    "in process",
    "perception process",
    "planar",
    "spatial",
    "LCM",
}


def parse_table(text: str, header: str) -> list[tuple[list[str], str, frozenset]]:
    """The rows ``(keys, second cell, conditions)`` of the markdown table under ``header``."""
    lines = [line.strip() for line in text.splitlines()]
    start = lines.index(header)
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split("|")]
        keys = re.findall(r"`([^`]+)`", cells[0])
        when = cells[2]
        conds = frozenset() if when == "always" else frozenset(w.strip() for w in when.split(","))
        unknown = conds - CONDITIONS
        if unknown or not keys:
            raise ValueError(f"bad row {line!r}: conditions {sorted(unknown)}, keys {keys}")
        rows.append((keys, cells[1], conds))
    return rows


def documented(rows, case: set[str]) -> dict[str, str]:
    """Key -> second cell of every row whose conditions all hold in ``case``."""
    return {k: second for keys, second, conds in rows if conds <= case for k in keys}


def width(shape: str, *, joints: int, pose: int, obstacles: int):
    """The second dimension a documented shape such as ``(T, 7 k)`` stands for (None: 1-D)."""
    inner = shape.strip("()").split(",", 1)[1].strip()
    if not inner:
        return None
    expr = inner.replace("s", str(joints)).replace("P", str(pose))
    expr = re.sub(r"(\d+) k", r"\1 * k", expr).replace("k", str(obstacles))
    return int(eval(expr, {"__builtins__": {}}))  # digits, + and * only


def check_run(out: Path, scenario) -> None:
    summary = json.loads((out / "summary.json").read_text())
    log = np.load(out / "log.npz")
    target = log["target_pose"]
    pose = target.shape[1]
    k = 3 if pose == 6 else 2
    moves = np.any(np.linalg.norm(np.diff(target[:, :k], axis=0), axis=1) > 1e-9)
    case = {"moving target" if moves else "static target", "spatial" if pose == 6 else "planar"}
    if scenario.track_attitude:
        case.add("attitude tracked")
    if scenario.obstacles:
        case.add("obstacles")
    if type(scenario.perception).__name__ == "Camera":
        case |= {"camera", "in process"}
    if type(scenario.perception).__name__ == "Lcm":
        case |= {"camera", "perception process"}
    if type(scenario.hardware).__name__ == "LcmHardware":
        case.add("LCM")
    text = DOCS.read_text()
    assert set(summary) == set(documented(parse_table(text, SUMMARY_HEADER), case)), case
    shapes = documented(parse_table(text, LOG_HEADER), case)
    assert set(log.files) == set(shapes), case
    joints = log["q"].shape[1]
    for key, shape in shapes.items():
        want = width(shape, joints=joints, pose=pose, obstacles=len(scenario.obstacles))
        got = log[key].shape[1] if log[key].ndim == 2 else None
        assert log[key].shape[0] == len(log["t"]) and got == want, (key, shape, log[key].shape)


def _run(tmp_path, name: str, overrides: str):
    from stap_drake.cli import main
    from stap_drake.scenario import load_scenario

    path = Path(__file__).resolve().parents[1] / "diagrams" / name
    out = tmp_path / name
    argv = ["simulate", str(path), "--out", str(out), "--scenario-text", overrides]
    assert main(argv) == 0
    return out, load_scenario(path, scenario_text=overrides)


def test_planar_run_with_obstacles_writes_the_documented_keys(tmp_path):
    """fig11 for 2 s: the target is still static (it starts at 6.5 s), two obstacles."""
    check_run(*_run(tmp_path, "fig11.yaml", "{duration_s: 2}"))


def test_spatial_moving_run_writes_the_documented_keys(tmp_path):
    """iiwa_moving for 2.5 s: the target moves from 2 s, attitude tracked, two spheres."""
    check_run(*_run(tmp_path, "iiwa_moving.yaml", "{duration_s: 2.5}"))


def test_planar_camera_run_writes_the_documented_keys(tmp_path):
    """fig11_vision for 0.3 s (10 frames): the perception keys and the estimate logs."""
    out, scenario = _run(tmp_path, "fig11_vision.yaml", "{duration_s: 0.3}")
    assert "detection_rate" in json.loads((out / "summary.json").read_text())
    check_run(out, scenario)


def test_spatial_camera_run_writes_the_documented_keys(tmp_path):
    """iiwa_moving_vision for 0.3 s: the depth camera's keys (its attitude is scripted)."""
    out, scenario = _run(tmp_path, "iiwa_moving_vision.yaml", "{duration_s: 0.3}")
    assert json.loads((out / "summary.json").read_text())["perception_attitude"] == "scripted"
    check_run(out, scenario)


def test_the_check_fails_on_a_table_missing_a_key():
    """A table without ``collided`` documents a key set the runs' keys would not equal."""
    text = DOCS.read_text()
    rows = parse_table(text, SUMMARY_HEADER)
    keys = set(documented(rows, {"static target", "planar", "obstacles"}))
    assert "collided" in keys and "final_attitude_error_rad" not in keys
    dropped = "\n".join(line for line in text.splitlines() if not line.startswith("  | `collided`"))
    case = {"static target", "planar", "obstacles"}
    fewer = set(documented(parse_table(dropped, SUMMARY_HEADER), case))
    assert keys - fewer == {"collided"}  # a run's keys would not equal this set
    with pytest.raises(ValueError, match="conditions"):
        parse_table(text.replace("| static target |", "| stationary |", 1), SUMMARY_HEADER)
    assert width("(T, 7 k)", joints=7, pose=3, obstacles=2) == 14
    assert width("(T, 2 + k)", joints=7, pose=3, obstacles=2) == 4
    assert width("(T, P)", joints=7, pose=6, obstacles=0) == 6
    assert width("(T,)", joints=7, pose=6, obstacles=0) is None
