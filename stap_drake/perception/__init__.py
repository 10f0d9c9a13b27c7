"""Where the planner's target and obstacles come from: the scripts, or a camera.

:func:`make_perception` is the one factory, as :func:`stap_drake.hardware.
make_hardware_interface` is for the arm: the scenario's tagged ``perception``
field picks ``!Scripted`` (the exact scripted truth, the default) or
``!Camera`` (render, detect, filter) or ``!Lcm`` (a perception process's
estimates on a bus, :mod:`stap_drake.perception.lcm`). All export ``target_pose``,
``target_velocity`` and ``obstacles``; the camera also exports
``perception_status``, ``detections`` and the truth as ``truth.*``.
"""

from stap_drake.perception.config import Camera, Lcm, Scripted

__all__ = ["Camera", "Lcm", "Scripted", "make_perception", "system_name", "truth_port"]


def system_name(perception) -> str:
    """Name of the source subsystem in the run's diagram for a ``perception`` config."""
    return "perception" if isinstance(perception, Camera | Lcm) else "scripted_source"


def make_perception(
    perception, target, obstacles, controller_plant, *, model: str, ee_frame: str, track_attitude
):
    """Builds the source side of the diagram for a ``perception`` config.

    Args:
        perception: a ``Scripted`` or ``Camera`` (not modified).
        target, obstacles: the ``TargetSpec`` and ``ObstacleSpec`` list the
            scripts follow (the truth a camera sees).
        controller_plant: plant of the arm alone.
        model: the arm's model (a camera renders the arm, too).
        ee_frame: the end-effector frame (a camera's tracker starts at its pose).
        track_attitude: whether the planar target's attitude is tracked.

    Returns:
        A system with output ports ``target_pose``, ``target_velocity`` and
        ``obstacles``; a camera also has the input ``arm_positions``.
    """
    p = perception
    if isinstance(p, Scripted):
        from stap_drake.sources.scripted import make_scripted_source

        return make_scripted_source(target, obstacles)
    if isinstance(p, Camera):
        from stap_drake.perception.camera import CameraPerception

        return CameraPerception(
            p,
            target,
            obstacles,
            controller_plant,
            model=model,
            ee_frame=ee_frame,
            track_attitude=track_attitude,
        )
    if isinstance(p, Lcm):
        from stap_drake.perception.lcm.source import LcmPerception

        return LcmPerception(p, target, obstacles, controller_plant, ee_frame=ee_frame)
    raise TypeError(f"perception: unknown source {type(p).__name__}")


def truth_port(source, name: str):
    """The true ``name`` signal of a source: its ``truth.<name>`` port, else ``name``."""
    if source.HasOutputPort(f"truth.{name}"):
        return source.GetOutputPort(f"truth.{name}")
    return source.GetOutputPort(name)
