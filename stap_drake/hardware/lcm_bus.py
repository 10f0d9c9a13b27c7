"""The real-arm side of the hardware seam: an adapter over an LCM bus.

The adapter speaks Drake's conventional arm messages (``lcmt_iiwa_command`` on
``LcmHardware.command_channel``, ``lcmt_iiwa_status`` on
``LcmHardware.status_channel``; both carry any joint count) and exports the
same ports as the simulated backend (``stap_drake.hardware``)::

    arm.position ──> CommandGuard ──> IiwaCommandSender ──> CommandGate ──> LcmPublisherSystem
    arm.velocity ──┘     ^  ^
                         │  └──────────────────── status_valid ─────────┐
    LcmSubscriberSystem ──> StatusGate ──> IiwaStatusReceiver ──> arm.position_measured, ...
                                └──> arm.status_valid, arm.status_age_s

Drake's ``IiwaStatusReceiver`` outputs zeros before the first message, holds
the last message forever and aborts the process on a message whose joint
count differs. :class:`StatusGate` stands in front of it: only messages with
the right joint count, finite values and an advancing time stamp get through,
and it runs the watchdog (``arm.status_valid`` drops to 0 when no valid
message arrived for ``status_timeout_s``). :class:`CommandGuard` is the last
guard before the bus: commands are finite, inside the URDF limits and within
``max_command_jump_rad`` of the measured position, and nothing but an empty
``lcmt_iiwa_command`` (``num_joints = 0``, "no command") is published before
the first valid status. ``lcmt_iiwa_command`` has no velocity field, so
``arm.velocity`` is checked but not sent; a driver derives its velocity
feed-forward from successive positions (as ``stap-drake arm-driver`` does).

A runner starts with :func:`make_lcm_run_hooks`: it waits for the first valid
status (:func:`wait_for_first_status`) and seeds the gate with it
(:func:`seed_first_status`), so the planner starts from the real position.
Run it paced in real time: the watchdog counts in the diagram's clock.
:func:`summarize_status_age`, :func:`hardware_counters` and
:class:`DeadlineMonitor` measure a run. See docs/HARDWARE.md.
"""

from __future__ import annotations

import logging
import math
import time
from typing import TYPE_CHECKING

import numpy as np
from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm, DrakeLcmInterface
from pydrake.manipulation import IiwaCommandSender, IiwaControlMode, IiwaStatusReceiver
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem

# _Serializer_[T] is the C++ serializer that LcmSubscriberSystem.Make(...,
# use_cpp_serializer=True) builds; the gate needs it to hand IiwaStatusReceiver
# a C++ lcmt_iiwa_status after checking the message in Python.
from pydrake.systems.lcm import (
    LcmInterfaceSystem,
    LcmPublisherSystem,
    LcmSubscriberSystem,
    SerializerInterface,
    _Serializer_,
)
from pydrake.systems.primitives import Multiplexer

from stap_drake.hardware.config import check_config

if TYPE_CHECKING:
    from stap_drake.scenario import LcmHardware

_log = logging.getLogger(__name__)

#: ``arm.status_age_s`` before the first valid status (finite, so logs stay finite).
NO_STATUS_AGE_S = 1.0e6

#: The array fields of ``lcmt_iiwa_status`` that ``IiwaStatusReceiver`` outputs.
STATUS_ARRAYS = (
    "joint_position_measured",
    "joint_velocity_estimated",
    "joint_position_commanded",
    "joint_position_ipo",
    "joint_torque_measured",
    "joint_torque_commanded",
    "joint_torque_external",
)


class HardwareError(RuntimeError):
    """The arm on the bus is missing or does not match the model."""


# ------------------------------------------------------------------ messages
class Undecodable:
    """Stands for bytes on the status channel that are not an ``lcmt_iiwa_status``."""

    def __init__(self, num_bytes: int, error: str):
        self.num_bytes = num_bytes
        self.error = error


class _RawStatusSerializer(SerializerInterface):
    """Keeps the status channel's raw bytes; never raises.

    The subscriber calls ``Deserialize`` from inside the LCM handler, where an
    exception would take the process down, so nothing is decoded there: the
    gate decodes each new message once (:func:`decode_status`), and a foreign
    message becomes an :class:`Undecodable` that it rejects. Holding immutable
    ``bytes`` also keeps the subscriber's state cheap to copy: Drake copies the
    whole diagram state at every unrestricted update (1 kHz here), and a
    decoded message is a Python object that each copy would deep-copy.
    """

    def __init__(self):
        SerializerInterface.__init__(self)

    def CreateDefaultValue(self):
        return AbstractValue.Make(None)

    def Deserialize(self, buffer, abstract_value):
        abstract_value.set_value(bytes(buffer))

    def Serialize(self, abstract_value):
        return abstract_value.get_value()


def decode_status(data: bytes):
    """The ``lcmt_iiwa_status`` in ``data``, or an :class:`Undecodable`."""
    try:
        return lcmt_iiwa_status.decode(data)
    except Exception as e:  # noqa: BLE001 -- any decode failure is a rejected message
        return Undecodable(len(data), str(e))


def check_status(msg, num_joints: int, last_utime: float | None) -> str | None:
    """Why ``msg`` must not reach the planner, or None when it is valid.

    Args:
        msg: a decoded ``lcmt_iiwa_status`` (or an :class:`Undecodable`).
        num_joints: joints of the arm model.
        last_utime: time stamp of the last accepted message, or None.

    Returns:
        A one-line reason (``"num_joints=8, the arm has 7"``), or None.
    """
    if isinstance(msg, Undecodable):
        return f"undecodable message ({msg.num_bytes} bytes): {msg.error}"
    if not isinstance(msg, lcmt_iiwa_status):
        return f"unexpected message type {type(msg).__name__}"
    if msg.num_joints != num_joints:
        return f"num_joints={msg.num_joints}, the arm has {num_joints}"
    for name in STATUS_ARRAYS:
        values = getattr(msg, name)
        if len(values) != num_joints:
            return f"{name} has {len(values)} values, the arm has {num_joints} joints"
        if not all(math.isfinite(v) for v in values):
            return f"{name} is not finite"
    if last_utime is not None and msg.utime <= last_utime:
        return f"utime {msg.utime} does not advance past {int(last_utime)}"
    return None


def wait_for_first_status(
    lcm: DrakeLcmInterface, channel: str, num_joints: int, timeout_s: float
) -> lcmt_iiwa_status:
    """Blocks until a valid ``lcmt_iiwa_status`` arrives on ``channel``.

    Call it before the simulator initializes, with the ``DrakeLcm`` the
    hardware diagram uses: the message then also reaches the diagram's
    subscriber, so the planner starts from the measured position.

    Args:
        lcm: the LCM bus.
        channel: the status channel.
        num_joints: joints of the arm model.
        timeout_s: seconds (wall clock) to wait.

    Returns:
        The first valid status message.

    Raises:
        HardwareError: on timeout (naming the channel, URL and any rejected
            messages), or at once when a status has the wrong joint count.
    """
    # The subscription cannot be removed (pydrake returns no handle), so the
    # handler only keeps the latest bytes.
    latest: list[bytes] = []
    lcm.Subscribe(channel, lambda data: latest.__setitem__(slice(None), [data]))
    deadline = time.monotonic() + timeout_s
    rejected: list[str] = []
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            break
        lcm.HandleSubscriptions(max(1, min(50, int(remaining * 1000))))
        if not latest:
            continue
        data = latest.pop()
        try:
            msg = lcmt_iiwa_status.decode(data)
        except Exception as e:  # noqa: BLE001
            rejected.append(f"undecodable message: {e}")
            continue
        if msg.num_joints != num_joints:
            raise HardwareError(
                f"status on {channel!r} has num_joints={msg.num_joints}, but the arm model "
                f"has {num_joints} joints: is the driver running the same URDF?"
            )
        reason = check_status(msg, num_joints, None)
        if reason is None:
            return msg
        rejected.append(reason)
    url = lcm.get_lcm_url() if hasattr(lcm, "get_lcm_url") else "?"
    detail = f"; rejected {len(rejected)}: {rejected[-1]}" if rejected else ""
    raise HardwareError(
        f"no valid lcmt_iiwa_status on channel {channel!r} ({url}) within {timeout_s:g} s"
        f"{detail}. Is the arm driver running (stap-drake arm-driver) on the same URL and "
        "channel, and does multicast reach this host (see docs/HARDWARE.md)?"
    )


# ------------------------------------------------------------------ status side
class StatusGate(LeafSystem):
    """Lets only valid status messages through; the watchdog of the bus.

    .. pydrake_system::

        name: status_gate
        input_ports:
        - lcmt_iiwa_status_raw
        output_ports:
        - lcmt_iiwa_status
        - status_valid
        - status_age_s

    Every ``poll_period_s`` the gate looks at the subscriber's latest message.
    A new message (different bytes) is accepted when :func:`check_status`
    finds nothing wrong; otherwise it is counted as rejected and the last
    accepted message stays on ``lcmt_iiwa_status`` (a C++ ``lcmt_iiwa_status``
    for ``IiwaStatusReceiver``; empty, i.e. zeros, before the first).
    ``status_age_s`` is the time since the last acceptance (``NO_STATUS_AGE_S``
    before it) and ``status_valid`` is 1 while that age is at most
    ``status_timeout_s``. After the status went stale, a sender whose time
    stamps restarted (a rebooted driver) is accepted again once two messages
    in a row advance.

    Args:
        num_joints: joints of the arm model.
        poll_period_s: how often the subscriber is looked at.
        status_timeout_s: age above which the status is stale.
    """

    # Layout of the discrete "watchdog" state.
    _HAS, _T_ACCEPT, _UTIME, _REJECTED, _ACCEPTED, _RESYNC_UTIME = range(6)

    def __init__(self, num_joints: int, *, poll_period_s: float, status_timeout_s: float):
        super().__init__()
        self.set_name("status_gate")
        self._s = num_joints
        self._timeout = status_timeout_s
        self._cpp = _Serializer_[lcmt_iiwa_status]()
        self._raw = self.DeclareAbstractInputPort(
            name="lcmt_iiwa_status_raw", model_value=AbstractValue.Make(None)
        )
        self._watchdog = self.DeclareDiscreteState(np.array([0.0, 0.0, 0.0, 0.0, 0.0, -1.0]))
        # Encoded bytes of the last accepted message, of the last message looked
        # at, and the last reject reason.
        self._accepted_bytes = self.DeclareAbstractState(AbstractValue.Make(b""))
        self._seen_bytes = self.DeclareAbstractState(AbstractValue.Make(b""))
        self._reason = self.DeclareAbstractState(AbstractValue.Make(""))
        self.DeclareAbstractOutputPort(
            name="lcmt_iiwa_status",
            alloc=self._cpp.CreateDefaultValue,
            calc=self._calc_message,
            prerequisites_of_calc={self.abstract_state_ticket(self._accepted_bytes)},
        )
        self._valid = self.DeclareVectorOutputPort(
            name="status_valid", size=1, calc=self._calc_valid
        )
        self._age = self.DeclareVectorOutputPort(name="status_age_s", size=1, calc=self._calc_age)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            period_sec=poll_period_s, offset_sec=0.0, update=self._poll
        )

    # ------------------------------------------------------------ queries
    def rejected_messages(self, context) -> int:
        return int(context.get_discrete_state(self._watchdog).value()[self._REJECTED])

    def accepted_messages(self, context) -> int:
        return int(context.get_discrete_state(self._watchdog).value()[self._ACCEPTED])

    def last_reject_reason(self, context) -> str:
        return context.get_abstract_state(int(self._reason)).get_value()

    def num_joints(self) -> int:
        return self._s

    def seed(self, context, msg: lcmt_iiwa_status) -> None:
        """Accepts ``msg`` as if it had just arrived (call before the simulator starts).

        Seeding the gate with the message from :func:`wait_for_first_status`
        makes the measured state valid at initialization, so the planner seeds
        its plan from the real position and the first command is that position.

        Args:
            context: this system's context.
            msg: a valid status message.

        Raises:
            HardwareError: when ``msg`` is not valid.
        """
        reason = check_status(msg, self._s, None)
        if reason is not None:
            raise HardwareError(f"cannot start from this status: {reason}")
        data = msg.encode()
        w = np.array([1.0, context.get_time(), msg.utime, 0.0, 1.0, -1.0])
        context.SetDiscreteState(int(self._watchdog), w)
        context.get_mutable_abstract_state(int(self._accepted_bytes)).set_value(data)
        context.get_mutable_abstract_state(int(self._seen_bytes)).set_value(data)

    # ------------------------------------------------------------ events
    def _age_at(self, context, w) -> float:
        if w[self._HAS] < 0.5:
            return NO_STATUS_AGE_S
        return max(0.0, context.get_time() - w[self._T_ACCEPT])

    def _poll(self, context, state):
        data = self._raw.Eval(context)
        if data is None:
            return
        if data == context.get_abstract_state(int(self._seen_bytes)).get_value():
            return  # nothing new (or a duplicate of the last message)
        state.get_mutable_abstract_state(int(self._seen_bytes)).set_value(data)
        msg = decode_status(data)
        w = context.get_discrete_state(self._watchdog).value().copy()
        last = w[self._UTIME] if w[self._HAS] > 0.5 else None
        reason = check_status(msg, self._s, last)
        stale = self._age_at(context, w) > self._timeout
        if reason is not None and reason.startswith("utime") and stale:
            # A sender that restarted its clock: accept once two messages advance.
            if w[self._RESYNC_UTIME] >= 0 and msg.utime > w[self._RESYNC_UTIME]:
                reason = None
            else:
                w[self._RESYNC_UTIME] = msg.utime
        if reason is None:
            w[self._HAS] = 1.0
            w[self._T_ACCEPT] = context.get_time()
            w[self._UTIME] = msg.utime
            w[self._ACCEPTED] += 1
            w[self._RESYNC_UTIME] = -1.0
            state.get_mutable_abstract_state(int(self._accepted_bytes)).set_value(data)
        else:
            w[self._REJECTED] += 1
            kind = reason.split(" ", 1)[0]
            previous = context.get_abstract_state(int(self._reason)).get_value()
            if previous.split(" ", 1)[0] != kind:
                _log.warning("status rejected (t=%.3f s): %s", context.get_time(), reason)
            state.get_mutable_abstract_state(int(self._reason)).set_value(reason)
        state.get_mutable_discrete_state(self._watchdog).set_value(w)

    # ------------------------------------------------------------ outputs
    def _calc_message(self, context, abstract_value):
        data = context.get_abstract_state(int(self._accepted_bytes)).get_value()
        if data:
            self._cpp.Deserialize(data, abstract_value)
        else:
            abstract_value.SetFrom(self._cpp.CreateDefaultValue())

    def _calc_age(self, context, output):
        w = context.get_discrete_state(self._watchdog).value()
        output.SetAtIndex(0, self._age_at(context, w))

    def _calc_valid(self, context, output):
        w = context.get_discrete_state(self._watchdog).value()
        fresh = w[self._HAS] > 0.5 and self._age_at(context, w) <= self._timeout
        output.SetAtIndex(0, 1.0 if fresh else 0.0)


# ------------------------------------------------------------------ command side
class CommandGuard(LeafSystem):
    """The last guard before the bus: finite, in-limit, small-step commands.

    .. pydrake_system::

        name: command_guard
        input_ports:
        - position
        - velocity
        - position_measured
        - status_valid
        output_ports:
        - position_command
        - armed

    Sampled every ``period_s`` and at initialization. The guard arms on the
    first valid status, starting from the measured position. Once armed, each
    non-finite entry of ``position`` is replaced by the last good command, the
    command is clamped to ``max_jump_rad`` around the measured position and to
    ``[q_lower, q_upper]``; while the status is stale the last good command is
    held.
    ``armed`` is 0 until the first valid status (the gate after the sender
    then publishes an empty command). Non-finite ``position`` or ``velocity``
    inputs are counted (see :meth:`sanitized_commands`).

    Args:
        q_lower, q_upper: joint position limits (rad).
        period_s: bus period.
        max_jump_rad: largest distance of a command from the measured position.
    """

    def __init__(self, q_lower, q_upper, *, period_s: float, max_jump_rad: float):
        super().__init__()
        self.set_name("command_guard")
        self._lo = np.asarray(q_lower, dtype=float)
        self._hi = np.asarray(q_upper, dtype=float)
        self._jump = max_jump_rad
        s = self._lo.size
        self._position = self.DeclareVectorInputPort(name="position", size=s)
        self._velocity = self.DeclareVectorInputPort(name="velocity", size=s)
        self._measured = self.DeclareVectorInputPort(name="position_measured", size=s)
        self._status = self.DeclareVectorInputPort(name="status_valid", size=1)
        self._command = self.DeclareDiscreteState(s)
        # [armed, number of updates that saw a non-finite input]
        self._flags = self.DeclareDiscreteState(2)
        self.DeclareStateOutputPort("position_command", self._command)
        self.DeclareVectorOutputPort(name="armed", size=1, calc=self._calc_armed)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=period_s, offset_sec=0.0, update=self._update
        )
        # Arms already at initialization when the status gate was seeded.
        self.DeclareInitializationDiscreteUpdateEvent(update=self._update)

    def sanitized_commands(self, context) -> int:
        return int(context.get_discrete_state(self._flags).value()[1])

    def _calc_armed(self, context, output):
        output.SetAtIndex(0, context.get_discrete_state(self._flags).value()[0])

    def _update(self, context, discrete_state):
        valid = self._status.Eval(context)[0] > 0.5
        flags = context.get_discrete_state(self._flags).value().copy()
        last = context.get_discrete_state(self._command).value().copy()
        measured = self._measured.Eval(context)
        if flags[0] < 0.5:
            if not valid:
                return
            flags[0] = 1.0
            last = np.clip(measured, self._lo, self._hi)
        q = np.array(self._position.Eval(context), dtype=float)
        bad = ~np.isfinite(q)
        if bad.any() or not np.all(np.isfinite(self._velocity.Eval(context))):
            flags[1] += 1
        if valid:
            q[bad] = last[bad]
            q = np.clip(q, measured - self._jump, measured + self._jump)
            q = np.clip(q, self._lo, self._hi)
        else:
            q = last
        discrete_state.get_mutable_vector(self._command).SetFromVector(q)
        discrete_state.get_mutable_vector(self._flags).SetFromVector(flags)


class CommandGate(LeafSystem):
    """Passes the command message once armed, an empty one before.

    .. pydrake_system::

        name: command_gate
        input_ports:
        - lcmt_iiwa_command_in
        - armed
        output_ports:
        - lcmt_iiwa_command

    An empty ``lcmt_iiwa_command`` (``num_joints = 0``) is the conventional
    "nothing commanded yet" (it is what ``IiwaCommandReceiver`` starts with);
    a driver holds its position on it.

    Args:
        model_value: a C++ ``lcmt_iiwa_command`` value (the sender's output).
    """

    def __init__(self, model_value: AbstractValue):
        super().__init__()
        self.set_name("command_gate")
        self._empty = model_value.Clone()
        self._in = self.DeclareAbstractInputPort(
            name="lcmt_iiwa_command_in", model_value=model_value.Clone()
        )
        self._armed = self.DeclareVectorInputPort(name="armed", size=1)
        self.DeclareAbstractOutputPort(
            name="lcmt_iiwa_command", alloc=self._empty.Clone, calc=self._calc
        )

    def _calc(self, context, abstract_value):
        if self._armed.Eval(context)[0] > 0.5:
            abstract_value.SetFrom(self._in.EvalAbstract(context))
        else:
            abstract_value.SetFrom(self._empty)


# ------------------------------------------------------------------ factory
def loopback_works(url: str, *, tries: int = 20) -> bool:
    """Whether a message published on ``url`` comes back to this process.

    A ``udpm://`` URL needs the host to route multicast to an interface that
    loops it back (``ip route add 239.0.0.0/8 dev lo`` on a machine without a
    LAN; docs/HARDWARE.md). Tests and benchmarks ask before they start a second
    process that would otherwise wait for a status that never comes.
    """
    lcm = DrakeLcm(url)
    got = []
    lcm.Subscribe("STAP_DRAKE_PROBE", got.append)
    for _ in range(tries):
        lcm.Publish("STAP_DRAKE_PROBE", b"probe")
        lcm.HandleSubscriptions(50)
        if got:
            return True
    return False


def make_lcm_hardware_interface(
    config: LcmHardware, controller_plant: MultibodyPlant, *, lcm: DrakeLcmInterface | None = None
) -> Diagram:
    """Builds the LCM adapter, a drop-in for the simulated hardware interface.

    Args:
        config: bus settings (not modified).
        controller_plant: finalized plant of the arm alone (joint count, limits).
        lcm: an existing ``DrakeLcm`` to use, or None for one on
            ``config.lcm_url``. The diagram pumps it (an ``LcmInterfaceSystem``
            inside), so do not add another pump for the same object.

    Returns:
        A ``Diagram`` named ``hardware_interface`` with inputs ``arm.position``,
        ``arm.velocity`` and outputs ``arm.position_measured``,
        ``arm.velocity_measured``, ``arm.state_estimated``, ``arm.status_valid``,
        ``arm.status_age_s``. Its subsystems ``status_gate`` and
        ``command_guard`` hold the counters read by :func:`hardware_counters`.

    Raises:
        ValueError: naming the ``hardware.*`` field that is wrong.
    """
    check_config(config)
    if not controller_plant.is_finalized():
        raise ValueError("controller_plant: must be finalized")
    s = controller_plant.num_positions()
    if lcm is None:
        lcm = DrakeLcm(config.lcm_url)
    builder = DiagramBuilder()
    bus = builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))

    subscriber = builder.AddNamedSystem(
        "status_subscriber",
        LcmSubscriberSystem(config.status_channel, _RawStatusSerializer(), bus),
    )
    gate = builder.AddSystem(
        StatusGate(s, poll_period_s=config.bus_period_s, status_timeout_s=config.status_timeout_s)
    )
    receiver = builder.AddNamedSystem("status_receiver", IiwaStatusReceiver(s))
    builder.Connect(subscriber.get_output_port(), gate.GetInputPort("lcmt_iiwa_status_raw"))
    builder.Connect(gate.GetOutputPort("lcmt_iiwa_status"), receiver.get_input_port())
    state = builder.AddNamedSystem("state_estimated", Multiplexer([s, s]))
    builder.Connect(receiver.get_position_measured_output_port(), state.get_input_port(0))
    builder.Connect(receiver.get_velocity_estimated_output_port(), state.get_input_port(1))

    guard = builder.AddSystem(
        CommandGuard(
            controller_plant.GetPositionLowerLimits(),
            controller_plant.GetPositionUpperLimits(),
            period_s=config.bus_period_s,
            max_jump_rad=config.max_command_jump_rad,
        )
    )
    builder.Connect(
        receiver.get_position_measured_output_port(), guard.GetInputPort("position_measured")
    )
    builder.Connect(gate.GetOutputPort("status_valid"), guard.GetInputPort("status_valid"))
    sender = builder.AddNamedSystem(
        "command_sender", IiwaCommandSender(s, IiwaControlMode.kPositionOnly)
    )
    builder.Connect(guard.GetOutputPort("position_command"), sender.get_position_input_port())
    command_gate = builder.AddSystem(CommandGate(sender.get_output_port().Allocate()))
    builder.Connect(sender.get_output_port(), command_gate.GetInputPort("lcmt_iiwa_command_in"))
    builder.Connect(guard.GetOutputPort("armed"), command_gate.GetInputPort("armed"))
    publisher = builder.AddNamedSystem(
        "command_publisher",
        LcmPublisherSystem.Make(
            channel=config.command_channel,
            lcm_type=lcmt_iiwa_command,
            lcm=bus,
            publish_period=config.bus_period_s,
            use_cpp_serializer=True,
        ),
    )
    builder.Connect(command_gate.GetOutputPort("lcmt_iiwa_command"), publisher.get_input_port())

    builder.ExportInput(guard.GetInputPort("position"), "arm.position")
    builder.ExportInput(guard.GetInputPort("velocity"), "arm.velocity")
    builder.ExportOutput(receiver.get_position_measured_output_port(), "arm.position_measured")
    builder.ExportOutput(receiver.get_velocity_estimated_output_port(), "arm.velocity_measured")
    builder.ExportOutput(state.get_output_port(), "arm.state_estimated")
    builder.ExportOutput(gate.GetOutputPort("status_valid"), "arm.status_valid")
    builder.ExportOutput(gate.GetOutputPort("status_age_s"), "arm.status_age_s")
    diagram = builder.Build()
    diagram.set_name("hardware_interface")
    return diagram


def seed_first_status(hardware_interface: Diagram, root_context, msg: lcmt_iiwa_status) -> None:
    """Starts the LCM hardware interface from ``msg`` (see :meth:`StatusGate.seed`).

    Args:
        hardware_interface: the diagram from :func:`make_lcm_hardware_interface`.
        root_context: the context of the root diagram it is part of.
        msg: the message returned by :func:`wait_for_first_status`.
    """
    gate = hardware_interface.GetSubsystemByName("status_gate")
    gate.seed(gate.GetMyMutableContextFromRoot(root_context), msg)


def make_lcm_run_hooks(config: LcmHardware, *, lcm: DrakeLcmInterface | None = None):
    """What a runner needs for an LCM run: the bus and a ``before_start`` hook.

    Args:
        config: the scenario's ``LcmHardware``.
        lcm: an existing bus, or None for a ``DrakeLcm`` on ``config.lcm_url``.

    Returns:
        ``(lcm, before_start)``. Pass ``lcm`` to the diagram factory; call
        ``before_start(built, root_context)`` (``built.hardware`` is the
        hardware interface) after the initial conditions are set and before the
        simulator initializes: it waits up to ``config.first_status_timeout_s``
        for a valid status and seeds the interface with it.

    Raises:
        HardwareError: from ``before_start``, when no valid status arrives.
    """
    check_config(config)
    bus = DrakeLcm(config.lcm_url) if lcm is None else lcm

    def before_start(built, root_context) -> None:
        hardware = getattr(built, "hardware", built)
        gate = hardware.GetSubsystemByName("status_gate")
        msg = wait_for_first_status(
            bus, config.status_channel, gate.num_joints(), config.first_status_timeout_s
        )
        seed_first_status(hardware, root_context, msg)

    return bus, before_start


# ------------------------------------------------------------------ measurements
def hardware_counters(hardware_interface: Diagram, root_context) -> dict:
    """Counters of an LCM hardware interface after (or during) a run.

    Args:
        hardware_interface: the diagram from :func:`make_lcm_hardware_interface`.
        root_context: the context of the root diagram it is part of.

    Returns:
        ``{"rejected_messages", "accepted_messages", "sanitized_commands",
        "last_reject_reason"}``.
    """
    gate = hardware_interface.GetSubsystemByName("status_gate")
    guard = hardware_interface.GetSubsystemByName("command_guard")
    gate_context = gate.GetMyContextFromRoot(root_context)
    guard_context = guard.GetMyContextFromRoot(root_context)
    return {
        "rejected_messages": gate.rejected_messages(gate_context),
        "accepted_messages": gate.accepted_messages(gate_context),
        "sanitized_commands": guard.sanitized_commands(guard_context),
        "last_reject_reason": gate.last_reject_reason(gate_context),
    }


def summarize_status_age(
    sample_times_s, status_age_s, *, status_timeout_s: float, rejected_messages: int = 0
) -> dict:
    """Summarises a logged ``arm.status_age_s`` series for summary.json.

    Percentiles are over the samples after the first valid status; stale time
    counts every sample whose age exceeds ``status_timeout_s`` (including the
    wait for the first status), each weighted by the time to the next sample.

    Args:
        sample_times_s: sample times (s), increasing.
        status_age_s: ``arm.status_age_s`` at those times.
        status_timeout_s: the watchdog timeout of the run.
        rejected_messages: from :func:`hardware_counters`.

    Returns:
        ``{"status_age_p50_s", "status_age_p99_s", "status_age_max_s",
        "stale_time_s", "rejected_messages", "time_to_first_status_s"}``;
        ages are None when no valid status ever arrived.
    """
    t = np.asarray(sample_times_s, dtype=float).ravel()
    age = np.asarray(status_age_s, dtype=float).ravel()
    if t.shape != age.shape:
        raise ValueError(f"status_age_s: {age.size} samples but sample_times_s has {t.size}")
    dt = np.diff(t, append=t[-1]) if t.size else t
    stale = float(np.sum(dt[age > status_timeout_s]))
    seen = np.flatnonzero(age < NO_STATUS_AGE_S)
    out = {
        "status_age_p50_s": None,
        "status_age_p99_s": None,
        "status_age_max_s": None,
        "stale_time_s": stale,
        "rejected_messages": int(rejected_messages),
        "time_to_first_status_s": None,
    }
    if seen.size:
        after = age[seen[0] :]
        out.update(
            status_age_p50_s=float(np.percentile(after, 50)),
            status_age_p99_s=float(np.percentile(after, 99)),
            status_age_max_s=float(np.max(after)),
            time_to_first_status_s=float(t[seen[0]] - t[0]),
        )
    return out


class DeadlineMonitor(LeafSystem):
    """Counts controller periods that started late against the wall clock.

    .. pydrake_system::

        name: deadline_monitor

    Every ``period_s`` of simulated time it compares the wall time elapsed
    since its first tick with the simulated time elapsed (divided by
    ``realtime_rate``). A tick that starts more than one period late means the
    previous period's command went out after its deadline. Only meaningful in
    a run paced with ``Simulator.set_target_realtime_rate``. The lateness of
    every tick goes into a histogram (``LATENESS_BIN_S`` wide bins up to
    ``LATENESS_MAX_S``, then one overflow bin), from which :meth:`summary`
    gives percentiles.

    Args:
        period_s: the controller (planner) period.
        realtime_rate: the target real-time rate of the run.
    """

    #: Width and range of the lateness histogram, s.
    LATENESS_BIN_S = 10e-6
    LATENESS_MAX_S = 0.02
    #: Late episodes (runs of consecutive late ticks) recorded with their times.
    EPISODES = 512

    # [ticks, missed, max_lateness_s, wall0, t0, episodes, open, histogram..., episodes
    # as (wall_start_s, sim_time_s, ticks, max_lateness_s)...]
    def __init__(self, period_s: float, *, realtime_rate: float = 1.0):
        super().__init__()
        self.set_name("deadline_monitor")
        if not realtime_rate > 0:
            raise ValueError(f"realtime_rate: must be > 0, got {realtime_rate}")
        self._period = period_s
        self._rate = realtime_rate
        self._bins = int(round(self.LATENESS_MAX_S / self.LATENESS_BIN_S)) + 1
        self._ep0 = 7 + self._bins
        self._stats = self.DeclareDiscreteState(self._ep0 + 4 * self.EPISODES)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=period_s, offset_sec=0.0, update=self._tick
        )

    def _tick(self, context, discrete_state):
        # In place: the discrete state handed to an update starts as a copy of the
        # Context's, and copying the histogram out and back would cost more than
        # the tick itself.
        x = discrete_state.get_mutable_value(self._stats)
        wall = time.perf_counter()
        if x[0] == 0:
            x[3], x[4] = wall, context.get_time()
        else:
            lateness = (wall - x[3]) - (context.get_time() - x[4]) / self._rate
            x[2] = max(x[2], lateness)
            if lateness > self._period:
                x[1] += 1
                self._record_late(x, wall, context.get_time(), lateness)
            else:
                x[6] = 0.0
            k = min(max(int(lateness / self.LATENESS_BIN_S), 0), self._bins - 1)
            x[7 + k] += 1
        x[0] += 1

    def _record_late(self, x, wall, t, lateness):
        """A late tick opens an episode or extends the open one."""
        n = int(x[5])
        if x[6] == 0.0:
            if n >= self.EPISODES:
                return
            e = self._ep0 + 4 * n
            x[e : e + 4] = (wall, t, 0.0, 0.0)
            x[5], x[6] = n + 1, 1.0
            n += 1
        e = self._ep0 + 4 * (n - 1)
        x[e + 2] += 1
        x[e + 3] = max(x[e + 3], lateness)

    def late_episodes(self, context) -> np.ndarray:
        """Runs of consecutive late ticks so far, one row each (the first
        ``EPISODES``): ``wall_start_s`` (``time.perf_counter``, the monotonic
        clock, comparable across processes), ``sim_time_s``, ``ticks`` and
        ``max_lateness_s``."""
        x = context.get_discrete_state(self._stats).value()
        n = int(x[5])
        return np.array(x[self._ep0 : self._ep0 + 4 * n]).reshape(n, 4)

    def summary(self, context) -> dict:
        """``{"planner_periods", "missed_deadlines", "missed_deadline_share",
        "max_lateness_s", "lateness_p50_s", "lateness_p99_s", "lateness_p999_s",
        "late_episodes"}`` so far.

        Percentiles are upper edges of histogram bins (10 us resolution; early
        ticks count as on time); the first tick, which sets the clocks, is not
        counted in them. ``late_episodes``: :meth:`late_episodes` as lists.
        """
        x = context.get_discrete_state(self._stats).value()
        hist = x[7 : self._ep0]
        n = hist.sum()
        out = {
            "planner_periods": int(x[0]),
            "missed_deadlines": int(x[1]),
            "missed_deadline_share": float(x[1] / max(x[0] - 1, 1)),
            "max_lateness_s": float(x[2]),
            "late_episodes": self.late_episodes(context).tolist(),
        }
        cum = np.cumsum(hist)
        for name, q in (
            ("lateness_p50_s", 0.5),
            ("lateness_p99_s", 0.99),
            ("lateness_p999_s", 0.999),
        ):
            k = int(np.searchsorted(cum, q * n)) if n else 0
            out[name] = float((k + 1) * self.LATENESS_BIN_S) if n else 0.0
            if k >= self._bins - 1:  # in the overflow bin: at least the range
                out[name] = max(float(x[2]), self.LATENESS_MAX_S)
        return out
