"""Where the planner's target and obstacles come from: the scripts, or a camera.

:func:`make_perception` is the one factory, as :func:`stap_drake.hardware.
make_hardware_interface` is for the arm: the scenario's tagged ``perception``
field picks ``!Scripted`` (the exact scripted truth, the default) or
``!Camera`` (render, detect, filter). Both export ``target_pose``,
``target_velocity`` and ``obstacles``; the camera also exports
``perception_status``, ``detections`` and the truth as ``truth.*``.
"""

from stap_drake.perception.config import Camera, Scripted

__all__ = ["Camera", "Scripted", "make_perception", "system_name", "truth_port"]


def system_name(scenario) -> str:
    """Name of the source subsystem in the run's diagram."""
    return "perception" if isinstance(scenario.perception, Camera) else "scripted_source"


def make_perception(scenario, controller_plant):
    """Builds the source side of the diagram for ``scenario.perception``.

    Args:
        scenario: the scenario (not modified).
        controller_plant: plant of the arm alone.

    Returns:
        A system with output ports ``target_pose``, ``target_velocity`` and
        ``obstacles``; a camera also has the input ``arm_positions``.
    """
    p = scenario.perception
    if isinstance(p, Scripted):
        from stap_drake.sources.scripted import make_scripted_source

        return make_scripted_source(scenario.target, scenario.obstacles)
    if isinstance(p, Camera):
        from stap_drake.perception.camera import CameraPerception

        return CameraPerception(scenario, controller_plant)
    raise TypeError(f"perception: unknown source {type(p).__name__}")


def truth_port(source, name: str):
    """The true ``name`` signal of a source: its ``truth.<name>`` port, else ``name``."""
    if source.HasOutputPort(f"truth.{name}"):
        return source.GetOutputPort(f"truth.{name}")
    return source.GetOutputPort(name)
