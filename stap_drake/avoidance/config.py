"""The avoidance's part of the planner parameters: its choice lists and its checks.

The fields live on ``PlannerParams`` (the YAML keeps them under ``planner:``);
this module names the values each choice may take, once, and checks them with
the messages the scenario loader shows (the field's dotted path first).
"""

import math

from stap_drake.errors import ScenarioError

#: The selectable forms (``PlannerParams.avoidance_form``).
AVOIDANCE_FORMS = ("robust", "literal", "damper")
#: The damper form's braking allowance (``PlannerParams.damper_brake``).
DAMPER_BRAKES = ("capacity", "constant")


def _positive(value, where):
    if not value > 0:
        raise ScenarioError(f"{where}: must be > 0, got {value}")


def _nonnegative(value, where):
    if not (math.isfinite(value) and value >= 0.0):
        raise ScenarioError(f"{where}: must be finite and >= 0, got {value}")


def _choice(value, choices, where):
    if value not in choices:
        raise ScenarioError(f"{where}: {value!r} is not one of {', '.join(choices)}")


def check_avoidance(params, where: str = "planner") -> None:
    """Checks the avoidance fields of ``params`` (a ``PlannerParams``).

    Args:
        params: the planner parameters.
        where: the dotted path of ``params`` in the scenario, for the messages.

    Raises:
        ScenarioError: naming the first bad field.
    """
    p = params
    _positive(p.d_m_m, f"{where}.d_m_m")
    if p.avoidance_form not in AVOIDANCE_FORMS:
        raise ScenarioError(
            f"{where}.avoidance_form: {p.avoidance_form!r} is not robust/literal/damper"
        )
    if not (math.isfinite(p.damper_brake_m_s2) and p.damper_brake_m_s2 > 0.0):
        raise ScenarioError(
            f"{where}.damper_brake_m_s2: must be finite and > 0, got {p.damper_brake_m_s2}"
        )
    _nonnegative(p.damper_sweep_horizon_s, f"{where}.damper_sweep_horizon_s")
    if not (
        math.isfinite(p.damper_safety_m)
        and math.isfinite(p.damper_influence_m)
        and 0.0 <= p.damper_safety_m < p.damper_influence_m
    ):
        raise ScenarioError(
            f"{where}.damper_safety_m: must be >= 0 and below {where}.damper_influence_m, got "
            f"{p.damper_safety_m} and {p.damper_influence_m}"
        )
    if not (
        math.isfinite(p.damper_safety_min_m) and 0.0 <= p.damper_safety_min_m <= p.damper_safety_m
    ):
        raise ScenarioError(
            f"{where}.damper_safety_min_m: must be >= 0 and at most {where}.damper_safety_m, "
            f"got {p.damper_safety_min_m} and {p.damper_safety_m}"
        )
    for name in (
        "damper_safety_time_s",
        "damper_response_time_s",
        "damper_accel_horizon_s",
        "damper_obstacle_accel_m_s2",
        "damper_obstacle_velocity_std_m_s",
    ):
        _nonnegative(getattr(p, name), f"{where}.{name}")
    _choice(p.damper_brake, DAMPER_BRAKES, f"{where}.damper_brake")
    if not (math.isfinite(p.damper_capacity_share) and 0.0 < p.damper_capacity_share <= 1.0):
        raise ScenarioError(
            f"{where}.damper_capacity_share: must be in (0, 1], got {p.damper_capacity_share}"
        )
