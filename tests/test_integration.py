"""End to end: fig8 converges, the literal form does not settle, a recorded CLI run opens offline.

Each simulation runs once per module (fig8 20 s takes ~10 s of wall time).
"""

import json
import subprocess

import numpy as np
import pytest
from test_cli import cli_args, cli_env
from test_models import TABLE1_LENGTHS_M
from test_scenario import FIG8

from stap_drake.kinematics import wrap_angle
from stap_drake.scenario import load_scenario
from stap_drake.simulate import run_scenario
from stap_drake.visualization import TARGET_PATH

POS_TOL_M, ATT_TOL_RAD = 1e-3, 0.01  # "converged": paper Fig. 8 scale
RECORD_DURATION_S = 4.0
LITERAL_DURATION_S = 10.0


@pytest.fixture(scope="module")
def fig8():
    return run_scenario(load_scenario(FIG8), progress=False)


@pytest.fixture(scope="module")
def literal():
    scenario = load_scenario(
        FIG8, scenario_text=f"{{planner: {{form: literal}}, duration_s: {LITERAL_DURATION_S}}}"
    )
    return run_scenario(scenario, progress=False)


@pytest.fixture(scope="module")
def recorded_cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli_record") / "out"
    proc = subprocess.run(
        cli_args(
            FIG8,
            out,
            scenario_text=f"{{duration_s: {RECORD_DURATION_S}}}",
            extra=["--record"],
        ),
        capture_output=True,
        text=True,
        env=cli_env(),
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    return out, proc


def _errors(log):
    pos = np.linalg.norm(log["target_pose"][:, :2] - log["ee_pose"][:, :2], axis=1)
    att = np.abs(wrap_angle(log["target_pose"][:, 2] - log["ee_pose"][:, 2]))
    return pos, att


def _after_first_arrival(log):
    pos, _ = _errors(log)
    arrived = np.flatnonzero(pos < POS_TOL_M)
    assert len(arrived), "never came within 1 mm"
    return arrived[0], pos


# ------------------------------------------------------------------ fig8 (robust form)
def test_fig8_converges_on_the_papers_time_scale(fig8):
    assert fig8["converged"]
    # The paper reports ~12 s for Fig. 8; the robust form is faster (~6.5 s per DESIGN.md,
    # measured 6.26 s here; the run is deterministic). +-1 s around that allows a
    # legitimate change of shaping or damping, not a return to the paper's 12 s or the
    # literal form's never.
    assert 5.3 < fig8["convergence_time_s"] < 7.3
    assert fig8["final_position_error_m"] < POS_TOL_M
    assert fig8["final_attitude_error_rad"] < ATT_TOL_RAD
    # No null-space drift after arrival (the literal form drifts ~0.3-1.3 rad).
    assert fig8["null_space_drift_rad"] < 0.1
    assert fig8["sim_time_s"] == pytest.approx(20.0, abs=1e-3)


def test_fig8_respects_joint_limits_and_is_finite(fig8):
    log = fig8["log"]
    for key in ("q", "qdot", "q_d", "qdot_d", "u", "beta"):
        assert np.all(np.isfinite(log[key])), key
    # Planned speeds strictly inside the 0.95 * 3 rad/s the planner may use: the
    # last-resort clip returns exactly the limit, so "strictly inside" means it never
    # had to act (limit shaping keeps a margin).
    assert np.max(np.abs(log["qdot_d"])) < 0.95 * 3.0
    assert np.all(log["planner_mode"] == 1.0)  # planning throughout, never holding
    # The position clip never acted either: every logged step of q_d is qdot_d dT (the
    # log samples every planner period; 1e-12 rad covers the rounding of one addition).
    dT = np.diff(log["t"])
    assert np.allclose(dT, 1e-3, atol=1e-9)
    step = np.diff(log["q_d"], axis=0) - log["qdot_d"][1:] * dT[:, None]
    assert np.max(np.abs(step)) <= 1e-12


def test_fig8_summary_matches_its_log(fig8):
    """The summary against the definitions it states, checked on the log (not by running
    metrics.py's formulas again): errors by hand forward kinematics of the logged q."""
    log = fig8["log"]
    t = log["t"]
    t_conv = fig8["convergence_time_s"]
    assert t_conv is not None, "fig8 did not converge"
    theta = np.cumsum(log["q"], axis=1)
    p = np.stack([np.cos(theta) @ TABLE1_LENGTHS_M, np.sin(theta) @ TABLE1_LENGTHS_M], axis=1)
    # The logged end-effector pose is that hand FK (1e-9 m: see test_models).
    np.testing.assert_allclose(log["ee_pose"][:, :2], p, atol=1e-9)
    pos = np.linalg.norm(log["target_pose"][:, :2] - p, axis=1)
    att = np.abs(wrap_angle(log["target_pose"][:, 2] - theta[:, -1]))
    # "First time after which both errors stay inside the tolerance, to the end": inside
    # from t_conv on, outside at the sample before (1e-9 m/rad: the FK agreement above).
    after = t >= t_conv - 1e-12
    i = int(np.argmax(after))
    assert i > 0 and np.all(after[i:])
    assert np.all(pos[after] < POS_TOL_M + 1e-9) and np.all(att[after] < ATT_TOL_RAD + 1e-9)
    assert pos[i - 1] >= POS_TOL_M - 1e-9 or att[i - 1] >= ATT_TOL_RAD - 1e-9
    # Path length: the polyline through the hand-FK points; 20 000 segments each off by
    # at most 2e-9 m, so 1e-4 relative of 0.28 m.
    path = np.sum(np.hypot(*np.diff(p, axis=0).T))
    assert fig8["path_length_m"] == pytest.approx(path, rel=1e-4)
    assert fig8["final_position_error_m"] == pytest.approx(pos[-1], abs=1e-9)


# ------------------------------------------------------------------ literal form
def test_literal_form_does_not_settle(fig8, literal):
    """The literal eqs. 1-14 reproduce DESIGN.md's pitfalls: bursts after arrival, drift."""
    assert not literal["converged"]
    i_lit, pos_lit = _after_first_arrival(literal["log"])
    i_rob, pos_rob = _after_first_arrival(fig8["log"])
    # It does get there (first arrival within the run)...
    assert literal["first_arrival_time_s"] < LITERAL_DURATION_S - 1.0
    # ...but the error bursts back out to several mm (measured ~9 mm), whereas the robust
    # form never leaves the 1 mm ball once inside it.
    burst_lit = pos_lit[i_lit:].max()
    assert burst_lit > 3 * POS_TOL_M
    assert pos_rob[i_rob:].max() < POS_TOL_M
    assert literal["final_position_error_m"] > POS_TOL_M
    # The redundant joints drift after arrival: > 0.1 rad and over 20x the robust form's
    # (measured ~0.31 rad vs ~0.002 rad).
    assert literal["null_space_drift_rad"] > 0.1
    assert literal["null_space_drift_rad"] > 20 * fig8["null_space_drift_rad"]


# ------------------------------------------------------------------ recorded CLI run
def test_cli_record_writes_all_outputs(recorded_cli_run):
    out, proc = recorded_cli_run
    for name in ("summary.json", "log.npz", "plots.png", "recording.html"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert (out / "plots.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "Traceback" not in proc.stderr
    printed = json.loads(proc.stdout)
    summary = json.loads((out / "summary.json").read_text())
    for key, value in printed.items():
        assert summary[key] == value, key


def test_cli_summary_matches_log_npz(recorded_cli_run):
    out, _ = recorded_cli_run
    summary = json.loads((out / "summary.json").read_text())
    with np.load(out / "log.npz") as npz:
        log = {k: npz[k] for k in npz.files}
    t = log["t"]
    assert t[-1] == pytest.approx(RECORD_DURATION_S, abs=1e-3)
    assert summary["sim_time_s"] == pytest.approx(t[-1] - t[0], abs=1e-12)
    pos, att = _errors(log)
    # JSON floats round-trip exactly; the recomputation differs only by summation order.
    assert summary["final_position_error_m"] == pytest.approx(pos[-1], rel=1e-12)
    assert summary["final_attitude_error_rad"] == pytest.approx(att[-1], rel=1e-12)
    path = np.sum(np.hypot(*np.diff(log["ee_pose"][:, :2], axis=0).T))
    assert summary["path_length_m"] == pytest.approx(path, rel=1e-12)
    bad = (pos >= POS_TOL_M) | (att >= ATT_TOL_RAD)
    if bad[-1]:
        expected_conv = None
    else:
        expected_conv = float(t[np.flatnonzero(bad)[-1] + 1]) if bad.any() else float(t[0])
    assert summary["convergence_time_s"] == expected_conv
    assert summary["converged"] == (expected_conv is not None)
    arrived = np.flatnonzero(pos < POS_TOL_M)
    expected_arrival = float(t[arrived[0]]) if len(arrived) else None
    assert summary["first_arrival_time_s"] == expected_arrival
    assert summary["max_joint_speed_rad_s"] == pytest.approx(np.abs(log["qdot"]).max(), rel=1e-15)


def test_recording_opens_offline_with_arm_and_target(recorded_cli_run):
    browser = pytest.importorskip("browser")
    try:
        browser.chromium_path()
    except browser.ChromiumNotFoundError as exc:
        pytest.skip(f"headless browser check needs Debian chromium: {exc}")
    out, _ = recorded_cli_run
    result = browser.inspect_recording(out / "recording.html", timeout_s=90)
    paths = result["scene_paths"]
    assert any("planar7" in p for p in paths), paths[:20]
    assert TARGET_PATH in paths
    assert result["blocked_requests"] == []
    assert result["console_errors"] == []
    # Drake floors each keyframe to a frame of 1/fps; three.js keeps key times as float32.
    fps = load_scenario(FIG8).visualization.frames_per_second
    duration = result["animation_duration_s"]
    assert RECORD_DURATION_S - 1.0 / fps - 1e-6 <= duration <= RECORD_DURATION_S + 1e-6


REPO_FIG11 = FIG8.parent / "fig11.yaml"


def test_fig11_recording_has_obstacles_that_move(tmp_path):
    """Obstacles are in the scene from the first frame and move by transforms."""
    browser = pytest.importorskip("browser")
    try:
        browser.chromium_path()
    except browser.ChromiumNotFoundError as exc:
        pytest.skip(f"headless browser check needs Debian chromium: {exc}")
    out = tmp_path / "fig11"
    proc = subprocess.run(
        cli_args(REPO_FIG11, out, scenario_text="{duration_s: 2.0}", extra=["--record"]),
        capture_output=True,
        text=True,
        env=cli_env(),
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    result = browser.inspect_recording(out / "recording.html", timeout_s=90)
    for name in ("obstacle1", "obstacle2"):
        assert any(p.endswith(f"/{name}") for p in result["scene_paths"]), name
        tracks = [
            track
            for clip in result["animation_clips"]
            if name in clip["path"]
            for track in clip["tracks"]
        ]
        assert any("position" in track for track in tracks), (name, result["animation_clips"][:3])
    assert result["blocked_requests"] == []
