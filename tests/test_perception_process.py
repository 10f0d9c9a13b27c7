"""The vision system as processes: world camera -> perceive -> planner over udpm:// on loopback.

Four real processes per run, on a bus of their own (a port unique to the test,
``ttl=0``; the images on a second port): ``arm-driver --model iiwa14`` plays
the arm, ``world-camera`` renders ``diagrams/iiwa_moving_vision.yaml``'s
camera of the scripted spheres and object at the arm's reported joints,
``perceive`` detects and filters, and the planner (``simulate`` over
``!LcmHardware`` with ``perception: !Lcm``) runs 10 s of the scenario in real
time. Nothing is mocked.

Settings for a shared, loaded 2-core machine (a render of the 320 x 240
colour and depth frames costs ~50 ms of CPU; under a load of 15 the planner
runs at ~0.1 of real time, and the world follows the planner's clock):

- camera at 10 Hz, and the two camera processes one ``nice`` step group lower
  (+5) than the control loops, as a vision computer would be;
- ``arm-driver --time-step 0.004``: at its default 1 ms plant step the driver
  needs ~0.25 of a core and, starved, falls into a catch-up spiral (measured:
  10 status messages in 60 s under a load of 15). At 4 ms its SAP step
  raised "failed to converge" while tracking in 2 of 4 runs of 20 s (none of
  the four 10 s runs of this module): if this test fails with the driver's
  traceback, that is the driver under load, not perception;
- ``stale_timeout_s: 1.0``: under this load the estimates arrive at 1-10 Hz,
  so a gap of more than the default 0.25 s between two of them is common;
  1 s keeps a slow but live stream from counting as stale.

What is asserted (bounds and why):

- estimates arrive: at least 5 in the run (10 Hz nominal; 1 Hz measured
  under load 15 at 0.1 real time is ~70);
- the planner uses them: its logged ``target_estimate`` (what it was given)
  moves with the truth: where the stream is fresh and every item seen, it
  is within 15 mm (detection, filter and the world's 5 ms clock step) plus
  the target's top speed times the estimate's age of the true target (the
  most the target can have moved since the frame; measured under load 16:
  64 mm at 0.52 s against a bound of 81 mm), and it moves by more than 50 mm
  over the run (the target moves ~200 mm); it is not the end effector's own
  pose (the fallback before any estimate);
- no command or estimate is non-finite (every logged series);
- killed: ``perceive`` gets SIGKILL once a frame shows scene time 6 s; from
  1.5 s after that (1 s timeout, plus up to 0.5 s for a frame in flight) the
  planner sees the stream stale (age > 1 s, flagged) and is given a held
  target (the end effector's pose, constant, zero velocity) and held
  obstacles (constant, at rest, their radius widened by the full 50 mm);
  nothing collides, nothing is NaN. Where the planner kept up with real time
  (real-time factor >= 0.8) the end effector also moves < 20 mm in the last
  second; on a machine that runs the planner at 0.1 of real time that is not
  asserted (the loop against the wall-clock driver oscillates there with or
  without perception). The same run with the perception process alive is
  the first test.
"""

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest
from pydrake.lcm import DrakeLcm

from stap_drake.hardware.lcm.factory import loopback_works
from stap_drake.perception.lcm.messages import decode_estimate

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SCENARIO = "diagrams/iiwa_moving_vision.yaml"
DURATION_S = 10.0
KILL_AT_SCENE_S = 6.0
CAMERA = (
    "{perception: !Camera {frame_rate_hz: 10.0, position_m: [1.5, -0.6, 1.4], "
    "look_at_m: [0.25, 0.0, 0.7], up_hint: [0.0, 0.0, 1.0]}}"
)
#: Generous: ~1.5 min at 0.1 real time, plus start-up, on a loaded machine.
RUN_TIMEOUT_S = 480


def _urls() -> tuple[str, str]:
    port = 30000 + (os.getpid() % 1000) * 20 + int(uuid.uuid4().int % 10) * 2
    return (f"udpm://239.255.76.67:{port}?ttl=0", f"udpm://239.255.76.67:{port + 1}?ttl=0")


@pytest.fixture(scope="module")
def urls():
    url, image_url = _urls()
    if not loopback_works(url):
        why = (
            f"LCM multicast does not loop back on this host ({url}). Typical fix (root): "
            "`ip link set lo multicast on && ip route add 239.0.0.0/8 dev lo`"
        )
        if os.environ.get("CI", "").lower() in ("true", "1"):
            pytest.fail(f"CI=true: {why}", pytrace=False)
        pytest.skip(why)
    return url, image_url


def _cli(*args, lower: bool = False, **kw):
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen(
        [sys.executable, "-m", "stap_drake.cli", *args],
        env=env,
        cwd=REPO,
        text=True,
        preexec_fn=(lambda: os.nice(5)) if lower else None,
        **kw,
    )


def _three_processes(url, image_url, out: Path, *, kill_at_scene_s=None) -> dict:
    grace = f"{DURATION_S * 60:g}"
    bus = ["--lcm-url", url]
    cam_bus = [*bus, "--image-lcm-url", image_url]
    pipe = dict(stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    q0 = ["22.3", "15.8", "-14.3", "-80.1", "3.9", "84.5", "8.2"]
    procs = {
        "arm": _cli(
            "arm-driver", *bus, "--model", "iiwa14", "--q0-deg", *q0, "--time-step", "0.004",
            "--duration", grace, **pipe,
        ),
        "world": _cli(
            "world-camera", SCENARIO, "--scenario-text", CAMERA, *cam_bus, "--duration", grace,
            lower=True, **pipe,
        ),
        "perceive": _cli(
            "perceive", SCENARIO, "--scenario-text", CAMERA, *cam_bus, "--duration", grace,
            lower=True, **pipe,
        ),
    }  # fmt: skip
    planner_text = (
        f"{{duration_s: {DURATION_S}, hardware: !LcmHardware {{lcm_url: '{url}', "
        f"first_status_timeout_s: 60.0}}, perception: !Lcm {{lcm_url: '{url}', "
        "stale_timeout_s: 1.0, first_estimate_timeout_s: 120.0}}"
    )
    killed_at = None
    try:
        sim = _cli(
            "simulate", SCENARIO, "--out", str(out), "--realtime", "1.0",
            "--scenario-text", planner_text, **pipe,
        )  # fmt: skip
        if kill_at_scene_s is not None:
            lcm = DrakeLcm(url)
            seen = []
            lcm.Subscribe("PERCEPTION_ESTIMATES", lambda d: seen.append(decode_estimate(d)[0]))
            deadline = time.monotonic() + RUN_TIMEOUT_S
            while time.monotonic() < deadline and sim.poll() is None:
                lcm.HandleSubscriptions(50)
                if seen and seen[-1] * 1e-6 >= kill_at_scene_s:
                    procs["perceive"].send_signal(signal.SIGKILL)
                    killed_at = seen[-1] * 1e-6
                    break
                seen[:-1] = []
        _, err = sim.communicate(timeout=RUN_TIMEOUT_S)
        assert sim.returncode == 0, err[-2000:]
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in procs.values():
            try:
                p.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()
    summary = json.loads((out / "summary.json").read_text())
    log = dict(np.load(out / "log.npz"))
    return {"summary": summary, "log": log, "killed_at": killed_at}


def _assert_finite(log):
    for key, series in log.items():
        assert np.all(np.isfinite(series)), f"{key} has a non-finite entry"


@pytest.fixture(scope="module")
def alive_run(urls, tmp_path_factory):
    return _three_processes(*urls, tmp_path_factory.mktemp("alive") / "run")


@pytest.fixture(scope="module")
def killed_run(urls, tmp_path_factory):
    url, image_url = _urls()  # a bus of its own
    return _three_processes(
        url, image_url, tmp_path_factory.mktemp("killed") / "run", kill_at_scene_s=KILL_AT_SCENE_S
    )


def test_estimates_arrive_and_the_planner_uses_them(alive_run):
    s, log = alive_run["summary"], alive_run["log"]
    assert s["perception"] == "lcm"
    assert s["perception_frames"] >= 5, s
    assert s["perception_estimates_rejected"] == 0
    est, truth, ee = log["target_estimate"], log["target_pose"], log["ee_pose"]
    status = log["perception_status"]
    fresh = status[:, 0] > 0.5
    assert fresh.sum() > 0
    # Since the frame was captured the target moved at most v_max * age.
    t = log["t"]
    v_max = np.max(np.linalg.norm(np.diff(truth[:, :3], axis=0), axis=1) / np.diff(t))
    err = np.linalg.norm(est[fresh, :3] - truth[fresh, :3], axis=1)
    bound = 0.015 + v_max * status[fresh, 1]
    worst = int(np.argmax(err - bound))
    assert np.all(err <= bound), (
        f"fresh estimate {1e3 * err[worst]:.1f} mm from the truth at age "
        f"{status[fresh, 1][worst]:.3f} s (bound {1e3 * bound[worst]:.1f} mm)"
    )
    travel = np.max(np.linalg.norm(est[:, :3] - est[0, :3], axis=1))
    assert travel > 0.05, f"the estimate moved only {1e3 * travel:.1f} mm"
    # Not the fallback (the end effector's own pose) all along.
    assert np.max(np.linalg.norm(est[:, :3] - ee[:, :3], axis=1)) > 0.005
    obstacles = log["obstacles_estimate"].reshape(len(log["t"]), -1, 7)
    assert np.all(obstacles[:, :, 2] < 5.0), "an obstacle was never seen"
    _assert_finite(log)


def test_killed_perception_holds_the_arm_without_collision_or_nan(killed_run):
    s, log = killed_run["summary"], killed_run["log"]
    assert killed_run["killed_at"] is not None, "perceive was not killed (no estimate at 6 s)"
    t = log["t"]
    status = log["perception_status"]
    # The last estimate shows scene time >= the kill's (a frame in flight may add
    # one more, 0.1 s at 10 Hz, 0.3 s measured under load); stale 1 s after it.
    after = t > killed_run["killed_at"] + 1.5
    assert after.sum() > 1000, "the run ended too soon after the kill"
    assert np.all(status[after, 1] > 1.0), "the estimate stream did not go stale"
    assert np.all(status[after, 0] < 0.5), "a stale stream flagged fresh"
    held = log["target_estimate"][after]
    assert np.ptp(held, axis=0).max() < 1e-9, "the target moved after the stream went stale"
    assert np.all(log["target_velocity_estimate"][after] == 0.0)
    # The obstacles are held where last estimated, at rest, widened by the full margin.
    n = len(log["t"])
    obs = log["obstacles_estimate"].reshape(n, -1, 7)[after]
    truth_r = log["obstacles"].reshape(n, -1, 7)[after][:, :, 6]
    assert np.ptp(obs[:, :, :3], axis=0).max() < 1e-9
    assert np.all(obs[:, :, 3:6] == 0.0)
    # (The estimate's radius crosses the bus in single precision: 1e-8 m.)
    assert np.all(obs[:, :, 6] >= truth_r + 0.05 - 1e-8)
    assert s["perception_stale_time_s"] > 1.0
    if s["real_time_factor"] >= 0.8:
        # Only a planner that keeps up with the driver's wall clock closes a valid
        # loop; at 0.1 of real time (a loaded machine) the driver's arm moves ten
        # times faster than the planner's model of it and the loop oscillates
        # whatever it is given (measured: 0.5 m/s of end-effector path before and
        # after the kill alike).
        ee = log["ee_pose"][:, :3]
        last = t > t[-1] - 1.0
        path = np.sum(np.linalg.norm(np.diff(ee[last], axis=0), axis=1))
        assert path < 0.02, f"end effector moved {1e3 * path:.1f} mm in the last second"
    assert not s["collided"], s["min_clearance_m"]
    _assert_finite(log)


def test_deploy_vision_gives_both_loops_the_real_time_priority():
    """``--rt-priority`` reaches the arm driver's command line and the planner's
    ``!LcmHardware`` (the two 1 kHz loops), and not the vision processes."""
    import argparse

    from stap_drake.cli.vision import deploy_commands
    from stap_drake.scenario import load_scenario

    args = argparse.Namespace(
        lcm_url="udpm://239.255.76.67:7667?ttl=0", image_lcm_url="udpm://239.255.76.68:7668?ttl=0",
        scenario="diagrams/iiwa_moving_vision.yaml", scenario_name=None, scenario_text=None,
        out="/tmp/x", arm_time_step=0.001, rt_priority=50,
    )  # fmt: skip
    cmds = deploy_commands(args, load_scenario("diagrams/iiwa_moving_vision.yaml"))
    driver = cmds["arm-driver"]
    assert driver[driver.index("--rt-priority") + 1] == "50"
    assert "realtime_priority: 50" in cmds["simulate"][-1]
    assert "--rt-priority" not in cmds["world-camera"] + cmds["perceive"]
    args.rt_priority = 0
    cmds = deploy_commands(args, load_scenario("diagrams/iiwa_moving_vision.yaml"))
    assert "--rt-priority" not in cmds["arm-driver"]
    assert "realtime_priority: 0" in cmds["simulate"][-1]
    # SCHED_FIFO 50 unless told: both loops kept every deadline in 4 of 4 runs there,
    # 2 of 5 at normal priority (docs/PERCEPTION.md).
    from stap_drake.cli import build_parser

    parsed = build_parser().parse_args(["deploy-vision", "s.yaml", "--out", "o"])
    assert parsed.rt_priority == 50
