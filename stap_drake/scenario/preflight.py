"""The checks that need the arm's model: joint count, target width, start inside the limits.

They run in one place, :func:`preflight`, which :func:`stap_drake.scenario.validate`
calls as a scenario is loaded, so a run refuses a scenario before it writes
anything (the command line exits with status 2).
"""

import math

from stap_drake.errors import ScenarioError
from stap_drake.scenario.yaml_check import first_line
from stap_drake.sources.config import check_motion, motion_size


def check_start_deg(q0_deg, plant, model: str, where: str = "q0_deg") -> None:
    """Raises ScenarioError unless a start configuration lies inside the joint limits.

    Args:
        q0_deg: joint angles in degrees, one per position of ``plant``.
        plant: finalized plant of the arm alone.
        model: the model's name, for the message.
        where: the field or option named in the message.
    """
    from pydrake.multibody.tree import JointIndex

    names = [""] * plant.num_positions()
    for i in range(plant.num_joints()):
        joint = plant.get_joint(JointIndex(i))
        for k in range(joint.num_positions()):
            names[joint.position_start() + k] = joint.name()
    lower, upper = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    for i, q in enumerate(q0_deg):
        if not math.isfinite(q):
            raise ScenarioError(f"{where}[{i}]: must be a finite number, got {q}")
        # 1e-9 rad: a start given exactly at a limit in degrees is inside.
        if not lower[i] - 1e-9 <= math.radians(q) <= upper[i] + 1e-9:
            raise ScenarioError(
                f"{where}[{i}]: {q:g} deg is outside the joint limits "
                f"[{math.degrees(lower[i]):.4g}, {math.degrees(upper[i]):.4g}] of model "
                f"{model!r} (joint {names[i]!r})"
            )


def _arm_plant(model: str, ee_frame: str):
    """The finalized plant of the arm alone, checked for the planner (end-effector frame,
    limits); ScenarioError naming ``model`` if it cannot be loaded."""
    from pydrake.multibody.plant import MultibodyPlant

    from stap_drake.models import add_arm, check_arm

    try:
        plant = MultibodyPlant(0.0)
        add_arm(plant, model)
        plant.Finalize()
        check_arm(plant, ee_frame, model)
    except Exception as e:
        raise ScenarioError(f"model: {first_line(e)}") from None
    return plant


def preflight(s, num_joints: int | None = None, target_size: int | None = None) -> int:
    """Checks ``s`` against its arm's model; returns the task size (3 planar, 6 spatial).

    Args:
        s: the scenario.
        num_joints, target_size: the arm's joint count and task size if already
            known (then the model is not loaded and the start is not checked
            against its limits; without ``target_size`` the target's own size
            is taken if it is a task's, else 3).

    Raises:
        ScenarioError: the model cannot be loaded, ``q0_deg`` has the wrong
            length or lies outside the joint limits, or the target's motion
            does not fit the task.
    """
    plant = None
    if num_joints is not None and target_size is None:
        n = motion_size(s.target.motion)
        target_size = n if n in (3, 6) else 3
    if num_joints is None:
        from stap_drake.task import is_planar_arm

        plant = _arm_plant(s.model, s.ee_frame)
        num_joints = plant.num_positions()
        target_size = 3 if is_planar_arm(plant) else 6
    if len(s.q0_deg) != num_joints:
        raise ScenarioError(
            f"q0_deg: expected {num_joints} joint angles for model {s.model!r}, got {len(s.q0_deg)}"
        )
    if plant is not None:
        check_start_deg(s.q0_deg, plant, s.model)
    check_motion(s.target.motion, target_size, "target.motion")
    return target_size
