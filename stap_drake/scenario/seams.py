"""The parts of the planner and avoidance seams' configuration held here.

Each block below belongs to one seam's ``config`` module
(:mod:`stap_drake.planner.config`, :mod:`stap_drake.avoidance.config`) and
is replaced by that module's import once it holds the block; the scenario
then imports nothing above layer 3.
"""

import math

from stap_drake.errors import ScenarioError, check_positive


def _nonnegative(value, where):
    if not (math.isfinite(value) and value >= 0.0):
        raise ScenarioError(f"{where}: must be finite and >= 0, got {value}")


# ------------------------------------------------- avoidance seam: the avoidance fields
def check_avoidance_fields(p) -> None:
    """Raises ScenarioError naming the first wrong avoidance field of ``planner.*``.

    Args:
        p: the scenario's ``PlannerParams``.
    """
    for name in ("d_m_m", "avoidance_urgency_s", "passing_max_speed_rad_s"):
        check_positive(getattr(p, name), f"planner.{name}")
    if p.avoidance_form not in ("robust", "literal", "passing", "damper"):
        raise ScenarioError(
            f"planner.avoidance_form: {p.avoidance_form!r} is not robust/literal/passing/damper"
        )
    from stap_drake.numerics.params import PASSING_ESCAPES, PASSING_SPEED_BOUNDS

    if p.passing_escape not in PASSING_ESCAPES:
        raise ScenarioError(
            f"planner.passing_escape: {p.passing_escape!r} is not one of "
            f"{', '.join(PASSING_ESCAPES)}"
        )
    if p.passing_speed_bound not in PASSING_SPEED_BOUNDS:
        raise ScenarioError(
            f"planner.passing_speed_bound: {p.passing_speed_bound!r} is not one of "
            f"{', '.join(PASSING_SPEED_BOUNDS)}"
        )
    if not (math.isfinite(p.passing_normal_weight) and p.passing_normal_weight >= 1.0):
        raise ScenarioError(
            f"planner.passing_normal_weight: must be finite and >= 1, got {p.passing_normal_weight}"
        )
    if p.damper_pairs not in ("closest", "links"):
        raise ScenarioError(
            f"planner.damper_pairs: {p.damper_pairs!r} is not one of closest, links"
        )
    if p.damper_profile not in ("linear", "braking"):
        raise ScenarioError(
            f"planner.damper_profile: {p.damper_profile!r} is not one of linear, braking"
        )
    if not (math.isfinite(p.damper_brake_m_s2) and p.damper_brake_m_s2 > 0.0):
        raise ScenarioError(
            f"planner.damper_brake_m_s2: must be finite and > 0, got {p.damper_brake_m_s2}"
        )
    _nonnegative(p.damper_sweep_horizon_s, "planner.damper_sweep_horizon_s")
    if p.damper_nominal not in ("passing", "none"):
        raise ScenarioError(
            f"planner.damper_nominal: {p.damper_nominal!r} is not one of passing, none"
        )
    if not (
        math.isfinite(p.damper_safety_m)
        and math.isfinite(p.damper_influence_m)
        and 0.0 <= p.damper_safety_m < p.damper_influence_m
    ):
        raise ScenarioError(
            "planner.damper_safety_m: must be >= 0 and below planner.damper_influence_m, got "
            f"{p.damper_safety_m} and {p.damper_influence_m}"
        )
    if not (
        math.isfinite(p.damper_safety_min_m) and 0.0 <= p.damper_safety_min_m <= p.damper_safety_m
    ):
        raise ScenarioError(
            "planner.damper_safety_min_m: must be >= 0 and at most planner.damper_safety_m, "
            f"got {p.damper_safety_min_m} and {p.damper_safety_m}"
        )
    _nonnegative(p.damper_safety_time_s, "planner.damper_safety_time_s")
    _nonnegative(p.damper_accel_horizon_s, "planner.damper_accel_horizon_s")
    _nonnegative(p.damper_speed_m_s, "planner.damper_speed_m_s")
