"""The hardware seam's configuration: which arm the planner drives, and its checks.

``Scenario.hardware`` is one of the two tagged variants below (``!SimHardware``
or ``!LcmHardware`` in YAML). :func:`check_hardware` validates either one and
raises :class:`~stap_drake.errors.ScenarioError` naming the field; the
factories in :mod:`stap_drake.hardware` call it too, so a config built in
Python is checked where it is applied. This module imports only the standard
library and the error type, so the scenario can compose it.
"""

import ipaddress
import math
import os
from dataclasses import dataclass

from stap_drake.errors import ScenarioError


@dataclass
class SimHardware:
    """The arm simulated by a discrete MultibodyPlant with joint PD drivers."""

    plant_time_step_s: float = 0.001
    bus_period_s: float = 0.001
    #: Joint driver gains (N m/rad, N m s/rad), as a position/velocity servo;
    #: None: the model's (``stap_drake.models.servo_gains``: 400 / 8 for planar7,
    #: 20000 / 400 for iiwa14, 20 Hz per joint for another arm).
    kp: float | None = None
    kd: float | None = None


@dataclass
class LcmHardware:
    """A real (or separately simulated) arm over LCM (``lcmt_iiwa_*`` messages)."""

    lcm_url: str = "udpm://239.255.76.67:7667?ttl=0"
    command_channel: str = "IIWA_COMMAND"
    status_channel: str = "IIWA_STATUS"
    bus_period_s: float = 0.005
    status_timeout_s: float = 0.1
    first_status_timeout_s: float = 10.0
    #: The adapter never commands a joint farther than this from its last measured
    #: position (radians); keep it below the driver's own jump refusal threshold.
    max_command_jump_rad: float = 0.1
    #: 0: the planner process runs at normal priority; 1-99: its loop runs under
    #: SCHED_FIFO at this priority with memory locked (needs CAP_SYS_NICE; see
    #: :mod:`stap_drake.hardware.realtime`).
    realtime_priority: int = 0


#: LCM providers (the part of a URL before ``://``) that liblcm implements.
LCM_PROVIDERS = ("udpm", "memq", "file", "tcpq", "mpudpm")


def lcm_url_problem(url: str, where: str) -> str | None:
    """What is wrong with an LCM URL, in one line, or None.

    liblcm accepts any string and then only prints an error on its own stderr
    (an unknown provider, a bad multicast address) and delivers nothing, so
    the URL is checked here first: a known provider, and for ``udpm`` a
    multicast IPv4 address and a port.

    Args:
        url: e.g. ``udpm://239.255.76.67:7667?ttl=0`` or ``memq://``.
        where: the option or field name the message starts with.
    """
    provider, sep, rest = url.partition("://")
    if not sep or provider not in LCM_PROVIDERS:
        return (
            f"{where}: {url!r} is not an LCM URL; expected PROVIDER://..., PROVIDER one of "
            f"{', '.join(LCM_PROVIDERS)} (e.g. udpm://239.255.76.67:7667?ttl=0 or memq://)"
        )
    if provider in ("udpm", "mpudpm"):
        address = rest.split("?", 1)[0]
        if not address:  # liblcm's default group and port
            return None
        host, _, port = address.partition(":")
        try:
            ip = ipaddress.IPv4Address(host)
        except ValueError:
            return f"{where}: {url!r}: {host!r} is not an IPv4 address"
        if not ip.is_multicast:
            return f"{where}: {url!r}: {host} is not a multicast address (224.0.0.0/4)"
        if port and not (port.isdigit() and 0 < int(port) < 65536):
            return f"{where}: {url!r}: port {port!r} is not in 1-65535"
    return None


def check_priority(priority: int, where: str) -> str | None:
    """The problem with a requested real-time priority, in one line, or None.

    Args:
        priority: 0 (normal scheduling) or a ``SCHED_FIFO`` priority.
        where: the option or field name the message starts with.
    """
    if isinstance(priority, bool) or not isinstance(priority, int):
        return f"{where}: must be an integer, got {priority!r}"
    lo = os.sched_get_priority_min(os.SCHED_FIFO)
    hi = os.sched_get_priority_max(os.SCHED_FIFO)
    if priority != 0 and not lo <= priority <= hi:
        return (
            f"{where}: must be 0 (normal scheduling) or a SCHED_FIFO priority "
            f"{lo}-{hi}, got {priority}"
        )
    return None


def _positive(value, where: str) -> None:
    if not value > 0:
        raise ScenarioError(f"{where}: must be > 0, got {value}")


def _check_sim(hw: SimHardware, where: str) -> None:
    # Drake aborts the process on negative servo gains (set_controller_gains).
    if hw.kp is not None and not hw.kp > 0:
        raise ScenarioError(f"{where}.kp: must be > 0, got {hw.kp}")
    if hw.kd is not None and not hw.kd >= 0:
        raise ScenarioError(f"{where}.kd: must be >= 0, got {hw.kd}")
    _positive(hw.bus_period_s, f"{where}.bus_period_s")
    _positive(hw.plant_time_step_s, f"{where}.plant_time_step_s")


def _check_lcm(hw: LcmHardware, where: str) -> None:
    for name in ("bus_period_s", "status_timeout_s", "first_status_timeout_s"):
        value = getattr(hw, name)
        if not (math.isfinite(value) and value > 0):
            raise ScenarioError(f"{where}.{name}: must be a finite number > 0, got {value}")
    jump = hw.max_command_jump_rad
    if not (math.isfinite(jump) and jump > 0):
        raise ScenarioError(
            f"{where}.max_command_jump_rad: must be a finite number > 0, got {jump}"
        )
    if hw.status_timeout_s < hw.bus_period_s:
        raise ScenarioError(
            f"{where}.status_timeout_s: {hw.status_timeout_s} is shorter than "
            f"{where}.bus_period_s {hw.bus_period_s}; the status would always be stale"
        )
    for name in ("lcm_url", "command_channel", "status_channel"):
        if not getattr(hw, name):
            raise ScenarioError(f"{where}.{name}: must not be empty")
    if hw.command_channel == hw.status_channel:
        raise ScenarioError(f"{where}.command_channel: must differ from {where}.status_channel")
    problem = lcm_url_problem(hw.lcm_url, f"{where}.lcm_url") or check_priority(
        hw.realtime_priority, f"{where}.realtime_priority"
    )
    if problem:
        raise ScenarioError(problem)


def check_hardware(hw: SimHardware | LcmHardware, where: str = "hardware") -> None:
    """Checks the values that would otherwise fail only when the diagram is built.

    Args:
        hw: the hardware config.
        where: the field name the messages start with.

    Raises:
        ScenarioError: naming the first field of ``hw`` that is wrong.
    """
    if isinstance(hw, SimHardware):
        _check_sim(hw, where)
    elif isinstance(hw, LcmHardware):
        _check_lcm(hw, where)
    else:
        raise ScenarioError(f"{where}: unknown backend {type(hw).__name__}")
