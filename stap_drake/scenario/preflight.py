"""The checks that need the arm's model: joint count, target width, start inside the limits.

They run in one place, :func:`preflight`, which :func:`stap_drake.scenario.validate`
calls as a scenario is loaded, so a run refuses a scenario before it writes
anything (the command line exits with status 2).

:func:`out_of_reach` is the one check that is a warning, not an error (``stap-drake
simulate`` prints it, and refuses the scenario with ``--strict``): a static target
farther from the arm's first joint than :func:`reach_bound` allows.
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


def reach_bound(plant, ee_frame: str, q=None):
    """``(origin, bound)``: no pose of the arm puts ``ee_frame`` farther than ``bound`` (m)
    from ``origin``, the first joint's position in the world.

    Along the chain from the world to the end-effector frame, consecutive joints'
    origins are fixed in the link between them (a revolute joint's origin lies on its
    axis and does not move as it turns), so their distances do not depend on ``q``:
    their sum, with the end-effector frame as the last point, bounds the distance.
    A prismatic joint adds its travel (``upper - lower``; infinite without limits).

    Args:
        plant: the finalized plant of the arm alone.
        ee_frame: the end-effector frame's name.
        q: the configuration to measure the distances at (default: zeros, clipped
            into the limits).
    """
    import numpy as np
    from pydrake.multibody.tree import PrismaticJoint

    frame = plant.GetFrameByName(ee_frame)
    context = plant.CreateDefaultContext()
    if q is None:
        q = np.clip(
            np.zeros(plant.num_positions()),
            plant.GetPositionLowerLimits(),
            plant.GetPositionUpperLimits(),
        )
    plant.SetPositions(context, q)
    joints = [plant.get_joint(i) for i in plant.GetJointIndices()]
    chain = []
    body = frame.body()
    while body.index() != plant.world_body().index():
        joint = next((j for j in joints if j.child_body().index() == body.index()), None)
        if joint is None:
            break
        chain.append(joint)
        body = joint.parent_body()
    chain.reverse()
    moving = [j for j in chain if j.num_positions() > 0]
    if not moving:
        return frame.CalcPoseInWorld(context).translation(), 0.0
    points = [j.frame_on_child().CalcPoseInWorld(context).translation() for j in moving]
    points.append(frame.CalcPoseInWorld(context).translation())
    bound = sum(float(np.linalg.norm(b - a)) for a, b in zip(points, points[1:], strict=False))
    for j in moving:
        if isinstance(j, PrismaticJoint):
            bound += float(j.position_upper_limits()[0] - j.position_lower_limits()[0])
    return points[0], bound


def target_distance(x_target, origin, target_size: int) -> float:
    """The distance of a target's position from ``origin`` (m): in 3-D for a spatial
    target, in the plane (x, y) for a planar one, which a projection only shortens."""
    import numpy as np

    k = 3 if target_size == 6 else 2
    return float(np.linalg.norm(np.asarray(x_target[:k], dtype=float) - np.asarray(origin)[:k]))


def out_of_reach(s) -> str | None:
    """One line if ``s``'s static target lies beyond :func:`reach_bound` (no pose reaches
    it), else None (a moving target, or one within the bound, which may still be out of
    reach: the bound is an upper one)."""
    from stap_drake.sources.config import Static
    from stap_drake.task import is_planar_arm

    if not isinstance(s.target.motion, Static):
        return None
    plant = _arm_plant(s.model, s.ee_frame)
    origin, bound = reach_bound(plant, s.ee_frame)
    size = 3 if is_planar_arm(plant) else 6
    d = target_distance(s.target.motion.position, origin, size)
    if d <= bound:
        return None
    return (
        f"target.motion: the target is {d:.3f} m from the first joint of model {s.model!r},"
        f" beyond its reach ({bound:.3f} m, the sum of its link lengths): the arm will stop"
        " at the closest pose it can reach"
    )
