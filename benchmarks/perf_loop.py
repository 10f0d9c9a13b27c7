"""Where the closed loop's time goes inside Drake: a ``perf`` sample of one run.

``benchmarks/run.py`` splits a period with cProfile (Python) and with four
diagrams timed side by side (``bench_loop_budget``, in
``benchmarks/stap_bench/loop_budget.py``). Neither sees inside the
C++ of ``Simulator::AdvanceTo``. This script does: it runs a scenario as
``stap-drake simulate`` does (10 ms logging), attaches ``perf record`` with
DWARF call graphs to that process for a few seconds of steady state, and
charges each sample to the step of the simulator loop it was taken in (the
outermost matching frame below ``Simulator::AdvanceTo``)::

    python benchmarks/perf_loop.py                 # fig8, 4 s of samples
    python benchmarks/perf_loop.py --scenario diagrams/fig11.yaml

It writes ``perf_loop.{json,md}`` next to this file (``--out`` to change).
Needs Linux ``perf`` with permission to attach to a child process; exits 2
with one line if that is missing.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

#: The simulator loop's steps, in the order a sample is tested (outermost first).
#: Each is (label, frame substring, sub-parts as (label, frame substring)); a sample
#: counts in the first part it matches (SAP builds its model inside its solve), and a
#: step's samples in none of its parts are its "rest" (for the planner's update: Drake's
#: side of it, the copy of the diagram state and the cache notifications).
STEPS = (
    (
        "discrete updates: the plant's SAP step (and the bus ZOH)",
        "Simulator<double>::HandleDiscreteUpdate",
        (
            (
                "SAP builds its model (SapModel, a LeafSystem and a Context, every step)",
                "SapModel<double>::SapModel",
            ),
            ("the rest of SAP's solve (its iterations)", "SapSolver<double>::SolveWithGuess"),
        ),
    ),
    (
        "the planner's periodic unrestricted update (Python: inputs, compiled period, state)",
        "Simulator<double>::HandleUnrestrictedUpdate",
        (("the planner's Python and its compiled period", "_PyEval_EvalFrameDefault"),),
    ),
    (
        "continuous-state integration of [z, w] (explicit Euler)",
        "Simulator<double>::IntegrateContinuousState",
        (
            (
                "the planner's DoCalcTimeDerivatives (Python)",
                "Diagram<double>::DoCalcTimeDerivatives",
            ),
            (
                "noting the continuous-state change to every cache",
                "SetTimeAndNoteContinuousStateChange",
            ),
            (
                "witness functions looked up again (forced after every unrestricted update)",
                "RedetermineActiveWitnessFunctionsIfNecessary",
            ),
        ),
    ),
    ("loggers (publish events)", "Simulator<double>::HandlePublish", ()),
    ("next event time", "System<double>::CalcNextUpdateTime", ()),
)

CHILD = """
import sys
from stap_drake.scenario import load_scenario
from stap_drake.simulate import run_scenario
scenario = load_scenario(sys.argv[1], scenario_text="{duration_s: %s}" % sys.argv[2])
def ready(built, context):
    print("ready", flush=True)
run_scenario(scenario, None, progress=False, log_period_s=0.01, before_start=ready)
"""


def _stacks(perf_script: str):
    """Leaf-first frame lists, one per sample, from ``perf script`` text."""
    stack: list[str] = []
    for line in perf_script.splitlines():
        if not line.strip():
            if stack:
                yield stack
            stack = []
        elif line[0] in " \t":
            parts = line.strip().split(" ", 1)
            stack.append(re.sub(r"\s*\(/.*\)$", "", parts[-1]))
    if stack:
        yield stack


def split(perf_script: str) -> dict:
    """Shares (of the samples inside ``Simulator::AdvanceTo``) per loop step."""
    steps, subs, rests = Counter(), Counter(), Counter()
    total = in_loop = 0
    for stack in _stacks(perf_script):
        total += 1
        if not any("Simulator<double>::AdvanceTo" in f for f in stack):
            continue
        in_loop += 1
        for label, frame, parts in STEPS:
            if any(frame in f for f in stack):
                steps[label] += 1
                for sub_label, sub_frame in parts:  # the first part that matches
                    if any(sub_frame in f for f in stack):
                        subs[(label, sub_label)] += 1
                        break
                else:
                    rests[label] += 1
                break
        else:
            steps["other (event bookkeeping)"] += 1
    if in_loop == 0:
        raise RuntimeError("no sample inside Simulator::AdvanceTo")
    out = {
        "samples": total,
        "samples_in_loop": in_loop,
        "steps": {},
    }
    for label, _, parts in (*STEPS, ("other (event bookkeeping)", None, ())):
        shares = {s: subs[(label, s)] / in_loop for s, _ in parts}
        if parts:
            shares["rest"] = rests[label] / in_loop
        out["steps"][label] = {"share": steps[label] / in_loop, "parts": shares}
    return out


def record(scenario: Path, seconds: float, warmup_s: float) -> str:
    """Runs the scenario in a child process and samples it with perf; returns
    the ``perf script`` text."""
    duration = 10.0 * (warmup_s + seconds) + 30.0  # sim seconds; the child is killed early
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(scenario), str(duration)],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("the simulation process did not start")
        time.sleep(warmup_s)
        with tempfile.TemporaryDirectory() as tmp:
            data = Path(tmp) / "perf.data"
            subprocess.run(
                ["perf", "record", "-q", "--call-graph", "dwarf,32768", "-F", "400"]
                + ["-p", str(child.pid), "-o", str(data), "--", "sleep", str(seconds)],
                check=True,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
            text = subprocess.run(
                ["perf", "script", "--no-inline", "-i", str(data)],
                check=True,
                capture_output=True,
                text=True,
            ).stdout
    finally:
        child.kill()
        child.wait()
    return text


def write_markdown(res: dict, path: Path) -> None:
    lines = [
        "# Where the closed loop's time goes inside Drake (perf)",
        "",
        f"`python benchmarks/perf_loop.py --scenario {res['scenario']}`, {res['date_utc']}; "
        f"{res['seconds']} s of steady state sampled at 400 Hz with DWARF call graphs, "
        f"{res['split']['samples_in_loop']} of {res['split']['samples']} samples inside "
        "`Simulator::AdvanceTo` (the rest: truncated stacks and Python outside the loop). "
        "Shares are of the samples inside the loop.",
        "",
        "| step of the simulator loop | share | of which |",
        "|---|---|---|",
    ]
    for label, step in res["split"]["steps"].items():
        parts = "; ".join(f"{k}: {100 * v:.0f} %" for k, v in step["parts"].items())
        lines.append(f"| {label} | {100 * step['share']:.0f} % | {parts} |")
    path.write_text("\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", type=Path, default=REPO / "diagrams" / "fig8.yaml")
    ap.add_argument("--seconds", type=float, default=4.0, help="wall seconds sampled")
    ap.add_argument("--warmup-s", type=float, default=1.0, help="wall seconds before sampling")
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent)
    args = ap.parse_args(argv)
    if shutil.which("perf") is None:
        print("perf_loop: Linux `perf` is not installed", file=sys.stderr)
        return 2
    try:
        text = record(args.scenario.resolve(), args.seconds, args.warmup_s)
        result = split(text)
    except (subprocess.CalledProcessError, RuntimeError) as exc:
        print(f"perf_loop: {exc}", file=sys.stderr)
        return 2
    try:
        scenario = str(args.scenario.resolve().relative_to(REPO))
    except ValueError:
        scenario = str(args.scenario)
    res = {
        "scenario": scenario,
        "date_utc": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "seconds": args.seconds,
        "split": result,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "perf_loop.json").write_text(json.dumps(res, indent=2) + "\n")
    write_markdown(res, args.out / "perf_loop.md")
    print((args.out / "perf_loop.md").read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
