"""Wires the whole run: source -> planner -> hardware interface -> planner, plus Meshcat.

::

    scripted_source --target_pose, target_velocity, obstacles--> planner
    hardware_interface --arm.state_estimated, arm.status_valid--> planner
    planner --position_command, velocity_command--> hardware_interface
    arm.position_measured + obstacles --> scene (SceneGraph) --> Meshcat
"""

from dataclasses import dataclass

import numpy as np
from pydrake.geometry import Meshcat, MeshcatVisualizer, MeshcatVisualizerParams, Role, SceneGraph
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, VectorLogSink
from pydrake.systems.rendering import MultibodyPositionToGeometryPose

from stap_drake.avoidance.forms import make_avoidance
from stap_drake.baselines import BASELINE_LAWS, make_baseline_planner
from stap_drake.hardware import make_controller_plant, make_hardware_interface
from stap_drake.perception import make_perception, system_name, truth_port
from stap_drake.planner import StapPlanner
from stap_drake.scenario import Scenario
from stap_drake.scene import SceneModel, ScenePositions
from stap_drake.visualization import TargetAndTrail


@dataclass
class BuiltDiagram:
    """The diagram and the handles a runner needs (all owned by ``diagram``)."""

    diagram: Diagram
    planner: StapPlanner
    hardware: Diagram
    source: object  # ScriptedSource, or CameraPerception (stap_drake.perception)
    controller_plant: object
    logs: dict[str, VectorLogSink]
    visualizer: MeshcatVisualizer | None
    deadline_monitor: object = None


def build_diagram(
    scenario: Scenario,
    *,
    meshcat: Meshcat | None = None,
    lcm=None,
    log_period_s: float | None = None,
    realtime_rate: float | None = None,
) -> BuiltDiagram:
    """Builds the planner diagram for ``scenario``.

    Args:
        scenario: the scenario (not modified).
        meshcat: where to draw, or None for no visualisation.
        lcm: a ``DrakeLcm`` for the LCM hardware backend.
        log_period_s: sampling period of the loggers (default: planner period).
        realtime_rate: for paced runs, adds a deadline monitor at this rate.

    Returns:
        A :class:`BuiltDiagram`.
    """
    builder = DiagramBuilder()
    controller_plant = make_controller_plant(scenario.model)
    s = controller_plant.num_positions()
    params = scenario.planner
    period = params.period_s if log_period_s is None else log_period_s

    hardware = builder.AddNamedSystem(
        "hardware_interface",
        make_hardware_interface(scenario.hardware, scenario.model, controller_plant, lcm=lcm),
    )
    source = builder.AddNamedSystem(
        system_name(scenario.perception),
        make_perception(
            scenario.perception,
            scenario.target,
            scenario.obstacles,
            controller_plant,
            model=scenario.model,
            ee_frame=scenario.ee_frame,
            track_attitude=scenario.track_attitude,
        ),
    )
    if source.HasInputPort("arm_positions"):  # a camera sees the arm, too
        builder.Connect(
            hardware.GetOutputPort("arm.position_measured"), source.GetInputPort("arm_positions")
        )
    avoidance = make_avoidance(
        scenario.planner, scenario.model, scenario.obstacles, scenario.ee_frame
    )
    if params.law in BASELINE_LAWS:
        # A baseline (e.g. Drake's differential IK) with the planner's port names.
        planner_system = make_baseline_planner(
            params.law,
            controller_plant,
            params,
            model=scenario.model,
            obstacles=scenario.obstacles,
            num_obstacles=len(scenario.obstacles),
            track_attitude=scenario.track_attitude,
            ee_frame=scenario.ee_frame,
        )
    else:
        planner_system = StapPlanner(
            controller_plant,
            params,
            num_obstacles=len(scenario.obstacles),
            avoidance=avoidance,
            track_attitude=scenario.track_attitude,
            ee_frame=scenario.ee_frame,
        )
    planner = builder.AddNamedSystem("planner", planner_system)
    builder.Connect(
        hardware.GetOutputPort("arm.state_estimated"), planner.GetInputPort("measured_state")
    )
    builder.Connect(
        hardware.GetOutputPort("arm.status_valid"), planner.GetInputPort("status_valid")
    )
    for name in ("target_pose", "target_velocity", "obstacles"):
        builder.Connect(source.GetOutputPort(name), planner.GetInputPort(name))
    builder.Connect(
        planner.GetOutputPort("position_command"), hardware.GetInputPort("arm.position")
    )
    builder.Connect(
        planner.GetOutputPort("velocity_command"), hardware.GetInputPort("arm.velocity")
    )

    logs = {
        "state": LogVectorOutput(hardware.GetOutputPort("arm.state_estimated"), builder, period),
        "q_d": LogVectorOutput(planner.GetOutputPort("position_command"), builder, period),
        "qdot_d": LogVectorOutput(planner.GetOutputPort("velocity_command"), builder, period),
        "diagnostics": LogVectorOutput(planner.GetOutputPort("diagnostics"), builder, period),
        # The truth: what tracking error and clearance are measured against.
        "target": LogVectorOutput(truth_port(source, "target_pose"), builder, period),
        "status_age": LogVectorOutput(hardware.GetOutputPort("arm.status_age_s"), builder, period),
    }
    if scenario.obstacles:
        logs["obstacles"] = LogVectorOutput(truth_port(source, "obstacles"), builder, period)
    if source.HasOutputPort("perception_status"):  # what the planner saw, and how fresh
        for key, port in (
            ("target_estimate", "target_pose"),
            ("target_velocity_estimate", "target_velocity"),
            ("perception_status", "perception_status"),
        ):
            logs[key] = LogVectorOutput(source.GetOutputPort(port), builder, period)
        if scenario.obstacles:
            logs["obstacles_estimate"] = LogVectorOutput(
                source.GetOutputPort("obstacles"), builder, period
            )
    for name, sink in logs.items():
        sink.set_name(f"log_{name}")

    visualizer = None
    # Drawing must not change the run: a publish period that is a whole
    # number of planner periods never splits an integration step.
    vis_period = params.period_s * max(
        1, round(1.0 / (scenario.visualization.frames_per_second * params.period_s))
    )
    task = planner_system.task
    if meshcat is not None:
        if task.name == "planar":
            # Look down on the arm's plane (slightly tilted: three.js keeps +z up).
            meshcat.SetCameraPose(
                camera_in_world=[0.2, -0.45, 0.85], target_in_world=[0.2, 0.12, 0.0]
            )
        else:
            # A spatial arm: an oblique 3-D view from the front right, above the
            # shoulder, framing the arm's reach around its base.
            reach = _reach_m(controller_plant)
            meshcat.SetCameraPose(
                camera_in_world=[1.6 * reach, -1.5 * reach, 1.1 * reach],
                target_in_world=[0.25 * reach, 0.0, 0.4 * reach],
            )
        scene_graph = builder.AddNamedSystem("scene_graph", SceneGraph())
        scene = SceneModel(scenario.model, scenario.obstacles, scene_graph)
        positions = builder.AddNamedSystem("scene_positions", ScenePositions(scene, s))
        to_pose = builder.AddNamedSystem(
            "scene_poses", MultibodyPositionToGeometryPose(scene.plant)
        )
        builder.Connect(
            hardware.GetOutputPort("arm.position_measured"), positions.GetInputPort("arm_positions")
        )
        builder.Connect(truth_port(source, "obstacles"), positions.GetInputPort("obstacles"))
        builder.Connect(positions.get_output_port(), to_pose.get_input_port())
        builder.Connect(
            to_pose.get_output_port(), scene_graph.get_source_pose_port(scene.plant.get_source_id())
        )
        vis_params = MeshcatVisualizerParams(role=Role.kIllustration, publish_period=vis_period)
        visualizer = MeshcatVisualizer.AddToBuilder(builder, scene_graph, meshcat, vis_params)
        marks = builder.AddNamedSystem(
            "target_and_trail",
            TargetAndTrail(
                meshcat,
                task,
                duration_s=scenario.duration_s,
                trail_points=scenario.visualization.trail_points,
                period_s=vis_period,
            ),
        )
        builder.Connect(truth_port(source, "target_pose"), marks.GetInputPort("target_pose"))
        builder.Connect(
            hardware.GetOutputPort("arm.position_measured"), marks.GetInputPort("arm_positions")
        )
        if source.HasOutputPort("detections"):  # draw what the camera sees
            from stap_drake.perception.view import add_camera_view

            add_camera_view(
                builder,
                source,
                meshcat,
                scenario.perception,
                scenario.target,
                scenario.obstacles,
                vis_period,
            )

    deadline_monitor = None
    if realtime_rate:
        from stap_drake.hardware.lcm.deadline import DeadlineMonitor

        deadline_monitor = builder.AddSystem(
            DeadlineMonitor(params.period_s, realtime_rate=realtime_rate)
        )

    diagram = builder.Build()
    diagram.set_name("stap_drake")
    return BuiltDiagram(
        diagram, planner, hardware, source, controller_plant, logs, visualizer, deadline_monitor
    )


def _reach_m(plant) -> float:
    """Farthest body origin from the world origin with all joints at zero, m (>= 0.3)."""
    ctx = plant.CreateDefaultContext()
    far = max(
        float(np.linalg.norm(plant.get_body(BodyIndex(i)).EvalPoseInWorld(ctx).translation()))
        for i in range(plant.num_bodies())
    )
    return max(far, 0.3)


def initial_positions(scenario: Scenario) -> np.ndarray:
    """The scenario's start configuration in rad."""
    return np.radians(np.asarray(scenario.q0_deg, dtype=float))
