"""``stap-drake`` command line: simulate, compare, sweep, crossings, arm-driver."""

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

from stap_drake.hardware.lcm.status import HardwareError
from stap_drake.scenario import ScenarioError, load_scenario

EXIT_BAD_INPUT = 2
EXIT_HARDWARE = 3


def _add_scenario_args(p: argparse.ArgumentParser):
    p.add_argument("scenario", help="scenario YAML file")
    p.add_argument("--scenario-name", default=None, help="named entry of the file")
    p.add_argument("--scenario-text", default=None, help="YAML overrides, e.g. '{duration_s: 5}'")
    p.add_argument("--out", required=True, help="output folder")


def _load(args):
    return load_scenario(
        args.scenario, scenario_name=args.scenario_name, scenario_text=args.scenario_text
    )


def prepare_out(out: str) -> Path:
    """Creates the ``--out`` folder before any work starts, so a long run is not lost at the end.

    Args:
        out: the folder named by ``--out``.

    Returns:
        The folder.

    Raises:
        ScenarioError: it cannot be created or written to.
    """
    path = Path(out)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ScenarioError(f"--out: cannot create {out}: {e.strerror or e}") from None
    if not os.access(path, os.W_OK | os.X_OK):
        raise ScenarioError(f"--out: cannot write to {out}: permission denied")
    return path


def _check_simulate_args(args) -> None:
    """The options argparse cannot check; raises ScenarioError naming the option."""
    if args.realtime is not None and not (math.isfinite(args.realtime) and args.realtime >= 0):
        raise ScenarioError(
            f"--realtime: must be a rate >= 0 (0: as fast as possible), got {args.realtime}"
        )
    if args.port != 0 and not 1024 <= args.port <= 65535:
        raise ScenarioError(f"--port: must be 0 (any free port) or in 1024..65535, got {args.port}")


def cmd_simulate(args) -> int:
    from stap_drake.simulate import run_scenario

    _check_simulate_args(args)
    scenario = _load(args)
    prepare_out(args.out)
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
        "final_position_error_m",
        "final_attitude_error_rad",
        "null_space_drift_rad",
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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="stap-drake", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("simulate", help="run one scenario headless")
    _add_scenario_args(p)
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
    p.set_defaults(func=cmd_simulate)
    try:
        from stap_drake.hardware.arm_driver import process as arm_driver

        d = sub.add_parser("arm-driver", help="play the robot on an LCM bus")
        arm_driver.add_arguments(d)
        d.set_defaults(func=arm_driver.run)
    except ImportError:
        pass
    try:
        from stap_drake import study

        study.add_subcommands(sub)
    except ImportError:
        pass
    from stap_drake import crossings

    crossings.add_subcommand(sub)
    return parser


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ScenarioError as e:
        print(f"stap-drake: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except HardwareError as e:
        print(f"stap-drake: hardware error: {e}", file=sys.stderr)
        return EXIT_HARDWARE
    except KeyboardInterrupt:
        print("stap-drake: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
