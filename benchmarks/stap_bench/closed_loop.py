"""The closed loop simulated: fig8 and fig11 as ``stap-drake simulate`` runs them,
their real-time factor against the simulated arm alone (constant commands, and
replaying the run's commands), and a cProfile split into planner / source / plant /
framework."""

from __future__ import annotations

import cProfile
import io
import json
import pstats
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator

from stap_bench import REPO
from stap_drake.diagram import initial_positions
from stap_drake.hardware import make_controller_plant, make_hardware_interface
from stap_drake.scenario import load_scenario


def hardware_step_cost(scenario, seconds: float) -> float:
    """Wall seconds per simulated second of the simulated arm alone (fixed commands)."""
    plant = make_controller_plant(scenario.model)
    hw = make_hardware_interface(scenario.hardware, scenario.model, plant)
    ctx = hw.CreateDefaultContext()
    q0 = initial_positions(scenario)
    hw.set_initial_positions(ctx, q0)
    hw.GetInputPort("arm.position").FixValue(ctx, q0)
    hw.GetInputPort("arm.velocity").FixValue(ctx, np.zeros_like(q0))
    sim = Simulator(hw, ctx)
    sim.Initialize()
    t0 = time.perf_counter()
    sim.AdvanceTo(seconds)
    return (time.perf_counter() - t0) / seconds


def hardware_replay_cost(scenario, log: dict) -> float:
    """Wall seconds per simulated second of the simulated arm alone, replaying the
    commands a closed-loop run sent it (``log["q_d"]``, ``log["qdot_d"]``).

    The arm's SAP step costs more when its commands move than when they are
    constant (more solver iterations), so this is the arm's share of the closed
    loop: the ceiling a planner that cost nothing would reach.
    """
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import Demultiplexer, TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    plant = make_controller_plant(scenario.model)
    t = np.asarray(log["t"], dtype=float)
    s = plant.num_positions()
    commands = np.hstack([log["q_d"], log["qdot_d"]]).T
    traj = PiecewisePolynomial.ZeroOrderHold(
        np.r_[t, t[-1] + 1.0], np.c_[commands, commands[:, -1]]
    )
    builder = DiagramBuilder()
    hw = builder.AddSystem(make_hardware_interface(scenario.hardware, scenario.model, plant))
    source = builder.AddSystem(TrajectorySource(traj))
    demux = builder.AddSystem(Demultiplexer([s, s]))
    builder.Connect(source.get_output_port(), demux.get_input_port())
    builder.Connect(demux.get_output_port(0), hw.GetInputPort("arm.position"))
    builder.Connect(demux.get_output_port(1), hw.GetInputPort("arm.velocity"))
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    hw.set_initial_positions(ctx, initial_positions(scenario))
    sim = Simulator(diagram, ctx)
    sim.Initialize()
    t0 = time.perf_counter()
    sim.AdvanceTo(float(t[-1]))
    return (time.perf_counter() - t0) / float(t[-1])


def _profile_shares(stats: pstats.Stats, total_s: float, hardware_s: float) -> dict:
    """Splits profiled wall time by who was called from the framework."""
    planner_fns = ("_update", "DoCalcTimeDerivatives", "_calc_diagnostics", "_initialize")
    # (the last two exist only before the one-evaluation planner; the same list serves both)
    source_fns = ("_calc_pose", "_calc_velocity", "_calc_obstacles")
    planner = source = 0.0
    for (filename, _, name), (_, _, _, cum, _) in stats.stats.items():
        if filename.endswith("planner/system.py") and name in planner_fns:
            planner += cum
        elif filename.endswith("sources/scripted.py") and name in source_fns:
            source += cum
    plant = min(hardware_s, max(total_s - planner - source, 0.0))
    framework = max(total_s - planner - source - plant, 0.0)
    return {
        "planner": planner / total_s,
        "source": source / total_s,
        "plant_and_bus (C++, measured alone)": plant / total_s,
        "framework_and_loggers": framework / total_s,
    }


def bench_closed_loop(path: Path, out: Path, duration_s: float | None, log_period_s) -> dict:
    from stap_drake.simulate import run_scenario

    text = None if duration_s is None else f"{{duration_s: {duration_s}}}"
    scenario = load_scenario(path, scenario_text=text)
    name = path.stem
    result = {"scenario": str(path.relative_to(REPO)), "duration_s": scenario.duration_s}
    runs = {}
    for label, lp in (("log_every_period", None), ("log_every_10ms", log_period_s)):
        kwargs = {} if lp is None else {"log_period_s": lp}
        try:
            summary = run_scenario(scenario, None, progress=False, **kwargs)
        except TypeError:  # run_scenario without log_period_s
            continue
        if label == "log_every_period":
            replay = hardware_replay_cost(scenario, summary["log"])
        runs[label] = {
            "real_time_factor": summary["real_time_factor"],
            "wall_time_s": summary["wall_time_s"],
            "converged": summary.get("converged"),
            "convergence_time_s": summary.get("convergence_time_s"),
            "final_position_error_m": summary.get("final_position_error_m"),
            "null_space_drift_rad": summary.get("null_space_drift_rad"),
        }
    result["runs"] = runs
    # The simulated arm alone (fixed commands), measured right after, in the same process.
    arm_alone = scenario.duration_s / (
        hardware_step_cost(scenario, min(scenario.duration_s, 5.0)) * scenario.duration_s
    )
    result["arm_alone_real_time_factor"] = arm_alone
    result["arm_alone_replayed_commands_real_time_factor"] = 1.0 / replay
    for run_ in runs.values():
        run_["ratio_to_arm_alone"] = run_["real_time_factor"] / arm_alone
        run_["ratio_to_arm_alone_replayed"] = run_["real_time_factor"] * replay

    # Profile (slower than the timed run; only the shares are used).
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    run_scenario(scenario, None, progress=False)
    prof.disable()
    total = time.perf_counter() - t0
    prof.dump_stats(str(out / f"{name}.prof"))
    stats = pstats.Stats(prof)
    hardware_s = hardware_step_cost(scenario, min(scenario.duration_s, 2.0)) * scenario.duration_s
    result["profile"] = {
        "wall_s": total,
        "hardware_alone_wall_s": hardware_s,
        "hardware_alone_real_time_factor": scenario.duration_s / hardware_s,
        "shares": _profile_shares(stats, total, hardware_s),
        "file": f"{name}.prof",
    }
    text_out = io.StringIO()
    pstats.Stats(prof, stream=text_out).sort_stats("tottime").print_stats(25)
    (out / f"{name}_profile.txt").write_text(
        f"cProfile of {result['scenario']} ({scenario.duration_s} s simulated)\n"
        f"shares of wall time: {json.dumps(result['profile']['shares'], indent=2)}\n\n"
        + text_out.getvalue()
    )
    return result
