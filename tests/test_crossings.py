"""Seeded obstacle crossings: the family of 20 (robust form, avoidance on and off) and a
CI-sized campaign through ``stap-drake crossings`` (damper form).

Safety property with its counter-check: with the default parameters no
crossing collides (SceneGraph signed distance >= 0 at every 2 ms sample);
with avoidance switched off the same family collides in most cases, which
shows the collision check can fail. Commands stay finite and within limits.
"""

import numpy as np
import pytest

from stap_drake.experiments.crossings.families import make_crossings
from stap_drake.experiments.crossings.report import collision_lines
from stap_drake.experiments.crossings.runs import run_crossings
from stap_drake.hardware import make_controller_plant

N = 20


@pytest.fixture(scope="module")
def family():
    return make_crossings(N, seed=0)


@pytest.fixture(scope="module")
def rows_on(family):
    return run_crossings(family, avoidance=True)


@pytest.fixture(scope="module")
def rows_off(family):
    return run_crossings(family, avoidance=False)


def test_family_is_seeded_and_varied(family):
    again = make_crossings(N, seed=0)
    assert [s.obstacles[0].motion for s in again] == [s.obstacles[0].motion for s in family]
    v = np.array([s.obstacles[0].motion.velocity[:2] for s in family])
    speeds = np.linalg.norm(v, axis=1)
    assert speeds.max() <= 0.10 + 1e-12 and speeds.min() >= 0.03 - 1e-12
    # Obstacles come from many directions (both sides of the arm).
    angles = np.arctan2(v[:, 1], v[:, 0])
    assert np.ptp(angles) > np.pi


def test_no_collision_with_avoidance(rows_on):
    collided = [r["index"] for r in rows_on if r["collided"]]
    assert collided == [], f"crossings {collided} collided"
    assert all(r["finite"] for r in rows_on)
    a_max = make_controller_plant().GetAccelerationUpperLimits()[0]
    assert max(r["max_joint_accel_rad_s2"] for r in rows_on) <= a_max


def test_most_collide_without_avoidance(rows_off):
    rate = np.mean([r["collided"] for r in rows_off])
    assert rate >= 0.8, rate


def test_tracking_is_kept_while_no_obstacle_is_near(rows_on):
    # Until the obstacle first comes within d_m the end effector holds its
    # target to 1 mm (the avoidance term is exactly zero there).
    worst = max(r["max_error_before_near_m"] for r in rows_on)
    assert worst < 1e-3, worst


def test_tracking_recovers_in_most_crossings(rows_on):
    # Measured floor, not a target: near contact the robust form trades
    # tracking for clearance, and a head-on obstacle can sweep the arm along
    # (README, "Obstacles"). Measured on this family (seed 0, runs that end 3 s
    # after the obstacle has left, commit 5f0dc05, run alone): 17 of 20 end within
    # 5 mm. The floor is 14: a crossing can flip on a last-bit difference (which
    # way the chain folds; see the fig11 fixture in test_obstacles.py), so three
    # are allowed to; losing more is a regression. The family now rejects
    # obstacles that start in a pocket of the chain and runs 2 s longer
    # (docs/AVOIDANCE.md, "Campaign"): the seed-0 family changed and still meets
    # this floor (the count itself was not re-measured).
    final = np.array([r["final_tracking_error_m"] for r in rows_on])
    assert np.sum(final < 5e-3) >= 14, np.round(final * 1e3, 1)


# ------------------------------------------------------------------ campaign (CI-sized)
#: A small family for CI (neither a tuning seed nor a held-out seed of
#: docs/AVOIDANCE.md): fast obstacles, so that each run is a few seconds of simulated
#: time. Seed 7's crossing 1 collides (a path that runs along links 2-5 from next to
#: the base; see docs/AVOIDANCE.md), so this is a regression check of a family that
#: passes, and the campaign figures are in the docs.
CI_SEED, CI_N, CI_SPEED = 8, 2, (0.15, 0.20)


@pytest.fixture(scope="module")
def ci_campaign(tmp_path_factory):
    import json

    from stap_drake import cli

    out = tmp_path_factory.mktemp("crossings")
    argv = ["crossings", "--n", str(CI_N), "--seed", str(CI_SEED), "--speed", *map(str, CI_SPEED)]
    argv += ["--override", "{planner: {avoidance_form: damper}}", "--jobs", "2"]
    argv += ["--oracle", "off"]  # tests/test_oracle.py tests the verdicts
    assert cli.main([*argv, "--out", str(out)]) == 0
    return out, json.loads((out / "crossings.json").read_text())


def test_campaign_command_writes_its_outputs(ci_campaign):
    out, doc = ci_campaign
    assert (out / "crossings.md").read_text().startswith("# Crossings")
    assert (out / "crossings.png").stat().st_size > 10_000
    assert doc["failures"] == [] and doc["summaries"]["sta_tanh"]["runs"] == CI_N


def test_campaign_has_no_collision_with_damper_avoidance(ci_campaign):
    _, doc = ci_campaign
    rows = doc["rows"]["sta_tanh"]
    assert [r["index"] for r in rows if r["collided"]] == []
    assert all(r["finite"] for r in rows)
    a_max = make_controller_plant().GetAccelerationUpperLimits()[0]
    assert max(r["max_joint_accel_rad_s2"] for r in rows) <= a_max


def test_the_same_campaign_collides_without_avoidance():
    # The counter-check: the same crossings, avoidance off, run until the obstacle
    # has left (no recovery phase needed to see the collision).
    import dataclasses

    family = make_crossings(CI_N, CI_SEED, speed_range=CI_SPEED)
    family = [dataclasses.replace(s, duration_s=s.duration_s - 3.0) for s in family]
    rows = run_crossings(family, avoidance=False, log_period_s=0.005)
    assert sum(r["collided"] for r in rows) == CI_N, [r["min_clearance_m"] for r in rows]
    # The contact diagnosis tells these collisions from speed-limited ones: with
    # avoidance off nothing asks the arm to move (the target is static), so no planned
    # joint speed comes near its limit before the contact.
    for r in rows:
        c = r["contact"]
        assert c["t_contact_s"] is not None and c["speed_share"] < 0.5, c
        assert c["saturated_joints"] == [] and c["limit_margin_rad"] > 0.0, c
    text = collision_lines({"sta_tanh": [{"index": i, **r} for i, r in enumerate(rows)]})
    assert text.count("\n- sta_tanh #") == CI_N, text


def test_contact_context_finds_the_saturated_joint():
    """Exact figures on a made-up log: joint 2 runs at its limit in the window before
    the first contact (t = 1.0 s), joint 1 touches its position limit earlier."""
    from stap_drake.metrics import contact_context

    t = np.linspace(0.0, 2.0, 201)  # 10 ms samples
    d = np.where(t < 1.0, 0.02, -0.001)
    q = np.zeros((201, 2))
    q[:50, 0] = 1.0  # at q_hi until 0.49 s: outside the 0.3 s window
    q[70:, 1] = 0.5
    qd = np.zeros((201, 2))
    qd[80:101, 1] = -2.0  # 0.8-1.0 s, in the window
    qd[101:, 0] = 3.0  # after the contact: not counted
    c = contact_context(t, d, q, qd, [-1.0, -1.0], [1.0, 1.0], [2.0, 4.0])
    assert c["t_contact_s"] == pytest.approx(1.0)
    assert c["speed_share"] == pytest.approx(0.5)  # 2 of joint 2's 4 rad/s
    assert c["saturated_joints"] == []
    assert c["limit_margin_rad"] == pytest.approx(0.5)  # joint 2 at 0.5 of 1
    c = contact_context(t, d, q, qd, [-1.0, -1.0], [1.0, 1.0], [2.0, 2.05])
    assert c["saturated_joints"] == [2] and c["speed_share"] == pytest.approx(2.0 / 2.05)
    assert contact_context(t, np.abs(d), q, qd, [-1, -1], [1, 1], [2, 2])["t_contact_s"] is None


def test_spatial_lines_keep_clear_of_what_the_first_joint_only_spins():
    """iiwa14: no obstacle line within BASE_MARGIN_M of the base and link 1 on joint 1's
    axis (z from 0 to joint 2, 0.36 m): joint 1 only spins them, so nothing moves it out of a line
    that comes along it (seed 2110's crossing 1 went through it at the axis, -84.8 mm,
    with the arm never moving, before such lines were rejected). The segment is found
    from the model."""
    from stap_drake.experiments.crossings import families as F
    from stap_drake.experiments.crossings import geometry as G
    from stap_drake.kinematics import ArmKinematics

    plant = make_controller_plant("iiwa14")
    kin = ArmKinematics(plant)
    q0 = np.radians(F.START_Q_DEG_IIWA14)
    fixed = G._fixed_points(plant, kin, q0)
    heights = sorted(float(p[2]) for p in fixed)
    assert max(abs(p[0]) + abs(p[1]) for p in fixed) < 1e-9
    assert heights[0] == pytest.approx(0.0, abs=1e-9) and heights[-1] == pytest.approx(0.36)
    for s in F.make_crossings(10, 2110, speed_range=(0.03, 0.2), model="iiwa14"):
        m = s.obstacles[0].motion
        u = np.asarray(m.velocity) / np.linalg.norm(m.velocity)
        gap = min(G._line_distance(u, np.asarray(m.start), p) for p in fixed)
        assert gap >= G.BASE_MARGIN_M, gap


def test_the_table_says_which_runs_had_no_recovery_window():
    """A run that ended before a full RECOVERY_S window after the pass is not counted as
    recovered, and the table says how many there were (held-out iiwa14 seed 2120: 2 of
    the 5 not back within 5 mm had no window)."""
    from stap_drake.experiments.crossings.report import markdown, summarize_rows

    base = {
        "collided": False, "min_clearance_m": 0.015, "max_tracking_error_m": 0.01,
        "recovery_time_s": 0.0, "accel_total_variation": 1.0, "max_joint_accel_rad_s2": 1.0,
        "step_time_s": 1e-3, "finite": True,
    }  # fmt: skip
    rows = [
        {**base, "recovered": True, "error_after_recovery_m": 0.001},
        {**base, "recovered": False, "error_after_recovery_m": 0.02},
        {**base, "recovered": False, "error_after_recovery_m": None, "recovery_time_s": None},
    ]
    s = summarize_rows(rows)
    assert (s["recovered"], s["no_window"]) == (1, 1)
    assert "| 1/3 (33 %; 1 without a window) |" in markdown({"sta_tanh": s}, "t")
    assert "without a window" not in markdown({"sta_tanh": summarize_rows(rows[:2])}, "t")
    rows[0]["extended_to_s"] = 30.0  # it ran on past the family's duration for its window
    assert "| 1/3 (33 %; 1 without a window; 1 run on for one) |" in markdown(
        {"sta_tanh": summarize_rows(rows)}, "t"
    )


@pytest.mark.parametrize("model", ["planar7", "iiwa14"])
def test_no_arm_posture_is_within_d_m_of_an_obstacle_that_has_departed(model):
    """``departure_time``'s bound: at that time every crossing's obstacle is more than
    ``d_m`` from the arm at 200 random postures within the joint limits (the bound is
    on any posture, so any violation is a bug; 1e-9 m for the distance's rounding)."""
    from stap_drake.avoidance.clearance import ClearanceModel
    from stap_drake.experiments.crossings.families import departure_time

    plant = make_controller_plant(model)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    rng = np.random.default_rng(5)
    for s in make_crossings(4, 2130, speed_range=(0.03, 0.2), model=model):
        t = departure_time(s)
        m = s.obstacles[0].motion
        assert t > 0.0
        p = np.asarray(m.start) + t * np.asarray(m.velocity)
        row = np.array([[*p, *m.velocity, s.obstacles[0].shape.radius_m]])
        clearance = ClearanceModel(model, s.obstacles, s.ee_frame)
        d = min(clearance.min_distance(rng.uniform(lo, hi), row) for _ in range(50))
        assert d > s.planner.d_m_m - 1e-9, d


def test_a_crossing_without_a_recovery_window_runs_on_until_it_has_one():
    """Tuning seed 3600, crossing 72 (0.037 m/s): the displaced arm stays within d_m of
    the slow obstacle past the family's duration (16.4 s pass, 18.2 s run), so at that
    duration its row had no window. The campaign's run goes on (the same deterministic
    run, longer) until it has one, and the row says so; without the extension
    ``extended_to_s`` would be None and ``error_after_recovery_m`` too."""
    from stap_drake.experiments.crossings.families import (
        RECOVERY_S,
        CrossingFamily,
        family_scenarios,
    )
    from stap_drake.experiments.crossings.runs import run_crossing

    family = CrossingFamily(n=100, seed=3600, speed_range=(0.03, 0.2))
    duration = family_scenarios(family)[72].duration_s
    row = run_crossing(family, {"index": 72, "law": "sta_tanh", "oracle": False})["summary"]
    assert row["extended_to_s"] is not None and row["extended_to_s"] > duration
    assert row["t_pass_s"] + RECOVERY_S <= row["extended_to_s"]
    assert row["error_after_recovery_m"] is not None


def test_a_spatial_crossing_is_back_within_the_window_at_the_spatial_task_rate():
    """iiwa14 tuning seed 3680, crossing 98 (0.19 m/s): the arm swings 0.4-0.5 m out of
    the obstacle's way. At the spatial crossings' task rate (``SPATIAL_ETA_P``, the
    error's time constant 1/3 s) it is back within 5 mm 2 s after the pass (measured
    2.5 mm); at Table 2's 1 s (``eta_p: 0.05``) the same crossing is still 57 mm off,
    since the error decays as exp(-t / 1 s) from there. The 5 mm tolerance is the
    campaign's; the margins either side are 2x and 10x."""
    from stap_drake.experiments.crossings.families import CrossingFamily
    from stap_drake.experiments.crossings.runs import run_crossing

    rows = {}
    for name, override in (("spatial", None), ("table2", "{planner: {eta_p: 0.05}}")):
        family = CrossingFamily(
            n=100, seed=3680, speed_range=(0.03, 0.2), model="iiwa14", override=override
        )
        params = {"index": 98, "law": "sta_tanh", "oracle": False}
        rows[name] = run_crossing(family, params)["summary"]
    assert rows["spatial"]["max_tracking_error_m"] > 0.3  # it did swing out of the way
    assert rows["spatial"]["recovered"] and rows["spatial"]["error_after_recovery_m"] < 0.005
    assert not rows["table2"]["recovered"] and rows["table2"]["error_after_recovery_m"] > 0.02


def test_the_campaign_runs_the_damper_form_unless_overridden():
    """``stap-drake crossings`` measures the campaign's avoidance (the damper form,
    ``CAMPAIGN_AVOIDANCE``) by default; an override picks another form;
    ``make_crossings`` alone keeps the global default (now the damper form too)."""
    from stap_drake.experiments.crossings.families import CrossingFamily, family_scenarios

    assert make_crossings(1, 0)[0].planner.avoidance_form == "damper"
    (s,) = family_scenarios(CrossingFamily(n=1, seed=0))
    assert s.planner.avoidance_form == "damper"
    assert s.planner.damper_safety_min_m == 0.001  # the damper form's defaults
    (s,) = family_scenarios(
        CrossingFamily(n=1, seed=0, override="{planner: {avoidance_form: robust}}")
    )
    assert s.planner.avoidance_form == "robust"
    (s,) = family_scenarios(CrossingFamily(n=1, seed=0, override="{planner: {k_a: 10.0}}"))
    assert (s.planner.avoidance_form, s.planner.k_a) == ("damper", 10.0)


def test_a_family_is_built_once_and_handed_out_as_copies(monkeypatch):
    """A campaign's runs each ask for their own crossing; the family is built once per
    process (not once per run: that made a campaign O(n^2)), and what each call returns
    is a copy, so a run that changes its scenario changes nobody else's."""
    from stap_drake.experiments.crossings import families

    built = []
    real = families.make_crossings
    monkeypatch.setattr(
        families, "make_crossings", lambda *a, **k: built.append(1) or real(*a, **k)
    )
    family = families.CrossingFamily(n=3, seed=12345)
    first = families.family_scenarios(family)
    first[1].duration_s = -1.0
    first[1].planner.k_a = -1.0
    again = families.family_scenario(family, 1)
    assert len(built) == 1
    assert again.duration_s > 0 and again.planner.k_a > 0
    assert families.family_scenarios(family)[1] == again
    assert len(built) == 1


def test_campaign_runs_on_a_dask_cluster(tmp_path):
    """``--dask-scheduler ADDR``: the campaign's runs go to the cluster (an in-process
    LocalCluster here) and land in the same outputs and run cache as on the pool. One
    crossing with ``drake_diffik`` keeps it short; the executor is what is tested."""
    import json

    distributed = pytest.importorskip("distributed")
    from stap_drake import cli

    with distributed.LocalCluster(
        processes=False, n_workers=1, threads_per_worker=1, dashboard_address=None
    ) as cluster:
        argv = ["crossings", "--n", "1", "--seed", str(CI_SEED), "--speed", *map(str, CI_SPEED)]
        argv += ["--laws", "drake_diffik", "--dask-scheduler", cluster.scheduler_address]
        argv += ["--oracle", "off"]
        assert cli.main([*argv, "--out", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "crossings.json").read_text())
    assert doc["failures"] == [] and len(doc["rows"]["drake_diffik"]) == 1
    assert len(list((tmp_path / "runs").glob("*.json"))) == 1
    assert (tmp_path / "crossings.md").is_file() and (tmp_path / "crossings.png").is_file()


def test_campaigns_of_one_family_merge_into_one_table(ci_campaign, tmp_path, capsys):
    """``crossings-merge``: the CI campaign (sta_tanh) and the same family run with
    drake_diffik in another folder give one table with both laws and its ``best`` row;
    a law in two folders, or another family, is one line and exit 2."""
    import json

    from stap_drake import cli

    out, doc = ci_campaign
    other = tmp_path / "diffik"
    argv = ["crossings", "--n", str(CI_N), "--seed", str(CI_SEED), "--speed", *map(str, CI_SPEED)]
    argv += ["--override", "{planner: {avoidance_form: damper}}", "--jobs", "2"]
    argv += ["--oracle", "off", "--laws", "drake_diffik"]
    assert cli.main([*argv, "--out", str(other)]) == 0
    merged = tmp_path / "merged"
    assert cli.main(["crossings-merge", str(out), str(other), "--out", str(merged)]) == 0
    m = json.loads((merged / "crossings.json").read_text())
    assert list(m["rows"]) == ["sta_tanh", "drake_diffik"]
    assert m["rows"]["sta_tanh"] == doc["rows"]["sta_tanh"]
    assert m["summaries"]["sta_tanh"] == doc["summaries"]["sta_tanh"]
    best = (merged / "crossings.md").read_text().split("\n| best |")[1].split("\n")[0]
    cells = [c.strip() for c in best.split("|")]
    # sta_tanh avoids both crossings; drake_diffik (blind to the obstacle) collides.
    n_diffik = m["summaries"]["drake_diffik"]["collisions"]
    assert n_diffik > 0 and cells[1] == "sta_tanh"
    capsys.readouterr()
    assert cli.main(["crossings-merge", str(out), str(out), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "law 'sta_tanh' is in two" in err[0]
    moved = tmp_path / "moved"
    moved.mkdir()
    (moved / "crossings.json").write_text(
        json.dumps({**m, "family": {**m["family"], "seed": CI_SEED + 1}, "rows": {"neo": []}})
    )
    assert cli.main(["crossings-merge", str(out), str(moved), "--out", str(tmp_path / "y")]) == 2
    assert "another family" in capsys.readouterr().err
