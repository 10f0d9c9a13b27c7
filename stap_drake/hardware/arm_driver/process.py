"""``stap-drake arm-driver``: a separate process that plays the robot on an LCM bus.

It does what a joint driver on a real arm does (drake-iiwa-driver for a KUKA
iiwa, say): it receives ``lcmt_iiwa_command`` on the command channel, tracks
the commanded positions with PD servos on its own discrete MultibodyPlant of
the same URDF, interpolating between commands along the velocity of successive
commands (a first-order hold, as a driver's interpolator does), and publishes
``lcmt_iiwa_status`` at its own rate. Its protections:

- it holds its position until the first command (an empty command,
  ``num_joints = 0``, is "nothing commanded" and is ignored);
- commands with the wrong joint count or non-finite values are refused;
- commanded positions are clamped to the URDF joint limits (a model without
  finite position and velocity limits is refused unless
  ``--allow-unlimited-joints``);
- a command farther than ``--max-jump-rad`` from the current position is
  refused (the arm keeps tracking the last accepted command);
- when commands stop coming it holds still after one command interval.

For tests it can inject faults on its status stream (``--drop``,
``--delay-s``, ``--duplicate``, ``--reorder``, ``--pause``,
``--wrong-joint-count``, ``--nan``). It stops after ``--duration`` seconds and
on SIGINT/SIGTERM, and prints a one-line JSON summary on stdout when it does.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys

import numpy as np
from pydrake.lcm import DrakeLcm

from stap_drake.hardware.arm_driver.arm import ArmDriver, Faults
from stap_drake.hardware.config import LcmHardware, check_priority, lcm_url_problem
from stap_drake.hardware.realtime import realtime_scheduling
from stap_drake.hardware.sim import make_controller_plant


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declares the ``arm-driver`` options on ``parser``."""
    d = LcmHardware()
    parser.add_argument("--lcm-url", default=d.lcm_url, help="LCM URL (default %(default)s)")
    parser.add_argument("--command-channel", default=d.command_channel)
    parser.add_argument("--status-channel", default=d.status_channel)
    parser.add_argument(
        "--model",
        default="planar7",
        help="arm model: a shipped name (planar7, iiwa14), a URDF/SDF path or a package:// URL",
    )
    parser.add_argument(
        "--q0-deg",
        type=float,
        nargs="+",
        default=None,
        help="initial joint angles in degrees (default: the default scenario's q0_deg)",
    )
    parser.add_argument("--rate-hz", type=float, default=200.0, help="status rate")
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        help="stop after this many seconds (default: run until SIGINT/SIGTERM)",
    )
    parser.add_argument("--time-step", type=float, default=0.001, help="plant time step (s)")
    parser.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        help="run the loop under SCHED_FIFO at this priority, memory locked (0: normal "
        "scheduling; needs CAP_SYS_NICE)",
    )
    parser.add_argument(
        "--kp", type=float, default=None, help="servo stiffness (N m/rad; default: the model's)"
    )
    parser.add_argument(
        "--kd", type=float, default=None, help="servo damping (N m s/rad; default: the model's)"
    )
    parser.add_argument(
        "--max-jump-rad",
        type=float,
        default=0.2,
        help="refuse commands farther than this from the current position",
    )
    parser.add_argument(
        "--allow-unlimited-joints",
        action="store_true",
        help="run a model whose joints lack finite position or velocity limits (no clamp)",
    )
    parser.add_argument(
        "--command-timeout-s",
        type=float,
        default=0.1,
        help="longest command interval that is interpolated (s)",
    )
    g = parser.add_argument_group("fault injection (status stream)")
    g.add_argument(
        "--drop",
        type=float,
        default=0.0,
        metavar="FRACTION",
        help="drop this fraction of status messages",
    )
    g.add_argument(
        "--duplicate", type=float, default=0.0, metavar="FRACTION", help="send this fraction twice"
    )
    g.add_argument(
        "--reorder",
        type=float,
        default=0.0,
        metavar="FRACTION",
        help="send this fraction after the next message",
    )
    g.add_argument("--delay-s", type=float, default=0.0, help="delay every status message")
    for name, what in (
        ("pause", "publish nothing"),
        ("wrong-joint-count", "send a wrong num_joints"),
        ("nan", "send NaN positions"),
    ):
        g.add_argument(
            f"--{name}",
            type=float,
            nargs=2,
            action="append",
            default=[],
            metavar=("START_S", "DURATION_S"),
            help=f"{what} in this window (repeatable)",
        )
    g.add_argument(
        "--wrong-joint-count-value",
        type=int,
        default=None,
        help="num_joints sent by --wrong-joint-count (default: joints + 1)",
    )
    g.add_argument("--seed", type=int, default=0, help="seed of the fault generator")


def _check_args(args) -> str | None:
    for name in ("drop", "duplicate", "reorder"):
        v = getattr(args, name)
        if not 0.0 <= v <= 1.0:
            return f"--{name}: must be in [0, 1], got {v}"
    for name in ("rate_hz", "time_step", "kp", "max_jump_rad", "command_timeout_s"):
        v = getattr(args, name)
        if v is None and name == "kp":
            continue
        if not (math.isfinite(v) and v > 0):
            return f"--{name.replace('_', '-')}: must be > 0, got {v}"
    for name in ("kd", "delay_s"):
        v = getattr(args, name)
        if v is None and name == "kd":
            continue
        if not (math.isfinite(v) and v >= 0):  # NaN gains abort Drake
            return f"--{name.replace('_', '-')}: must be >= 0, got {v}"
    for name in ("pause", "wrong_joint_count", "nan"):
        for start, duration in getattr(args, name):
            if not (math.isfinite(start) and math.isfinite(duration) and duration > 0):
                return (
                    f"--{name.replace('_', '-')}: expected START_S DURATION_S with "
                    f"DURATION_S > 0, got {start:g} {duration:g}"
                )
    if args.duration is not None and not args.duration > 0:
        return f"--duration: must be > 0, got {args.duration}"
    if args.wrong_joint_count_value is not None and args.wrong_joint_count_value < 0:
        return "--wrong-joint-count-value: must be >= 0"
    return lcm_url_problem(args.lcm_url, "--lcm-url") or check_priority(
        args.rt_priority, "--rt-priority"
    )


def unlimited_joint(plant) -> str | None:
    """What the driver's clamp lacks: the first joint without finite position or
    velocity limits, in words, or None if every joint has both."""
    from pydrake.multibody.tree import JointIndex

    names = [""] * plant.num_positions()
    for i in range(plant.num_joints()):
        joint = plant.get_joint(JointIndex(i))
        for k in range(joint.num_positions()):
            names[joint.position_start() + k] = joint.name()
    for what, lo, hi in (
        ("position", plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()),
        ("velocity", plant.GetVelocityLowerLimits(), plant.GetVelocityUpperLimits()),
    ):
        bad = np.flatnonzero(~(np.isfinite(lo) & np.isfinite(hi)))
        if bad.size:
            return f"joint {names[bad[0]]!r} has no finite {what} limit"
    return None


def _default_q0_deg(num_joints: int):
    from stap_drake.scenario import Scenario

    q0 = Scenario().q0_deg
    return q0 if len(q0) == num_joints else [0.0] * num_joints


def run(args) -> int:
    """Runs the driver; returns the process exit code."""
    problem = _check_args(args)
    if problem:
        print(f"arm-driver: error: {problem}", file=sys.stderr)
        return 2
    faults = Faults(
        drop=args.drop,
        duplicate=args.duplicate,
        reorder=args.reorder,
        delay_s=args.delay_s,
        pause=[tuple(w) for w in args.pause],
        wrong_joint_count=[tuple(w) for w in args.wrong_joint_count],
        wrong_joint_count_value=args.wrong_joint_count_value,
        nan=[tuple(w) for w in args.nan],
    )
    try:
        lcm = DrakeLcm(args.lcm_url)
    except Exception as e:  # noqa: BLE001 -- report a bad URL in one line
        print(f"arm-driver: error: --lcm-url {args.lcm_url!r}: {e}", file=sys.stderr)
        return 2
    try:
        from stap_drake.models import servo_gains
        from stap_drake.scenario.preflight import check_start_deg

        plant = make_controller_plant(args.model)
        unlimited = None if args.allow_unlimited_joints else unlimited_joint(plant)
        if unlimited:
            raise ValueError(
                f"--model {args.model!r}: {unlimited}; the driver clamps commands to the "
                "joint limits (--allow-unlimited-joints runs it without them)"
            )
        s = plant.num_positions()
        q0_deg = args.q0_deg if args.q0_deg is not None else _default_q0_deg(s)
        if len(q0_deg) == s:  # a wrong count is the driver's own error below
            check_start_deg(q0_deg, plant, args.model, where="--q0-deg")
        kp, kd = servo_gains(args.model)
        kp = kp if args.kp is None else args.kp
        kd = kd if args.kd is None else args.kd
        driver = ArmDriver(
            lcm,
            command_channel=args.command_channel,
            status_channel=args.status_channel,
            model=args.model,
            q0=np.radians(q0_deg),
            time_step_s=args.time_step,
            kp=kp,
            kd=kd,
            max_jump_rad=args.max_jump_rad,
            command_timeout_s=args.command_timeout_s,
            faults=faults,
            seed=args.seed,
        )
    except (ValueError, RuntimeError) as e:
        print(f"arm-driver: error: {e}", file=sys.stderr)
        return 2

    stop = []
    previous = {}

    def on_signal(signum, _frame):
        stop.append(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            previous[sig] = signal.signal(sig, on_signal)
        except ValueError:  # not the main thread: rely on --duration
            pass
    print(
        f"arm-driver: {driver.num_joints} joints, status on {args.status_channel!r} at "
        f"{args.rate_hz:g} Hz, commands on {args.command_channel!r}, {args.lcm_url}",
        file=sys.stderr,
    )
    try:
        with realtime_scheduling(args.rt_priority, who="arm-driver"):
            driver.run(
                rate_hz=args.rate_hz, duration_s=args.duration, should_stop=lambda: bool(stop)
            )
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    summary = driver.summary()
    summary["stopped_by"] = signal.Signals(stop[0]).name if stop else "duration"
    print(json.dumps(summary), flush=True)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="stap-drake arm-driver",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_arguments(parser)
    return run(parser.parse_args(argv))
