"""The perception process's pieces in one process: the world camera's frames through the
perception process's detector, and the planner's ``!Lcm`` source on ``memq://``.

No timing: the source runs in a Simulator without pacing, fed by messages
published at known scene times, so every figure below is exact or bounded by
the detector's noise.

- A frame rendered by ``WorldCamera`` (the arm at its start, the object under
  its tool) and decoded by ``Perceiver`` (the
  ``lcmt_image_array`` round trip, zlib) gives the object and the spheres
  within 5 mm of the script (the RGB-D detector's bound in
  ``test_perception.py`` is 3-5 mm with noise).
- The source predicts an item forward by its age on its velocity (to 1e-6 m,
  the single precision of the message), holds a missed target with zero
  velocity after ``target_hold_s`` (0.12 s here) of misses in the frames (the
  latency is not a miss), widens an obstacle by ``sigmas * sigma +
  speed * age`` (capped), and once the stream is stale holds the target at the
  end effector's pose and the obstacles at rest, widened by the full cap; a
  message with a NaN is refused and counted; no output is ever non-finite.
  Without the widening (both terms 0) the radius stays the estimate's.
- An estimate older than ``max_predict_s`` on a live stream keeps the
  obstacle's velocity, and its sphere contains the true obstacle moving on
  (to 1 um): reported frozen and at rest, it did neither.
"""

import dataclasses

import numpy as np
import pytest
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator

from stap_drake.hardware.sim import make_controller_plant
from stap_drake.perception.config import Lcm
from stap_drake.perception.lcm.messages import encode_estimate
from stap_drake.perception.lcm.perceive import Perceiver
from stap_drake.perception.lcm.predict import predict_into
from stap_drake.perception.lcm.source import LcmPerception
from stap_drake.perception.lcm.world import WorldCamera
from stap_drake.scenario import load_scenario
from stap_drake.sources.motion import MotionFn

SCENARIO = "diagrams/iiwa_moving_vision.yaml"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIO)


def test_world_frames_through_the_perception_process_find_the_truth(scenario):
    cam = scenario.perception
    world, perceiver = WorldCamera(scenario, cam), Perceiver(scenario, cam)
    q = np.radians(scenario.q0_deg)
    t = 1.0  # the object under the tool at q0 (the arm is not moved here)
    for k in range(4):  # a few frames so the filters settle
        data = world.message(t + k / cam.frame_rate_hz, q, wall_utime=123 + k)
        wall, values, scene_t = perceiver.process(data)
    assert wall == 126 and scene_t == pytest.approx(t + 3 / cam.frame_rate_hz)
    target = MotionFn(scenario.target.motion)(scene_t)[0][:3]
    got = np.array([values[f"target.{a}"] for a in "xyz"])
    assert values["target.seen"] == 1.0
    assert np.linalg.norm(got - target) < 0.005
    for o in scenario.obstacles:
        p = MotionFn(o.motion)(scene_t)[0][:3]
        est = np.array([values[f"{o.name}.{a}"] for a in "xyz"])
        assert values[f"{o.name}.seen"] == 1.0
        assert np.linalg.norm(est - p) < 0.005, o.name
    with pytest.raises(ValueError):
        perceiver.process(b"not an image")


def _values(scenario, *, p_t, v_t, seen_t=1.0, age_t=0.0, sigma=0.002, speed=0.1):
    v = {"frame": 1.0, "scene_time_s": 0.0, "pipeline_s": 0.01, "publish_wall_mod_s": 0.0}
    v |= {"target.seen": seen_t, "target.age_s": age_t, "target.sigma_m": 0.001}
    for a, x, u in zip(("x", "y", "z"), p_t, v_t, strict=True):
        v[f"target.{a}"], v[f"target.v{a}"] = x, u
    for i, o in enumerate(scenario.obstacles):
        p = np.array([0.0, 0.3 * i, 1.2])
        for k, a in enumerate("xyz"):
            v[f"{o.name}.{a}"] = p[k]
            v[f"{o.name}.v{a}"] = speed if a == "x" else 0.0
        v |= {f"{o.name}.seen": 1.0, f"{o.name}.age_s": 0.0}
        v |= {f"{o.name}.sigma_m": sigma, f"{o.name}.radius_m": o.shape.radius_m}
    return v


def _source(scenario, config, lcm):
    plant = make_controller_plant(scenario.model)
    src = LcmPerception(
        config, scenario.target, scenario.obstacles, plant, ee_frame=scenario.ee_frame, lcm=lcm
    )
    ctx = src.CreateDefaultContext()
    q = np.radians(scenario.q0_deg)
    src.GetInputPort("arm_positions").FixValue(ctx, q)
    sim = Simulator(src, ctx)
    from stap_drake.task import make_task

    return src, sim, make_task(plant, scenario.ee_frame).pose(q)


def _out(src, sim, name):
    return src.GetOutputPort(name).Eval(sim.get_context()).copy()


def test_the_source_predicts_holds_widens_and_never_emits_nan(scenario):
    lcm = DrakeLcm("memq://")
    cfg = Lcm(lcm_url="memq://", stale_timeout_s=0.25, max_predict_s=0.3, target_hold_s=0.12)
    src, sim, ee_pose = _source(scenario, cfg, lcm)
    p0, v0 = np.array([0.5, 0.1, 0.6]), np.array([0.1, -0.05, 0.02])
    lcm.Publish(cfg.estimate_channel, encode_estimate(0, _values(scenario, p_t=p0, v_t=v0)))
    sim.Initialize()
    sim.AdvanceTo(0.1)
    pose = _out(src, sim, "target_pose")
    assert np.allclose(pose[:3], p0 + 0.1 * v0, atol=1e-6)
    assert np.allclose(_out(src, sim, "target_velocity")[:3], v0, atol=1e-6)
    rows = _out(src, sim, "obstacles").reshape(-1, 7)
    r = scenario.obstacles[0].shape.radius_m
    # 3 sigma (6 mm) + speed x age (0.1 m/s x 0.1 s = 10 mm).
    assert rows[0, 6] == pytest.approx(r + 0.006 + 0.010, abs=1e-6)
    assert rows[0, 0] == pytest.approx(0.0 + 0.1 * 0.1, abs=1e-6)

    # A missed target (age since detection 0.2 s > target_hold_s): held, zero velocity.
    t1 = 0.15
    missed = _values(scenario, p_t=p0, v_t=v0, seen_t=0.0, age_t=0.2)
    missed["frame"] = 2.0
    lcm.Publish(cfg.estimate_channel, encode_estimate(round(t1 * 1e6), missed))
    sim.AdvanceTo(0.2)
    assert np.allclose(_out(src, sim, "target_pose")[:3], p0, atol=1e-6)
    assert np.all(_out(src, sim, "target_velocity") == 0.0)
    assert _out(src, sim, "perception_status")[0] == 0.0

    # A message with a NaN is refused and counted; the last good one stays.
    bad = _values(scenario, p_t=[np.nan, 0, 0], v_t=v0)
    bad["frame"] = 3.0
    lcm.Publish(cfg.estimate_channel, encode_estimate(round(0.19 * 1e6), bad))
    sim.AdvanceTo(0.22)
    assert src.frame_counts(sim.get_context())["rejected"] == 1

    # Stale (no estimate for 0.25 s): the target is the end effector's pose, at rest;
    # the obstacles are held at rest, widened by the full cap.
    sim.AdvanceTo(0.6)
    assert np.allclose(_out(src, sim, "target_pose"), ee_pose, atol=1e-9)
    assert np.all(_out(src, sim, "target_velocity") == 0.0)
    held = _out(src, sim, "obstacles").reshape(-1, 7)
    assert np.all(held[:, 3:6] == 0.0)
    assert held[0, 6] == pytest.approx(r + cfg.max_margin_growth_m, abs=1e-6)
    sim.AdvanceTo(0.8)
    assert np.allclose(_out(src, sim, "obstacles").reshape(-1, 7), held)
    for name in ("target_pose", "target_velocity", "obstacles", "perception_status"):
        assert np.all(np.isfinite(_out(src, sim, name)))
    # Predicted, missed, NaN-refused and stale periods all ran the one compiled
    # specialization the source warmed up (another argument type would have compiled
    # a second one, in the loop: a stall of seconds on a machine without the cache).
    assert len(predict_into.signatures) == 1


def test_a_target_seen_in_the_newest_frame_is_predicted_whatever_the_latency(scenario):
    """The target detected in the newest frame, that frame 0.2 s old when used (the
    deploy-vision pipeline's 0.12-0.17 s latency is above the default
    ``target_hold_s``, 0.1 s): predicted ``p + v age`` with its velocity, not held.
    Counting the latency as a miss held it at rest in 88-99 % of deploy-vision's
    fresh periods. 1e-6 m: the message's single precision."""
    lcm = DrakeLcm("memq://")
    cfg = Lcm(lcm_url="memq://")
    assert cfg.target_hold_s < 0.2 < min(cfg.stale_timeout_s, cfg.max_predict_s)
    src, sim, _ = _source(scenario, cfg, lcm)
    p0, v0 = np.array([0.5, 0.1, 0.6]), np.array([0.1, -0.05, 0.02])
    lcm.Publish(cfg.estimate_channel, encode_estimate(0, _values(scenario, p_t=p0, v_t=v0)))
    sim.Initialize()
    sim.AdvanceTo(0.2)
    assert np.allclose(_out(src, sim, "target_pose")[:3], p0 + 0.2 * v0, atol=1e-6)
    assert np.allclose(_out(src, sim, "target_velocity")[:3], v0, atol=1e-6)


def test_without_widening_the_radius_stays_the_estimates(scenario):
    lcm = DrakeLcm("memq://")
    cfg = dataclasses.replace(
        Lcm(lcm_url="memq://"), uncertainty_sigmas=0.0, max_margin_growth_m=0.0
    )
    src, sim, _ = _source(scenario, cfg, lcm)
    values = _values(scenario, p_t=[0.5, 0.1, 0.6], v_t=[0, 0, 0])
    lcm.Publish(cfg.estimate_channel, encode_estimate(0, values))
    sim.Initialize()
    sim.AdvanceTo(0.1)
    rows = _out(src, sim, "obstacles").reshape(-1, 7)
    assert np.allclose(rows[:, 6], [o.shape.radius_m for o in scenario.obstacles], atol=1e-7)


def test_an_estimate_older_than_the_prediction_keeps_moving_and_covers_the_truth(scenario):
    """A live stream (``stale_timeout_s`` 1 s) whose estimate is older than
    ``max_predict_s`` (0.3 s), as on a loaded machine: the obstacle keeps its
    velocity (the planner's braking sees it approach) and the sphere it is
    given contains the true obstacle moving on at that velocity, whatever the
    age up to the timeout. Reported frozen and at rest, the true obstacle left
    the 50 mm cap at 0.3 s + 0.05 m / 0.1 m/s = 0.8 s, and the braking saw a
    static obstacle from 0.3 s on."""
    lcm = DrakeLcm("memq://")
    cfg = Lcm(lcm_url="memq://", stale_timeout_s=1.0, max_predict_s=0.3)
    src, sim, _ = _source(scenario, cfg, lcm)
    speed = 0.1
    values = _values(scenario, p_t=[0.5, 0.1, 0.6], v_t=[0, 0, 0], speed=speed)
    lcm.Publish(cfg.estimate_channel, encode_estimate(0, values))
    sim.Initialize()
    r = scenario.obstacles[0].shape.radius_m
    for age in (0.2, 0.5, 0.8, 0.95):
        sim.AdvanceTo(age)
        assert _out(src, sim, "perception_status")[1] < cfg.stale_timeout_s  # still live
        row = _out(src, sim, "obstacles").reshape(-1, 7)[0]
        assert np.allclose(row[3:6], [speed, 0, 0], atol=1e-6), age
        truth = np.array([speed * age, 0.0, 1.2])
        # Inside with 1 um to spare (the message's single precision).
        assert np.linalg.norm(row[:3] - truth) + r <= row[6] + 1e-6, age


def test_a_live_stream_of_late_estimates_is_not_stale(scenario):
    """Stale means no new estimate for ``stale_timeout_s`` (the perception process died
    or stalled), not an old one: on a loaded machine every estimate arrives 0.4 s after
    its capture (above the default 0.25 s), one every 0.1 s. Those are predicted and
    widened, not held: the obstacle keeps its velocity and the target follows the
    estimates (counting the latency as staleness held the obstacles at rest for 14-16
    s of deploy-vision's 20, while they moved on into the held arm). Once the
    estimates stop, the stream is stale 0.25 s after the last one arrived."""
    lcm = DrakeLcm("memq://")
    cfg = Lcm(lcm_url="memq://")
    latency, speed = 0.4, 0.1
    assert latency > cfg.stale_timeout_s
    src, sim, ee_pose = _source(scenario, cfg, lcm)
    v0 = np.array([0.05, 0.0, 0.0])
    arrived = 0.0
    for k in range(12):
        arrived = 0.5 + 0.1 * k
        capture = arrived - latency
        p_t = np.array([0.5, 0.1, 0.6]) + v0 * capture
        values = _values(scenario, p_t=p_t, v_t=v0, speed=speed)
        values["frame"] = float(k + 1)
        lcm.Publish(cfg.estimate_channel, encode_estimate(round(capture * 1e6), values))
        if k == 0:
            sim.get_mutable_context().SetTime(arrived)
            sim.Initialize()
        sim.AdvanceTo(arrived + 0.05)
        status = _out(src, sim, "perception_status")
        assert status[0] == 1.0 and status[1] > cfg.stale_timeout_s, k  # fresh, yet old
        row = _out(src, sim, "obstacles").reshape(-1, 7)[0]
        assert np.allclose(row[3:6], [speed, 0, 0], atol=1e-6), k  # still moving
        pose = _out(src, sim, "target_pose")
        assert np.allclose(pose[:3], p_t + cfg.max_predict_s * v0, atol=1e-6), k
    assert src.frame_counts(sim.get_context())["stale_time_s"] == 0.0
    sim.AdvanceTo(arrived + cfg.stale_timeout_s + 0.02)
    assert _out(src, sim, "perception_status")[0] == 0.0
    assert np.allclose(_out(src, sim, "target_pose"), ee_pose, atol=1e-9)
    assert np.all(_out(src, sim, "obstacles").reshape(-1, 7)[:, 3:6] == 0.0)


def test_the_sources_state_is_copied_by_sharing_what_is_never_changed_in_place(scenario):
    """Drake copies the source's abstract state at every poll (twice); a deep copy of the
    newest record and of the list of ages grew with the run. Every field is replaced,
    never changed in place, so a copy shares them: here after 20 estimates and a stale
    hold, a deep copy holds the very same record, ages and held pose, and each of them
    refuses a change in place (so no later poll can change a copy behind its back). The
    counts still see every estimate."""
    import copy

    lcm = DrakeLcm("memq://")
    cfg = Lcm(lcm_url="memq://", stale_timeout_s=0.25)
    src, sim, _ = _source(scenario, cfg, lcm)
    p0, v0 = np.array([0.5, 0.1, 0.6]), np.array([0.1, -0.05, 0.02])
    for k in range(20):
        values = _values(scenario, p_t=p0, v_t=v0)
        values["frame"] = float(k + 1)
        lcm.Publish(cfg.estimate_channel, encode_estimate(round(k * 0.01 * 1e6), values))
        if k == 0:
            sim.Initialize()  # waits for the first estimate
        sim.AdvanceTo(0.01 * (k + 1))
    sim.AdvanceTo(0.7)  # stale: the pose is held
    st = src.estimates.estimate_state(sim.get_context())
    assert st.received == 20 and len(st.ages) == 20 and st.hold_pose is not None
    twin = copy.deepcopy(st)
    assert twin is not st
    assert twin.values is st.values and twin.ages is st.ages and twin.hold_pose is st.hold_pose
    with pytest.raises(TypeError):
        st.values["frame"] = 0.0
    with pytest.raises(ValueError):
        st.hold_pose[0] = 0.0
    assert isinstance(st.ages, tuple) and isinstance(st.obstacles_seen, tuple)
    counts = src.frame_counts(sim.get_context())
    assert counts["frames"] == 20 and len(counts["estimate_age_at_receipt_s"]) == 20


def test_a_spatial_targets_attitude_is_its_script_read_from_the_truth(scenario):
    """The camera measures no attitude: a fresh spatial estimate carries the script's
    attitude and angular velocity, which the source reads from the truth's ports (the
    script is evaluated once per time for both), so they agree exactly, at rest before
    the script moves and while it turns."""
    lcm = DrakeLcm("memq://")
    cfg = Lcm(lcm_url="memq://", stale_timeout_s=10.0, max_predict_s=10.0)
    src, sim, _ = _source(scenario, cfg, lcm)
    p0, v0 = np.array([0.5, 0.1, 0.6]), np.zeros(3)
    for k, t in enumerate((0.5, 3.0, 5.0)):
        values = _values(scenario, p_t=p0, v_t=v0)
        values["frame"] = float(k + 1)
        lcm.Publish(cfg.estimate_channel, encode_estimate(round(t * 1e6), values))
        if k == 0:
            sim.Initialize()
        sim.AdvanceTo(t + 0.01)
        for port in ("target_pose", "target_velocity"):
            got, truth = _out(src, sim, port), _out(src, sim, f"truth.{port}")
            np.testing.assert_array_equal(got[3:], truth[3:], err_msg=f"{port} at {t} s")
        if t > 2.5:  # the script turns from 2 s on
            assert np.linalg.norm(_out(src, sim, "target_velocity")[3:]) > 1e-3
