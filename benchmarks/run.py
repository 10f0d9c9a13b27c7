"""Benchmarks: the planner's cost per step, against Drake's differential IK, and how it scales.

One command, one process::

    python benchmarks/run.py [--smoke] [--out DIR] [--lcm-seconds S]

writes ``results.json``, ``results.md``, ``scaling.png`` and, per closed-loop
scenario, ``<name>.prof`` (cProfile) and ``<name>_profile.txt`` into ``DIR``
(default: ``benchmarks/``). ``--smoke`` runs a few iterations of everything
(CI), so that the script cannot rot; its timings mean nothing.

What is timed (per call, ``time.perf_counter_ns``, after a warm-up):

- ``planner_step``: the planner as Drake runs it: on a Context with fixed
  inputs, the measured state is nudged (outside the timed region) so that the
  cache is invalid, then ``EvalTimeDerivatives`` + the periodic unrestricted
  update are timed;
- ``planner_maths``: the same maths without the framework
  (``StapPlanner.plan`` on numpy arrays);
- ``drake_diffik``: ``DoDifferentialInverseKinematics`` on the same arm, state
  and target (SetPositions/SetVelocities + the call);
- ``closed_loop``: fig8 (and fig11) simulated, real-time factor without
  recording, and a cProfile split into planner / source / plant / framework;
- ``scaling``: generated planar chains of 7-56 joints with 0-16 obstacles.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

# As stap_drake/__init__.py does for the CLI: one BLAS thread, set before numpy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# Loaded by file path (tests/test_benchmarks_smoke.py, the LCM run's own process):
# the repository for stap_drake, this folder for the stap_bench package.
BENCHMARKS = Path(__file__).resolve().parent
REPO = BENCHMARKS.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(BENCHMARKS))

from stap_bench import FIG8, FIG11  # noqa: E402
from stap_bench.closed_loop import bench_closed_loop  # noqa: E402
from stap_bench.compile import bench_compile  # noqa: E402

# bench_lcm: what the LCM run's own process calls, as ``run.bench_lcm``.
from stap_bench.lcm import bench_lcm, bench_lcm_in_process_of_its_own  # noqa: E402, F401
from stap_bench.loop_budget import bench_loop_budget  # noqa: E402
from stap_bench.report import _check_finite, machine, plot_scaling, write_markdown  # noqa: E402
from stap_bench.steps import (  # noqa: E402
    DAMPER_OBSTACLES,
    bench_breakdown,
    bench_diffik,
    bench_scaling,
    bench_steps,
    bench_vs_dik,
    damper_ratios,
    robust_ratios,
)

from stap_drake.hardware.realtime import freeze_heap  # noqa: E402
from stap_drake.scenario import load_scenario  # noqa: E402


def run_steps(out: Path, n: int) -> dict:
    """Only the per-step rows (robust and damper, 1 / 4 / 16 obstacles) and Drake's DIK,
    into ``out / results_steps.json``: a quick check, not the full benchmark."""
    out.mkdir(parents=True, exist_ok=True)
    freeze_heap()
    res = {"machine": machine(), "repeats": n}
    res["damper_vs_dik"] = bench_vs_dik(n, "damper")
    res["robust_vs_dik"] = bench_vs_dik(n, "robust", (0, *DAMPER_OBSTACLES))
    res["step"] = bench_steps(n, "robust", res["robust_vs_dik"], DAMPER_OBSTACLES)
    res["damper_step"] = bench_steps(n, "damper", res["damper_vs_dik"], DAMPER_OBSTACLES)
    res["drake_diffik"] = bench_diffik(n, max(n // 10, 2))
    res["headline"] = {
        **robust_ratios(res["robust_vs_dik"]),
        **damper_ratios(res["damper_vs_dik"]),
    }
    _check_finite(res)
    (out / "results_steps.json").write_text(json.dumps(res, indent=2) + "\n")
    return res


def run(out: Path, smoke: bool, lcm_seconds: float = 60.0) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    n, warmup = (20, 5) if smoke else (3000, 300)
    res = {"smoke": smoke, "machine": machine()}
    res["compile"] = bench_compile(fresh_cache=not smoke)
    # As the real-time runs do (stap_drake.simulate, arm-driver): what is built
    # so far leaves the collector's generations, so that a periodic full
    # collection does not land in a timed step.
    freeze_heap()
    res["damper_vs_dik"] = bench_vs_dik(n, "damper")
    res["robust_vs_dik"] = bench_vs_dik(n, "robust", (0, *DAMPER_OBSTACLES))
    res["step"] = bench_steps(n, "robust", res["robust_vs_dik"], (0, *DAMPER_OBSTACLES))
    res["damper_step"] = bench_steps(n, "damper", res["damper_vs_dik"], DAMPER_OBSTACLES)
    res["breakdown"] = bench_breakdown(n, warmup)
    res["drake_diffik"] = bench_diffik(n, warmup)
    kin = res["breakdown"]["kinematics (Drake pose + Jacobian)"]
    res["headline"] = {
        **robust_ratios(res["robust_vs_dik"]),
        "floor_ratio_median": kin["median_us"] / res["drake_diffik"]["median_us"],
        **damper_ratios(res["damper_vs_dik"]),
    }
    res["closed_loop"] = {}
    for path in (FIG8, FIG11):
        if not path.is_file():
            res["closed_loop"][path.stem] = {"skipped": f"{path.name} not found"}
            continue
        res["closed_loop"][path.stem] = bench_closed_loop(
            path, out, 0.2 if smoke else None, log_period_s=0.01
        )
    if FIG8.is_file():
        res["loop_budget"] = bench_loop_budget(FIG8, 0.2 if smoke else 3.0)
    before = Path(__file__).resolve().parent / "fig8_before.json"
    if before.is_file() and "fig8" in res["closed_loop"]:
        res["closed_loop"]["fig8"]["profile_before"] = json.loads(before.read_text())
    res["lcm"] = {
        "no_faults": bench_lcm_in_process_of_its_own(lcm_seconds, faults=False),
        "status_faults": bench_lcm_in_process_of_its_own(lcm_seconds, faults=True),
        # The same as no_faults at normal priority: what the real-time policy buys.
        "no_faults_normal_priority": bench_lcm_in_process_of_its_own(
            lcm_seconds, faults=False, priority=0
        ),
    }
    if FIG11.is_file():
        # Two moving obstacles, the default (damper) avoidance: the planner's CPU
        # per period when avoidance works, over the whole scripted scenario.
        res["lcm"]["fig11_no_faults"] = bench_lcm_in_process_of_its_own(
            min(lcm_seconds, load_scenario(FIG11).duration_s), faults=False, scenario_path=FIG11
        )
    joints = (7, 14) if smoke else (7, 14, 28, 56)
    obstacles = (0, 1) if smoke else (0, 1, 2, 4, 8, 16)
    res["scaling"] = bench_scaling(joints, obstacles, max(n // 10, 10), max(warmup // 10, 2))
    plot_scaling(res["scaling"], out / "scaling.png")
    _check_finite(res)
    (out / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    write_markdown(res, out / "results.md")
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="a few iterations (CI)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent), help="output folder")
    ap.add_argument(
        "--lcm-seconds",
        type=float,
        default=None,
        help="length of each real-time LCM run (default 60 s; 2 s with --smoke)",
    )
    ap.add_argument(
        "--steps-only",
        type=int,
        default=None,
        metavar="N",
        help="only the per-step rows (robust, damper, Drake DIK; 1/4/16 obstacles), N calls"
        " each, into OUT/results_steps.json",
    )
    args = ap.parse_args(argv)
    if args.steps_only:
        h = run_steps(Path(args.out), args.steps_only)["headline"]
        print(
            f"Drake diff IK {h['diffik_median_us']:.1f} µs; ratio robust / damper, 1 / 4 / 16"
            " obstacles: "
            + " / ".join(
                f"{h['ratio_1_obstacle_median' if k == 1 else f'ratio_{k}_obstacles_median']:.2f}"
                f" / {h[f'damper_ratio_{k}_obstacles_median']:.2f}"
                for k in DAMPER_OBSTACLES
            )
        )
        return 0
    lcm_seconds = args.lcm_seconds if args.lcm_seconds else (2.0 if args.smoke else 60.0)
    res = run(Path(args.out), args.smoke, lcm_seconds)
    h = res["headline"]
    print(
        f"planner step {h['planner_median_us']:.1f} µs median, p99 {h['planner_p99_us']:.1f} µs;"
        f" Drake diff IK {h['diffik_median_us']:.1f} µs; ratio {h['ratio_median']:.2f}"
        f" (floor {h['floor_ratio_median']:.2f}; 4 obstacles {h['ratio_4_obstacles_median']:.2f})"
    )
    for label, r in res["lcm"].items():
        if "skipped" in r:
            print(f"LCM {label}: skipped ({r['skipped']})")
        else:
            print(
                f"LCM {label}: missed {100 * r['missed_deadline_share']:.2f}% of"
                f" {r['planner_periods']} periods, lateness p99 {1e3 * r['lateness_p99_s']:.2f} ms,"
                f" planner CPU {r['planner_process_cpu_per_period_us']:.0f} µs per period"
            )
    for name, r in res["closed_loop"].items():
        for label, run_ in r.get("runs", {}).items():
            print(
                f"{name} {label}: real-time factor {run_['real_time_factor']:.2f}"
                f" ({run_['ratio_to_arm_alone']:.2f} of the arm alone)"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
