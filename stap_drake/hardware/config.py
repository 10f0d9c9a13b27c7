"""What the hardware seam's configuration is checked with, below the scenario.

The LCM backend's bus settings and the real-time priority are checked here,
where the scenario's validation can reach them without importing the
backends themselves (:mod:`stap_drake.hardware.lcm_bus`,
:mod:`stap_drake.hardware.realtime`), which use the same checks.
"""

import ipaddress
import math
import os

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


def check_config(config) -> None:
    """Raises ValueError naming the ``hardware.*`` field of ``config`` (an
    ``LcmHardware``) that is wrong."""
    for name in ("bus_period_s", "status_timeout_s", "first_status_timeout_s"):
        value = getattr(config, name)
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"hardware.{name}: must be a finite number > 0, got {value}")
    jump = config.max_command_jump_rad
    if not (math.isfinite(jump) and jump > 0):
        raise ValueError(f"hardware.max_command_jump_rad: must be a finite number > 0, got {jump}")
    if config.status_timeout_s < config.bus_period_s:
        raise ValueError(
            f"hardware.status_timeout_s: {config.status_timeout_s} is shorter than "
            f"hardware.bus_period_s {config.bus_period_s}; the status would always be stale"
        )
    for name in ("lcm_url", "command_channel", "status_channel"):
        if not getattr(config, name):
            raise ValueError(f"hardware.{name}: must not be empty")
    if config.command_channel == config.status_channel:
        raise ValueError("hardware.command_channel: must differ from hardware.status_channel")
    problem = lcm_url_problem(config.lcm_url, "hardware.lcm_url")
    if problem:
        raise ValueError(problem)


def check_priority(priority: int, where: str) -> str | None:
    """The problem with a requested priority, in one line, or None.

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
