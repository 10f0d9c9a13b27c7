"""Runs one scenario headless and writes summary.json, log.npz, plots.png (+ recording)."""

import json
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import EventStatus

from stap_drake.diagram import build_diagram, initial_positions
from stap_drake.errors import SimulationError
from stap_drake.hardware import SimHardwareInterface
from stap_drake.hardware.config import LcmHardware
from stap_drake.hardware.realtime import freeze_heap, realtime_scheduling
from stap_drake.metrics import summarize, target_reachable
from stap_drake.progress import Progress
from stap_drake.scenario import Scenario


def _step_timer(step_times: list):
    """A simulator monitor that appends the wall time between successive steps."""
    last = [None]

    def monitor(context):
        now = time.perf_counter()
        if last[0] is not None:
            step_times.append(now - last[0])
        last[0] = now
        return EventStatus.DidNothing()

    return monitor


def run_scenario(
    scenario: Scenario,
    out_dir: str | Path | None = None,
    *,
    record=False,
    meshcat=None,
    realtime: float | None = None,
    progress=True,
    replay=False,
    lcm=None,
    before_start=None,
    log_period_s: float | None = None,
    step_times: list | None = None,
) -> dict:
    """Simulates ``scenario`` and returns (and optionally writes) its results.

    Args:
        scenario: the validated scenario.
        out_dir: folder for summary.json, log.npz, plots.png, recording.html;
            None writes nothing.
        record: save a self-contained Meshcat recording (needs ``meshcat``).
        meshcat: a ``pydrake.geometry.Meshcat`` to draw in, or None.
        realtime: target real-time rate, or None to run as fast as possible.
        progress: show progress on stderr (a bar with ETA on a terminal, a few
            plain lines otherwise; see :mod:`stap_drake.progress`).
        replay: record the run in ``meshcat`` and publish it there when it
            ends, so the live viewer can replay it (``record`` implies it).
        lcm: a ``DrakeLcm`` for the LCM hardware backend.
        before_start: called with (built, context) after initial conditions are
            set, before the simulator initializes (e.g. to wait for hardware).
        log_period_s: sampling period of the logged series (default: the
            planner period). Every logged sample evaluates the planner's
            diagnostics, so a coarser period makes the run faster.
        step_times: a list to append the wall time of every simulator step to (s;
            the whole diagram's step, planner included), or None.

    Returns:
        The summary dict; its ``"log"`` entry holds the time series.
    """
    built = build_diagram(
        scenario, meshcat=meshcat, lcm=lcm, log_period_s=log_period_s, realtime_rate=realtime
    )
    diagram = built.diagram
    context = diagram.CreateDefaultContext()
    q0 = initial_positions(scenario)
    if isinstance(built.hardware, SimHardwareInterface):
        built.hardware.set_initial_positions(context, q0)
    if before_start is not None:
        before_start(built, context)
    simulator = Simulator(diagram, context)
    # The planner's integrals [z, w] are continuous, driven by the rates its
    # periodic update holds over each period: explicit Euler with one step per
    # planner period integrates them exactly. The plant and the bus are discrete.
    ApplySimulatorConfig(
        SimulatorConfig(
            integration_scheme="explicit_euler",
            max_step_size=scenario.planner.period_s,
            use_error_control=False,
            target_realtime_rate=realtime or 0.0,
        ),
        simulator,
    )
    if step_times is not None:
        simulator.set_monitor(_step_timer(step_times))
    recording = meshcat is not None and (record or replay)
    if recording:
        built.visualizer.StartRecording(set_transforms_while_recording=True)
    freeze_heap()
    priority = (
        scenario.hardware.realtime_priority if isinstance(scenario.hardware, LcmHardware) else 0
    )
    T = scenario.duration_s
    steps = max(1, min(100, int(T / 0.1)))
    bar = Progress(T, "simulate", "s") if progress else None
    with realtime_scheduling(priority, who="simulate"):
        wall0, cpu0 = time.perf_counter(), time.process_time()
        simulator.Initialize()
        try:
            for k in range(1, steps + 1):
                try:
                    simulator.AdvanceTo(T * k / steps)
                except RuntimeError as e:
                    if "SAP solver failed" not in str(e):
                        raise
                    raise SimulationError(
                        f"{str(e).split('. Reasons')[0]} s (the simulated arm's "
                        "plant diverged: its servo gains, hardware: !SimHardware {kp, kd}, "
                        "may be too stiff for the model's inertias)"
                    ) from e
                if bar is not None:
                    bar.update_to(T * k / steps)
        finally:
            if bar is not None:
                bar.close()
    wall = time.perf_counter() - wall0
    cpu = time.process_time() - cpu0
    if recording:
        built.visualizer.StopRecording()
        built.visualizer.PublishRecording()

    logs = {k: v.FindLog(context) for k, v in built.logs.items()}
    t = logs["state"].sample_times()
    s = built.controller_plant.num_positions()
    x = logs["state"].data().T
    q, qdot = x[:, :s], x[:, s:]
    task = built.planner.task
    ee = np.array([task.pose(qi) for qi in q])
    layout = built.planner.layout
    diag = logs["diagnostics"].data()
    series = {
        "t": t,
        "q": q,
        "qdot": qdot,
        "q_d": logs["q_d"].data().T,
        "qdot_d": logs["qdot_d"].data().T,
        "u": layout.get(diag, "u").T,
        "beta": layout.get(diag, "beta").T,
        "alpha": layout.get(diag, "alpha").T,
        "varrho": layout.get(diag, "varrho"),
        "planner_mode": layout.get(diag, "mode"),
        "k_o": layout.get(diag, "k_o"),
        "clearance_m": layout.get(diag, "clearance_m"),
        "protective_stop": layout.get(diag, "protective_stop"),
        "damper_qp_status": layout.get(diag, "damper_qp_status"),
        "damper_qp_failures": layout.get(diag, "damper_qp_failures"),
        "ee_pose": ee,
        "target_pose": logs["target"].data().T,
        "status_age_s": logs["status_age"].data().ravel(),
    }
    if "obstacles" in logs:
        series["obstacles"] = logs["obstacles"].data().T
    for key in ("target_estimate", "target_velocity_estimate", "obstacles_estimate"):
        if key in logs:  # what a camera gave the planner (stap_drake.perception)
            series[key] = logs[key].data().T
    summary = summarize(
        t,
        q,
        qdot,
        series["qdot_d"],
        ee,
        series["target_pose"],
        track_attitude=scenario.track_attitude,
    )
    from stap_drake.scenario.preflight import reach_bound

    origin, bound = reach_bound(built.controller_plant, scenario.ee_frame)
    summary["target_reachable"] = target_reachable(series["target_pose"], origin, bound, summary)
    summary.update(obstacle_metrics(scenario, series))
    if "perception_status" in logs:
        from stap_drake.perception.metrics import perception_metrics

        series["perception_status"] = logs["perception_status"].data().T
        counts = built.source.frame_counts(context)
        summary.update(
            perception_metrics(
                scenario.perception,
                series,
                counts,
                track_attitude=scenario.track_attitude,
                num_obstacles=len(scenario.obstacles),
            )
        )
    if built.deadline_monitor is not None:
        summary.update(
            built.deadline_monitor.summary(built.deadline_monitor.GetMyContextFromRoot(context))
        )
    if isinstance(scenario.hardware, LcmHardware):
        from stap_drake.hardware.lcm_run import lcm_metrics

        summary.update(lcm_metrics(scenario.hardware, built, context, series))
    summary["wall_time_s"] = wall
    # CPU this process spent in the simulation loop (all threads): what a 1 ms
    # period costs whatever else the machine runs.
    summary["cpu_time_s"] = cpu
    summary["real_time_factor"] = summary["sim_time_s"] / wall if wall > 0 else None
    summary["law"] = scenario.planner.law
    summary["form"] = scenario.planner.form
    summary["hold_time_s"] = (
        float(np.sum(series["planner_mode"] != 1.0) * np.median(np.diff(t))) if len(t) > 1 else 0.0
    )
    summary.update(protective_stop_metrics(t, series["protective_stop"]))
    summary.update(qp_metrics(t, series["damper_qp_failures"]))
    if out_dir is not None:
        write_outputs(Path(out_dir), scenario, summary, series, meshcat if record else None, built)
    summary["log"] = series
    return summary


def protective_stop_metrics(t, stop) -> dict:
    """``protective_stop_time_s``: the first time (s) the planner commanded a protective
    stop (None: never); ``protective_stop_share``: the share of logged periods with one."""
    on = np.asarray(stop) > 0.5
    first = float(t[np.argmax(on)]) if on.any() else None
    share = float(np.mean(on)) if len(on) else 0.0
    return {"protective_stop_time_s": first, "protective_stop_share": share}


def qp_metrics(t, failures) -> dict:
    """``damper_qp_failures``: the periods whose damper QP was cut off at its iteration
    limit or met a singular KKT system (the planner's running count, exact whatever the
    log period); ``damper_qp_first_failure_s``: the first logged time with one (None:
    never)."""
    failures = np.asarray(failures)
    count = int(failures[-1]) if len(failures) else 0
    first = float(t[np.argmax(failures > 0.5)]) if count else None
    return {"damper_qp_failures": count, "damper_qp_first_failure_s": first}


def write_outputs(out: Path, scenario, summary, series, meshcat, built) -> None:
    """Writes summary.json, log.npz, plots.png and (with meshcat) recording.html.

    ``meshcat``, if given, holds the run's published recording.
    """
    from stap_drake.plots import plot_run

    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    np.savez_compressed(out / "log.npz", **series)
    plot_run(series, out / "plots.png", title=f"{scenario.planner.law} ({scenario.planner.form})")
    if meshcat is not None:  # the recording was published when the run ended
        (out / "recording.html").write_text(meshcat.StaticHtml())


def obstacle_metrics(scenario: Scenario, series: dict) -> dict:
    """Clearance metrics and the tracking deviation near obstacles.

    ``max_tracking_deviation_m`` is None without obstacles, the only key then.
    The clearance is recomputed from the logged measured joints and obstacle
    states with SceneGraph signed distances (independent of what the planner
    saw), so ``collided`` means real penetration of arm and obstacle geometry.
    """
    from stap_drake.avoidance.clearance import ClearanceModel
    from stap_drake.avoidance.forms import obstacle_rows
    from stap_drake.metrics import TRACKING_ARRIVAL_M
    from stap_drake.task import pose_errors

    t = series["t"]
    if not scenario.obstacles:
        return {"max_tracking_deviation_m": None}
    out = {}
    model = ClearanceModel(
        scenario.model,
        scenario.obstacles,
        scenario.ee_frame,
        scenario.planner.backend,
        bound_boxes=False,
    )
    d = np.array(
        [
            model.min_distance(q, obstacle_rows(o))
            for q, o in zip(series["q"], series["obstacles"], strict=True)
        ]
    )
    series["clearance_true_m"] = d
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    out["min_clearance_m"] = float(np.min(d))
    out["collided"] = bool(np.any(d < 0.0))
    out["time_within_critical_distance_s"] = float(np.sum(d < scenario.planner.d_m_m) * dt)
    # The largest position error while an obstacle is within the avoidance's
    # influence distance, after the first arrival within TRACKING_ARRIVAL_M.
    p = scenario.planner
    influence = p.damper_influence_m if p.avoidance_form == "damper" else p.d_m_m
    err, _ = pose_errors(series["target_pose"], series["ee_pose"])
    near = d < influence
    start = np.flatnonzero(err < TRACKING_ARRIVAL_M)
    if len(start):
        near[: start[0]] = False
    else:
        near[:] = False
    out["max_tracking_deviation_m"] = float(np.max(err[near])) if near.any() else None
    return out
