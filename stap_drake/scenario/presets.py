"""The two named presets of the planner: ``recommended`` and ``paper``.

A scenario's ``preset:`` chooses the planner's defaults; the fields the YAML
sets itself override them (the file is loaded with ``yaml_load_typed`` on
``defaults=`` the preset's scenario).

- ``recommended`` (the default): the package's defaults, :class:`PlannerParams` as
  it stands: the robust form (docs/METHOD.md) and the damper form of avoidance, the
  one that holds on crossings it was not tuned on (docs/AVOIDANCE.md), for every
  model (the shipped arms and a user's URDF alike).
- ``paper``: the literal reproduction of the paper: eqs. 1-14 as printed
  (``form: literal``: no null-space damping, the S-function on the output, no limit
  shaping) and eq. 3 as printed (``avoidance_form: literal``), with Table 2's constant
  damping and the gains in millimetres (docs/METHOD.md, docs/REPRODUCTION.md).
"""

import dataclasses

from stap_drake.errors import ScenarioError
from stap_drake.planner.config import PlannerParams

#: The planner fields each preset sets; both presets name the same fields, so that
#: changing the preset changes each of them.
PRESETS = {
    "recommended": dict(
        form="robust",
        avoidance_form="damper",
        damping="constant",
        task_length_unit_m=0.001,
        integral_anti_windup=False,
        joint_centering_speed_rad_s=0.0,
    ),
    "paper": dict(
        form="literal",
        avoidance_form="literal",
        damping="constant",
        task_length_unit_m=0.001,
        integral_anti_windup=False,
        joint_centering_speed_rad_s=0.0,
    ),
}
#: The preset of a scenario that names none.
DEFAULT_PRESET = "recommended"


def check_preset(name, where: str = "preset") -> str:
    """``name`` if it is a preset, else a :class:`ScenarioError` naming ``where``."""
    if not isinstance(name, str) or name not in PRESETS:
        raise ScenarioError(f"{where}: {name!r} is not one of {', '.join(PRESETS)}")
    return name


def preset_planner(name: str, base: PlannerParams | None = None) -> PlannerParams:
    """The planner parameters of the preset ``name`` (on ``base``, default
    :class:`PlannerParams`)."""
    return dataclasses.replace(PlannerParams() if base is None else base, **PRESETS[name])


def switch_preset(planner: PlannerParams, old: str, new: str) -> PlannerParams:
    """``planner`` (loaded with the preset ``old``) with the preset ``new``: each field
    the presets set takes ``new``'s value where it still has ``old``'s (where the YAML
    did not set it to something else)."""
    changes = {k: v for k, v in PRESETS[new].items() if getattr(planner, k) == PRESETS[old][k]}
    return dataclasses.replace(planner, **changes)
