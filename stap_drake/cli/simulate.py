"""``stap-drake simulate``: one scenario, headless, live in Meshcat or on an LCM bus."""

import json
import math
import sys
import time
from pathlib import Path

from stap_drake.cli.options import add_out_arg, add_scenario_args, load
from stap_drake.cli.output import prepare_out
from stap_drake.errors import ScenarioError


def _check_simulate_args(args) -> None:
    """The options argparse cannot check; raises ScenarioError naming the option."""
    if args.realtime is not None and not (math.isfinite(args.realtime) and args.realtime >= 0):
        raise ScenarioError(
            f"--realtime: must be a rate >= 0 (0: as fast as possible), got {args.realtime}"
        )
    if args.port != 0 and not 1024 <= args.port <= 65535:
        raise ScenarioError(f"--port: must be 0 (any free port) or in 1024..65535, got {args.port}")


def _check_reach(scenario, strict: bool) -> None:
    """A static target beyond the arm's reach: a warning, or with ``--strict`` an error."""
    from stap_drake.scenario.preflight import out_of_reach

    message = out_of_reach(scenario)
    if message is None:
        return
    if strict:
        raise ScenarioError(f"{message} (--strict)")
    print(f"stap-drake: warning: {message}", file=sys.stderr, flush=True)


def cmd_simulate(args) -> int:
    """``stap-drake simulate``: writes summary.json (and log, plots, recording) to ``--out``."""

    _check_simulate_args(args)
    scenario = load(args)
    _check_reach(scenario, getattr(args, "strict", False))
    out_existed = Path(args.out).exists()
    prepare_out(args.out)
    try:
        return _simulate(args, scenario)
    except BaseException:
        # A run that fails before writing anything leaves no empty --out behind.
        out = Path(args.out)
        if not out_existed and out.is_dir() and not any(out.iterdir()):
            out.rmdir()
        raise


def _simulate(args, scenario) -> int:
    """The body of :func:`cmd_simulate` once ``--out`` exists."""
    from stap_drake.simulate import run_scenario

    meshcat = None
    if args.record or args.meshcat:
        from pydrake.geometry import Meshcat, MeshcatParams

        try:
            meshcat = Meshcat(MeshcatParams(port=args.port)) if args.meshcat else Meshcat()
        except RuntimeError as e:  # the port is taken (or none is free)
            where = (
                f"--port: cannot serve Meshcat on port {args.port}" if args.meshcat else "Meshcat"
            )
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise ScenarioError(f"{where}: {first}") from None
        if args.meshcat:
            print(f"Meshcat: {meshcat.web_url()}", file=sys.stderr, flush=True)
            if args.realtime is None:
                args.realtime = 1.0  # live mode: watch it at the speed it happens
    lcm = None
    before_start = None
    from stap_drake.hardware.config import LcmHardware

    if isinstance(scenario.hardware, LcmHardware):
        from stap_drake.hardware.lcm_run import prepare_lcm_run

        lcm, before_start = prepare_lcm_run(scenario.hardware)
        if not args.realtime:
            # The bus watchdog counts in the diagram's clock: a run faster than
            # the wall clock would see every status as stale.
            args.realtime = 1.0
            print("LCM backend: pacing at --realtime 1.0", file=sys.stderr)
    from stap_drake.perception.config import Lcm

    if isinstance(scenario.perception, Lcm) and not args.realtime:
        # The estimates' ages are measured on the wall clock.
        args.realtime = 1.0
        print("LCM perception: pacing at --realtime 1.0", file=sys.stderr)
    summary = run_scenario(
        scenario,
        args.out,
        record=args.record,
        meshcat=meshcat,
        replay=args.meshcat,
        realtime=args.realtime,
        lcm=lcm,
        before_start=before_start,
    )
    summary.pop("log")
    keys = (
        "converged",
        "convergence_time_s",
        "tracking_within_tolerance",
        "tracking_rms_error_m",
        "max_tracking_deviation_m",
        "final_position_error_m",
        "final_attitude_error_rad",
        "null_space_drift_rad",
        "target_reachable",
        "path_length_m",
        "max_joint_speed_rad_s",
        "max_joint_accel_rad_s2",
        "collided",
        "min_clearance_m",
        "estimate_error_rms_mm",
        "estimate_error_max_mm",
        "detection_rate",
        "obstacle_estimate_error_rms_mm",
        "obstacle_detection_rate",
        "end_to_end_latency_mean_s",
        "missed_deadline_share",
        "real_time_factor",
    )
    print(json.dumps({k: summary[k] for k in keys if k in summary}, indent=2), flush=True)
    print(f"wrote {Path(args.out) / 'summary.json'}", file=sys.stderr, flush=True)
    if args.meshcat and not args.no_wait:
        serve_until_interrupted(meshcat)
    return 0


def serve_until_interrupted(meshcat, stream=None) -> None:
    """Keeps Meshcat serving the finished run (its replay published) until Ctrl-C.

    Args:
        meshcat: the live ``Meshcat``; its recording has been published.
        stream: where to say so (default: stderr).
    """
    stream = sys.stderr if stream is None else stream
    print(
        f"Meshcat: the run has ended; replay it at {meshcat.web_url()} (Animation controls). "
        "Serving until Ctrl-C (--no-wait: exit at once).",
        file=stream,
        flush=True,
    )
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        print("Meshcat: stopped", file=stream, flush=True)


def add_subcommand(subparsers) -> None:
    """Adds ``simulate`` to the ``stap-drake`` command line."""
    p = subparsers.add_parser("simulate", help="run one scenario headless")
    add_scenario_args(p)
    add_out_arg(p)
    p.add_argument("--record", action="store_true", help="save recording.html")
    p.add_argument(
        "--meshcat",
        action="store_true",
        help="serve Meshcat live (paced at --realtime, default 1); keeps serving the replay after",
    )
    p.add_argument(
        "--port", type=int, default=7000, help="Meshcat port with --meshcat (0: any free port)"
    )
    p.add_argument(
        "--no-wait",
        action="store_true",
        help="with --meshcat, exit when the run ends (default: serve its replay until Ctrl-C)",
    )
    p.add_argument("--realtime", type=float, default=None, help="target real-time rate")
    p.add_argument(
        "--strict",
        action="store_true",
        help="refuse a target beyond the arm's reach (default: warn and run)",
    )
    p.set_defaults(func=cmd_simulate)
