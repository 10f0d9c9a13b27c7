"""The arm-driver: its protections and faults in process (memq), and the process itself."""

import argparse
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.lcm import DrakeLcm

from stap_drake.hardware import make_controller_plant
from stap_drake.hardware.arm_driver import process as arm_driver
from stap_drake.hardware.arm_driver.arm import ArmDriver, Faults

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
Q0 = np.radians([-1.0, 5, 8, 10, 10, 20, 20])


class _Bench:
    """An ArmDriver on a memq bus, stepped by hand at 200 Hz."""

    def __init__(self, q0=Q0, **kwargs):
        self.lcm = DrakeLcm("memq://")
        self.driver = ArmDriver(
            self.lcm, command_channel="CMD", status_channel="ST", q0=q0, log=None, **kwargs
        )
        self.status: list[lcmt_iiwa_status] = []
        self.lcm.Subscribe("ST", lambda data: self.status.append(lcmt_iiwa_status.decode(data)))
        self.t = 0.0
        self.utime = 0

    def command(self, q, *, num_joints=None, utime=None):
        m = lcmt_iiwa_command()
        self.utime = self.utime + 5000 if utime is None else utime
        m.utime = self.utime
        m.num_joints = len(q) if num_joints is None else num_joints
        m.joint_position = list(q)[: m.num_joints]
        m.num_torques = 0
        self.lcm.Publish("CMD", m.encode())

    def run(self, duration, q=None, period=0.005):
        end = self.t + duration
        while self.t < end - 1e-9:
            if q is not None:
                self.command(q(self.t) if callable(q) else q)
            self.lcm.HandleSubscriptions(0)  # delivers commands to the driver
            self.driver.step(self.t)
            self.lcm.HandleSubscriptions(0)  # delivers status to the bench
            self.t += period


def test_holds_before_the_first_command_and_publishes_status():
    b = _Bench()
    b.run(0.3)
    np.testing.assert_allclose(b.driver.position(), Q0, atol=1e-9)
    assert len(b.status) == 60
    m = b.status[-1]
    assert m.num_joints == 7
    np.testing.assert_allclose(m.joint_position_measured, Q0, atol=1e-9)
    utimes = [s.utime for s in b.status]
    assert all(b > a for a, b in zip(utimes, utimes[1:], strict=False))
    assert utimes[-1] - utimes[0] == pytest.approx(0.295e6, abs=1)


def test_empty_commands_mean_hold():
    b = _Bench()
    b.run(0.2, np.zeros(0))
    np.testing.assert_allclose(b.driver.position(), Q0, atol=1e-9)
    assert b.driver.counts["commands_empty"] == 40
    assert not b.driver.refusals


def test_tracks_a_moving_command_with_velocity_feed_forward():
    b = _Bench()
    rate = np.linspace(-0.5, 0.5, 7)  # rad/s

    def q_cmd(t):
        return Q0 + rate * t

    b.run(1.0, q_cmd)
    # 1 ms plant, 5 ms commands: the servo follows the ramp closely.
    np.testing.assert_allclose(b.driver.position(), q_cmd(b.t - 0.005), atol=3e-3)
    np.testing.assert_allclose(b.driver.velocity(), rate, atol=0.05)
    assert b.driver.counts["commands_accepted"] == 200
    # Commands stop: the set point is extrapolated for one command interval, then held.
    last = q_cmd(b.t - 0.005)
    b.run(0.5)
    np.testing.assert_allclose(b.driver.position(), last + rate * 0.005, atol=1e-3)
    np.testing.assert_allclose(b.driver.velocity(), 0.0, atol=1e-3)


IIWA_Q0 = np.radians([5, 35, -5, -110, 5, -40, 10])


def _settle_stiff_iiwa():
    """Moves the iiwa14 for 1 s (0.3 rad/s on every joint), then holds for 1.5 s."""
    from stap_drake.models import servo_gains

    kp, kd = servo_gains("iiwa14")
    b = _Bench(q0=IIWA_Q0, model="iiwa14", kp=kp, kd=kd)
    b.run(1.0, lambda t: IIWA_Q0 + 0.3 * t)
    b.run(1.5)
    return b


def test_stiff_iiwa14_holds_after_the_commands_stop():
    """``arm-driver --model iiwa14``: after the commands stop, the arm settles onto the held
    set point and stays there (Drake's SAP step fails at rest under the iiwa's stiff servos
    ~0.4 s later, see ``ArmDriver._advance``: the driver retries that step from the set
    point, a change below 1e-6 rad), at rest and finite."""
    b = _settle_stiff_iiwa()
    assert b.driver.counts["rest_resets"] >= 1
    last = IIWA_Q0 + 0.3 * (1.0 - 0.005)
    np.testing.assert_allclose(b.driver.position(), last + 0.3 * 0.005, atol=1e-3)
    np.testing.assert_allclose(b.driver.velocity(), 0.0, atol=1e-6)
    assert len(b.status) == 500 and not b.driver.refusals


def test_without_the_rest_retry_the_stiff_iiwa14_plant_step_fails(monkeypatch):
    """The same hold with the retry off raises SAP's failure (the driver would exit)."""

    def plain(self, t_next):
        self._simulator.AdvanceTo(t_next)

    monkeypatch.setattr(ArmDriver, "_advance", plain)
    with pytest.raises(RuntimeError, match="SAP solver failed to converge"):
        _settle_stiff_iiwa()


def test_protections_refuse_bad_commands():
    b = _Bench(max_jump_rad=0.2)
    b.run(0.05, Q0 + 0.5)  # too far from the current position
    b.run(0.05, np.append(Q0, 0.0))  # wrong joint count
    bad = Q0.copy()
    bad[2] = np.nan
    b.run(0.05, bad)
    b.lcm.Publish("CMD", b"garbage")
    b.run(0.05)
    assert dict(b.driver.refusals) == {
        "jump": 10,
        "joint_count": 10,
        "non_finite": 10,
        "undecodable": 1,
    }
    np.testing.assert_allclose(b.driver.position(), Q0, atol=1e-9)


def test_clamps_commands_to_the_joint_limits():
    hi = make_controller_plant().GetPositionUpperLimits()
    q0 = hi - 0.05
    b = _Bench(q0=q0)
    b.run(0.5, hi + 0.1)  # 0.15 rad away (< max jump) but beyond the limits
    assert b.driver.counts["commands_clamped"] == 100
    np.testing.assert_allclose(b.driver.position(), hi, atol=2e-3)
    assert np.all(b.driver.position() <= hi + 1e-3)


def test_fault_windows_pause_nan_wrong_joint_count():
    faults = Faults(pause=[(0.1, 0.1)], nan=[(0.3, 0.05)], wrong_joint_count=[(0.4, 0.05)])
    b = _Bench(faults=faults)
    b.run(0.5)
    sec = lambda m: (m.utime - b.status[0].utime) * 1e-6  # noqa: E731
    times = np.array([sec(m) for m in b.status])
    assert not np.any((times >= 0.1 - 1e-9) & (times < 0.2 - 1e-9))
    nan = [m for m in b.status if not np.all(np.isfinite(m.joint_position_measured))]
    assert len(nan) == 10 and all(0.3 - 1e-9 <= sec(m) < 0.35 for m in nan)
    wrong = [m for m in b.status if m.num_joints != 7]
    assert len(wrong) == 10 and all(m.num_joints == 8 for m in wrong)
    assert len(b.status) == 100 - 20
    assert b.driver.counts["status_paused"] == 20


def test_random_faults_drop_duplicate_reorder_delay():
    b = _Bench(faults=Faults(drop=0.2, duplicate=0.2, reorder=0.2, delay_s=0.02), seed=3)
    b.run(2.0)
    c = b.driver.counts
    assert c["status_sampled"] == 400
    assert 40 < c["status_dropped"] < 120
    assert c["status_duplicated"] > 20 and c["status_reordered"] > 20
    utimes = np.array([m.utime for m in b.status])
    steps = np.diff(utimes)
    assert np.any(steps == 0)  # duplicates
    assert np.any(steps < 0)  # reordered
    assert c["status_published"] == len(b.status)


def test_delay_holds_each_message_back():
    b = _Bench(faults=Faults(delay_s=0.02))
    b.run(0.015)
    assert not b.status and b.driver.counts["status_sampled"] == 3
    b.run(0.1)
    # Sent 20 ms after being sampled: the latest one out is 4 ticks old.
    assert len(b.status) == b.driver.counts["status_sampled"] - 4
    assert (b.status[-1].utime - b.status[0].utime) == pytest.approx(0.09e6, abs=1)


def _parse(*argv):
    parser = argparse.ArgumentParser()
    arm_driver.add_arguments(parser)
    return parser.parse_args(list(argv))


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--drop", "1.5"], "--drop: must be in [0, 1]"),
        (["--rate-hz", "0"], "--rate-hz: must be > 0"),
        (["--duration", "-1"], "--duration: must be > 0"),
        (["--q0-deg", "1", "2"], "q0: expected 7 joint positions, got 2"),
    ],
)
def test_bad_arguments_exit_2_with_one_line(argv, needle, capsys):
    assert arm_driver.run(_parse("--lcm-url", "memq://", *argv)) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1


def test_run_in_process_stops_after_duration(capsys):
    args = _parse("--lcm-url", "memq://", "--duration", "0.2", "--pause", "0.05", "0.05")
    t0 = time.monotonic()
    assert arm_driver.run(args) == 0
    assert time.monotonic() - t0 < 1.0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["stopped_by"] == "duration"
    assert 1 <= summary["status_sampled"] <= 41  # 200 Hz for 0.2 s; ticks are skipped when late


def _spawn(*argv):
    env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.Popen(
        [sys.executable, *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        cwd=REPO,
    )


def test_process_stops_on_sigterm():
    p = _spawn("-m", "stap_drake.hardware.arm_driver", "--lcm-url", "memq://")
    try:
        banner = p.stderr.readline()  # printed once the driver is running
        assert "arm-driver: 7 joints" in banner
        p.send_signal(signal.SIGTERM)
        out, err = p.communicate(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 0, err
    assert json.loads(out.strip().splitlines()[-1])["stopped_by"] == "SIGTERM"


def test_cli_subcommand_runs_the_driver():
    p = _spawn("-m", "stap_drake.cli", "arm-driver", "--lcm-url", "memq://", "--duration", "0.2")
    out, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    assert json.loads(out.strip().splitlines()[-1])["stopped_by"] == "duration"
