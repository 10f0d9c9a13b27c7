"""Builds the LCM adapter and what a run on it needs (the bus, the first status).

:func:`make_lcm_hardware_interface` wires the adapter (see
:mod:`stap_drake.hardware.lcm`); :func:`make_lcm_run_hooks` waits for the
first valid status and seeds the gate with it; :func:`hardware_counters` and
:func:`summarize_status_age` measure a run.
"""

from __future__ import annotations

import numpy as np
from drake import lcmt_iiwa_command, lcmt_iiwa_status
from pydrake.lcm import DrakeLcm, DrakeLcmInterface
from pydrake.manipulation import IiwaCommandSender, IiwaControlMode, IiwaStatusReceiver
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.lcm import LcmInterfaceSystem, LcmPublisherSystem, LcmSubscriberSystem
from pydrake.systems.primitives import Multiplexer

from stap_drake.hardware.config import LcmHardware, check_hardware
from stap_drake.hardware.lcm.command import CommandGate, CommandGuard
from stap_drake.hardware.lcm.status import (
    NO_STATUS_AGE_S,
    RawStatusSerializer,
    StatusGate,
    wait_for_first_status,
)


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
    check_hardware(config)
    if not controller_plant.is_finalized():
        raise ValueError("controller_plant: must be finalized")
    s = controller_plant.num_positions()
    if lcm is None:
        lcm = DrakeLcm(config.lcm_url)
    builder = DiagramBuilder()
    bus = builder.AddNamedSystem("lcm", LcmInterfaceSystem(lcm))

    subscriber = builder.AddNamedSystem(
        "status_subscriber",
        LcmSubscriberSystem(config.status_channel, RawStatusSerializer(), bus),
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
    check_hardware(config)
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
