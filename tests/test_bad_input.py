"""Every class of bad input the project rejects, through the command line, one row each.

For each row the command must exit 2 with exactly one stderr line that starts
with ``<prog>: error:`` and contains every needle (the field, the value, ...),
print no traceback and nothing on stdout, and leave ``--out`` empty or absent.

**Adding a class is one tuple in ROWS**: ``(id, argv, needles)`` or
``(id, argv, needles, files)``.

- ``argv``: the ``stap-drake`` arguments. ``sim(text)`` is
  ``simulate diagrams/fig8.yaml --scenario-text TEXT``. ``{tmp}`` in any
  argument is replaced by a fresh folder, into which ``files``
  (``{name: content}``) are written first. Commands that take ``--out`` get
  ``--out {tmp}/out`` appended unless the row names its own ``--out``.
- ``needles``: substrings the one error line must contain.

The rows run in process (``cli.main``) for speed; ``test_process_rows`` runs a
few of them as real processes (exit status and stderr bytes of the process).
"""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from stap_drake import cli

REPO = Path(__file__).resolve().parent.parent
FIG8 = str(REPO / "diagrams" / "fig8.yaml")
FIG5 = str(REPO / "diagrams" / "fig5.yaml")
TAKES_OUT = {"simulate", "compare", "sweep", "crossings"}
PREFIX = {"arm-driver": "arm-driver: error: "}  # others: "stap-drake: error: "


def sim(text: str) -> list[str]:
    """``simulate fig8.yaml --scenario-text TEXT``."""
    return ["simulate", FIG8, "--scenario-text", text]


def sweep(*argv: str) -> list[str]:
    return ["sweep", FIG5, "--scenario-text", "{duration_s: 0.05}", *argv]


def compare(*argv: str) -> list[str]:
    return ["compare", FIG8, "--scenario-text", "{duration_s: 0.05}", *argv]


def driver(*argv: str) -> list[str]:
    return ["arm-driver", "--lcm-url", "memq://", "--duration", "0.05", *argv]


def crossings(*argv: str) -> list[str]:
    return ["crossings", "--n", "1", "--jobs", "1", *argv]


BAD_FILE = ["simulate", "{tmp}/bad.yaml"]
Q0_400 = "{q0_deg: [400, 0, 0, 0, 0, 0, 0]}"
IIWA = "{model: iiwa14, q0_deg: [0, 30, 0, -60, 0, 60, 0]"
IIWA_TARGET = "target: {motion: !Static {position: [0.5, 0.1, 0.6, 0, 3.1416, 0]}}"
# Two joints with position and velocity limits but no drake:acceleration.
NO_LIMITS_URDF = """<?xml version="1.0"?>
<robot name="nolimits">
  <link name="base"/><link name="l1"/><link name="ee"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="ee"/>
    <origin xyz="0.1 0 0"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
</robot>
"""
# Two joints without any <limit> (the driver's clamp has nothing to clamp to).
NO_JOINT_LIMITS_URDF = """<?xml version="1.0"?>
<robot name="unlimited">
  <link name="base"/><link name="l1"/><link name="ee"/>
  <joint name="j1" type="continuous"><parent link="base"/><child link="l1"/>
    <axis xyz="0 0 1"/></joint>
  <joint name="j2" type="continuous"><parent link="l1"/><child link="ee"/>
    <origin xyz="0.1 0 0"/><axis xyz="0 0 1"/></joint>
</robot>
"""
# Full limits, but a <transmission> on the first joint only: the simulated drivers
# would servo one joint of two.
PART_ACTUATED_URDF = """<?xml version="1.0"?>
<robot name="part" xmlns:drake="http://drake.mit.edu">
  <link name="base"/><link name="l1"/><link name="ee"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="1" velocity="1" drake:acceleration="5"/></joint>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="ee"/>
    <origin xyz="0.1 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1" drake:acceleration="5"/></joint>
  <transmission name="t1" type="SimpleTransmission"><actuator name="m1"/><joint name="j1"/>
    <mechanicalReduction>1</mechanicalReduction></transmission>
</robot>
"""

ROWS = [
    # --- scenario schema (yaml_load_typed plus the path-aware checks) ---
    ("unknown_key", sim("{bogus_key: 1}"), ["bogus_key", "unknown field"]),
    (
        "unknown_nested_key_text",
        sim("{planner: {avodance: 1}}"),
        ["planner.avodance", "unknown field", "avoidance"],
    ),
    (
        "unknown_nested_key_in_file",
        BAD_FILE,
        ["bad.yaml", "line 2, column 3", "planner.k_aa", "unknown field"],
        {"bad.yaml": "planner:\n  k_aa: 1.0\n"},
    ),
    (
        "unknown_key_in_list_item",
        sim("{obstacles: [{name: a}, {motion: !Circle {radiuss: 1}}]}"),
        ["obstacles[1].motion.radiuss", "radius_m"],
    ),
    (
        "repeated_key",
        sim("{planner: {k_a: 5, k_r: 1, k_a: 6}}"),
        ["line 1, column 28", "planner.k_a: repeated key"],
    ),
    ("not_a_number", sim("{planner: {k_a: abc}}"), ["planner.k_a", "number", "abc"]),
    ("list_for_a_number", sim("{duration_s: [1, 2]}"), ["duration_s", "number", "list"]),
    ("not_a_bool", sim("{track_attitude: 1}"), ["track_attitude", "true or false"]),
    ("not_a_mapping", sim("{planner: 3}"), ["planner", "mapping"]),
    ("root_not_a_mapping", sim("5"), ["--scenario-text", "mapping"]),
    # --- tagged fields: the tags allowed, by name ---
    (
        "unknown_motion_tag",
        sim("{target: {motion: !Teleport {}}}"),
        [
            "target.motion: unknown tag !Teleport; "
            "expected one of !Static, !ConstantVelocity, !Waypoints, !Circle"
        ],
    ),
    (
        "unknown_hardware_tag",
        sim("{hardware: !FooHardware {}}"),
        ["hardware: unknown tag !FooHardware; expected one of !SimHardware, !LcmHardware"],
    ),
    (
        "unknown_shape_tag",
        sim("{obstacles: [{shape: !Box {}}]}"),
        ["obstacles[0].shape: unknown tag !Box; expected one of !Sphere, !Cylinder"],
    ),
    ("tag_on_untagged_field", sim("{planner: !Fast {}}"), ["planner", "no tag", "!Fast"]),
    # --- YAML syntax: line and column ---
    (
        "malformed_yaml_text",
        sim("{duration_s: [1, 2"),
        ["--scenario-text", "line 1, column 19", "flow sequence"],
    ),
    (
        "malformed_yaml_file",
        BAD_FILE,
        ["bad.yaml", "line 2, column 6", "mapping values are not allowed"],
        {"bad.yaml": "duration_s: 5\n  bad: : x\n"},
    ),
    # --- files and named entries ---
    (
        "missing_file",
        ["simulate", "{tmp}/no_such_scenario.yaml"],
        ["no_such_scenario.yaml", "not found"],
    ),
    (
        "unknown_scenario_name",
        ["simulate", "{tmp}/named.yaml", "--scenario-name", "nothere"],
        ["--scenario-name", "nothere", "short"],
        {"named.yaml": "short:\n  duration_s: 0.05\n"},
    ),
    # --- values (scenario.validate) ---
    ("wrong_joint_count", sim("{q0_deg: [1, 2, 3]}"), ["q0_deg", "expected 7", "got 3"]),
    (
        "q0_outside_joint_limits",
        sim(Q0_400),
        ["q0_deg[0]: 400 deg is outside the joint limits [-170, 170] of model 'planar7'"],
    ),
    ("unknown_model", sim("{model: nosuch}"), ["model", "nosuch", "planar7"]),
    ("nan_number", sim("{duration_s: .nan}"), ["duration_s", "finite"]),
    ("inf_in_list", sim("{q0_deg: [0, 0, 0, .inf, 0, 0, 0]}"), ["q0_deg[3]", "finite"]),
    (
        "inf_nested_in_file",
        BAD_FILE,
        ["planner.k_a", "finite"],
        {"bad.yaml": "planner:\n  k_a: -.inf\n"},
    ),
    ("non_positive_duration", sim("{duration_s: 0}"), ["duration_s", "> 0"]),
    ("negative_gain", sim("{planner: {k_r: -1}}"), ["planner.k_r", ">= 0"]),
    ("limit_fraction_range", sim("{planner: {limit_fraction: 1.5}}"), ["planner.limit_fraction"]),
    ("bad_law", sim("{planner: {law: sta_bogus}}"), ["planner.law", "sta_bogus"]),
    ("bad_form", sim("{planner: {form: sloppy}}"), ["planner.form", "sloppy"]),
    ("bad_preset", sim("{preset: fastest}"), ["preset", "'fastest'", "recommended, paper"]),
    (
        "bad_avoidance_form",
        sim("{planner: {avoidance_form: maybe}}"),
        ["planner.avoidance_form", "maybe"],
    ),
    ("bad_backend", sim("{planner: {backend: cuda}}"), ["planner.backend", "cuda"]),
    (
        "bad_attitude_branch",
        sim("{planner: {attitude_branch: longest}}"),
        ["planner.attitude_branch", "longest", "limit_aware"],
    ),
    (
        "bad_damping",
        sim("{planner: {damping: bogus}}"),
        ["planner.damping", "bogus", "error_scaled"],
    ),
    (
        "damper_safety_beyond_influence",
        sim("{planner: {damper_safety_m: 0.2, damper_influence_m: 0.1}}"),
        ["planner.damper_safety_m", "damper_influence_m", "0.2"],
    ),
    (
        "damper_safety_min_above_max",
        sim("{planner: {damper_safety_min_m: 0.02}}"),
        ["planner.damper_safety_min_m", "damper_safety_m", "0.02", "0.015"],
    ),
    (
        "negative_damper_safety_time",
        sim("{planner: {damper_safety_time_s: -0.1}}"),
        ["planner.damper_safety_time_s", ">= 0", "-0.1"],
    ),
    (
        "negative_damper_response_time",
        sim("{planner: {damper_response_time_s: -0.04}}"),
        ["planner.damper_response_time_s", ">= 0", "-0.04"],
    ),
    (
        "negative_damper_sweep_horizon",
        sim("{planner: {damper_sweep_horizon_s: -1.0}}"),
        ["planner.damper_sweep_horizon_s", ">= 0", "-1.0"],
    ),
    (
        "negative_obstacle_velocity_std",
        sim("{planner: {damper_obstacle_velocity_std_m_s: -0.005}}"),
        ["planner.damper_obstacle_velocity_std_m_s", ">= 0", "-0.005"],
    ),
    (
        "negative_damper_accel_horizon",
        sim("{planner: {damper_accel_horizon_s: -1}}"),
        ["planner.damper_accel_horizon_s", ">= 0", "-1"],
    ),
    (
        "zero_damper_brake",
        sim("{planner: {damper_brake_m_s2: 0}}"),
        ["planner.damper_brake_m_s2", "> 0", "0"],
    ),
    (
        "target_vector_length",
        sim("{target: {motion: !Static {position: [0.2, 0.3]}}}"),
        ["target.motion.position", "expected 3", "got 2"],
    ),
    # --- spatial arms and bring-your-own models ---
    (
        "spatial_target_wrong_length",
        sim(IIWA + ", target: {motion: !Static {position: [0.5, 0.1, 0.6]}}}"),
        ["target.motion.position", "expected 6", "got 3"],
    ),
    (
        "unknown_ee_frame",
        sim(IIWA + ", ee_frame: tool0, " + IIWA_TARGET + "}"),
        ["model", "no frame named 'tool0'", "ee_frame", "iiwa_link_7"],
    ),
    (
        "model_without_acceleration_limits",
        sim("{model: '{tmp}/nolimits.urdf', q0_deg: [0, 0]}"),
        ["model", "nolimits.urdf", "no finite acceleration limit"],
        {"nolimits.urdf": NO_LIMITS_URDF},
    ),
    (
        "model_partly_actuated",
        sim("{model: '{tmp}/part.urdf', q0_deg: [0, 0]}"),
        ["model", "part.urdf", "joint 'j2' has no actuator", "<transmission>"],
        {"part.urdf": PART_ACTUATED_URDF},
    ),
    (
        "driver_model_without_joint_limits",
        driver("--model", "{tmp}/unlimited.urdf"),
        ["--model", "unlimited.urdf", "no finite position limit", "--allow-unlimited-joints"],
        {"unlimited.urdf": NO_JOINT_LIMITS_URDF},
    ),
    ("unknown_model_lists_shipped", sim("{model: iiwa15}"), ["model", "iiwa15", "iiwa14, planar7"]),
    ("model_file_missing", sim("{model: '{tmp}/arm.urdf'}"), ["model", "arm.urdf", "not found"]),
    (
        "driver_unknown_model",
        driver("--model", "iiwa15"),
        ["iiwa15", "iiwa14, planar7"],
    ),
    (
        "waypoint_times_not_increasing",
        sim("{target: {motion: !Waypoints {times_s: [1, 1], points: [[0, 0, 0], [0, 0, 0]]}}}"),
        ["target.motion.times_s", "increasing"],
    ),
    (
        "circle_radius",
        sim("{target: {motion: !Circle {radius_m: 0}}}"),
        ["target.motion.radius_m", "> 0"],
    ),
    (
        "obstacle_name_twice",
        sim("{obstacles: [{name: a}, {name: a}]}"),
        ["obstacles[1].name", "twice"],
    ),
    (
        "obstacle_radius",
        sim("{obstacles: [{shape: !Sphere {radius_m: -0.01}}]}"),
        ["obstacles[0].shape.radius_m", "> 0"],
    ),
    (
        "bus_period",
        sim("{hardware: !SimHardware {bus_period_s: 0}}"),
        ["hardware.bus_period_s", "> 0"],
    ),
    (
        "cylinder_length",
        sim("{obstacles: [{shape: !Cylinder {length_m: 0}}]}"),
        ["obstacles[0].shape.length_m", "> 0"],
    ),
    # --- capsule obstacles ---
    (
        "capsule_length",
        sim("{obstacles: [{shape: !Capsule {length_m: 0}}]}"),
        ["obstacles[0].shape.length_m", "> 0"],
    ),
    (
        "capsule_radius",
        sim("{obstacles: [{shape: !Capsule {radius_m: -0.01}}]}"),
        ["obstacles[0].shape.radius_m", "> 0"],
    ),
    (
        "capsule_axis_count",
        sim("{obstacles: [{shape: !Capsule {axis: [1.0, 0.0]}}]}"),
        ["obstacles[0].shape.axis", "expected 3 numbers, got 2"],
    ),
    (
        "capsule_axis_zero",
        sim("{obstacles: [{shape: !Capsule {axis: [0.0, 0.0, 0.0]}}]}"),
        ["obstacles[0].shape.axis", "non-zero"],
    ),
    (
        "capsule_unknown_field",
        sim("{obstacles: [{shape: !Capsule {lenght_m: 0.1}}]}"),
        ["obstacles[0].shape.lenght_m", "unknown field", "length_m"],
    ),
    (
        "capsule_with_camera",
        sim("{perception: !Camera {}, obstacles: [{shape: !Capsule {}}]}"),
        ["obstacles[0].shape", "!Capsule", "!Camera"],
    ),
    (
        "centering_speed_negative",
        sim("{planner: {joint_centering_speed_rad_s: -0.3}}"),
        ["planner.joint_centering_speed_rad_s", ">= 0"],
    ),
    ("servo_gain", sim("{hardware: !SimHardware {kp: -1}}"), ["hardware.kp", "> 0"]),
    ("servo_damping", sim("{hardware: !SimHardware {kd: -1}}"), ["hardware.kd", ">= 0"]),
    (
        "lcm_command_jump",
        sim("{hardware: !LcmHardware {max_command_jump_rad: -1}}"),
        ["hardware.max_command_jump_rad", "> 0"],
    ),
    (
        "lcm_empty_channel",
        sim("{hardware: !LcmHardware {command_channel: ''}}"),
        ["hardware.command_channel", "empty"],
    ),
    (
        "lcm_same_channels",
        sim("{hardware: !LcmHardware {command_channel: A, status_channel: A}}"),
        ["hardware.command_channel", "differ"],
    ),
    (
        "lcm_timeout_below_bus_period",
        sim("{hardware: !LcmHardware {status_timeout_s: 0.001, bus_period_s: 0.005}}"),
        ["hardware.status_timeout_s", "stale"],
    ),
    (
        "trail_points",
        sim("{visualization: {trail_points: -1}}"),
        ["visualization.trail_points", ">= 0"],
    ),
    # --- perception: !Lcm ---
    (
        "lcm_perception_url",
        sim("{perception: !Lcm {lcm_url: 'udpm://10.0.0.1:7667'}}"),
        ["perception.lcm_url", "not a multicast address"],
    ),
    (
        "lcm_perception_stale_timeout",
        sim("{perception: !Lcm {stale_timeout_s: 0}}"),
        ["perception.stale_timeout_s", "> 0"],
    ),
    (
        "lcm_perception_margin",
        sim("{perception: !Lcm {max_margin_growth_m: -0.01}}"),
        ["perception.max_margin_growth_m", ">= 0"],
    ),
    (
        "perceive_needs_a_camera",
        ["perceive", "diagrams/iiwa_moving.yaml", "--duration", "0.05"],
        ["perceive:", "must be !Camera", "!Scripted"],
    ),
    (
        "world_camera_image_url",
        [
            "world-camera",
            "diagrams/iiwa_moving_vision.yaml",
            "--image-lcm-url",
            "udpm://10.0.0.1:1",
        ],
        ["--image-lcm-url", "not a multicast address"],
    ),
    (
        "deploy_vision_arm_time_step",
        [
            "deploy-vision",
            "diagrams/iiwa_moving_vision.yaml",
            "--out",
            "{tmp}/o",
            "--arm-time-step",
            "0",
        ],
        ["--arm-time-step", "(0, 0.01]"],
    ),
    (
        "deploy_vision_rt_priority",
        [
            "deploy-vision",
            "diagrams/iiwa_moving_vision.yaml",
            "--out",
            "{tmp}/o",
            "--rt-priority",
            "500",
        ],
        ["--rt-priority", "SCHED_FIFO priority", "500"],
    ),
    # --- perception: !Camera ---
    (
        "unknown_perception_tag",
        sim("{perception: !Eyes {}}"),
        ["perception: unknown tag !Eyes", "!Scripted", "!Camera"],
    ),
    (
        "camera_frame_rate",
        sim("{perception: !Camera {frame_rate_hz: 0}}"),
        ["perception.frame_rate_hz", "> 0"],
    ),
    (
        "camera_width",
        sim("{perception: !Camera {width_px: 4}}"),
        ["perception.width_px", "[16, 4096]", "4"],
    ),
    (
        "camera_fov",
        sim("{perception: !Camera {fov_y_rad: 3.1}}"),
        ["perception.fov_y_rad", "0.95 pi"],
    ),
    (
        "camera_latency",
        sim("{perception: !Camera {latency_s: -0.01}}"),
        ["perception.latency_s", ">= 0"],
    ),
    (
        "camera_noise",
        sim("{perception: !Camera {pixel_noise_std: -1}}"),
        ["perception.pixel_noise_std", ">= 0"],
    ),
    (
        "camera_position_len",
        sim("{perception: !Camera {position_m: [0, 1]}}"),
        ["perception.position_m", "expected 3 numbers"],
    ),
    (
        "camera_looks_up",
        sim("{perception: !Camera {position_m: [0, 0, -1]}}"),
        ["perception.position_m", "look down"],
    ),
    (
        "camera_look_at_self",
        sim("{perception: !Camera {look_at_m: [0.2, 0.15, 1.0]}}"),
        ["perception.look_at_m", "must differ"],
    ),
    (
        "camera_filter",
        sim("{perception: !Camera {filter: median}}"),
        ["perception.filter", "'median'", "kalman, gaussian"],
    ),
    (
        "camera_spatial_beyond_depth_range",
        [
            "simulate",
            str(REPO / "diagrams" / "iiwa_static.yaml"),
            "--scenario-text",
            "{perception: !Camera {position_m: [20, 0, 1]}}",
        ],
        ["perception.look_at_m", "depth camera measures 0.05 to 10 m"],
    ),
    (
        "camera_too_many_obstacles",
        sim(
            "{perception: !Camera {}, obstacles: ["
            + ", ".join(f"{{name: o{i}}}" for i in range(5))
            + "]}"
        ),
        ["perception: the camera tells at most 4 obstacles apart", "has 5"],
    ),
    (
        "camera_nan",
        sim("{perception: !Camera {latency_s: .nan}}"),
        ["perception.latency_s", "finite"],
    ),
    # --- the output folder ---
    (
        "out_not_creatable",
        [*sim("{duration_s: 0.05}"), "--out", "/proc/nope"],
        ["--out: cannot create /proc/nope: "],
    ),
    (
        "out_is_a_file",
        [*sim("{duration_s: 0.05}"), "--out", "{tmp}/file"],
        ["--out: cannot create", "file"],
        {"file": "not a folder\n"},
    ),
    (
        "compare_out_not_creatable",
        [*compare("--laws", "sta_tanh"), "--out", "/proc/nope"],
        ["--out: cannot create /proc/nope"],
    ),
    (
        "sweep_out_not_creatable",
        [*sweep("--param", "k_a=5"), "--out", "/proc/nope"],
        ["--out: cannot create /proc/nope"],
    ),
    # --- simulate options ---
    ("realtime_negative", [*sim("{duration_s: 0.05}"), "--realtime", "-1"], ["--realtime", "-1"]),
    ("realtime_nan", [*sim("{duration_s: 0.05}"), "--realtime", "nan"], ["--realtime", "nan"]),
    ("port_out_of_range", [*sim("{duration_s: 0.05}"), "--port", "70000"], ["--port", "70000"]),
    ("port_privileged", [*sim("{duration_s: 0.05}"), "--port", "80"], ["--port", "1024"]),
    # --- compare and sweep options ---
    ("sweep_param_no_values", sweep("--param", "k_a"), ["--param", "NAME=V1"]),
    ("sweep_unknown_param", sweep("--param", "no_such=1,2"), ["--param", "no_such"]),
    ("sweep_value_not_a_number", sweep("--param", "k_a=1,abc"), ["--param", "abc"]),
    ("sweep_param_twice", sweep("--param", "k_a=1", "--param", "k_a=2"), ["--param", "twice"]),
    ("sweep_non_scalar_param", sweep("--param", "q0_deg=1,2"), ["--param", "q0_deg", "scalar"]),
    (
        "sweep_bad_scenario",
        ["sweep", FIG5, "--scenario-text", "{bogus: 1}", "--param", "k_a=1"],
        ["bogus"],
    ),
    ("compare_unknown_law", compare("--laws", "sta_tanh,bogus"), ["--laws", "bogus"]),
    ("compare_empty_laws", compare("--laws", ","), ["--laws"]),
    ("compare_law_twice", compare("--laws", "sta_tanh,sta_tanh"), ["--laws", "twice"]),
    ("compare_jobs", compare("--jobs", "0"), ["--jobs", ">= 1"]),
    # --- crossings campaign: every option checked before the first run ---
    ("crossings_n_zero", ["crossings", "--n", "0"], ["--n", ">= 1", "0"]),
    ("crossings_speed_order", crossings("--speed", "0.2", "0.03"), ["--speed", "MIN <= MAX"]),
    ("crossings_speed_negative", crossings("--speed", "-1", "0.1"), ["--speed", "-1"]),
    ("crossings_obstacles", crossings("--obstacles", "3"), ["--obstacles", "1 or 2", "3"]),
    ("crossings_model", crossings("--model", "ur5"), ["--model", "ur5", "planar7"]),
    (
        "crossings_ee_frame",
        crossings("--model", "iiwa14", "--ee-frame", "tool0"),
        ["--ee-frame", "no frame named 'tool0'", "iiwa_link_7"],
    ),
    ("crossings_law", crossings("--laws", "sta_tanh,bogus"), ["--laws", "bogus"]),
    ("crossings_jobs", crossings("--jobs", "0"), ["--jobs", ">= 1"]),
    (
        "crossings_override_field",
        crossings("--override", "{planner: {avoidance_from: damper}}"),
        ["planner.avoidance_from", "unknown field"],
    ),
    (
        "crossings_override_form",
        crossings("--override", "{planner: {avoidance_form: maybe}}"),
        ["planner.avoidance_form", "maybe"],
    ),
    ("crossings_out", [*crossings(), "--out", "/proc/nope"], ["--out: cannot create /proc/nope"]),
    # --- arm-driver ---
    (
        "driver_q0_outside_joint_limits",
        driver("--q0-deg", "0", "0", "0", "0", "0", "0", "400"),
        ["--q0-deg[6]: 400 deg is outside the joint limits [-170, 170] of model 'planar7'"],
    ),
    ("driver_q0_count", driver("--q0-deg", "1", "2"), ["q0", "expected 7", "got 2"]),
    ("driver_q0_nan", driver("--q0-deg", "0", "0", "0", "0", "0", "0", "nan"), ["--q0-deg[6]"]),
    ("driver_damping_nan", driver("--kd", "nan"), ["--kd", ">= 0"]),
    ("driver_delay", driver("--delay-s", "-1"), ["--delay-s", ">= 0"]),
    ("driver_pause_window", driver("--pause", "1", "-1"), ["--pause", "DURATION_S > 0"]),
    ("driver_drop_range", driver("--drop", "1.5"), ["--drop", "[0, 1]"]),
    ("driver_rate", driver("--rate-hz", "0"), ["--rate-hz", "> 0"]),
    ("driver_duration", ["arm-driver", "--lcm-url", "memq://", "--duration", "-1"], ["--duration"]),
    ("driver_rt_priority", driver("--rt-priority", "100"), ["--rt-priority", "1-99", "100"]),
    (
        "driver_lcm_url_provider",
        ["arm-driver", "--lcm-url", "bogus://", "--duration", "0.05"],
        ["--lcm-url", "'bogus://'", "not an LCM URL", "udpm"],
    ),
    (
        "driver_lcm_url_not_multicast",
        ["arm-driver", "--lcm-url", "udpm://10.0.0.1:7667", "--duration", "0.05"],
        ["--lcm-url", "10.0.0.1 is not a multicast address"],
    ),
    (
        "lcm_url_bad_host",
        sim("{hardware: !LcmHardware {lcm_url: 'udpm://notanip:7667'}}"),
        ["hardware.lcm_url", "'notanip' is not an IPv4 address"],
    ),
    (
        "lcm_realtime_priority",
        sim("{hardware: !LcmHardware {lcm_url: 'memq://', realtime_priority: -3}}"),
        ["hardware.realtime_priority", "1-99", "-3"],
    ),
]

#: Rows also run as real processes (the exit status and stderr bytes of the process).
PROCESS_ROWS = ("q0_outside_joint_limits", "out_not_creatable", "unknown_motion_tag")


def _unpack(row):
    case_id, argv, needles, *rest = row
    return case_id, argv, needles, (rest[0] if rest else {})


ROW_BY_ID = {_unpack(r)[0]: _unpack(r) for r in ROWS}


def _materialise(row, tmp: Path) -> tuple[list[str], Path | None]:
    """The command line of a row, with its files written; and the --out folder."""
    _, argv, _, files = _unpack(row)
    for name, content in files.items():
        (tmp / name).write_text(content)
    argv = [str(a).replace("{tmp}", str(tmp)) for a in argv]
    if argv[0] in TAKES_OUT and "--out" not in argv:
        argv += ["--out", str(tmp / "out")]
    out = Path(argv[argv.index("--out") + 1]) if "--out" in argv else None
    return argv, out


def _check(case_id, needles, rc, stdout, stderr, out: Path | None, prog: str):
    assert rc == 2, f"{case_id}: exit {rc}\n{stderr}"
    assert "Traceback" not in stderr and "Traceback" not in stdout, stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, f"{case_id}: expected one stderr line, got:\n{stderr}"
    (line,) = lines
    assert line.startswith(PREFIX.get(prog, "stap-drake: error: ")), line
    for needle in needles:
        assert needle in line, f"{case_id}: {needle!r} not in {line!r}"
    assert stdout == "", stdout
    if out is not None:
        assert not out.is_dir() or not any(out.iterdir()), f"{case_id}: wrote {list(out.iterdir())}"


def test_row_ids_are_unique():
    ids = [_unpack(r)[0] for r in ROWS]
    assert len(ids) == len(set(ids))


@pytest.mark.parametrize("case_id", list(ROW_BY_ID))
def test_bad_input_exits_2_with_one_line(case_id, tmp_path, capfd):
    row = ROW_BY_ID[case_id]
    argv, out = _materialise(row, tmp_path)
    try:
        rc = cli.main(argv)
    except SystemExit as e:  # argparse's own usage errors
        rc = e.code
    stdout, stderr = capfd.readouterr()
    _check(case_id, row[2], rc, stdout, stderr, out, argv[0])


def test_process_rows(tmp_path_factory):
    """A few rows as real processes, started together: the process's exit status and bytes."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    procs = {}
    for case_id in PROCESS_ROWS:
        tmp = tmp_path_factory.mktemp(case_id)
        argv, out = _materialise(ROW_BY_ID[case_id], tmp)
        cmd = [sys.executable, "-m", "stap_drake.cli", *argv]
        procs[case_id] = (subprocess.Popen(cmd, stdout=-1, stderr=-1, env=env, cwd=tmp), out, argv)
    for case_id, (proc, out, argv) in procs.items():
        stdout, stderr = proc.communicate(timeout=120)
        assert b"\r" not in stderr
        _check(
            case_id,
            ROW_BY_ID[case_id][2],
            proc.returncode,
            stdout.decode(),
            stderr.decode(),
            out,
            argv[0],
        )


def test_meshcat_port_in_use(tmp_path, capfd):
    """A --port that another Meshcat holds is bad input too (needs a live port, so not a row)."""
    from pydrake.geometry import Meshcat, MeshcatParams

    holder = Meshcat(MeshcatParams(port=0))
    capfd.readouterr()  # Drake's own "listening" line for the holder
    out = tmp_path / "out"
    argv = [*sim("{duration_s: 0.05}"), "--meshcat", "--port", str(holder.port())]
    rc = cli.main([*argv, "--out", str(out), "--no-wait"])
    stdout, stderr = capfd.readouterr()
    _check(
        "port_in_use",
        [f"--port: cannot serve Meshcat on port {holder.port()}"],
        rc,
        stdout,
        stderr,
        out,
        "simulate",
    )


def test_what_the_joint_limit_check_prevents():
    """With the start check off, a start beyond the limits is simulated from there."""
    import numpy as np

    from stap_drake.scenario import ScenarioError, load_scenario, validate
    from stap_drake.simulate import run_scenario

    s = load_scenario(FIG8, scenario_text="{duration_s: 0.01}")
    s.q0_deg = [400.0, 0, 0, 0, 0, 0, 0]
    validate(s, num_joints=7)  # the model is not loaded: no limits, no check
    q = run_scenario(s, None, progress=False)["log"]["q"]
    assert np.degrees(q[0, 0]) > 390.0  # the arm starts 230 deg past its 170 deg limit
    with pytest.raises(ScenarioError, match=r"q0_deg\[0\]: 400 deg is outside"):
        validate(s)  # the check (on by default) refuses it
