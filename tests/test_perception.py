"""Perception: camera, detector, filters, the hold on a miss, the full loop.

Bounds and why:
- detector, object disc: 1 mm without pixel noise, 1.5 mm with 6 levels (a
  pixel is 3.3 mm on the plane; a 60 mm disc is ~250 px, so its centroid is
  good to a small fraction of a pixel; measured <= 0.4 mm / <= 0.8 mm);
- detector, obstacle spheres: 3 mm (a 20 mm sphere is ~30 px and its shaded
  rim loses pixels on the dark side; measured <= 2.1 mm);
- partly hidden object (the end effector over it): 3 mm (enclosing circle).
"""

import copy
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from stap_drake.diagram import build_diagram
from stap_drake.hardware import make_controller_plant
from stap_drake.kinematics import ArmKinematics
from stap_drake.perception import Camera, Scripted
from stap_drake.perception.camera import CameraPerception
from stap_drake.perception.filters import (
    ConstantVelocityKalman,
    GaussianSmoother,
    gaussian_lag_s,
)
from stap_drake.scenario import Scenario, load_scenario, override_scenario
from stap_drake.simulate import run_scenario
from stap_drake.sources.config import (
    ConstantVelocity,
    ObstacleSpec,
    Sphere,
    Static,
    TargetSpec,
    Waypoints,
)

REPO = Path(__file__).resolve().parent.parent
FIG11_VISION = str(REPO / "diagrams" / "fig11_vision.yaml")


def _camera(s, controller_plant):
    """The camera perception of scenario ``s``, handed its parts as the diagram hands them."""
    return CameraPerception(
        s.perception,
        s.target,
        s.obstacles,
        controller_plant,
        model=s.model,
        ee_frame=s.ee_frame,
        track_attitude=s.track_attitude,
    )


def _render(scenario, q, times):
    """Truth and detections of the camera's frames at ``times`` (arm fixed at ``q``)."""
    perception = _camera(scenario, make_controller_plant(scenario.model))
    ctx = perception.CreateDefaultContext()
    perception.GetInputPort("arm_positions").FixValue(ctx, q)
    det = perception.tracker._detector
    rng = np.random.default_rng(1)
    out = []
    for t in times:
        ctx.SetTime(t)
        rgb = np.asarray(perception.GetOutputPort("camera.color_image").Eval(ctx).data)[:, :, :3]
        out.append(
            (
                perception.GetOutputPort("truth.target_pose").Eval(ctx).copy(),
                perception.GetOutputPort("truth.obstacles").Eval(ctx).reshape(-1, 7).copy(),
                det.detect(det.noisy(rgb, rng)),
            )
        )
    return out


# ---------------------------------------------------------------- structure
def test_default_is_scripted_and_its_diagram_is_unchanged():
    assert isinstance(Scenario().perception, Scripted)
    s = load_scenario(str(REPO / "diagrams" / "fig11.yaml"))
    built = build_diagram(s)
    names = {sys.get_name() for sys in built.diagram.GetSystems()}
    assert "scripted_source" in names and "perception" not in names
    assert not any(k.endswith("_estimate") for k in built.logs)


def test_camera_exports_the_scripted_source_ports():
    s = load_scenario(FIG11_VISION)
    built = build_diagram(s)
    src = built.source
    assert src.get_name() == "perception"
    n = len(s.obstacles)
    for name, size in (("target_pose", 3), ("target_velocity", 3), ("obstacles", 7 * n)):
        assert src.GetOutputPort(name).size() == size
        assert src.GetOutputPort(f"truth.{name}").size() == size
    assert src.GetOutputPort("perception_status").size() == 2 + n
    # The planner reads the estimates; the logs and the scene keep the truth.
    wires = {
        (dst.get_name(), dst.get_input_port(di).get_name()): (
            src.get_name(),
            src.get_output_port(so).get_name(),
        )
        for (dst, di), (src, so) in built.diagram.connection_map().items()
    }
    for name in ("target_pose", "target_velocity", "obstacles"):
        assert wires[("planner", name)] == ("perception", name)
    assert wires[("perception", "arm_positions")] == ("hardware_interface", "arm.position_measured")
    assert wires[("log_target", "data")] == ("perception", "truth.target_pose")
    assert wires[("log_obstacles", "data")] == ("perception", "truth.obstacles")


# ---------------------------------------------------------------- detector
@pytest.mark.parametrize("noise, obj_tol", [(0.0, 1.0e-3), (6.0, 1.5e-3)])
def test_detector_on_rendered_frames(noise, obj_tol):
    s = load_scenario(FIG11_VISION)
    s.perception = dataclasses.replace(s.perception, pixel_noise_std=noise)
    # Arm pointing along +y, clear of the object and the obstacles' paths.
    q = np.radians([90, 0, 0, 0, 0, 0, 0])
    for truth, obstacles, d in _render(s, q, [0.0, 6.0, 8.0, 10.0, 12.0, 14.0]):
        assert d.target_p is not None
        assert np.linalg.norm(d.target_p - truth[:2]) < obj_tol
        for row, p in zip(obstacles, d.obstacles, strict=True):
            assert p is not None and np.linalg.norm(p[:2] - row[:2]) < 3e-3


def test_detector_reads_the_attitude_from_the_marker():
    s = load_scenario(FIG11_VISION)
    s.track_attitude = True
    q = np.radians([90, 0, 0, 0, 0, 0, 0])
    for phi in (-2.5, -0.3, 1.0, 2.9):
        s.target = TargetSpec(Static([0.2, 0.1, phi]))
        ((_, _, d),) = _render(s, q, [0.0])
        # A marker bar 12 mm from the centre, centroid good to ~0.3 mm.
        assert abs(np.angle(np.exp(1j * (d.target_phi - phi)))) < 0.05


def test_detector_finds_the_object_under_the_end_effector():
    s = load_scenario(FIG11_VISION)
    q = np.radians(s.q0_deg)
    ee = ArmKinematics(make_controller_plant()).pose(q)
    s.target = TargetSpec(Static([float(ee[0]), float(ee[1]), 0.0]))
    s.obstacles = []
    ((truth, _, d),) = _render(s, q, [0.0])
    # The last link hides part of the disc; the enclosing circle still finds it.
    assert d.target_p is not None and np.linalg.norm(d.target_p - truth[:2]) < 3e-3


# ---------------------------------------------------------------- filters
def _ramp(speed=0.1, fps=30.0, seconds=8.0, noise=1.5e-3, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, seconds, 1.0 / fps)
    truth = np.column_stack([speed * t, 0.5 * speed * t])
    return t, truth, truth + rng.normal(0.0, noise, truth.shape)


def test_kalman_has_no_lag_on_a_ramp_and_reduces_the_noise():
    t, truth, z = _ramp()
    f = ConstantVelocityKalman(2, accel_psd=1e-3, meas_std=1.5e-3, max_coast_s=0.3)
    err, verr, ahead = [], [], []
    for k in range(len(t)):
        f.update(t[k], z[k])
        if t[k] > 2.0:  # after the filter has settled (~1.5 s from a 0.3 m/s prior)
            p, v = f.estimate(t[k])
            err.append(p - truth[k])
            verr.append(v - [0.1, 0.05])
            # Extrapolated 50 ms ahead (a latency), still on the line.
            p50, _ = f.estimate(t[k] + 0.05)
            ahead.append(p50 - (truth[k] + 0.05 * np.array([0.1, 0.05])))
    err, verr, ahead = map(np.asarray, (err, verr, ahead))
    # Lag: the mean error (bias) stays below 0.3 mm = 3 ms at 0.1 m/s.
    assert np.all(np.abs(err.mean(axis=0)) < 3e-4)
    assert np.all(np.abs(ahead.mean(axis=0)) < 5e-4)
    # Noise: the estimate is quieter than the 1.5 mm measurements.
    assert np.sqrt(np.mean(err**2)) < 1.0e-3
    assert np.all(np.abs(verr.mean(axis=0)) < 5e-3)


def test_gaussian_smoothing_lags_by_its_kernel_mean_age():
    t, truth, _ = _ramp(noise=0.0)
    _, _, z = _ramp()
    sigma, window, fps = 1.5, 6, 30.0
    lag = gaussian_lag_s(sigma, window, fps)
    assert 0.02 < lag < 0.05  # 0.91 frames at 30 Hz
    clean = GaussianSmoother(2, sigma, window, fps, 0.3)
    noisy = GaussianSmoother(2, sigma, window, fps, 0.3)
    lags, resid = [], []
    for k in range(len(t)):
        clean.update(t[k], truth[k])
        noisy.update(t[k], z[k])
        if k >= window:
            lags.append((truth[k, 0] - clean.estimate(t[k])[0][0]) / 0.1)
            resid.append(noisy.estimate(t[k])[0] - clean.estimate(t[k])[0])
    assert np.allclose(lags, lag, rtol=1e-6)  # exact on a noise-free ramp
    assert np.sqrt(np.mean(np.square(resid))) < 1.0e-3  # quieter than 1.5 mm


# ---------------------------------------------------------------- misses
def _leaving_scenario(**camera):
    """Object and obstacle both leave the camera's view at about 0.5 s."""
    s = Scenario()
    s.track_attitude = False
    s.target = TargetSpec(ConstantVelocity([0.2, 0.3, 0.0], [-1.2, 0.0, 0.0]))
    s.obstacles = [
        ObstacleSpec(
            name="o", shape=Sphere(0.01), motion=ConstantVelocity([0.3, 0.3, 0.0], [0.0, 0.6, 0.0])
        )
    ]
    s.perception = Camera(**camera)
    return s


def _run_perception(s, seconds, q):
    builder = DiagramBuilder()
    perception = builder.AddSystem(_camera(s, make_controller_plant()))
    logs = {
        name: LogVectorOutput(perception.GetOutputPort(name), builder, 0.01)
        for name in ("target_pose", "target_velocity", "obstacles", "perception_status")
    }
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    perception.GetInputPort("arm_positions").FixValue(perception.GetMyContextFromRoot(ctx), q)
    sim = Simulator(diagram, ctx)
    sim.AdvanceTo(seconds)
    out = {k: v.FindLog(ctx).data().T for k, v in logs.items()}
    out["t"] = logs["target_pose"].FindLog(ctx).sample_times()
    return out


def test_a_missed_item_is_held_flagged_and_never_nan():
    s = _leaving_scenario(max_coast_s=0.2, max_radius_growth_m=0.03)
    out = _run_perception(s, 1.5, np.radians([-90, 0, 0, 0, 0, 0, 0]))
    t = out["t"]
    for k in ("target_pose", "target_velocity", "obstacles", "perception_status"):
        assert np.isfinite(out[k]).all(), k
    status = out["perception_status"]
    early, late = t < 0.3, t > 1.0
    assert np.all(status[early, 0] == 1.0)  # all seen, fresh
    assert np.all(status[late, 0] == 0.0)  # flagged
    # Ages grow with time once the items are gone.
    assert np.all(np.diff(status[late, 1]) > 0) and np.all(np.diff(status[late, 2]) > 0)
    # Held: coasted at most max_coast_s, then constant, with zero velocity.
    pose, vel, obs = out["target_pose"], out["target_velocity"], out["obstacles"]
    assert np.ptp(pose[late, :2], axis=0).max() < 1e-12
    assert np.all(vel[late] == 0.0) and np.all(obs[late, 3:6] == 0.0)
    assert np.ptp(obs[late, :3], axis=0).max() < 1e-12
    # The held object is where it left the view, not wherever it is now.
    x_exit = -0.32  # left edge of the view on the plane, about
    assert abs(pose[late, 0][0] - x_exit) < 0.3 * 1.2 + 0.05
    # The held obstacle's radius has grown, and is bounded.
    assert obs[late, 6].max() > 0.01 + 0.02
    assert obs[:, 6].max() <= 0.01 + 0.03 + 1e-12


def _moving_obstacle_estimates(blend):
    """The estimated obstacle (at 1 ms) of a sphere crossing the view at 50 mm/s, with
    the camera's correction blend on or off; times after 0.2 s (the filter settled)."""
    s = Scenario()
    s.track_attitude = False
    s.target = TargetSpec(Static([0.2, 0.3, 0.0]))
    s.obstacles = [
        ObstacleSpec(
            name="o", shape=Sphere(0.01), motion=ConstantVelocity([0.3, 0.0, 0.0], [0.0, 0.05, 0.0])
        )
    ]
    s.perception = Camera(blend_corrections=blend)
    builder = DiagramBuilder()
    perception = builder.AddSystem(_camera(s, make_controller_plant()))
    log = LogVectorOutput(perception.GetOutputPort("obstacles"), builder, 0.001)
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    q = np.radians([-90, 0, 0, 0, 0, 0, 0])
    perception.GetInputPort("arm_positions").FixValue(perception.GetMyContextFromRoot(ctx), q)
    Simulator(diagram, ctx).AdvanceTo(0.6)
    t, x = log.FindLog(ctx).sample_times(), log.FindLog(ctx).data().T
    keep = t > 0.2
    truth = np.array([0.3, 0.0]) + np.outer(t[keep], [0.0, 0.05])
    return x[keep], np.linalg.norm(x[keep, :2] - truth, axis=1)


def test_blended_corrections_make_the_estimates_continuous_without_losing_accuracy():
    # Stepped (blend off), each frame's correction enters in one 1 ms step: measured
    # 0.61 mm and 4.6 mm/s. Blended over the frame (33 ms): 0.025 mm (the motion's
    # 0.05 mm per step taken out) and 0.14 mm/s. The error to the truth is the same
    # (RMS 0.30 / 0.31 mm): the blend delays a correction, not the prediction.
    on, err_on = _moving_obstacle_estimates(True)
    off, err_off = _moving_obstacle_estimates(False)

    def steps(x):
        dp = np.abs(np.diff(x[:, :2], axis=0) - [0.0, 0.05e-3]).max()
        return dp, np.abs(np.diff(x[:, 3:5], axis=0)).max()

    (dp_on, dv_on), (dp_off, dv_off) = steps(on), steps(off)
    assert dp_off > 0.2e-3 and dv_off > 2e-3  # the counter-check: steps at the frames
    assert dp_on < 0.1e-3 and dv_on < 1e-3
    rms = [float(np.sqrt(np.mean(e**2))) for e in (err_on, err_off)]
    assert rms[0] < 1.2 * rms[1] + 0.1e-3, rms


def test_without_radius_growth_a_missed_obstacle_stays_its_size():
    s = _leaving_scenario(max_radius_growth_m=0.0)
    out = _run_perception(s, 1.2, np.radians([-90, 0, 0, 0, 0, 0, 0]))
    assert np.all(out["obstacles"][:, 6] == 0.01)


def test_an_object_never_seen_gives_the_end_effector_pose():
    s = _leaving_scenario()
    s.target = TargetSpec(Static([2.0, 2.0, 0.0]))  # far out of view
    q = np.radians([-90, 0, 0, 0, 0, 0, 0])
    out = _run_perception(s, 0.2, q)
    ee = ArmKinematics(make_controller_plant()).pose(q)
    assert np.allclose(out["target_pose"][:, :2], ee[:2])
    assert np.all(out["perception_status"][:, 0] == 0.0)


# ---------------------------------------------------------------- full loop
@pytest.fixture(scope="module")
def fig11_vision_run():
    # 10 s: the object starts moving at 6.5 s and obstacle 1 passes link 5
    # closest at about 9 s (diagrams/fig11.yaml).
    s = load_scenario(FIG11_VISION, scenario_text="{duration_s: 10.0}")
    return run_scenario(s, None, progress=False, log_period_s=0.005)


def test_fig11_vision_is_collision_free_and_tracks_the_truth(fig11_vision_run):
    r = fig11_vision_run
    assert r["collided"] is False and r["min_clearance_m"] > 0.0
    assert r["estimate_finite"] is True
    assert r["detection_rate"] >= 0.95 and r["obstacle_detection_rate"] >= 0.95
    # Estimates within a few pixels-worth (1 px = 3.3 mm) of the truth.
    assert r["estimate_error_rms_mm"] < 2.0 and r["obstacle_estimate_error_rms_mm"] < 3.0
    # Tracking measured against the truth, not the estimate.
    log = r["log"]
    from stap_drake.sources.motion import MotionFn

    truth = MotionFn(load_scenario(FIG11_VISION).target.motion)
    k = len(log["t"]) // 2
    assert np.allclose(log["target_pose"][k], truth(log["t"][k])[0])
    assert not np.allclose(log["target_estimate"], log["target_pose"])
    # Arrived (5.5 s) and following the object as it starts to move (6.5 s),
    # before obstacle 1 drags the arm aside (scripted: 2.0-3.3 mm here too).
    err = np.linalg.norm(log["target_pose"][:, :2] - log["ee_pose"][:, :2], axis=1)
    window = (log["t"] > 5.5) & (log["t"] < 7.0)
    assert np.max(err[window]) < 5e-3


def test_scenario_copies_are_independent():
    s = load_scenario(FIG11_VISION)
    t = copy.deepcopy(s)
    t.perception.latency_s = 0.05
    assert s.perception.latency_s == 0.0


# ---------------------------------------------------------------- recording
def test_recording_shows_what_the_camera_sees(tmp_path):
    """Frustum, detections and estimates are in the scene from the start and move."""
    import subprocess

    from test_cli import cli_args, cli_env

    browser = pytest.importorskip("browser")
    try:
        browser.chromium_path()
    except browser.ChromiumNotFoundError as exc:
        pytest.skip(f"headless browser check needs Debian chromium: {exc}")
    out = tmp_path / "fig11_vision"
    proc = subprocess.run(
        cli_args(FIG11_VISION, out, scenario_text="{duration_s: 1.0}", extra=["--record"]),
        capture_output=True,
        text=True,
        env=cli_env(),
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    printed = json.loads(proc.stdout)
    assert printed["collided"] is False
    assert 0.0 <= printed["detection_rate"] <= 1.0 and "estimate_error_rms_mm" in printed
    result = browser.inspect_recording(out / "recording.html", timeout_s=120)
    paths = result["scene_paths"]
    from stap_drake.perception.view import ROOT

    for leaf in ("frustum", "object/disc", "detections/object", "detections/obstacle1"):
        assert f"{ROOT}/{leaf}" in paths, (leaf, [p for p in paths if ROOT in p])
    moved = {
        clip["path"]
        for clip in result["animation_clips"]
        if any("position" in track for track in clip["tracks"])
    }
    for leaf in ("detections/obstacle0", "estimates/obstacle0", "object"):
        assert any(p.endswith(f"{ROOT}/{leaf}") or p == f"{ROOT}/{leaf}" for p in moved), (
            leaf,
            sorted(moved)[:10],
        )
    assert result["console_errors"] == []


def test_an_object_hidden_by_the_arm_is_held_and_flagged():
    # The camera straight above the base; the object slides under the base
    # (r = 30 mm, as the disc) and stays there, hidden: occluded, not out of view.
    s = Scenario()
    s.track_attitude = False
    s.target = TargetSpec(Waypoints([0.0, 0.5], [[0.12, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    s.perception = Camera(position_m=[0.0, 0.0, 1.0], look_at_m=[0.0, 0.0, 0.0])
    q = np.radians([90, 0, 0, 0, 0, 0, 0])  # the links point away from the object
    out = _run_perception(s, 1.2, q)
    t, pose, status = out["t"], out["target_pose"], out["perception_status"]
    assert np.isfinite(pose).all() and np.isfinite(status).all()
    assert np.all(status[t < 0.2, 0] == 1.0)
    hidden = t > 0.7
    assert np.all(status[hidden, 0] == 0.0)  # flagged
    assert np.all(np.diff(status[hidden, 1]) > 0)  # and aging
    # Coasted on its last velocity for max_coast_s (0.3 s; it was last seen
    # at ~0.4 s on its way in, so it overshoots the origin by ~6 cm), then held.
    assert np.ptp(pose[t > 0.9, :2], axis=0).max() < 1e-12
    assert 0.0 < np.linalg.norm(pose[-1, :2]) < 0.12


# ---------------------------------------------------------------- spatial (RGB-D)
# Bounds and why (the default spatial view, 320 x 240 px, fov 0.75 rad: a pixel
# is 4.5-5 mm at the 1.4-1.6 m the items are from the camera):
# - depth detector, object sphere and obstacle spheres: 4 mm without noise,
#   5 mm with 6 levels of pixel noise and 1 mm of depth noise. The centroid of
#   a 6-9 px-radius blob is good to about half a pixel (the shaded rim loses
#   pixels on the dark side); the depth of each visible pixel is turned into
#   the distance to the centre exactly (Pinhole.sphere_centre), up to the
#   tessellated sphere; measured: object 0.9 mm / 0.8 mm, obstacles 3.0 mm /
#   3.4 mm (the 40 mm sphere's shaded side; arm turned away, nothing hidden);
# - full loop on iiwa_static through the camera, its first 0.5 s: the estimate
#   within 5 mm of the truth at every log sample (the detector's bound,
#   filtered; measured 1.5 mm max, 1.0 mm RMS). From about 0.6 s to 2 s the
#   wrist, rising to the target, hides the object from the default view: the
#   estimate is then held and flagged (the misses tests above), and coasts up
#   to 0.3 s on the velocity of its last, partly hidden detections (measured
#   up to 13 mm off in that window; 3 s run).
IIWA_STATIC = str(REPO / "diagrams" / "iiwa_static.yaml")
#: The iiwa turned away from the camera (joint 1 at 180 deg): it hides nothing.
IIWA_AWAY_DEG = [180, 30, 0, -60, 0, 60, 0]


def _spatial_scenario(**camera):
    s = load_scenario(IIWA_STATIC)
    s = override_scenario(
        s,
        "{target: {motion: !Circle {center: [0.45, 0.05, 0.5, 0.0, 3.14159265, 0.0],"
        " radius_m: 0.12, period_s: 4.0}},"
        " obstacles: [{name: a, shape: !Sphere {radius_m: 0.04},"
        " motion: !Static {position: [0.3, -0.3, 0.3]}},"
        " {name: b, shape: !Sphere {radius_m: 0.03},"
        " motion: !Circle {center: [0.6, 0.3, 0.8], radius_m: 0.1, period_s: 3.0}}]}",
    )
    s.perception = Camera(**camera)
    return s


def _render_spatial(q, times, attitude, **camera):
    """Truth (object centre, obstacle centres) and detections at ``times``.

    The target circles with ``attitude``, which sets where the object sphere
    sits about the target point (the detector measures only its centre).
    """
    from stap_drake.perception.scene import object_centre

    s = _spatial_scenario(**camera)
    s.target.motion.center[3:] = list(attitude)
    cp = _camera(s, make_controller_plant(s.model))
    ctx = cp.CreateDefaultContext()
    cp.GetInputPort("arm_positions").FixValue(ctx, q)
    det = cp.tracker._detector
    rng = np.random.default_rng(2)
    sensor_ctx = cp.camera.GetMyContextFromRoot(ctx)
    out = []
    for t in times:
        ctx.SetTime(t)
        x = cp.GetOutputPort("truth.target_pose").Eval(ctx)
        rgb = np.asarray(cp.camera.color_image_output_port().Eval(sensor_ctx).data)[:, :, :3]
        depth = np.asarray(cp.camera.depth_image_32F_output_port().Eval(sensor_ctx).data)
        obstacles = cp.GetOutputPort("truth.obstacles").Eval(ctx).reshape(-1, 7)[:, :3].copy()
        found = det.detect(det.noisy(rgb, rng), depth, rng)
        out.append((object_centre(s.perception, x), obstacles, found))
    return out


@pytest.mark.parametrize(
    ("noise", "bound_m"),
    [({"pixel_noise_std": 0.0, "depth_noise_std_m": 0.0}, 0.004), ({}, 0.005)],
)
def test_depth_detector_finds_the_object_and_spheres_in_3d(noise, bound_m):
    q = np.radians(IIWA_AWAY_DEG)
    rows = []
    # Attitudes that put the object below, beside and tilted from the target point.
    for k, attitude in enumerate(([0, np.pi, 0], [np.pi / 2, 0, 0], [0.5, 2.5, 0.3])):
        rows += _render_spatial(q, [0.6 * k, 0.6 * k + 1.7], attitude, **noise)
    worst_t, worst_o = 0.0, 0.0
    for centre, obstacles, det in rows:
        assert det.target_p is not None and det.target_p.shape == (3,)
        worst_t = max(worst_t, np.linalg.norm(det.target_p - centre))
        for p, truth in zip(det.obstacles, obstacles, strict=True):
            assert p is not None
            worst_o = max(worst_o, np.linalg.norm(p - truth))
    assert worst_t < bound_m, worst_t
    assert worst_o < bound_m, worst_o


def test_spatial_camera_defaults_to_the_spatial_view_and_keeps_a_given_one():
    from stap_drake.perception.camera import make_pinhole
    from stap_drake.perception.config import SPATIAL_VIEW

    s = load_scenario(IIWA_STATIC)
    s = override_scenario(s, "{perception: !Camera {}}")
    cp = _camera(s, make_controller_plant(s.model))
    np.testing.assert_allclose(cp.pinhole.X_WC.translation(), SPATIAL_VIEW[0])
    given = Camera(position_m=[0.0, -1.5, 0.5], look_at_m=[0.4, 0.0, 0.4], up_hint=[0, 0, 1])
    np.testing.assert_allclose(make_pinhole(given, spatial=True).X_WC.translation(), [0, -1.5, 0.5])


def test_spatial_loop_through_the_depth_camera_tracks_the_truth():
    s = load_scenario(IIWA_STATIC)
    s = override_scenario(s, "{duration_s: 0.5, perception: !Camera {}}")
    r = run_scenario(s, None, progress=False)
    log = r["log"]
    assert r["estimate_finite"] and np.isfinite(log["q"]).all()
    assert r["detection_rate"] > 0.9 and r["perception_flagged_time_s"] == 0.0
    err = np.linalg.norm(log["target_estimate"][:, :3] - log["target_pose"][:, :3], axis=1)
    assert err.max() < 0.005, err.max()
    assert r["estimate_error_max_mm"] < 5.0
    # The attitude is the script's, not measured: exactly the truth's.
    np.testing.assert_array_equal(log["target_estimate"][:, 3:], log["target_pose"][:, 3:])
    assert r["perception_attitude"] == "scripted"


def test_iiwa_moving_vision_is_iiwa_moving_through_the_camera():
    vision = load_scenario(str(REPO / "diagrams" / "iiwa_moving_vision.yaml"))
    assert isinstance(vision.perception, Camera)
    moving = load_scenario(str(REPO / "diagrams" / "iiwa_moving.yaml"))
    assert dataclasses.replace(vision, perception=Scripted()) == moving


def test_a_partly_hidden_sphere_is_flagged_and_widened_by_the_bound_of_its_error():
    """iiwa_moving_vision's sphere 2 as it closes on the elbow, at the arm's postures of
    the shipped run at 12.13-12.3 s (copied from its log): the elbow hides part of it.
    Each detection is flagged partial, is within ``partial_error_bound`` of the truth
    (0.53 r = 21 mm for r = 40 mm; measured 10-16 mm, where a whole blob is within 5
    mm), and the tracker widens the sphere by the bound for PARTIAL_HOLD_FRAMES frames
    from the last partial one (its own and the next two), then not. Before
    2026-12-24 nothing was widened there and the shipped run touched sphere 2 (-1.6 mm)."""
    from stap_drake.perception.tracker import PARTIAL_HOLD_FRAMES

    s = load_scenario(str(REPO / "diagrams" / "iiwa_moving_vision.yaml"))
    cp = _camera(s, make_controller_plant(s.model))
    ctx = cp.CreateDefaultContext()
    det, tracker = cp.tracker._detector, cp.tracker
    sensor_ctx = cp.camera.GetMyContextFromRoot(ctx)
    bound = det.partial_error_bound(0.04)
    assert bound == pytest.approx(0.04 * np.sqrt(1 - 0.85**2))
    st = tracker.initial_state()
    postures = {
        12.134: [7.93, 31.89, -40.75, -69.21, 11.03, 82.69, -31.62],
        12.234: [7.89, 31.69, -41.54, -69.0, 10.54, 83.09, -30.14],
        12.3: [7.85, 31.54, -42.01, -68.83, 10.23, 83.45, -29.14],
    }
    errors = []
    for t, q_deg in postures.items():
        q = np.radians(q_deg)
        cp.GetInputPort("arm_positions").FixValue(ctx, q)
        ctx.SetTime(t)
        truth = cp.GetOutputPort("truth.obstacles").Eval(ctx).reshape(-1, 7)[1, :3].copy()
        rgb = np.asarray(cp.camera.color_image_output_port().Eval(sensor_ctx).data)[:, :, :3]
        depth = np.asarray(cp.camera.depth_image_32F_output_port().Eval(sensor_ctx).data)
        rng = np.random.default_rng(0)  # the same noise draws in every frame
        found = det.detect(det.noisy(rgb, rng), depth[:, :, 0], rng)
        assert found.obstacles[1] is not None and found.obstacles_partial[1], t
        errors.append(np.linalg.norm(found.obstacles[1] - truth))
        st.rng = np.random.default_rng(0)  # the tracker's detection is the one above
        tracker.step(st, t, rgb, depth[:, :, 0], lambda q=q: q)
        radius = tracker.estimates(st, t, blend=False)["obstacles"].reshape(-1, 7)[1, 6]
        assert radius == pytest.approx(0.04 + bound, abs=1e-12), t
    assert max(errors) <= bound, errors
    assert max(errors) > 0.005, errors  # what a whole blob's bound would not cover
    # Whole frames (the arm turned away) after the last partial one.
    away = np.radians(IIWA_AWAY_DEG)
    cp.GetInputPort("arm_positions").FixValue(ctx, away)
    period = 1.0 / s.perception.frame_rate_hz
    for k in range(1, PARTIAL_HOLD_FRAMES + 1):
        t = 12.3 + k * period
        ctx.SetTime(t)
        rgb = np.asarray(cp.camera.color_image_output_port().Eval(sensor_ctx).data)[:, :, :3]
        depth = np.asarray(cp.camera.depth_image_32F_output_port().Eval(sensor_ctx).data)
        tracker.step(st, t, rgb, depth[:, :, 0], lambda: away)
        radius = tracker.estimates(st, t, blend=False)["obstacles"].reshape(-1, 7)[1, 6]
        held = k < PARTIAL_HOLD_FRAMES
        assert radius == pytest.approx(0.04 + (bound if held else 0.0), abs=1e-12), k
