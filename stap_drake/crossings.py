"""Seeded families of obstacle crossings, to test and report avoidance.

Each crossing: the arm rests at a start configuration holding its
end-effector position (the target is static at the start pose, or moves on a
small circle with ``moving_target``); one or two spheres move on straight
lines through points of the arm's links, at speeds in ``speed_range``, from
any direction. For the planar arm a line is kept only if the base and the end
effector lie on the same side of it: the arm can then always clear it by
reshaping in the null space (a line that separates the base from the held end
effector cuts every possible chain and cannot be avoided without giving up
the task). Every line keeps clear of the welded base and of the held end
effector, and every obstacle starts outside ``d_m`` of the arm.

A run lasts until the last obstacle has left the start posture's ``d_m`` + 2 cm
for good, plus ``RECOVERY_S``. Metrics per crossing (:func:`crossing_metrics`):
collision and minimum clearance (SceneGraph, at every log sample), maximum
tracking error, the time ``t_pass`` after which every obstacle stays beyond
``d_m`` (the obstacle has passed), the error ``RECOVERY_S`` after it, and the
recovery time (from ``t_pass`` until the error stays below ``RECOVERY_TOL_M``).

``stap-drake crossings --n N --seed S --speed MIN MAX [--obstacles K]
[--moving-target] [--model M] [--laws ...] --jobs J --out DIR`` runs a family
on a process pool or a Dask cluster (the executor of ``stap_drake.study``)
and writes ``crossings.json``, ``crossings.md`` and ``crossings.png``.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from stap_drake.metrics import CONTACT_SATURATION, CONTACT_WINDOW_S, contact_context
from stap_drake.scenario import Scenario, ScenarioError
from stap_drake.sources.config import (
    Circle,
    ConstantVelocity,
    ObstacleSpec,
    Sphere,
    Static,
    TargetSpec,
)

#: Where fig8 ends (EE at (249, 279) mm): a posture with room in the null space.
START_Q_DEG = [-25.3, 14.8, 36.6, 43.0, 30.9, 14.9, -23.0]
#: iiwa14: elbow bent, wrist down, EE in front of the base.
START_Q_DEG_IIWA14 = [0.0, 40.0, 0.0, -70.0, 0.0, 60.0, 0.0]
OBSTACLE_RADIUS_M = 0.010
APPROACH_M = 0.16  # obstacle starts this far before the crossed point
START_CLEARANCE_M = 0.06  # ... and at least this far from every link
RECOVERY_S = 2.0
#: A run lasts this long beyond the recovery window the start posture predicts: the
#: arm reshapes while it lets an obstacle pass, and a slow obstacle can then stay
#: within d_m of it for longer (with 1 s, 3 of 20 tuning crossings had no window).
END_MARGIN_S = 3.0
RECOVERY_TOL_M = 0.005
BASE_MARGIN_M = 0.06  # the obstacle's path keeps this far from the base
#: Log (and clearance-check) period of campaign runs: 1 mm of obstacle travel at 0.2 m/s.
LOG_PERIOD_S = 0.005
#: Arms with a crossing start posture.
CROSSING_MODELS = ("planar7", "iiwa14")
#: Moving target: circle radius and period (the EE speed is 2 pi r / T = 21 mm/s).
TARGET_CIRCLE_M = 0.02
TARGET_PERIOD_S = 6.0


#: The avoidance every campaign crossing runs before ``CrossingFamily.override``: the
#: damper form (docs/AVOIDANCE.md, round 9), the one that meets issue 11's goals on
#: held-out seeds. The global default form (``robust``) is one override away.
CAMPAIGN_AVOIDANCE = "{planner: {avoidance_form: damper}}"


@dataclasses.dataclass(frozen=True)
class CrossingFamily:
    """What defines a family; :func:`make_crossings` turns it into scenarios."""

    n: int = 20
    seed: int = 0
    speed_range: tuple = (0.03, 0.10)
    obstacles: int = 1
    moving_target: bool = False
    model: str = "planar7"
    #: YAML overrides applied to every crossing after :data:`CAMPAIGN_AVOIDANCE` (e.g.
    #: '{planner: {avoidance_form: robust}}').
    override: str | None = None


def _probe_scenario(model: str, k: int = 1) -> Scenario:
    s = Scenario()
    s.model = model
    s.obstacles = [
        ObstacleSpec(name=f"crossing{i}", shape=Sphere(OBSTACLE_RADIUS_M)) for i in range(k)
    ]
    return s


def _cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def _line_distance(d, p, x):
    """Distance from point ``x`` to the line through ``p`` along unit ``d``."""
    r = np.asarray(x, dtype=float) - p
    return float(np.linalg.norm(r - np.dot(r, d) * d))


def make_crossings(
    n: int = 20,
    seed: int = 0,
    *,
    speed_range=(0.03, 0.10),
    obstacles: int = 1,
    moving_target: bool = False,
    model: str = "planar7",
) -> list[Scenario]:
    """``n`` crossing scenarios (deterministic for a given ``seed`` and options).

    Args:
        n: number of crossings.
        seed: seed of the family.
        speed_range: obstacle speeds ``(min, max)``, m/s.
        obstacles: spheres per crossing (1 or 2); the second crosses another
            link point, arriving within 0.5 s of the first.
        moving_target: the target moves on a circle of ``TARGET_CIRCLE_M``
            (period ``TARGET_PERIOD_S``) instead of staying still.
        model: ``planar7`` or a spatial arm (``iiwa14``): lines in 3-D.

    Returns:
        The scenarios.

    Raises:
        ScenarioError: bad options.
        RuntimeError: the family could not be generated.
    """
    from stap_drake.avoidance.clearance import ClearanceModel
    from stap_drake.hardware import make_controller_plant
    from stap_drake.kinematics import ArmKinematics

    if n < 1:
        raise ScenarioError(f"--n: must be >= 1, got {n}")
    if obstacles not in (1, 2):
        raise ScenarioError(f"--obstacles: must be 1 or 2, got {obstacles}")
    lo, hi = (float(v) for v in speed_range)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 < lo <= hi):
        raise ScenarioError(f"--speed: expected 0 < MIN <= MAX, got {lo} {hi}")
    planar = model == "planar7"
    plant = make_controller_plant(model)
    kin = ArmKinematics(plant)
    q_deg = START_Q_DEG if planar else START_Q_DEG_IIWA14
    if len(q_deg) != plant.num_positions():
        raise ScenarioError(f"--model: no crossing start posture for {model!r}")
    q0 = np.radians(q_deg)
    ee = kin.pose(q0)
    ee3 = kin.positions_of_points(q0, ["ee"], [[0.0, 0.0, 0.0]])[0]
    if planar:
        target_pose = [ee[0], ee[1], 0.0]
    else:
        from stap_drake.task import make_task

        target_pose = list(make_task(plant, "ee", track_attitude=False).pose(q0))
        if moving_target:
            raise ScenarioError("--moving-target: only for the planar arm so far")
    links = _link_segments(plant, kin, q0, planar)
    fixed = [] if planar else _fixed_points(plant, kin, q0)
    clearance = ClearanceModel(model, _probe_scenario(model).obstacles)
    chain = _chain_points(kin, q0) if planar else None
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(1000 * n):
        if len(out) == n:
            break
        lines = []
        for _ in range(obstacles):
            line = _draw_line(rng, kin, links, ee, ee3, planar, q0, fixed)
            if line is None:
                break
            lines.append(line)
        if len(lines) < obstacles:
            continue
        speeds = [float(rng.uniform(lo, hi)) for _ in lines]
        # Second obstacle: timed to reach its point within 0.5 s of the first.
        starts, vels, t_exit = [], [], 0.0
        t_first = APPROACH_M / speeds[0]
        ok = True
        for k, ((p, d), speed) in enumerate(zip(lines, speeds, strict=True)):
            lead = APPROACH_M if k == 0 else speed * max(t_first + rng.uniform(-0.5, 0.5), 0.5)
            start = p - lead * d
            row = np.array([[*start, 0.0, 0.0, 0.0, OBSTACLE_RADIUS_M]])
            if clearance.min_distance(q0, row) < START_CLEARANCE_M:
                ok = False
                break
            starts.append(start)
            vels.append(speed * d)
            t_exit = max(t_exit, _exit_time(clearance, q0, start, speed * d, lead / speed))
        if not ok:
            continue
        if planar and any(
            _ray_crossings(chain, st[:2], ve[:2]) % 2 for st, ve in zip(starts, vels, strict=True)
        ):
            continue  # the obstacle starts in a pocket of the chain (see _ray_crossings)
        s = Scenario()
        s.model = model
        s.q0_deg = list(q_deg)
        s.duration_s = float(t_exit + RECOVERY_S + END_MARGIN_S)
        s.track_attitude = False
        if moving_target:
            phase = float(rng.uniform(-np.pi, np.pi))
            c = ee3[:2] - TARGET_CIRCLE_M * np.array([np.cos(phase), np.sin(phase)])
            s.target = TargetSpec(
                Circle(
                    [float(c[0]), float(c[1]), float(ee3[2]) if not planar else 0.0],
                    TARGET_CIRCLE_M,
                    TARGET_PERIOD_S,
                    phase,
                    0.0,
                    1.0,
                )
            )
        else:
            s.target = TargetSpec(Static([float(v) for v in target_pose]))
        s.obstacles = [
            ObstacleSpec(
                name=f"crossing{k}" if k else "crossing",
                shape=Sphere(OBSTACLE_RADIUS_M),
                motion=ConstantVelocity([float(v) for v in st], [float(v) for v in ve]),
            )
            for k, (st, ve) in enumerate(zip(starts, vels, strict=True))
        ]
        s.planner = dataclasses.replace(s.planner, lambda_sq=3.0)
        out.append(s)
    if len(out) < n:
        raise RuntimeError(f"could only generate {len(out)} of {n} crossings")
    return out


def _chain_points(kin, q0) -> np.ndarray:
    """The planar chain at ``q0`` as a polyline (x, y): the base, every joint, the end effector."""
    from stap_drake.models import PLANAR7_LINK_LENGTHS_M

    names = [f"link{i}" for i in range(1, len(PLANAR7_LINK_LENGTHS_M) + 1)]
    origins = kin.positions_of_points(q0, names, [[0.0, 0.0, 0.0]] * len(names))
    tip = kin.positions_of_points(q0, [names[-1]], [[PLANAR7_LINK_LENGTHS_M[-1], 0.0, 0.0]])
    return np.vstack([np.asarray(origins)[:, :2], np.asarray(tip)[:, :2]])


def _ray_crossings(chain, start, velocity) -> int:
    """How often the obstacle's path ahead of ``start`` (along ``velocity``) cuts the chain.

    With the base and the held end effector on one side of the line, the
    chain cuts the line an even number of times. Reshaping the chain moves
    these cuts along the line but cannot carry one past the obstacle (that
    would be a collision): two cuts can only vanish together, on the same
    side of the obstacle. So the crossing can be avoided with the end effector
    held only if the path ahead cuts the chain an even number of times; with
    an odd number the obstacle starts in a pocket of the chain, and it gets
    out only through the chain or by carrying the end effector across its
    path (no method can do that and track).
    """
    d = np.asarray(velocity, dtype=float) / np.linalg.norm(velocity)
    n = 0
    for a, b in zip(chain[:-1], chain[1:], strict=True):
        sa, sb = _cross(d, a - start), _cross(d, b - start)
        if sa == sb or np.sign(sa) == np.sign(sb):
            continue
        x = a + (b - a) * (sa / (sa - sb))  # where the segment meets the line
        if np.dot(x - start, d) > 0.0:
            n += 1
    return n


def _exit_time(clearance, q0, start, velocity, t_cross, d_clear=0.10):
    """When the obstacle has left the arm at ``q0`` for good (clearance above ``d_clear``).

    Sampled every 2 mm of travel from the crossed point until 0.5 m beyond it.
    """
    speed = float(np.linalg.norm(velocity))
    ts = t_cross + np.arange(0.0, 0.5, 0.002) / speed
    last = t_cross
    for t in ts:
        row = np.array([[*(start + velocity * t), *velocity, OBSTACLE_RADIUS_M]])
        if clearance.min_distance(q0, row) < d_clear:
            last = t
    return float(last + 0.002 / speed)


def _link_segments(plant, kin, q0, planar: bool):
    """The crossable links at ``q0``: ``(frame name, length, p_start, p_end)``.

    Planar: links 2..6 (the redundant middle of the chain), by frame and length.
    Spatial: segments longer than 5 cm between consecutive body origins of the
    chain, without the first and the last (the base and the wrist).
    """
    from stap_drake.models import PLANAR7_LINK_LENGTHS_M

    if planar:
        return [(f"link{i}", PLANAR7_LINK_LENGTHS_M[i - 1], None, None) for i in range(2, 7)]
    segs = _chain_segments(plant, kin, q0)
    # Without the base, the wrist and what lies on the first joint's axis (the
    # first joint only spins it: nothing moves it out of a line that comes along it).
    segs = [seg for seg in segs[1:-1] if not _on_first_axis(plant, kin, q0, seg)]
    return segs if segs else _chain_segments(plant, kin, q0)


def _chain_segments(plant, kin, q0):
    """Segments longer than 5 cm between consecutive body origins of the spatial chain."""
    names = [plant.get_body(i).name() for i in plant.GetBodyIndices(kin_instance(plant))]
    origins = kin.positions_of_points(q0, names, [np.zeros(3)] * len(names))
    return [
        (None, None, a, b)
        for a, b in zip(origins[:-1], origins[1:], strict=True)
        if np.linalg.norm(b - a) > 0.05
    ]


def _first_axis(plant, kin, q0):
    """The first joint's axis at ``q0``: ``(point, unit direction)`` (world)."""
    from stap_drake.task.chain import serial_chain

    chain = serial_chain(plant, "ee")
    axis = np.asarray(chain.axis[0], dtype=float)
    X = np.asarray(chain.A[0], dtype=float)  # the first joint's frame on its parent
    return X[:3, 3], X[:3, :3] @ axis / np.linalg.norm(axis)


def _on_first_axis(plant, kin, q0, seg, tol=1e-3):
    """Does the segment lie on the first joint's axis (within ``tol``, m)?"""
    o, u = _first_axis(plant, kin, q0)
    return all(_line_distance(u, o, x) < tol for x in (seg[2], seg[3]))


def _fixed_points(plant, kin, q0, n=20):
    """Points of the spatial chain that no joint moves off the first joint's axis."""
    segs = [seg for seg in _chain_segments(plant, kin, q0) if _on_first_axis(plant, kin, q0, seg)]
    return [a + f * (b - a) for _, _, a, b in segs for f in np.linspace(0.0, 1.0, n)]


def kin_instance(plant):
    """The arm's model instance in a plant of the arm alone (the one holding ``ee``)."""
    return plant.GetFrameByName("ee").model_instance()


def _draw_line(rng, kin, links, ee, ee3, planar, q0, fixed=()):
    """One obstacle line ``(point, unit direction)`` through a link, or None (rejected)."""
    if planar:
        link = int(rng.integers(2, 7))
        frac = float(rng.uniform(0.2, 0.8))
        name, length, _, _ = links[link - 2]
        p = kin.positions_of_points(q0, [name], [[frac * length, 0, 0]])[0][:2]
        theta = float(rng.uniform(-np.pi, np.pi))
        d = np.array([np.cos(theta), np.sin(theta)])
        if np.sign(_cross(d, -p)) != np.sign(_cross(d, ee[:2] - p)):
            return None  # the line would separate base and end effector
        # Keep clear of the end effector (the tracking task's point) and of the
        # welded base (the root of link 1 cannot move): no method avoids those.
        if np.linalg.norm(p - ee[:2]) < 0.06 or abs(_cross(d, -p)) < BASE_MARGIN_M:
            return None
        return np.r_[p, 0.0], np.r_[d, 0.0]
    k = int(rng.integers(0, len(links)))
    frac = float(rng.uniform(0.2, 0.8))
    _, _, a, b = links[k]
    p = a + frac * (b - a)
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    if np.linalg.norm(p - ee3) < 0.08 or _line_distance(d, p, np.zeros(3)) < BASE_MARGIN_M:
        return None
    # ... and of the links the first joint only spins (the iiwa14's link 1 on its axis).
    if any(_line_distance(d, p, x) < BASE_MARGIN_M for x in fixed):
        return None
    if _line_distance(d, p, ee3) < 0.06:
        return None
    return p, d


# ------------------------------------------------------------------ metrics
def crossing_metrics(scenario: Scenario, result: dict) -> dict:
    """The crossing's row from a :func:`~stap_drake.simulate.run_scenario` result.

    Args:
        scenario: the crossing.
        result: the run's summary with its ``log``.

    Returns:
        Collision, clearance, tracking, pass and recovery figures (m, s, rad/s^2).
    """
    log = result["log"]
    t = log["t"]
    from stap_drake.task import pose_errors

    err, _ = pose_errors(log["target_pose"], log["ee_pose"])  # position error, m
    d = log["clearance_true_m"]
    d_m = scenario.planner.d_m_m
    near = np.flatnonzero(d < d_m)
    before = err[: near[0]] if len(near) else err
    # The obstacles have passed once the clearance is beyond d_m for good.
    t_pass = float(t[near[-1] + 1]) if len(near) and near[-1] + 1 < len(t) else None
    if not len(near):
        t_pass = float(t[0])
    err_after = rec_time = None
    recovered = False
    if t_pass is not None and t_pass + RECOVERY_S <= t[-1] + 1e-9:
        i2 = int(np.searchsorted(t, t_pass + RECOVERY_S - 1e-9))
        err_after = float(np.max(err[i2:]))
        recovered = bool(err_after < RECOVERY_TOL_M)
        ip = int(np.searchsorted(t, t_pass - 1e-9))
        above = np.flatnonzero(err[ip:] >= RECOVERY_TOL_M)
        if not len(above):
            rec_time = 0.0
        elif above[-1] + ip + 1 < len(t):
            rec_time = float(t[above[-1] + ip + 1] - t_pass)
    speeds = [float(np.linalg.norm(o.motion.velocity)) for o in scenario.obstacles]
    steps = result["sim_time_s"] / scenario.planner.period_s
    contact = contact_context(t, d, log["q"], log["qdot_d"], *_planner_limits(scenario))
    return {
        "speed_m_s": max(speeds),
        "collided": bool(result["collided"]),
        "min_clearance_m": float(result["min_clearance_m"]),
        "max_tracking_error_m": float(err.max()),
        "final_tracking_error_m": float(err[-1]),
        "max_error_before_near_m": float(before.max()) if len(before) else 0.0,
        "t_pass_s": t_pass,
        "error_after_recovery_m": err_after,
        "recovered": recovered,
        "recovery_time_s": rec_time,
        "max_joint_accel_rad_s2": float(result["max_joint_accel_rad_s2"]),
        "accel_total_variation": float(result["accel_total_variation"]),
        "step_time_s": float(result["wall_time_s"] / max(steps, 1.0)),
        "finite": bool(np.isfinite(log["q_d"]).all() and np.isfinite(log["qdot_d"]).all()),
        # Before a first contact: joint speed share of its limit, position margin.
        "contact": contact,
    }


def _planner_limits(scenario: Scenario):
    """``(q_lo, q_hi, v_max)`` as the planner respects them (its ``limit_fraction``)."""
    from stap_drake.hardware import make_controller_plant

    plant = make_controller_plant(scenario.model)
    return (
        plant.GetPositionLowerLimits(),
        plant.GetPositionUpperLimits(),
        scenario.planner.limit_fraction * plant.GetVelocityUpperLimits(),
    )


def family_scenarios(family: CrossingFamily) -> list[Scenario]:
    """The family's scenarios with :data:`CAMPAIGN_AVOIDANCE`, then ``family.override``,
    applied to each (:func:`make_crossings` alone keeps the global defaults)."""
    from stap_drake.scenario import override_scenario

    scenarios = make_crossings(
        family.n,
        family.seed,
        speed_range=family.speed_range,
        obstacles=family.obstacles,
        moving_target=family.moving_target,
        model=family.model,
    )
    scenarios = [override_scenario(s, CAMPAIGN_AVOIDANCE, where="crossings") for s in scenarios]
    if family.override:
        scenarios = [override_scenario(s, family.override, where="--override") for s in scenarios]
    return scenarios


def run_crossing(family: CrossingFamily, params: dict, out_dir=None) -> dict:
    """Runs crossing ``params["index"]`` of ``family`` with ``params["law"]`` (a study runner).

    Never raises: a failure is a record (see :func:`stap_drake.study.run_one`).
    """
    record = {"params": dict(params), "status": "failed", "error": None, "summary": None}
    try:
        from stap_drake.simulate import run_scenario

        s = family_scenarios(family)[int(params["index"])]
        planner = dataclasses.replace(s.planner, law=params.get("law", s.planner.law))
        if "avoidance" in params:
            planner = dataclasses.replace(planner, avoidance=bool(params["avoidance"]))
        s = dataclasses.replace(s, planner=planner)
        r = run_scenario(
            s, None, progress=False, log_period_s=params.get("log_period_s", LOG_PERIOD_S)
        )
        record.update(status="ok", summary=crossing_metrics(s, r))
    except Exception as e:  # a failed run is reported, not lost
        lines = str(e).strip().splitlines()
        record["error"] = f"{type(e).__name__}: {lines[0] if lines else ''}"
    return record


def run_crossings(
    scenarios, *, avoidance: bool = True, law: str | None = None, log_period_s: float = 0.002
) -> list:
    """Runs each crossing in this process; returns one row of metrics per crossing."""
    from stap_drake.simulate import run_scenario

    rows = []
    for i, s in enumerate(scenarios):
        planner = dataclasses.replace(s.planner, avoidance=avoidance)
        if law is not None:
            planner = dataclasses.replace(planner, law=law)
        s = dataclasses.replace(s, planner=planner)
        r = run_scenario(s, None, progress=False, log_period_s=log_period_s)
        rows.append({"index": i, **crossing_metrics(s, r)})
    return rows


def summarize_rows(rows: list[dict]) -> dict:
    """Campaign figures over the rows of one law (failed runs counted apart)."""
    ok = [r for r in rows if r is not None]
    if not ok:
        return {"runs": 0}

    def med(key):
        v = [r[key] for r in ok if r.get(key) is not None]
        return float(np.median(v)) if v else None

    rec = [r["recovery_time_s"] for r in ok if r["recovery_time_s"] is not None]
    return {
        "runs": len(ok),
        "collisions": int(sum(r["collided"] for r in ok)),
        "worst_clearance_m": float(min(r["min_clearance_m"] for r in ok)),
        "recovered": int(sum(r["recovered"] for r in ok)),
        "recovered_share": float(np.mean([r["recovered"] for r in ok])),
        # Runs that ended before a full RECOVERY_S window after the pass (counted as not
        # recovered: nothing says they were).
        "no_window": int(sum(r["error_after_recovery_m"] is None for r in ok)),
        "median_recovery_time_s": float(np.median(rec)) if rec else None,
        "median_max_error_m": med("max_tracking_error_m"),
        "max_max_error_m": float(max(r["max_tracking_error_m"] for r in ok)),
        "median_accel_total_variation": med("accel_total_variation"),
        "max_joint_accel_rad_s2": float(max(r["max_joint_accel_rad_s2"] for r in ok)),
        "median_step_time_s": med("step_time_s"),
        "all_finite": bool(all(r["finite"] for r in ok)),
    }


def markdown(summaries: dict, title: str) -> str:
    """The campaign table: one row per law."""
    head = (
        "| law | runs | collisions | worst clearance (mm) | back within 5 mm 2 s after "
        "| median recovery (s) | median max error (mm) | worst max error (mm) "
        "| median accel TV (rad/s^2) | median step (ms) |"
    )
    lines = [f"# Crossings: {title}", "", head, "|" + "---|" * 10]

    def f(v, scale=1.0, fmt="{:.1f}"):
        return "-" if v is None else fmt.format(v * scale)

    for law, s in summaries.items():
        if not s.get("runs"):
            lines.append(f"| {law} | 0 | - | - | - | - | - | - | - | - |")
            continue
        lines.append(
            f"| {law} | {s['runs']} | {s['collisions']} | {f(s['worst_clearance_m'], 1e3)} "
            f"| {s['recovered']}/{s['runs']} ({100 * s['recovered_share']:.0f} %"
            f"{f'; {nw} without a window' if (nw := s.get('no_window')) else ''}) "
            f"| {f(s['median_recovery_time_s'], 1, '{:.2f}')} "
            f"| {f(s['median_max_error_m'], 1e3)} | {f(s['max_max_error_m'], 1e3)} "
            f"| {f(s['median_accel_total_variation'], 1, '{:.4g}')} "
            f"| {f(s['median_step_time_s'], 1e3, '{:.2f}')} |"
        )
    return "\n".join(lines) + "\n"


def collision_lines(rows_by_law: dict) -> str:
    """Markdown list of the crossings that collided, with what the joints did before.

    A planned joint speed at its limit before the contact says the arm could not move
    faster there; a share well below 1, that the avoidance did not ask it to.
    """
    lines = []
    for law, rows in rows_by_law.items():
        for r in rows:
            c = r.get("contact") or {}
            if not r["collided"] or c.get("t_contact_s") is None:
                continue
            sat = ", ".join(str(j) for j in c["saturated_joints"]) or "none"
            above = f"above {CONTACT_SATURATION:g}"
            lines.append(
                f"- {law} #{r['index']}, {r['speed_m_s']:.3f} m/s: "
                f"{1e3 * r['min_clearance_m']:.1f} mm, first contact at {c['t_contact_s']:.2f} s; "
                f"in the {CONTACT_WINDOW_S:g} s before, the fastest planned joint at "
                f"{c['speed_share']:.2f} of its speed limit ({above}: {sat}), "
                f"the closest joint {c['limit_margin_rad']:.3f} rad from a position limit"
            )
    if not lines:
        return ""
    return "\nCollisions:\n\n" + "\n".join(lines) + "\n"


def plot_campaign(rows_by_law: dict, path, title: str = "") -> None:
    """Clearance, recovery time and maximum error against obstacle speed, per law."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for law, rows in rows_by_law.items():
        rows = [r for r in rows if r is not None]
        v = np.array([r["speed_m_s"] for r in rows])
        axes[0].scatter(v, [1e3 * r["min_clearance_m"] for r in rows], s=12, label=law)
        rec = [
            (r["speed_m_s"], r["recovery_time_s"] if r["recovery_time_s"] is not None else np.nan)
            for r in rows
        ]
        axes[1].scatter([a for a, _ in rec], [b for _, b in rec], s=12, label=law)
        axes[2].scatter(v, [1e3 * r["max_tracking_error_m"] for r in rows], s=12, label=law)
    axes[0].axhline(0.0, color="k", lw=0.8)
    axes[0].set(xlabel="obstacle speed (m/s)", ylabel="min clearance (mm)", title="clearance")
    axes[1].axhline(RECOVERY_S, color="k", lw=0.8, ls="--")
    axes[1].set(
        xlabel="obstacle speed (m/s)",
        ylabel="recovery time (s)",
        title=f"back within {1e3 * RECOVERY_TOL_M:.0f} mm after the pass",
    )
    axes[2].set(xlabel="obstacle speed (m/s)", ylabel="max tracking error (mm)", title="max error")
    axes[2].set_yscale("log")
    # Below the axes: inside, it can hide the points that matter (a collision).
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=max(1, len(labels)), frameon=False)
    fig.suptitle(title)
    fig.tight_layout(rect=(0.0, 0.07, 1.0, 1.0))
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ campaign
def campaign(
    family: CrossingFamily, laws: list[str], out_dir, *, executor=None, progress: bool = True
) -> tuple[dict, str]:
    """Runs every crossing of ``family`` with every law; writes the three outputs.

    Runs are cached in ``out_dir/runs/`` as by :func:`stap_drake.study.run_study`.

    Returns:
        ``(document written to crossings.json, markdown table)``.
    """
    from stap_drake.study import run_study

    params = [{"index": i, "law": law} for law in laws for i in range(family.n)]
    records = run_study(
        family, params, out_dir, executor=executor, progress=progress, runner=run_crossing
    )
    rows_by_law = {law: [] for law in laws}
    failures = []
    for p, r in zip(params, records, strict=True):
        if r["status"] == "ok":
            rows_by_law[p["law"]].append({"index": p["index"], **r["summary"]})
        else:
            failures.append({**p, "error": r["error"]})
    summaries = {law: summarize_rows(rows) for law, rows in rows_by_law.items()}
    title = (
        f"{family.n} crossings, seed {family.seed}, {family.obstacles} obstacle(s), "
        f"{family.speed_range[0]:g}-{family.speed_range[1]:g} m/s"
        f"{', moving target' if family.moving_target else ''}, {family.model}"
        f", {CAMPAIGN_AVOIDANCE}{f' then {family.override}' if family.override else ''}"
    )
    doc = {
        "title": title,
        "family": dataclasses.asdict(family),
        "summaries": summaries,
        "failures": failures,
        "rows": rows_by_law,
    }
    out = Path(out_dir)
    (out / "crossings.json").write_text(json.dumps(doc, indent=2) + "\n")
    table = markdown(summaries, title)
    if failures:
        table += (
            f"\n{len(failures)} run(s) failed: "
            + "; ".join(f"{f['law']} #{f['index']}: {f['error']}" for f in failures[:5])
            + "\n"
        )
    table += collision_lines(rows_by_law)
    (out / "crossings.md").write_text(table)
    plot_campaign(rows_by_law, out / "crossings.png", title=title)
    return doc, table


def cmd_crossings(args) -> int:
    """``stap-drake crossings``: a seeded crossing campaign.

    Every option is checked before the first run (bad input exits 2 naming it).
    """
    from stap_drake.cli import prepare_out
    from stap_drake.study import _executor_args_ok, _with_executor, parse_laws

    if args.n < 1:
        raise ScenarioError(f"--n: must be >= 1, got {args.n}")
    lo, hi = args.speed
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 < lo <= hi):
        raise ScenarioError(f"--speed: expected 0 < MIN <= MAX (m/s), got {lo:g} {hi:g}")
    if args.obstacles not in (1, 2):
        raise ScenarioError(f"--obstacles: must be 1 or 2, got {args.obstacles}")
    if args.model not in CROSSING_MODELS:
        raise ScenarioError(
            f"--model: {args.model!r} has no crossing family; one of {', '.join(CROSSING_MODELS)}"
        )
    laws = parse_laws(args.laws)
    _executor_args_ok(args)
    family = CrossingFamily(
        n=args.n,
        seed=args.seed,
        speed_range=(float(lo), float(hi)),
        obstacles=args.obstacles,
        moving_target=args.moving_target,
        model=args.model,
        override=args.override,
    )
    family_scenarios(dataclasses.replace(family, n=1))  # a bad --override fails here, once
    prepare_out(args.out)
    _, table = _with_executor(args, lambda ex: campaign(family, laws, args.out, executor=ex))
    print(table, end="")
    print(
        f"wrote {Path(args.out) / 'crossings.md'}, crossings.json, crossings.png", file=sys.stderr
    )
    return 0


def add_subcommand(subparsers) -> None:
    """Adds ``crossings`` to the ``stap-drake`` command line."""
    c = subparsers.add_parser("crossings", help="a seeded campaign of obstacle crossings")
    c.add_argument("--n", type=int, default=20, help="crossings in the family")
    c.add_argument("--seed", type=int, default=0, help="seed of the family")
    c.add_argument(
        "--speed",
        type=float,
        nargs=2,
        default=[0.03, 0.10],
        metavar=("MIN", "MAX"),
        help="obstacle speeds, m/s",
    )
    c.add_argument("--obstacles", type=int, default=1, help="obstacles per crossing (1 or 2)")
    c.add_argument("--moving-target", action="store_true", help="the target moves on a circle")
    c.add_argument("--model", default="planar7", help="arm model (planar7, iiwa14)")
    c.add_argument("--laws", default="sta_tanh", help="comma-separated laws (e.g. drake_diks)")
    c.add_argument(
        "--override",
        default=None,
        help="YAML overrides for every crossing, after the campaign's damper form, e.g. "
        "'{planner: {avoidance_form: robust}}'",
    )
    c.add_argument("--out", required=True, help="output folder (runs are cached in OUT/runs/)")
    c.add_argument("--jobs", type=int, default=None, help="local worker processes (default: cores)")
    c.add_argument(
        "--dask-scheduler", default=None, metavar="ADDRESS", help="run on this Dask cluster"
    )
    c.set_defaults(func=cmd_crossings)


def main(argv=None) -> int:
    """``python -m stap_drake.crossings``: the same as ``stap-drake crossings``."""
    from stap_drake.cli import main as cli_main

    return cli_main(["crossings", *(argv or sys.argv[1:])])


if __name__ == "__main__":
    raise SystemExit(main())
