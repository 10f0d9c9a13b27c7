"""One crossing's run and its metrics."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from stap_drake.experiments.crossings.families import (
    END_MARGIN_S,
    LOG_PERIOD_S,
    RECOVERY_S,
    RECOVERY_TOL_M,
    CrossingFamily,
    departure_time,
    family_scenario,
)
from stap_drake.metrics import contact_context
from stap_drake.scenario import Scenario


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
        "accel_total_variation": float(result["accel_total_variation_rad_s2"]),
        "step_time_s": float(result["wall_time_s"] / max(steps, 1.0)),
        "jerk_rms_rad_s3": float(result["jerk_rms_rad_s3"]),
        "protective_stop_time_s": result.get("protective_stop_time_s"),
        "damper_qp_failures": int(result.get("damper_qp_failures", 0)),
        # Wall time of every simulator step (the whole diagram's), when it was timed.
        **_step_percentiles(result.get("step_times_s")),
        "finite": bool(np.isfinite(log["q_d"]).all() and np.isfinite(log["qdot_d"]).all()),
        # Before a first contact: joint speed share of its limit, position margin.
        "contact": contact,
    }


def _step_percentiles(step_times) -> dict:
    if not step_times:
        return {}
    st = np.asarray(step_times, dtype=float)
    return {
        "step_time_median_s": float(np.median(st)),
        "step_time_p99_s": float(np.percentile(st, 99)),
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


def run_crossing(family: CrossingFamily, params: dict, out_dir=None, oracle_dir=None) -> dict:
    """Runs crossing ``params["index"]`` of ``family`` with ``params["law"]`` (a study runner).

    Never raises: a failure is a record (see :func:`stap_drake.experiments.study.runs.run_one`).
    A collided run's row gets the avoidability oracle's verdict (``avoidable``, ``oracle``:
    :mod:`stap_drake.experiments.crossings.oracle`) unless ``params["oracle"]`` is false;
    with ``oracle_dir`` verdicts are shared there between runs of the same crossing that
    left the arm in the same motion (``oracle.row_fields``).
    """
    record = {"params": dict(params), "status": "failed", "error": None, "summary": None}
    try:
        s = family_scenario(family, int(params["index"]))
        planner = dataclasses.replace(s.planner, law=params.get("law", s.planner.law))
        if "avoidance" in params:
            planner = dataclasses.replace(planner, avoidance=bool(params["avoidance"]))
        s = dataclasses.replace(s, planner=planner)
        log_period = params.get("log_period_s", LOG_PERIOD_S)
        s, r, summary = _run_with_window(s, log_period)
        if params.get("oracle", True):  # the avoidability oracle, on collided runs
            from stap_drake.experiments.crossings.oracle import row_fields

            summary.update(row_fields(s, r["log"], summary["collided"], oracle_dir))
        record.update(status="ok", summary=summary)
    except Exception as e:  # a failed run is reported, not lost
        lines = str(e).strip().splitlines()
        record["error"] = f"{type(e).__name__}: {lines[0] if lines else ''}"
    return record


def _run_with_window(s: Scenario, log_period_s: float):
    """Runs crossing ``s`` until it has a full recovery window after the pass:
    ``(scenario, result, metrics)``.

    The family's duration is what the start posture predicts, but the arm reshapes
    while it lets the obstacle by, and a slow obstacle can keep a displaced link within
    ``d_m`` (herd it along) past the run's end. Such a run has no window, and counting
    it as not recovered measured the duration, not the arm. It is run again (the same
    deterministic run, longer): until its pass plus :data:`RECOVERY_S` and
    :data:`END_MARGIN_S` (twice as long where it saw no pass), and where that still
    leaves none, until the obstacles are out of the arm's reach for good
    (:func:`departure_time`) plus the window. The row's
    ``extended_to_s`` says how long it ran (None: the family's duration).
    """
    from stap_drake.simulate import run_scenario

    extended = None
    for attempt in range(3):
        step_times: list = []
        r = run_scenario(s, None, progress=False, log_period_s=log_period_s, step_times=step_times)
        r["step_times_s"] = step_times
        summary = crossing_metrics(s, r)
        if summary["error_after_recovery_m"] is not None or attempt == 2:
            break
        t_pass, t_end = summary["t_pass_s"], departure_time(s) + RECOVERY_S + 2 * LOG_PERIOD_S
        if attempt == 0:  # the cheap guess first: the pass it saw, or twice as long
            t_guess = t_pass + RECOVERY_S + END_MARGIN_S if t_pass is not None else 2 * s.duration_s
            t_end = min(t_end, t_guess)
        if not (math.isfinite(t_end) and t_end > s.duration_s + 1e-9):
            break
        extended = t_end
        s = dataclasses.replace(s, duration_s=float(t_end))
    summary["extended_to_s"] = extended
    return s, r, summary


def run_crossings(
    scenarios, *, avoidance: bool = True, law: str | None = None, log_period_s: float = 0.002
) -> list:
    """Runs each crossing in this process; returns one row of metrics per crossing."""
    rows = []
    for i, s in enumerate(scenarios):
        planner = dataclasses.replace(s.planner, avoidance=avoidance)
        if law is not None:
            planner = dataclasses.replace(planner, law=law)
        s = dataclasses.replace(s, planner=planner)
        rows.append({"index": i, **_run_with_window(s, log_period_s)[2]})
    return rows
