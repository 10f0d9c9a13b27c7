"""The report: the machine the numbers came from, the check that every number is
finite, ``results.md`` and the scaling plot."""

from __future__ import annotations

import importlib.metadata
import math
import os
import platform
import subprocess
from pathlib import Path

from stap_bench.steps import DAMPER_OBSTACLES


def plot_scaling(rows, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    joints = sorted({r["joints"] for r in rows})
    obstacles = sorted({r["obstacles"] for r in rows})
    for k in obstacles:
        sel = [r for r in rows if r["obstacles"] == k]
        ax1.plot([r["joints"] for r in sel], [r["median_us"] for r in sel], "o-", label=f"{k} obs")
    for s in joints:
        sel = [r for r in rows if r["joints"] == s]
        ax2.plot([r["obstacles"] for r in sel], [r["median_us"] for r in sel], "o-", label=f"{s} j")
    ax1.set(xlabel="joints", ylabel="planner step, median (µs)", xscale="log", yscale="log")
    ax2.set(xlabel="obstacles", ylabel="planner step, median (µs)")
    for ax in (ax1, ax2):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("STAP planner step cost (sta_tanh, generated planar chains)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def machine() -> dict:
    info = {"python": platform.python_version(), "platform": platform.platform()}
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in lscpu.splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("Model name", "CPU(s)", "Thread(s) per core"):
                info[key.strip()] = value.strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    try:
        info["drake"] = importlib.metadata.version("drake")
    except importlib.metadata.PackageNotFoundError:
        info["drake"] = "unknown"
    info["load_average_1min"] = os.getloadavg()[0]
    return info


def _fmt(stats) -> str:
    return f"{stats['median_us']:.1f} | {stats['p99_us']:.1f} | {stats['max_us']:.1f}"


def write_markdown(res: dict, path: Path):
    m = res["machine"]
    h = res["headline"]
    c = res["compile"]
    lines = [
        "# Benchmark results",
        "",
        f"Machine: {m.get('Model name', '?')}, {m.get('CPU(s)', '?')} CPUs; "
        f"Python {m['python']}, Drake {m['drake']}; 1-min load average at the start "
        f"{m['load_average_1min']:.1f}."
        + (" **Smoke run: timings are meaningless.**" if res["smoke"] else ""),
        "",
        "## Headline",
        "",
        "- **Ratio planner step / Drake diff IK (median, 0 obstacles, interleaved with DIK in"
        f" {res['robust_vs_dik']['rounds']} rounds as below): {h['ratio_median']:.2f}**"
        f" [{h['ratio_range'][0]:.2f}-{h['ratio_range'][1]:.2f}] (goal <= 0.3); floor"
        f" (Drake pose + Jacobian alone, timed apart): {h['floor_ratio_median']:.2f}.",
        f"- Planner step p50 / p99 / max: {h['planner_median_us']:.1f} / "
        f"{h['planner_p99_us']:.1f} / {h['planner_max_us']:.1f} µs (goal p99 <= 100 µs).",
        f"- Ratio with 1 / 4 / 16 obstacles (interleaved): {h['ratio_1_obstacle_median']:.2f} / "
        f"**{h['ratio_4_obstacles_median']:.2f}** / {h['ratio_16_obstacles_median']:.2f}"
        " (goal with 4: <= 1).",
        "- Damper form, ratio with 1 / 4 / 16 obstacles (interleaved with Drake's DIK in"
        f" {res['damper_vs_dik']['rounds']} rounds; median of the rounds, their range in"
        " brackets): "
        + " / ".join(
            f"{h[f'damper_ratio_{k}_obstacles_median']:.2f}"
            f" [{h[f'damper_ratio_{k}_obstacles_range'][0]:.2f}-"
            f"{h[f'damper_ratio_{k}_obstacles_range'][1]:.2f}]"
            for k in DAMPER_OBSTACLES
        )
        + " (goal <= 0.5 / 1.0 / 2.0); p99 "
        + " / ".join(f"{h[f'damper_{k}_obstacles_p99_us']:.0f}" for k in DAMPER_OBSTACLES)
        + " µs.",
        "- Kernel compile, first run in a fresh cache: "
        + (
            "not measured (--smoke)"
            if c["first_run_compile_s"] is None
            else f"{c['first_run_compile_s']:.2f} s"
        )
        + "; "
        f"cached start {c['cached_start_s']:.2f} s vs {c['reference_start_s']:.2f} s for the "
        f"uncompiled reference backend (**adds {c['cached_start_added_s']:.2f} s**, goal <= 1 s).",
    ]
    for name, r in res["closed_loop"].items():
        for label, run_ in r.get("runs", {}).items():
            lines.append(
                f"- {name} closed loop ({r['duration_s']} s, {label}): real-time factor "
                f"**{run_['real_time_factor']:.2f}**, **{run_['ratio_to_arm_alone']:.2f}** of the "
                f"simulated arm alone with constant commands "
                f"({r['arm_alone_real_time_factor']:.2f}x), "
                f"{run_['ratio_to_arm_alone_replayed']:.2f} of the arm replaying this run's "
                f"commands ({r['arm_alone_replayed_commands_real_time_factor']:.2f}x)."
            )
    for label, r in res["lcm"].items():
        if "skipped" in r:
            lines.append(f"- LCM {label}: skipped ({r['skipped']}).")
            continue
        lines.append(
            f"- LCM at 1 kHz vs arm-driver, {r.get('scenario', 'fig8')}, "
            f"{r['duration_s']:.0f} s real time, {label}: "
            f"missed **{100 * r['missed_deadline_share']:.3f}%** "
            f"({r['missed_deadlines']} of {r['planner_periods']}); lateness p50 / p99 / max "
            f"{1e3 * r['lateness_p50_s']:.2f} / **{1e3 * r['lateness_p99_s']:.2f}** / "
            f"{1e3 * r['max_lateness_s']:.2f} ms (faults: {r['faults']}; "
            + (
                f"both loops SCHED_FIFO {r['realtime_priority']}"
                if r.get("granted")
                else "normal scheduling"
            )
            + (
                f"; host steal {100 * r['host_steal_share']:.0f} % of a CPU, up to "
                f"{r['host_steal_max_in_50ms_ms']:.0f} ms in 50 ms"
                if "host_steal_share" in r
                else ""
            )
            + "); planner process CPU "
            f"{r.get('planner_process_cpu_per_period_us', float('nan')):.0f} µs per 1 ms period."
            + (
                f" {r['late_episodes']} late episodes; "
                f"{100 * r['missed_ticks_in_steal_heavy_windows_share']:.0f} % of the missed "
                f"periods fell in the {100 * r['time_in_steal_heavy_windows_share']:.0f} % of "
                f"the time charged with the heaviest host steal (>= "
                f"{r['steal_heavy_window_ms']:.0f} ms in 50 ms, the top 10 % of windows); "
                f"median steal where an episode started "
                f"{r['late_episode_window_steal_median_ms']:.0f} ms per 50 ms, over all windows "
                f"{r['all_windows_steal_median_ms']:.0f} ms."
                if "late_episode_window_steal_median_ms" in r and r["steal_heavy_window_ms"] > 0
                else (
                    f" {r['late_episodes']} late episodes; too little steal for a top 10 % of "
                    f"windows; median steal where an episode started "
                    f"{r['late_episode_window_steal_median_ms']:.0f} ms per 50 ms, over all "
                    f"windows {r['all_windows_steal_median_ms']:.0f} ms."
                    if "late_episode_window_steal_median_ms" in r
                    else ""
                )
            )
            + (
                f" Avoidance {r['avoidance_form']}: min clearance "
                f"{1e3 * r['min_clearance_m']:.1f} mm"
                + (
                    f", tracking RMS {1e3 * r['tracking_rms_error_m']:.2f} mm."
                    if r.get("tracking_rms_error_m") is not None
                    else " (too short for a tracking window)."
                )
                if r.get("avoidance_form") and r.get("min_clearance_m") is not None
                else ""
            )
        )
    lines += ["", "## Per call (µs)", "", "| what | median | p99 | max |", "|---|---|---|---|"]
    for k, r in res["step"].items():
        lines.append(
            f"| planner step, sta_tanh, {k} obstacles (interleaved rounds) |"
            f" {_fmt(r['planner_step'])} |"
        )
        lines.append(
            f"| planner maths (no framework), {k} obstacles | {_fmt(r['planner_maths'])} |"
        )
        for key, what in (
            ("avoidance_compute", "avoidance.compute"),
            ("clearance_query", "ClearanceModel.closest_points (compiled closed form)"),
            ("clearance_query_full", "ClearanceModel.closest_points_full (SceneGraph)"),
        ):
            if key in r:
                lines.append(f"| {what}, {k} obstacles | {_fmt(r[key])} |")
    for k, r in res.get("damper_step", {}).items():
        lines.append(
            f"| planner step, damper form, {k} obstacles (interleaved rounds) |"
            f" {_fmt(r['planner_step'])} |"
        )
        lines.append(
            f"| planner maths (no framework), damper form, {k} obstacles |"
            f" {_fmt(r['planner_maths'])} |"
        )
    lines.append(f"| Drake DoDifferentialInverseKinematics | {_fmt(res['drake_diffik'])} |")
    lines.append(
        "| Drake DoDifferentialInverseKinematics, interleaved with the robust steps |"
        f" {_fmt(res['robust_vs_dik']['drake_diffik'])} |"
    )
    lines += [
        "",
        "## Where one step goes (7 joints, 0 obstacles)",
        "",
        "| piece | median | p99 | max |",
        "|---|---|---|---|",
    ]
    for name, r in res["breakdown"].items():
        lines.append(f"| {name} | {_fmt(r)} |")
    if "loop_budget" in res:
        b = res["loop_budget"]
        lines += [
            "",
            "## Where one 1 ms period of the fig8 closed loop goes (µs of CPU)",
            "",
            f"Minimum of three interleaved {b['seconds_each']:g} s runs of each diagram, "
            "this thread's CPU clock (`bench_loop_budget`).",
            "",
            "| part | µs per period |",
            "|---|---|",
        ]
        for what, v in b["budget_us"].items():
            lines.append(f"| {what} | {v:.0f} |")
        lines.append(f"| **the closed loop** | **{b['us_per_period']['closed_loop']:.0f}** |")
    lines += ["", "## Closed-loop profiles", ""]
    for name, r in res["closed_loop"].items():
        if "skipped" in r:
            lines.append(f"- {name}: skipped ({r['skipped']})")
            continue
        prof = r["profile"]
        shares = ", ".join(f"{k} {100 * v:.0f}%" for k, v in prof["shares"].items())
        lines.append(f"- {name} (`{prof['file']}`): {shares}")
        if "profile_before" in r:
            b = r["profile_before"]
            shares = ", ".join(f"{k} {100 * v:.0f}%" for k, v in b["profile"]["shares"].items())
            rtf = ", ".join(f"{k} {v['real_time_factor']:.2f}x" for k, v in b["runs"].items())
            lines.append(
                f"- {name} before (`{b['profile']['file']}`, the pre-kernel planner, recorded "
                f"{b.get('recorded', '?')}, load {b['machine']['load_average_1min']:.1f}): "
                f"{shares}; real-time factor then {rtf}"
            )
    lines += ["", "## Scaling (planner step, median µs)", "", "![scaling](scaling.png)", ""]
    obstacles = sorted({r["obstacles"] for r in res["scaling"]})
    lines.append("| joints | " + " | ".join(f"{k} obs" for k in obstacles) + " |")
    lines.append("|---" * (len(obstacles) + 1) + "|")
    for s in sorted({r["joints"] for r in res["scaling"]}):
        cells = [
            f"{r['median_us']:.0f}"
            for k in obstacles
            for r in res["scaling"]
            if r["joints"] == s and r["obstacles"] == k
        ]
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    path.write_text("\n".join(lines) + "\n")


def _check_finite(obj, where="results"):
    if isinstance(obj, dict):
        for k, v in obj.items():
            _check_finite(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_finite(v, f"{where}[{i}]")
    elif isinstance(obj, float) and not math.isfinite(obj):
        raise ValueError(f"{where} is not finite: {obj}")
