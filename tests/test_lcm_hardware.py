"""The LCM hardware adapter: structure, in-process (memq) checks, and two-process runs.

The two-process tests start a real ``stap_drake.hardware.arm_driver`` subprocess on a
loopback multicast URL (``udpm://239.255.76.67:<port>?ttl=0``, a port and
channel suffix unique to the test) and run the adapter in real time against it.
"""

import dataclasses
import itertools
import json
import os
import signal
import subprocess
import sys
import time
import uuid

import numpy as np
import pytest
from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, LogVectorOutput

from stap_drake.hardware import PORT_NAMES_IN, PORT_NAMES_OUT, make_controller_plant
from stap_drake.hardware.config import LcmHardware, SimHardware
from stap_drake.hardware.lcm.deadline import DeadlineMonitor
from stap_drake.hardware.lcm.factory import (
    hardware_counters,
    loopback_works,
    make_lcm_hardware_interface,
    make_lcm_run_hooks,
    seed_first_status,
    summarize_status_age,
)
from stap_drake.hardware.lcm.status import (
    NO_STATUS_AGE_S,
    STATUS_ARRAYS,
    HardwareError,
    check_status,
    wait_for_first_status,
)
from stap_drake.models import add_arm, planar_chain_urdf

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
_ports = itertools.count()


def _unique_url() -> str:
    port = 20000 + (os.getpid() % 2000) * 10 + next(_ports) % 10
    return f"udpm://239.255.76.67:{port}?ttl=0"


def _channels(config: LcmHardware) -> LcmHardware:
    suffix = uuid.uuid4().hex[:8]
    config.command_channel = f"IIWA_COMMAND_{suffix}"
    config.status_channel = f"IIWA_STATUS_{suffix}"
    return config


def _plant(num_links=None):
    if num_links is None:
        return make_controller_plant()
    from pydrake.multibody.plant import MultibodyPlant

    plant = MultibodyPlant(0.0)
    add_arm(plant, urdf_text=planar_chain_urdf([0.1] * num_links))
    plant.Finalize()
    return plant


def _status(utime_us: int, q, *, num_joints=None) -> lcmt_iiwa_status:
    q = list(q)
    n = len(q) if num_joints is None else num_joints
    m = lcmt_iiwa_status()
    m.utime = utime_us
    m.num_joints = n
    for name in STATUS_ARRAYS:
        setattr(m, name, (q + [0.0] * n)[:n] if name == "joint_position_measured" else [0.0] * n)
    return m


# ------------------------------------------------------------------ structure
@pytest.mark.parametrize("num_links", [None, 4])
def test_structure_matches_the_contract(num_links):
    plant = _plant(num_links)
    s = plant.num_positions()
    # A udpm URL: the structure is built without any driver on the bus.
    hw = make_lcm_hardware_interface(_channels(LcmHardware(lcm_url=_unique_url())), plant)
    assert hw.get_name() == "hardware_interface"
    inputs = {
        hw.get_input_port(i).get_name(): hw.get_input_port(i).size()
        for i in range(hw.num_input_ports())
    }
    outputs = {
        hw.get_output_port(i).get_name(): hw.get_output_port(i).size()
        for i in range(hw.num_output_ports())
    }
    assert inputs == {"arm.position": s, "arm.velocity": s}
    assert outputs == {
        "arm.position_measured": s,
        "arm.velocity_measured": s,
        "arm.state_estimated": 2 * s,
        "arm.status_valid": 1,
        "arm.status_age_s": 1,
    }
    names = {sys_.get_name() for sys_ in hw.GetSystems()}
    for name in (
        "lcm",
        "status_subscriber",
        "status_gate",
        "status_receiver",
        "command_guard",
        "command_sender",
        "command_gate",
        "command_publisher",
    ):
        assert name in names


def test_same_ports_as_the_simulated_backend():
    from stap_drake.hardware import SimHardwareInterface

    plant = make_controller_plant()
    sim = SimHardwareInterface("planar7", SimHardware())
    lcm = make_lcm_hardware_interface(LcmHardware(lcm_url="memq://"), plant)

    def ports(d):
        return (
            [
                (d.get_input_port(i).get_name(), d.get_input_port(i).size())
                for i in range(d.num_input_ports())
            ],
            [
                (d.get_output_port(i).get_name(), d.get_output_port(i).size())
                for i in range(d.num_output_ports())
            ],
        )

    assert ports(lcm) == ports(sim)
    assert [n for n, _ in ports(lcm)[0]] == list(PORT_NAMES_IN)
    assert [n for n, _ in ports(lcm)[1]] == list(PORT_NAMES_OUT)


@pytest.mark.parametrize(
    "field, value, needle",
    [
        ("status_timeout_s", 0.001, "hardware.status_timeout_s"),
        ("bus_period_s", 0.0, "hardware.bus_period_s"),
        ("max_command_jump_rad", float("nan"), "hardware.max_command_jump_rad"),
        ("status_channel", "IIWA_COMMAND", "hardware.command_channel"),
    ],
)
def test_bad_config_names_the_field(field, value, needle):
    config = LcmHardware(lcm_url="memq://")
    setattr(config, field, value)
    with pytest.raises(ValueError, match=needle):
        make_lcm_hardware_interface(config, make_controller_plant())


def test_factory_does_not_modify_its_config():
    config = LcmHardware(lcm_url="memq://")
    before = dataclasses.asdict(config)
    make_lcm_hardware_interface(config, make_controller_plant())
    assert dataclasses.asdict(config) == before


# ------------------------------------------------------------------ memq, in process
class _Bench:
    """The adapter on a memq bus, stepped by hand (no real-time pacing)."""

    def __init__(self, config=None, command=None):
        self.lcm = DrakeLcm("memq://")
        self.config = config or LcmHardware(lcm_url="memq://")
        self.plant = make_controller_plant()
        self.s = self.plant.num_positions()
        self.hw = make_lcm_hardware_interface(self.config, self.plant, lcm=self.lcm)
        self.context = self.hw.CreateDefaultContext()
        self.position = self.hw.GetInputPort("arm.position").FixValue(
            self.context, np.zeros(self.s) if command is None else command
        )
        self.hw.GetInputPort("arm.velocity").FixValue(self.context, np.zeros(self.s))
        self.commands: list[lcmt_iiwa_command] = []
        self.lcm.Subscribe(
            self.config.command_channel,
            lambda data: self.commands.append(lcmt_iiwa_command.decode(data)),
        )
        self.simulator = Simulator(self.hw, self.context)
        self.simulator.Initialize()
        self.utime = 1_000_000

    def out(self, name):
        return self.hw.GetOutputPort(name).Eval(self.context).copy()

    def publish(self, msg):
        self.lcm.Publish(
            self.config.status_channel, msg if isinstance(msg, bytes) else msg.encode()
        )

    def run(self, duration, q=None, **kwargs):
        """Publishes a status every bus period (when ``q`` is given) for ``duration``."""
        t_end = self.context.get_time() + duration
        while self.context.get_time() < t_end - 1e-9:
            if q is not None:
                self.utime += 5000
                self.publish(_status(self.utime, q, **kwargs))
            self.simulator.AdvanceTo(self.context.get_time() + self.config.bus_period_s)

    def counters(self):
        return hardware_counters(self.hw, self.context)


def test_no_status_yet_is_invalid_and_publishes_empty_commands():
    b = _Bench()
    b.run(0.1)
    assert b.out("arm.status_valid")[0] == 0.0
    assert b.out("arm.status_age_s")[0] == NO_STATUS_AGE_S
    assert np.all(np.isfinite(b.out("arm.state_estimated")))
    assert b.commands and all(c.num_joints == 0 for c in b.commands)


def test_valid_status_then_wrong_joint_count_nan_and_recovery():
    q = np.linspace(-0.3, 0.3, 7)
    b = _Bench(command=q + 0.01)
    b.run(0.05, q)
    assert b.out("arm.status_valid")[0] == 1.0
    assert b.out("arm.status_age_s")[0] <= b.config.bus_period_s + 1e-9
    np.testing.assert_allclose(b.out("arm.position_measured"), q, atol=1e-12)
    np.testing.assert_allclose(b.commands[-1].joint_position, q + 0.01, atol=1e-12)

    # Wrong joint count: rejected (IiwaStatusReceiver would abort the process), goes stale.
    b.run(0.3, np.append(q, 0.0))
    assert b.out("arm.status_valid")[0] == 0.0
    assert b.out("arm.status_age_s")[0] > b.config.status_timeout_s
    np.testing.assert_allclose(b.out("arm.position_measured"), q, atol=1e-12)  # last valid
    counters = b.counters()
    assert counters["rejected_messages"] >= 50
    assert "num_joints=8, the arm has 7" in counters["last_reject_reason"]

    b.run(0.05, q)
    assert b.out("arm.status_valid")[0] == 1.0

    bad = q.copy()
    bad[3] = np.nan
    b.run(0.3, bad)
    assert b.out("arm.status_valid")[0] == 0.0
    assert "not finite" in b.counters()["last_reject_reason"]
    assert np.all(np.isfinite(b.out("arm.state_estimated")))
    b.run(0.05, q)
    assert b.out("arm.status_valid")[0] == 1.0


def test_stale_and_reordered_time_stamps_are_rejected():
    q = np.zeros(7)
    b = _Bench()
    b.run(0.05, q)
    b.run(0.01)  # let the gate poll the last message
    accepted = b.counters()["accepted_messages"]
    # Same message again (duplicate): nothing new, neither accepted nor rejected.
    b.publish(_status(b.utime, q))
    b.run(0.01)
    assert b.counters()["accepted_messages"] == accepted
    assert b.counters()["rejected_messages"] == 0
    # An older message after a newer one.
    b.publish(_status(b.utime - 2000, q + 0.1))
    b.run(0.01)
    assert b.counters()["rejected_messages"] == 1
    assert "does not advance" in b.counters()["last_reject_reason"]
    np.testing.assert_allclose(b.out("arm.position_measured"), q)
    # No message for longer than the timeout: stale. The status age keeps growing.
    b.run(0.2)
    assert b.out("arm.status_valid")[0] == 0.0
    age = b.out("arm.status_age_s")[0]
    assert age > 0.2
    b.run(0.05)
    assert b.out("arm.status_age_s")[0] == pytest.approx(age + 0.05, abs=1e-9)


def test_restarted_driver_clock_is_resynchronised_after_stale():
    q = np.zeros(7)
    b = _Bench()
    b.run(0.05, q)
    b.run(0.2)  # the driver went away
    b.utime = 10_000  # and came back with its clock restarted
    b.run(0.05, q + 0.05)
    assert b.out("arm.status_valid")[0] == 1.0
    np.testing.assert_allclose(b.out("arm.position_measured"), q + 0.05)


def test_restarted_clock_needs_two_advancing_messages_not_one():
    """After a stale spell, one message with a restarted clock is not enough to resync."""
    q = np.zeros(7)
    b = _Bench()
    b.run(0.05, q)
    b.run(0.2)  # stale
    assert b.out("arm.status_valid")[0] == 0.0
    b.publish(_status(10_000, q + 0.05))  # the first message of the restarted clock
    b.run(0.01)
    assert b.out("arm.status_valid")[0] == 0.0
    np.testing.assert_allclose(b.out("arm.position_measured"), q)  # still the old one
    b.publish(_status(15_000, q + 0.05))  # the second, advancing: now resynchronised
    b.run(0.01)
    assert b.out("arm.status_valid")[0] == 1.0
    np.testing.assert_allclose(b.out("arm.position_measured"), q + 0.05)


def test_check_status_rejects_an_equal_time_stamp():
    """A message that does not advance (same utime, new content) is rejected."""
    q = np.zeros(7)
    assert check_status(_status(100, q), 7, None) is None
    assert check_status(_status(101, q), 7, 100) is None
    reason = check_status(_status(100, q + 0.1), 7, 100)
    assert reason is not None and "does not advance" in reason
    assert "does not advance" in check_status(_status(99, q), 7, 100)
    # Anything else on the channel is named by its type.
    assert check_status(5, 7, None) == "unexpected message type int"


def test_garbage_on_the_status_channel_does_not_kill_the_process():
    b = _Bench()
    b.publish(b"this is not an lcmt_iiwa_status")
    b.run(0.02)
    assert "undecodable" in b.counters()["last_reject_reason"]
    b.run(0.05, np.zeros(7))
    assert b.out("arm.status_valid")[0] == 1.0


def test_command_guard_sanitises_commands():
    plant = make_controller_plant()
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    q = hi - 0.02  # the arm near its upper limits
    b = _Bench(command=q)
    b.run(0.05, q)
    good = np.array(b.commands[-1].joint_position)
    np.testing.assert_allclose(good, q)

    # Out of the URDF limits: clamped to them.
    b.position.GetMutableData().set_value(hi + 0.05)
    b.run(0.02, q)
    np.testing.assert_allclose(b.commands[-1].joint_position, hi)

    # Non-finite entries: replaced by the last good command.
    cmd = q.copy()
    cmd[[0, 4]] = [np.nan, np.inf]
    cmd[1] -= 0.01
    b.position.GetMutableData().set_value(cmd)
    b.run(0.02, q)
    sent = np.array(b.commands[-1].joint_position)
    assert np.all(np.isfinite(sent))
    np.testing.assert_allclose(sent[[0, 4]], hi[[0, 4]])
    assert sent[1] == pytest.approx(q[1] - 0.01)
    assert b.counters()["sanitized_commands"] >= 1

    # A far command: limited to max_command_jump_rad around the measured position.
    b.position.GetMutableData().set_value(lo)
    b.run(0.02, q)
    sent = np.array(b.commands[-1].joint_position)
    np.testing.assert_allclose(sent, q - b.config.max_command_jump_rad)

    # Stale status: the last good command is held whatever the input does.
    b.run(0.15)
    assert b.out("arm.status_valid")[0] == 0.0
    held = np.array(b.commands[-1].joint_position)
    b.position.GetMutableData().set_value(q)
    b.run(0.1)
    np.testing.assert_allclose(b.commands[-1].joint_position, held)
    assert b.commands[0].num_joints == 0  # before the first status
    for c in b.commands:
        if c.num_joints:
            sent = np.array(c.joint_position)
            assert np.all(np.isfinite(sent)) and np.all(sent >= lo) and np.all(sent <= hi)


def test_wait_for_first_status():
    lcm = DrakeLcm("memq://")
    with pytest.raises(HardwareError, match="no valid lcmt_iiwa_status on channel 'ST'"):
        wait_for_first_status(lcm, "ST", 7, 0.05)
    lcm.Publish("ST", _status(5, np.zeros(8)).encode())
    with pytest.raises(HardwareError, match="num_joints=8, but the arm model has 7 joints"):
        wait_for_first_status(lcm, "ST", 7, 1.0)
    bad = _status(6, np.zeros(7))
    bad.joint_velocity_estimated = [np.nan] * 7
    lcm.Publish("ST", bad.encode())
    with pytest.raises(HardwareError, match="rejected 1: joint_velocity_estimated is not finite"):
        wait_for_first_status(lcm, "ST", 7, 0.1)
    lcm.Publish("ST", _status(7, np.full(7, 0.2)).encode())
    msg = wait_for_first_status(lcm, "ST", 7, 1.0)
    assert msg.utime == 7
    assert list(msg.joint_position_measured) == [0.2] * 7


def test_seeded_start_is_valid_from_initialization():
    config = LcmHardware(lcm_url="memq://")
    lcm, before_start = make_lcm_run_hooks(config, lcm=DrakeLcm("memq://"))
    hw = make_lcm_hardware_interface(config, make_controller_plant(), lcm=lcm)
    commands = []
    lcm.Subscribe(config.command_channel, lambda d: commands.append(lcmt_iiwa_command.decode(d)))
    q = np.linspace(0.1, 0.7, 7)
    context = hw.CreateDefaultContext()
    hw.GetInputPort("arm.position").FixValue(context, q + 0.01)
    hw.GetInputPort("arm.velocity").FixValue(context, np.zeros(7))
    lcm.Publish(config.status_channel, _status(123, q).encode())
    before_start(hw, context)
    simulator = Simulator(hw, context)
    simulator.Initialize()
    # Valid before the first step: a planner seeds its plan from the real position.
    assert hw.GetOutputPort("arm.status_valid").Eval(context)[0] == 1.0
    np.testing.assert_allclose(hw.GetOutputPort("arm.position_measured").Eval(context), q)
    simulator.AdvanceTo(0.02)
    assert commands and all(c.num_joints == 7 for c in commands)  # no empty command
    np.testing.assert_allclose(commands[0].joint_position, q + 0.01)
    with pytest.raises(HardwareError, match="within 0.01 s"):
        config.first_status_timeout_s = 0.01
        make_lcm_run_hooks(config, lcm=DrakeLcm("memq://"))[1](hw, context)


def test_summarize_status_age():
    t = np.arange(0.0, 1.0, 0.01)  # 100 samples
    age = np.full(t.size, 0.005)
    age[:10] = NO_STATUS_AGE_S  # 0.1 s before the first status
    age[50:70] = np.linspace(0.01, 0.2, 20)  # a gap: 0.11..0.2 s are stale (10 samples)
    out = summarize_status_age(t, age, status_timeout_s=0.1, rejected_messages=3)
    assert out["time_to_first_status_s"] == pytest.approx(0.1)
    assert out["stale_time_s"] == pytest.approx(0.1 + 0.1)
    assert out["status_age_max_s"] == pytest.approx(0.2)
    assert out["status_age_p50_s"] == pytest.approx(0.005)
    assert 0.1 < out["status_age_p99_s"] <= 0.2
    assert out["rejected_messages"] == 3
    none = summarize_status_age(t, np.full(t.size, NO_STATUS_AGE_S), status_timeout_s=0.1)
    assert none["status_age_max_s"] is None and none["stale_time_s"] == pytest.approx(0.99)


class _Slow(LeafSystem):
    """Takes ``work_s`` of wall time every ``period_s`` of simulated time (only at
    simulated times in ``window``, if given)."""

    def __init__(self, period_s, work_s, window=None):
        super().__init__()
        self._work = work_s
        self._window = window
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._spin)

    def _spin(self, context):
        if self._window is not None and not (
            self._window[0] <= context.get_time() < self._window[1]
        ):
            return
        end = time.perf_counter() + self._work
        while time.perf_counter() < end:
            pass


def test_deadline_monitor_counts_late_periods():
    builder = DiagramBuilder()
    monitor = builder.AddSystem(DeadlineMonitor(0.002, realtime_rate=1.0))
    builder.AddSystem(_Slow(0.002, 0.004))  # twice the period: every tick is late
    diagram = builder.Build()
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(1.0)
    simulator.AdvanceTo(0.1)
    out = monitor.summary(monitor.GetMyContextFromRoot(simulator.get_context()))
    assert out["planner_periods"] in (50, 51)
    assert out["missed_deadlines"] > 25
    assert out["max_lateness_s"] > 0.05
    # Lateness grows ~2 ms per tick: the median tick is tens of ms late (past the
    # histogram's 20 ms range), and the percentiles are ordered.
    assert out["missed_deadline_share"] > 0.5
    assert 0.01 < out["lateness_p50_s"] <= out["lateness_p99_s"] <= out["max_lateness_s"]
    # Every tick after the first is late: one episode holding all the missed ticks.
    (episode,) = out["late_episodes"]
    assert set(episode) == {"wall_start_s", "sim_start_s", "late_ticks", "max_lateness_s"}
    assert episode["late_ticks"] == out["missed_deadlines"]
    assert episode["max_lateness_s"] == out["max_lateness_s"]


def test_deadline_monitor_records_when_late_episodes_start():
    """A stall of 30 ms at 0.1 s of simulated time is one late episode, at that time,
    and on the monotonic clock of the process (what benchmarks/ lines up against the
    host-steal samples); on-time ticks before and after open none."""
    builder = DiagramBuilder()
    monitor = builder.AddSystem(DeadlineMonitor(0.002, realtime_rate=1.0))
    builder.AddSystem(_Slow(0.002, 0.030, window=(0.1, 0.101)))
    simulator = Simulator(builder.Build())
    simulator.set_target_realtime_rate(1.0)
    before = time.perf_counter()
    simulator.AdvanceTo(0.3)
    ctx = monitor.GetMyContextFromRoot(simulator.get_context())
    episodes = monitor.late_episodes(ctx)
    # On a loaded machine another stall may add an episode; the one we caused is there:
    # the episode that holds the stalled tick at 0.1 s. It may begin up to 10 ms before
    # it, where a tick already late by chance runs on into the stall (CI, 2026-12-24:
    # late from 0.098 s, 17 ticks).
    period = 0.002
    ours = [e for e in episodes if 0.09 <= e[1] <= 0.1 + 1e-6 and e[1] + e[2] * period >= 0.1]
    assert len(ours) == 1, episodes
    wall, t, ticks, worst = ours[0]
    # Paced at real time, the simulation is never ahead of the wall clock.
    assert before + t <= wall <= time.perf_counter()
    # A 30 ms stall makes the next ticks late until the clock has caught up (late by
    # more than one 2 ms period: about 14 ticks). The catch-up runs on the wall clock, so
    # CPU stolen by the host during it adds ticks (19 measured with the host stealing
    # 44-95 % of a CPU) and can add to the worst lateness: the bounds leave 25 ticks and
    # 40 ms of that; a stall that was not caught (no episode) or not ours (an episode
    # elsewhere, or one under 5 ticks) still fails.
    assert 5 <= ticks <= 40 and 0.02 < worst < 0.08
    assert monitor.summary(ctx)["missed_deadlines"] >= ticks


# ------------------------------------------------------------------ two processes over udpm
@pytest.fixture(scope="module")
def udpm_url_factory():
    """Checks that loopback multicast works here; skips with the fix otherwise (fails in CI)."""
    url = _unique_url()
    if loopback_works(url):
        return _unique_url
    why = (
        f"LCM multicast does not loop back on this host ({url}). Typical fix (root): "
        "`ip link set lo multicast on && ip route add 239.0.0.0/8 dev lo`"
    )
    if os.environ.get("CI", "").lower() in ("true", "1"):
        # In CI (.ci/run, or any CI that sets CI=true) the two-process tests must run:
        # fail loudly rather than let the suite pass without them.
        pytest.fail(f"CI=true: {why}", pytrace=False)
    pytest.skip(why)


class _Driver:
    """A real ``stap_drake.hardware.arm_driver`` subprocess."""

    def __init__(self, config: LcmHardware, *args):
        env = dict(os.environ, PYTHONPATH=REPO + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "stap_drake.hardware.arm_driver",
                "--lcm-url",
                config.lcm_url,
                "--command-channel",
                config.command_channel,
                "--status-channel",
                config.status_channel,
                "--duration",
                "20",
                *args,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
            cwd=REPO,
        )

    def stop(self) -> dict:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        out, err = self.proc.communicate(timeout=10)
        assert self.proc.returncode == 0, err
        return json.loads(out.strip().splitlines()[-1])

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.communicate()


def _run_against_driver(url, driver_args, *, duration_s=2.0, offset_rad=0.15):
    # 0.2 s rather than the default 0.1 s: this machine may be shared with other
    # tests, and a 100 ms scheduling hiccup must not count as a fault.
    config = _channels(LcmHardware(lcm_url=url, status_timeout_s=0.2))
    driver = _Driver(config, *driver_args)
    try:
        lcm = DrakeLcm(url)
        plant = make_controller_plant()
        builder = DiagramBuilder()
        hw = builder.AddSystem(make_lcm_hardware_interface(config, plant, lcm=lcm))
        # The first status tells where the arm is; the command is relative to it.
        first = wait_for_first_status(lcm, config.status_channel, plant.num_positions(), 15.0)
        q_start = np.array(first.joint_position_measured)
        target = q_start + offset_rad
        source = builder.AddSystem(ConstantVectorSource(target))
        builder.Connect(source.get_output_port(), hw.GetInputPort("arm.position"))
        zero = builder.AddSystem(ConstantVectorSource(np.zeros(plant.num_positions())))
        builder.Connect(zero.get_output_port(), hw.GetInputPort("arm.velocity"))
        logs = {
            name: LogVectorOutput(hw.GetOutputPort(name), builder, config.bus_period_s)
            for name in ("arm.status_valid", "arm.status_age_s", "arm.state_estimated")
        }
        diagram = builder.Build()
        context = diagram.CreateDefaultContext()
        seed_first_status(hw, context, first)
        simulator = Simulator(diagram, context)
        simulator.set_target_realtime_rate(1.0)
        simulator.Initialize()
        # The driver's clock started about when it sent ``first`` (same host clock).
        ahead_s = time.time() - first.utime * 1e-6
        simulator.AdvanceTo(duration_s)
        context = simulator.get_context()
        result = {name: log.FindLog(context) for name, log in logs.items()}
        result["counters"] = hardware_counters(hw, context)
        result["driver"] = driver.stop()
    finally:
        driver.kill()
    result.update(config=config, plant=plant, target=target, q_start=q_start, ahead_s=ahead_s)
    return result


def _stale_segments(t, stale):
    """``[(t_start, t_end)]`` of the runs of ``stale`` samples (after the first poll)."""
    stale = stale & (t > 0.01)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], stale.astype(int), [0]])))
    return [(t[i], t[j - 1]) for i, j in zip(edges[::2], edges[1::2], strict=True)]


def _check_alive_and_sane(r):
    plant = r["plant"]
    s = plant.num_positions()
    x = r["arm.state_estimated"].data().T
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(r["arm.status_age_s"].data()))
    q = x[:, :s]
    assert np.all(q >= plant.GetPositionLowerLimits()) and np.all(
        q <= plant.GetPositionUpperLimits()
    )
    valid = r["arm.status_valid"].data()[0]
    assert set(np.unique(valid)) <= {0.0, 1.0}
    assert np.all(valid[-20:] == 1.0), "status must be valid at the end of the run"
    # The adapter never sent anything the driver had to refuse (its jump guard is tighter).
    assert r["driver"]["refusals"] == {}
    # The commands moved the arm to the target.
    np.testing.assert_allclose(q[-1], r["target"], atol=5e-3)
    return valid


def test_adapter_moves_a_real_driver_process(udpm_url_factory):
    r = _run_against_driver(udpm_url_factory(), [])
    valid = _check_alive_and_sane(r)
    assert np.mean(valid) > 0.9
    assert r["counters"]["rejected_messages"] == 0
    assert r["driver"]["commands_accepted"] > 100
    np.testing.assert_allclose(r["driver"]["final_position"], r["target"], atol=5e-3)
    summary = summarize_status_age(
        r["arm.status_age_s"].sample_times(),
        r["arm.status_age_s"].data()[0],
        status_timeout_s=r["config"].status_timeout_s,
    )
    assert summary["status_age_p50_s"] <= 0.011  # 200 Hz status, 5 ms polling


@pytest.mark.parametrize(
    "fault",
    [
        ["--drop", "0.3"],
        ["--delay-s", "0.03"],
        ["--duplicate", "0.5"],
        ["--reorder", "0.3"],
    ],
    ids=lambda f: f[0].lstrip("-"),
)
def test_noisy_bus_keeps_the_adapter_alive(udpm_url_factory, fault):
    r = _run_against_driver(udpm_url_factory(), fault, duration_s=1.5)
    valid = _check_alive_and_sane(r)
    assert np.mean(valid) > 0.8


@pytest.mark.parametrize(
    "fault, reason",
    [
        ("--pause", None),
        ("--nan", "not finite"),
        ("--wrong-joint-count", "num_joints=8, the arm has 7"),
    ],
    ids=["pause", "nan", "wrong_joint_count"],
)
def test_stale_status_goes_invalid_then_recovers(udpm_url_factory, fault, reason):
    # The fault window is in the driver's clock, which starts just before the
    # first status, i.e. just before the adapter's simulation starts.
    r = _run_against_driver(udpm_url_factory(), [fault, "0.5", "0.7"], duration_s=2.0)
    valid = _check_alive_and_sane(r)
    t = r["arm.status_valid"].sample_times()
    segments = _stale_segments(t, valid == 0.0)
    assert segments, "status_valid never dropped during the fault"
    # 0.7 s without valid status, of which the first 0.2 s (the timeout) still count as
    # fresh. (A heavily loaded machine may add short stale spells of its own: when the
    # simulation falls behind the wall clock, the status is old in its clock.)
    start, end = max(segments, key=lambda s: s[1] - s[0])
    assert 0.35 < end - start < 0.75
    # The window ends at driver time 1.2 s; the simulation never runs ahead of the wall clock.
    assert end < 1.2 + r["config"].status_timeout_s - r["ahead_s"] + 0.05
    age = r["arm.status_age_s"].data()[0]
    assert age[valid == 0.0].min() > r["config"].status_timeout_s - 1e-9
    if reason is None:
        assert r["counters"]["rejected_messages"] == 0
    else:
        assert r["counters"]["rejected_messages"] > 10
        assert reason in r["counters"]["last_reject_reason"]


def _scenario_against_a_driver(url_factory, yaml_name, duration_s, *driver_args):
    """Runs ``diagrams/<yaml_name>`` for ``duration_s`` in real time on ``!LcmHardware``
    against a real ``arm-driver`` process started with ``driver_args``.

    The driver starts only in the run's ``before_start`` hook, so that its clock (and
    any pause window it is given) starts with the simulation rather than while the
    diagram is built.

    Returns:
        ``(scenario, summary, report)``: the loaded scenario, ``run_scenario``'s
        summary and the driver's exit report.
    """
    from stap_drake.scenario import load_scenario
    from stap_drake.simulate import run_scenario

    config = _channels(LcmHardware(lcm_url=url_factory(), status_timeout_s=0.2))
    text = (
        f"{{duration_s: {duration_s}, hardware: !LcmHardware {{"
        f"lcm_url: '{config.lcm_url}', command_channel: {config.command_channel}, "
        f"status_channel: {config.status_channel}, status_timeout_s: 0.2}}}}"
    )
    scenario = load_scenario(os.path.join(REPO, "diagrams", yaml_name), scenario_text=text)
    lcm, wait_and_seed = make_lcm_run_hooks(scenario.hardware)
    drivers = []

    def before_start(built, context):
        drivers.append(_Driver(config, *driver_args))
        wait_and_seed(built, context)

    try:
        summary = run_scenario(
            scenario, None, realtime=1.0, lcm=lcm, before_start=before_start, progress=False
        )
        report = drivers[0].stop()
    finally:
        for driver in drivers:
            driver.kill()
    return scenario, summary, report


def test_end_to_end_planner_holds_while_the_driver_pauses(udpm_url_factory):
    """fig8 with the real planner, paced in real time, against a driver that pauses."""
    scenario, summary, report = _scenario_against_a_driver(
        udpm_url_factory, "fig8.yaml", 3.0, "--pause", "1.0", "0.6"
    )
    log = summary["log"]
    age, q, q_d = log["status_age_s"], log["q"], log["q_d"]
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(q_d))
    assert report["refusals"] == {}  # nothing the planner sent was refused by the driver
    t = log["t"]
    stale = age > 0.2
    segments = _stale_segments(t, stale)
    assert segments and not stale[-10:].any()
    start, end = max(segments, key=lambda s: s[1] - s[0])
    assert end - start > 0.3  # the 0.6 s pause less the 0.2 s timeout
    # While stale the planner holds its plan (and the guard holds the command); it
    # sees the status go stale at its next period.
    for start, end in segments:
        held = q_d[(t >= start + 2 * scenario.planner.period_s) & (t <= end)]
        assert held.size == 0 or np.max(np.abs(held - held[0])) < 1e-9
    # The arm moved towards the target before and after the pause.
    assert np.max(np.abs(q[-1] - q[0])) > 0.05


def test_end_to_end_iiwa_static_against_an_iiwa14_driver_process(udpm_url_factory):
    """The spatial arm over two processes: ``arm-driver --model iiwa14`` plays the robot on
    ``udpm://`` loopback, the planner runs ``diagrams/iiwa_static.yaml`` against it in real
    time (6 s of the 15 s scenario).

    Bounds, from the same scenario on ``SimHardware`` (README: converges at 6.2 s): the
    position error falls from 0.28 m to below 5 mm and the attitude error from 1.3 rad to
    below 0.05 rad by 6 s, i.e. the arm converges over LCM as it does in simulation (a
    loaded machine may lose real-time periods, hence not the 1 mm / 0.01 rad of the full
    run); every measured and planned joint stays finite and inside the iiwa's limits; the
    driver refuses nothing the planner sent.
    """
    from stap_drake.scenario import load_scenario

    path = os.path.join(REPO, "diagrams", "iiwa_static.yaml")
    q0 = [str(v) for v in load_scenario(path).q0_deg]
    scenario, summary, report = _scenario_against_a_driver(
        udpm_url_factory, "iiwa_static.yaml", 6.0, "--model", "iiwa14", "--q0-deg", *q0
    )
    log = summary["log"]
    plant = make_controller_plant("iiwa14")
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    for key in ("q", "q_d", "qdot_d"):
        assert np.all(np.isfinite(log[key])), key
    for key in ("q", "q_d"):
        assert np.all(log[key] >= lo) and np.all(log[key] <= hi), key
    assert np.all(np.abs(log["qdot_d"]) <= plant.GetVelocityUpperLimits())
    assert report["refusals"] == {}
    np.testing.assert_allclose(report["final_position"], log["q"][-1], atol=0.01)
    print(
        f"\niiwa14 over LCM: final error {summary['final_position_error_m'] * 1e3:.2f} mm, "
        f"{summary['final_attitude_error_rad']:.4f} rad; "
        f"missed deadlines {summary.get('missed_deadlines')}"
    )
    assert summary["final_position_error_m"] < 5e-3
    assert summary["final_attitude_error_rad"] < 0.05
