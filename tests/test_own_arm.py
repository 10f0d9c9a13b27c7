"""A new user's own arm: a 7-joint URDF of boxes and cylinders as CAD exports it.

Joint limits (position, velocity, ``drake:acceleration``) as docs/SPATIAL.md asks,
an end-effector link named ``tool`` (not ``ee``) and no ``<transmission>`` tags:
the simulated arm gives each joint an actuator, and the end-effector frame is
the scenario's in the planner, the avoidance and the crossing families.
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JointActuatorIndex

from stap_drake.experiments.crossings.families import make_crossings
from stap_drake.models import add_arm
from stap_drake.scenario import load_scenario, override_scenario
from stap_drake.simulate import run_scenario

START_DEG = [0, 30, 0, -60, 0, 40, 0]


def own_arm_urdf(*, limits: bool = True, ee: str = "tool") -> str:
    """URDF text of a spatial 7-joint arm (axes z, y, z, y, ...), no transmissions.

    Args:
        limits: give every joint position, velocity and acceleration limits.
        ee: name of the end-effector link.
    """
    lengths = [0.2, 0.2, 0.2, 0.2, 0.2, 0.15, 0.08]
    out = ['<?xml version="1.0"?>', '<robot name="my_arm" xmlns:drake="http://drake.mit.edu">']
    box = '<geometry><box size="0.2 0.2 0.1"/></geometry>'
    out.append(
        '<link name="base"><inertial><mass value="5"/>'
        '<inertia ixx="0.05" iyy="0.05" izz="0.05" ixy="0" ixz="0" iyz="0"/></inertial>'
        f"<visual>{box}</visual><collision>{box}</collision></link>"
    )
    parent, z = "base", 0.05
    for i, length in enumerate(lengths, start=1):
        m, r = 1.0, 0.04
        ixx, izz = m * (3 * r * r + length * length) / 12, m * r * r / 2
        if i % 3 == 0:
            shape = f'<box size="{2 * r} {2 * r} {length}"/>'
        else:
            shape = f'<cylinder radius="{r}" length="{length}"/>'
        at = f'<origin xyz="0 0 {length / 2}"/>'
        out.append(
            f'<link name="link{i}"><inertial>{at}<mass value="{m}"/>'
            f'<inertia ixx="{ixx}" iyy="{ixx}" izz="{izz}" ixy="0" ixz="0" iyz="0"/></inertial>'
            f"<visual>{at}<geometry>{shape}</geometry></visual>"
            f"<collision>{at}<geometry>{shape}</geometry></collision></link>"
        )
        limit = (
            '<limit lower="-2.9" upper="2.9" effort="100" velocity="2.0" drake:acceleration="10"/>'
            if limits
            else ""
        )
        axis = "0 0 1" if i % 2 else "0 1 0"
        out.append(
            f'<joint name="j{i}" type="revolute"><parent link="{parent}"/>'
            f'<child link="link{i}"/><origin xyz="0 0 {z}"/><axis xyz="{axis}"/>{limit}</joint>'
        )
        parent, z = f"link{i}", length
    out.append(
        f'<link name="{ee}"/><joint name="{ee}_fixed" type="fixed"><parent link="{parent}"/>'
        f'<child link="{ee}"/><origin xyz="0 0 {z}"/></joint>'
    )
    out.append("</robot>")
    return "\n".join(out)


def _write(tmp_path, **kw):
    path = tmp_path / "my_arm.urdf"
    path.write_text(own_arm_urdf(**kw))
    return path


def _tool_pose(path, q_deg) -> list[float]:
    """The ``tool`` frame's pose at ``q_deg``: position and rotation vector."""
    plant = MultibodyPlant(0.0)
    add_arm(plant, str(path))
    plant.Finalize()
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, np.radians(q_deg))
    X = plant.GetFrameByName("tool").CalcPoseInWorld(context)
    aa = X.rotation().ToAngleAxis()
    return [float(v) for v in [*X.translation(), *(aa.angle() * aa.axis())]]


def test_own_arm_without_transmissions_reaches_a_static_pose(tmp_path):
    path = _write(tmp_path)
    target = _tool_pose(path, [2, 32, 2, -58, 2, 42, 2])  # about 60 mm from the start
    s = load_scenario(
        scenario_text=f"{{model: '{path}', ee_frame: tool, q0_deg: {START_DEG}, "
        f"duration_s: 5.0, target: {{motion: !Static {{position: {target}}}}}}}"
    )
    r = run_scenario(s, None, progress=False, log_period_s=0.01)
    assert r["converged"], (r["final_position_error_m"], r.get("final_attitude_error_rad"))
    assert r["final_position_error_m"] < 1e-3


def test_own_arm_crossing_is_avoided_with_its_own_ee_frame(tmp_path):
    """One crossing of the spatial family through a link of the user's arm: with
    avoidance the obstacle passes without contact; without, it hits the arm."""
    path = _write(tmp_path)
    (s,) = make_crossings(1, 0, model=str(path), ee_frame="tool", speed_range=(0.08, 0.1))
    assert s.ee_frame == "tool"
    s = override_scenario(
        s, "{duration_s: 4.0, planner: {avoidance: true, avoidance_form: damper}}"
    )
    r = run_scenario(s, None, progress=False, log_period_s=0.005)
    assert not r["collided"] and r["min_clearance_m"] > 0.0
    # The drag off the static target while the obstacle passes is reported, in metres.
    assert math.isfinite(r["max_tracking_deviation_m"]) and r["max_tracking_deviation_m"] > 0.0
    off = override_scenario(s, "{planner: {avoidance: false}}")
    assert run_scenario(off, None, progress=False, log_period_s=0.005)["collided"]


def test_arm_driver_runs_an_unlimited_arm_only_when_asked(tmp_path, capsys):
    from stap_drake.hardware.arm_driver.process import main

    path = _write(tmp_path, limits=False)
    argv = ["--lcm-url", "memq://", "--duration", "0.02", "--model", str(path)]
    assert main(argv) == 2
    assert "--allow-unlimited-joints" in capsys.readouterr().err
    assert main([*argv, "--allow-unlimited-joints"]) == 0


def test_a_simulate_that_fails_before_writing_leaves_no_empty_out(tmp_path, monkeypatch):
    import stap_drake.simulate
    from stap_drake import cli

    def fail(*args, **kwargs):
        raise RuntimeError("the diagram cannot be built")

    monkeypatch.setattr(stap_drake.simulate, "run_scenario", fail)
    out = tmp_path / "out"
    fig8 = str(Path(__file__).resolve().parent.parent / "diagrams" / "fig8.yaml")
    with pytest.raises(RuntimeError):
        cli.main(["simulate", fig8, "--out", str(out)])
    assert not out.exists()
    out.mkdir()  # a folder the user made is kept
    with pytest.raises(RuntimeError):
        cli.main(["simulate", fig8, "--out", str(out)])
    assert out.is_dir()


#: A target 2.9 m from the base of an arm that reaches 1.23 m (tool pointing down).
FAR = [2.5, 1.0, 1.0, 0.0, 3.14159265, 0.0]


def _far_scenario(path, duration_s: float = 8.0, planner: str = ""):
    return load_scenario(
        scenario_text=f"{{model: '{path}', ee_frame: tool, q0_deg: {START_DEG}, "
        f"duration_s: {duration_s}, target: {{motion: !Static {{position: {FAR}}}}}"
        + (f", planner: {planner}" if planner else "")
        + "}"
    )


def _last_2_s_speed(r) -> float:
    t, qdot = r["log"]["t"], r["log"]["qdot"]
    return float(np.max(np.abs(qdot[t >= t[-1] - 2.0])))


def test_reach_bound_holds_on_sampled_configurations(tmp_path):
    """The sum of the link lengths bounds the tool's distance from the first joint: no
    sampled configuration exceeds it, and the stretched arm comes within 1 % of it."""
    from stap_drake.scenario.preflight import reach_bound

    path = _write(tmp_path)
    plant = MultibodyPlant(0.0)
    add_arm(plant, str(path))
    plant.Finalize()
    origin, bound = reach_bound(plant, "tool")
    assert bound == pytest.approx(0.2 * 4 + 0.15 + 0.08 + 0.2, abs=1e-9)  # j1 at z = 0.05
    context = plant.CreateDefaultContext()
    frame = plant.GetFrameByName("tool")
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    for q in np.random.default_rng(1).uniform(lo, hi, size=(500, 7)):
        plant.SetPositions(context, q)
        assert np.linalg.norm(frame.CalcPoseInWorld(context).translation() - origin) <= bound
    plant.SetPositions(context, np.zeros(7))
    stretched = np.linalg.norm(frame.CalcPoseInWorld(context).translation() - origin)
    assert stretched >= 0.99 * bound


def test_out_of_reach_target_is_refused_with_strict_and_warned_without(tmp_path, capsys):
    from stap_drake import cli

    path = _write(tmp_path)
    text = f"{{model: '{path}', ee_frame: tool, q0_deg: {START_DEG}, duration_s: 0.05, "
    text += f"target: {{motion: !Static {{position: {FAR}}}}}}}"
    fig8 = str(Path(__file__).resolve().parent.parent / "diagrams" / "fig8.yaml")
    out = tmp_path / "out"
    argv = ["simulate", fig8, "--scenario-text", text, "--out", str(out)]
    assert cli.main([*argv, "--strict"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "beyond its reach" in err[0] and "--strict" in err[0], err
    assert not out.exists()
    assert cli.main(argv) == 0
    err = capsys.readouterr().err
    assert "warning:" in err and "beyond its reach" in err
    assert json.loads((out / "summary.json").read_text())["target_reachable"] is False


def test_out_of_reach_target_ends_at_rest_under_error_scaled_damping(tmp_path):
    """``damping: error_scaled`` (iiwa_static's) gets the singularity floor beyond
    ``epsilon``: measured |qdot| 0.009 rad/s over the last 2 s, where without the floor
    it swung at 1.9 rad/s."""
    path = _write(tmp_path)
    r = run_scenario(
        _far_scenario(path, planner="{damping: error_scaled}"), None, progress=False,
        log_period_s=0.01,
    )  # fmt: skip
    assert _last_2_s_speed(r) < 0.05
    assert r["target_reachable"] is False
    off = _far_scenario(path, planner="{damping: error_scaled, singularity_damping_sigma: 0}")
    r_off = run_scenario(off, None, progress=False, log_period_s=0.01)
    assert _last_2_s_speed(r_off) > 0.5


def test_out_of_reach_target_ends_at_rest_and_is_reported_unreachable(tmp_path):
    """The arm stops at the closest pose the damped least squares finds (the tool
    pointing down, as far out as it gets: 2.0 m short; measured |qdot| 0.005 rad/s over
    the last 2 s); without the singularity floor under Table 2's damping
    (``singularity_damping_sigma: 0``) it swings through the stretched pose at its speed
    limit (measured 1.9 rad/s, ``u`` up to 246)."""
    path = _write(tmp_path)
    r = run_scenario(_far_scenario(path), None, progress=False, log_period_s=0.01)
    assert _last_2_s_speed(r) < 0.05
    assert r["target_reachable"] is False
    assert r["final_position_error_m"] > 1.5
    off = _far_scenario(path, planner="{singularity_damping_sigma: 0}")
    r_off = run_scenario(off, None, progress=False, log_period_s=0.01)
    assert _last_2_s_speed(r_off) > 0.5


#: The start posture of the arm's crossing family 3100 (``make_crossings``), deg.
HOLD_DEG = [-37.443, 38.245, 9.779, -78.975, -25.135, -81.644, -31.728]


def _hold_scenario(path, hardware: str = ""):
    """0.1 s holding ``HOLD_DEG``, the target its tool pose rounded to 9 digits (as a user
    copies it into a YAML file), no obstacle."""
    target = [round(v, 9) for v in _tool_pose(path, HOLD_DEG)]
    return load_scenario(
        scenario_text=f"{{model: '{path}', ee_frame: tool, q0_deg: {HOLD_DEG}, "
        f"duration_s: 0.1, target: {{motion: !Static {{position: {target}}}}}{hardware}}}"
    )


def test_the_model_servo_design_simulates_an_arm_that_holds_still(tmp_path):
    """The arm's simulated servos (``models.servo_gains``: 20 Hz per joint on the largest
    inertia it sees) hold it still: the run completes and the arm stays within 0.1 mm of
    its start (the target is nanometres away). The design before, one servo for every
    joint on the largest entry of the mass matrix at q = 0 (41119 N m/rad, 458 N m s/rad
    on this arm), made the light wrist joints so stiff that Drake's SAP solver failed to
    converge at 12 ms: the same run with those gains raises, below."""
    path = _write(tmp_path)
    r = run_scenario(_hold_scenario(path), None, progress=False, log_period_s=0.001)
    q = np.asarray(r["log"]["q"])
    assert np.max(np.abs(q - np.radians(HOLD_DEG))) < 1e-4
    with pytest.raises(RuntimeError, match="SAP solver failed to converge"):
        old = ", hardware: !SimHardware {kp: 41118.6, kd: 458.1}"
        run_scenario(_hold_scenario(path, old), None, progress=False)


def test_a_plant_that_diverges_is_one_line_and_exit_4(tmp_path, capsys):
    """The same diverging run from the command line: one line naming the solver's failure,
    its time and what to look at, exit status 4 (``cli.options.EXIT_SIMULATION``), no
    traceback and no output folder."""
    from stap_drake import cli
    from stap_drake.cli.options import EXIT_SIMULATION

    path = _write(tmp_path)
    target = [round(v, 9) for v in _tool_pose(path, HOLD_DEG)]
    yaml = tmp_path / "hold.yaml"
    yaml.write_text(
        f"model: '{path}'\nee_frame: tool\nq0_deg: {HOLD_DEG}\nduration_s: 0.1\n"
        f"target: {{motion: !Static {{position: {target}}}}}\n"
        "hardware: !SimHardware {kp: 41118.6, kd: 458.1}\n"
    )
    out = tmp_path / "out"
    assert cli.main(["simulate", str(yaml), "--out", str(out)]) == EXIT_SIMULATION
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    assert err[0].startswith("stap-drake: simulation error: The SAP solver failed")
    assert "kp, kd" in err[0]
    assert not out.exists()


def test_per_joint_servo_gains_reach_their_own_joints(tmp_path):
    """Each actuator of the driven plant gets its own joint's gains (by velocity index),
    and the wrist's are far below the shoulder's (the point of the per-joint design:
    on this arm 36479 N m/rad on joint 1 and 12.6 N m/rad on joint 7)."""
    from stap_drake.hardware.sim import make_driven_plant
    from stap_drake.models import servo_gains

    path = str(_write(tmp_path))
    kp, kd = servo_gains(path)
    assert kp.shape == kd.shape == (7,) and kp[-1] < 1e-2 * kp[0]
    plant, _ = make_driven_plant(path, 0.001, kp, kd)
    for i in range(plant.num_actuators()):
        actuator = plant.get_joint_actuator(JointActuatorIndex(i))
        j = actuator.joint().velocity_start()
        gains = actuator.get_controller_gains()
        assert (gains.p, gains.d) == (kp[j], kd[j]), actuator.name()
