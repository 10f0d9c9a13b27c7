"""Shared test inputs: earlier settings of the damper form, as overrides of its defaults,
and the avoidance's objects built from a whole scenario.

The damper form's defaults are the shipped ones; the tests compare them with the
settings they replaced (docs/AVOIDANCE.md, "what was tried"):

- ``DAMPERS_WITHOUT_SWEEP``: the braking dampers with a fixed 15 mm safety distance and
  no sweep dampers;
- ``FIXED_MARGIN``: the shipped form with a fixed 15 mm safety distance (not growing
  with the obstacle's speed).

Both keep the arm's response time (``damper_response_time_s``): ``t_r n^T v_o`` on top
of the 15 mm while an obstacle approaches.
"""

from stap_drake.avoidance.clearance import ClearanceModel
from stap_drake.avoidance.forms import Avoidance

DAMPERS_WITHOUT_SWEEP = (
    "{planner: {avoidance_form: damper, damper_safety_min_m: 0.015, damper_sweep_horizon_s: 0.0}}"
)
FIXED_MARGIN = "{planner: {avoidance_form: damper, damper_safety_min_m: 0.015}}"


def clearance_model(scenario) -> ClearanceModel:
    """The clearance model of a scenario's arm and obstacles."""
    return ClearanceModel(
        scenario.model, scenario.obstacles, scenario.ee_frame, scenario.planner.backend
    )


def avoidance(scenario) -> Avoidance:
    """The avoidance of a scenario (its planner parameters, arm and obstacles)."""
    return Avoidance(scenario.planner, scenario.model, scenario.obstacles, scenario.ee_frame)
