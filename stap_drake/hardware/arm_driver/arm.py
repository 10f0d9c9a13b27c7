"""The arm that ``stap-drake arm-driver`` plays: a PD-servoed plant on an LCM bus.

:class:`ArmDriver` takes ``lcmt_iiwa_command`` messages, tracks them with the
plant's joint servos and publishes ``lcmt_iiwa_status`` (through the faults of
:class:`Faults`, for tests); :mod:`stap_drake.hardware.arm_driver.process` is
the command that runs it.
"""

from __future__ import annotations

import collections
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.lcm import DrakeLcmInterface
from pydrake.systems.analysis import Simulator

from stap_drake.hardware.lcm.status import STATUS_ARRAYS
from stap_drake.hardware.realtime import freeze_heap
from stap_drake.hardware.sim import make_driven_plant


@dataclass
class Faults:
    """Faults injected on the status stream (times in seconds since the start)."""

    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    delay_s: float = 0.0
    pause: list[tuple[float, float]] = field(default_factory=list)
    wrong_joint_count: list[tuple[float, float]] = field(default_factory=list)
    wrong_joint_count_value: int | None = None
    nan: list[tuple[float, float]] = field(default_factory=list)

    @staticmethod
    def active(windows, t: float) -> bool:
        return any(start <= t < start + duration for start, duration in windows)


class ArmDriver:
    """The robot: a PD-servoed plant that tracks commands and reports status.

    Args:
        lcm: the bus.
        command_channel, status_channel: channel names.
        model: the arm model (same URDF as the controller's; see
            ``stap_drake.models.resolve_model``).
        q0: initial joint positions (rad).
        time_step_s: plant time step.
        kp, kd: joint servo gains (N m/rad, N m s/rad): one value, or one per joint.
        max_jump_rad: commands farther than this from the current position are refused.
        command_timeout_s: commands further apart get no velocity feed-forward, and the
            set point is never extrapolated longer than this.
        faults: status faults to inject.
        seed: seed of the fault random generator.
        log: stream for refusal messages (rate-limited), or None.
    """

    def __init__(
        self,
        lcm: DrakeLcmInterface,
        *,
        command_channel: str,
        status_channel: str,
        model: str = "planar7",
        q0=None,
        time_step_s: float = 0.001,
        kp: float = 400.0,
        kd: float = 8.0,
        max_jump_rad: float = 0.2,
        command_timeout_s: float = 0.1,
        faults: Faults | None = None,
        seed: int = 0,
        log=sys.stderr,
    ):
        self._lcm = lcm
        self._status_channel = status_channel
        # Sampled output ports (Drake's default): the status reports the torque of the
        # step just taken. Computed ports would solve SAP again at every status, and at
        # rest with stiff gains that extra solve can fail to converge.
        plant, self._instance = make_driven_plant(
            model, time_step_s, kp, kd, sampled_output_ports=True
        )
        self._plant = plant
        s = self.num_joints = plant.num_positions()
        self._lo = plant.GetPositionLowerLimits()
        self._hi = plant.GetPositionUpperLimits()
        self._v_max = plant.GetVelocityUpperLimits()
        q0 = np.zeros(s) if q0 is None else np.asarray(q0, dtype=float)
        if q0.shape != (s,):
            raise ValueError(f"q0: expected {s} joint positions, got {q0.size}")
        q0 = np.clip(q0, self._lo, self._hi)
        self._simulator = Simulator(plant)
        self._context = self._simulator.get_mutable_context()
        plant.SetPositions(self._context, q0)
        plant.get_actuation_input_port().FixValue(self._context, np.zeros(plant.num_actuators()))
        self._time_step = time_step_s
        self._q_desired = q0.copy()
        self._v_desired = np.zeros(s)
        # The accepted command being interpolated: q(tau) = q + v (tau - t), for
        # tau - t up to horizon (the interval between the last two commands).
        self._ipo = (q0.copy(), np.zeros(s), 0.0, 0.0)
        self._desired_port = plant.get_desired_state_input_port(self._instance)
        self._apply_desired()
        self._simulator.Initialize()
        self._max_jump = max_jump_rad
        self._command_timeout = command_timeout_s
        self._faults = faults or Faults()
        self._rng = np.random.default_rng(seed)
        self._log = log
        self._last_log: dict[str, float] = {}
        self._inbox: list[bytes] = []
        self._last_command: tuple[float, np.ndarray] | None = None  # (utime s, q)
        self._outbox: collections.deque = collections.deque()  # (due time, bytes)
        self._held_back: bytes | None = None
        self._t = 0.0
        self._utime0 = int(time.time() * 1e6)
        self.counts = collections.Counter()
        self.refusals = collections.Counter()
        lcm.Subscribe(command_channel, self._inbox.append)

    # ------------------------------------------------------------ queries
    def position(self) -> np.ndarray:
        return self._plant.GetPositions(self._context).copy()

    def velocity(self) -> np.ndarray:
        return self._plant.GetVelocities(self._context).copy()

    def summary(self) -> dict:
        return {
            **{k: int(v) for k, v in sorted(self.counts.items())},
            "refusals": dict(sorted(self.refusals.items())),
            "final_position": [round(float(v), 6) for v in self.position()],
        }

    # ------------------------------------------------------------ commands
    def _apply_desired(self):
        self._desired_port.FixValue(
            self._context, np.concatenate([self._q_desired, self._v_desired])
        )

    def _refuse(self, kind: str, detail: str):
        self.refusals[kind] += 1
        if self._log is not None and self._t - self._last_log.get(kind, -math.inf) >= 1.0:
            self._last_log[kind] = self._t
            print(f"arm-driver: refused command ({detail})", file=self._log)

    def _take_command(self, data: bytes):
        self.counts["commands_received"] += 1
        try:
            msg = lcmt_iiwa_command.decode(data)
        except Exception as e:  # noqa: BLE001 -- garbage on the channel is refused
            self._refuse("undecodable", str(e))
            return
        if msg.num_joints == 0:
            self.counts["commands_empty"] += 1  # "nothing commanded yet": hold
            return
        if msg.num_joints != self.num_joints:
            self._refuse("joint_count", f"num_joints={msg.num_joints}, arm has {self.num_joints}")
            return
        q = np.asarray(msg.joint_position, dtype=float)
        if not np.all(np.isfinite(q)):
            self._refuse("non_finite", "non-finite joint_position")
            return
        clamped = np.clip(q, self._lo, self._hi)
        if np.any(clamped != q):
            self.counts["commands_clamped"] += 1
        jump = np.max(np.abs(clamped - self.position()))
        if jump > self._max_jump:
            self._refuse("jump", f"{jump:.3f} rad from the current position > {self._max_jump}")
            return
        utime_s = msg.utime * 1e-6
        v = np.zeros(self.num_joints)
        if self._last_command is not None:
            dt = utime_s - self._last_command[0]
            if 0.0 < dt <= self._command_timeout:
                v = np.clip((clamped - self._last_command[1]) / dt, -self._v_max, self._v_max)
        horizon = 0.0
        if self._last_command is not None:
            horizon = min(max(utime_s - self._last_command[0], 0.0), self._command_timeout)
        self._last_command = (utime_s, clamped)
        self._ipo = (clamped, v, self._t, horizon)
        self.counts["commands_accepted"] += 1

    def _interpolate(self, tau: float):
        # A joint driver interpolates between the sparse commands (KUKA's "ipo"):
        # first-order hold along the feed-forward for one command interval, then
        # hold still (commands late or stopped).
        q, v, t_received, horizon = self._ipo
        elapsed = tau - t_received
        if elapsed < horizon:
            self._q_desired = np.clip(q + v * max(elapsed, 0.0), self._lo, self._hi)
            self._v_desired = v
        else:
            self._q_desired = np.clip(q + v * horizon, self._lo, self._hi)
            self._v_desired = np.zeros(self.num_joints)

    # ------------------------------------------------------------ status
    def _status(self) -> lcmt_iiwa_status:
        s = self.num_joints
        q, v = self.position(), self.velocity()
        tau = self._plant.get_net_actuation_output_port().Eval(self._context)
        m = lcmt_iiwa_status()
        m.utime = self._utime0 + int(round(self._t * 1e6))
        m.num_joints = s
        m.joint_position_measured = list(q)
        m.joint_velocity_estimated = list(v)
        m.joint_position_commanded = list(self._ipo[0])
        m.joint_position_ipo = list(self._q_desired)
        m.joint_torque_measured = list(tau)
        m.joint_torque_commanded = list(tau)
        m.joint_torque_external = [0.0] * s
        return m

    def _corrupt(self, m: lcmt_iiwa_status) -> lcmt_iiwa_status:
        f, t = self._faults, self._t
        if Faults.active(f.wrong_joint_count, t):
            n = f.wrong_joint_count_value
            n = self.num_joints + 1 if n is None else n
            for name in STATUS_ARRAYS:
                values = list(getattr(m, name))[:n]
                setattr(m, name, values + [0.0] * (n - len(values)))
            m.num_joints = n
            self.counts["status_wrong_joint_count"] += 1
        if Faults.active(f.nan, t):
            m.joint_position_measured = [math.nan] * m.num_joints
            self.counts["status_nan"] += 1
        return m

    def _send_status(self):
        f = self._faults
        self.counts["status_sampled"] += 1
        if Faults.active(f.pause, self._t):
            self.counts["status_paused"] += 1
            return
        if self._rng.random() < f.drop:
            self.counts["status_dropped"] += 1
            return
        data = self._corrupt(self._status()).encode()
        copies = [data]
        if self._rng.random() < f.duplicate:
            copies.append(data)
            self.counts["status_duplicated"] += 1
        if self._held_back is not None:
            copies.append(self._held_back)  # the older message after the newer one
            self._held_back = None
        elif self._rng.random() < f.reorder:
            self._held_back = copies.pop(0)
            self.counts["status_reordered"] += 1
        due = self._t + f.delay_s
        self._outbox.extend((due, c) for c in copies)

    def _flush(self):
        while self._outbox and self._outbox[0][0] <= self._t:
            self._lcm.Publish(self._status_channel, self._outbox.popleft()[1])
            self.counts["status_published"] += 1

    # ------------------------------------------------------------ loop
    def step(self, t: float, *, publish: bool = True):
        """Handles received commands, advances the arm to ``t`` and publishes.

        Args:
            t: seconds since the driver started (monotonic).
            publish: sample and send a status message at ``t``.
        """
        self._t = t
        inbox, self._inbox[:] = list(self._inbox), []
        for data in inbox:
            self._take_command(data)
        # Step the plant one time step at a time so the servo set point moves smoothly.
        h = self._time_step
        while self._context.get_time() + h <= t + 1e-9:
            self._interpolate(self._context.get_time())
            self._apply_desired()
            self._advance(self._context.get_time() + h)
        if publish:
            self._send_status()
        self._flush()

    #: At rest to within this (rad, rad/s), a failed plant step is retried from the set point.
    REST_TOLERANCE = 1e-6

    def _advance(self, t_next: float) -> None:
        """One plant step, robust to SAP's failure at rest under stiff servos.

        With stiff joint servos (iiwa14: 20000 N m/rad at a 1 ms step) an arm that
        settles onto a constant set point approaches it exponentially; once its
        velocity is ~1e-10 rad/s the SAP solver's convergence test (an absolute
        tolerance against the round-off of the servo terms) can no longer be met
        and the step raises (measured: 0.3-0.4 s after the commands stop). Only
        then, and only if the arm is at rest at its set point to ``REST_TOLERANCE``,
        the step is retried from exactly the set point at rest (a change of at most
        1e-6 rad, far below the measured noise of a real arm). Anything else raises.
        """
        t_prev = self._context.get_time()
        try:
            self._simulator.AdvanceTo(t_next)
            return
        except RuntimeError:
            q, v = self.position(), self.velocity()
            tol = self.REST_TOLERANCE
            if np.max(np.abs(v)) > tol or np.max(np.abs(q - self._q_desired)) > tol:
                raise
        self.counts["rest_resets"] += 1
        self._context.SetTime(t_prev)
        self._plant.SetPositions(self._context, self._q_desired)
        self._plant.SetVelocities(self._context, np.zeros(self.num_joints))
        self._simulator.Initialize()
        self._simulator.AdvanceTo(t_next)

    def run(self, *, rate_hz: float, duration_s: float | None, should_stop=lambda: False):
        """Runs in real time until ``duration_s`` elapsed or ``should_stop()``."""
        period = 1.0 / rate_hz
        freeze_heap()
        start = time.monotonic()
        next_tick = start
        while not should_stop():
            now = time.monotonic()
            if duration_s is not None and now - start >= duration_s:
                break
            wait = min(next_tick, self._next_due(start)) - now
            if wait > 0:
                self._lcm.HandleSubscriptions(max(1, int(wait * 1000)))
                continue
            self._lcm.HandleSubscriptions(0)
            tick = now >= next_tick
            self.step(now - start, publish=tick)
            if tick:
                next_tick += period
                if next_tick < now:  # fell behind: skip, do not burst
                    next_tick = now + period

    def _next_due(self, start: float) -> float:
        return start + self._outbox[0][0] if self._outbox else math.inf
