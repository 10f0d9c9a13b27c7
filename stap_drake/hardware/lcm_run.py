"""Glue for runs on the LCM hardware backend (used by the CLI)."""

from stap_drake.hardware.config import LcmHardware


def prepare_lcm_run(config: LcmHardware):
    """``(lcm, before_start)`` for ``run_scenario``: the bus and the first-status wait.

    Args:
        config: the scenario's ``hardware``.
    """
    from stap_drake.hardware.lcm.factory import make_lcm_run_hooks

    assert isinstance(config, LcmHardware)
    return make_lcm_run_hooks(config)


def lcm_metrics(config: LcmHardware, built, context, series) -> dict:
    """Status-age distribution and bus counters for summary.json.

    Args:
        config: the scenario's ``hardware``.
        built: the run's ``BuiltDiagram`` (its ``hardware`` is the LCM interface).
        context: the root context after the run.
        series: the logged series (``t``, ``status_age_s``).
    """
    from stap_drake.hardware.lcm.factory import hardware_counters, summarize_status_age

    counters = hardware_counters(built.hardware, context)
    out = summarize_status_age(
        series["t"],
        series["status_age_s"],
        status_timeout_s=config.status_timeout_s,
        rejected_messages=counters["rejected_messages"],
    )
    out["bus_counters"] = counters
    return out
