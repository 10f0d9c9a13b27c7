"""Glue for runs on the LCM hardware backend (used by the CLI)."""

from stap_drake.scenario import LcmHardware, Scenario


def prepare_lcm_run(scenario: Scenario):
    """``(lcm, before_start)`` for ``run_scenario``: the bus and the first-status wait."""
    from stap_drake.hardware.lcm_bus import make_lcm_run_hooks

    assert isinstance(scenario.hardware, LcmHardware)
    return make_lcm_run_hooks(scenario.hardware)


def lcm_metrics(scenario: Scenario, built, context, series) -> dict:
    """Status-age distribution and bus counters for summary.json."""
    from stap_drake.hardware.lcm_bus import hardware_counters, summarize_status_age

    counters = hardware_counters(built.hardware, context)
    out = summarize_status_age(
        series["t"],
        series["status_age_s"],
        status_timeout_s=scenario.hardware.status_timeout_s,
        rejected_messages=counters["rejected_messages"],
    )
    out["bus_counters"] = counters
    return out
