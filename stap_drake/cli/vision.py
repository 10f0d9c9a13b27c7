"""``stap-drake world-camera``, ``perceive`` and ``deploy-vision``: the vision system as processes.

- ``world-camera SCENARIO``: renders the scenario's camera (its ``perception:
  !Camera``) of the scripted world and of the arm the driver reports, and
  publishes the images (:mod:`stap_drake.perception.lcm.world`).
- ``perceive SCENARIO``: the vision computer: images in, estimates out
  (:mod:`stap_drake.perception.lcm.perceive`).
- ``deploy-vision SCENARIO --out DIR``: starts ``arm-driver``, ``world-camera``
  and ``perceive`` on one bus, then runs the planner (``simulate`` with
  ``hardware: !LcmHardware`` and ``perception: !Lcm``) in real time, and stops
  them when it ends. For a real arm and camera, start only ``perceive`` and
  ``simulate`` (docs/PERCEPTION.md).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from stap_drake.cli.options import add_out_arg, add_scenario_args, load
from stap_drake.errors import ScenarioError
from stap_drake.hardware.config import check_priority
from stap_drake.perception.config import ESTIMATE_CHANNEL, IMAGE_CHANNEL, IMAGE_LCM_URL, Camera

DEFAULT_URL = "udpm://239.255.76.67:7667?ttl=0"


def _camera(scenario, command: str) -> Camera:
    if not isinstance(scenario.perception, Camera):
        raise ScenarioError(
            f"{command}: the scenario's perception must be !Camera (its camera, detector and "
            f"filter), got !{type(scenario.perception).__name__}"
        )
    return scenario.perception


def _check_url(url: str, where: str = "--lcm-url") -> None:
    from stap_drake.hardware.config import lcm_url_problem

    problem = lcm_url_problem(url, where)
    if problem:
        raise ScenarioError(problem)


def _stopper():
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda signum, _frame: stop.append(signum))
    return lambda: bool(stop)


def _log(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def _run_camera_process(args, command: str, run, **channels) -> int:
    """Runs ``run`` (a camera-side process) on the scenario's camera and prints its summary.

    Args:
        args: the parsed command line (scenario, buses, ``--image-channel``, ``--duration``).
        command: the command's name, for the error lines.
        run: ``run_world_camera`` or ``run_perceive``.
        **channels: its other channel arguments.
    """
    scenario = load(args)
    cam = _camera(scenario, command)
    _check_url(args.lcm_url)
    _check_url(args.image_lcm_url, "--image-lcm-url")
    summary = run(
        scenario,
        cam,
        lcm_url=args.lcm_url,
        image_lcm_url=args.image_lcm_url,
        image_channel=args.image_channel,
        **channels,
        duration_s=args.duration,
        should_stop=_stopper(),
        log=_log,
    )
    print(json.dumps(summary), flush=True)
    return 0


def cmd_world_camera(args) -> int:
    from stap_drake.perception.lcm.world import run_world_camera

    return _run_camera_process(
        args,
        "world-camera",
        run_world_camera,
        status_channel=args.status_channel,
        command_channel=args.command_channel,
    )


def cmd_perceive(args) -> int:
    from stap_drake.perception.lcm.perceive import run_perceive

    return _run_camera_process(
        args, "perceive", run_perceive, estimate_channel=args.estimate_channel
    )


def deploy_commands(args, scenario) -> dict:
    """The command lines of the four processes of a simulated deployment.

    The three beside the planner run until it ends (then SIGINT): a loaded
    machine may run the planner much slower than real time.
    """
    py = [sys.executable, "-m", "stap_drake.cli"]
    common = ["--lcm-url", args.lcm_url]
    cam_bus = ["--image-lcm-url", args.image_lcm_url]
    scen = [args.scenario] + (["--scenario-name", args.scenario_name] if args.scenario_name else [])
    text = ["--scenario-text", args.scenario_text] if args.scenario_text else []
    q0 = [f"{v:g}" for v in scenario.q0_deg]
    url = args.lcm_url
    rt = args.rt_priority
    planner_text = (
        f"{{hardware: !LcmHardware {{lcm_url: '{url}', realtime_priority: {rt}}},"
        f" perception: !Lcm {{lcm_url: '{url}'}}}}"
    )
    simulate = py + ["simulate", *scen, "--out", args.out, "--realtime", "1.0"]
    if args.scenario_text:
        # Two overrides in a row: the scenario's own, then the bus.
        simulate += ["--scenario-text", _merge_text(args.scenario_text, planner_text)]
    else:
        simulate += ["--scenario-text", planner_text]
    return {
        "arm-driver": py
        + ["arm-driver", *common, "--model", scenario.model, "--q0-deg", *q0]
        + ["--time-step", f"{args.arm_time_step:g}"]
        + (["--rt-priority", str(rt)] if rt else []),
        "world-camera": py + ["world-camera", *scen, *text, *common, *cam_bus],
        "perceive": py + ["perceive", *scen, *text, *common, *cam_bus],
        "simulate": simulate,
    }


def _merge_text(a: str, b: str) -> str:
    """Two YAML flow maps as one (``b``'s keys last)."""
    a, b = a.strip(), b.strip()
    if not (a.startswith("{") and a.endswith("}")):
        raise ScenarioError("--scenario-text: deploy-vision needs a YAML flow map {...}")
    if "perception" in a or "hardware" in a:
        raise ScenarioError(
            "--scenario-text: deploy-vision sets the planner's perception and hardware itself; "
            "put the camera in the scenario file"
        )
    inner = a[1:-1].strip()
    return "{" + (inner + ", " if inner else "") + b[1:-1] + "}"


def cmd_deploy_vision(args) -> int:
    if not (0 < args.arm_time_step <= 0.01):
        raise ScenarioError(f"--arm-time-step: must be in (0, 0.01] s, got {args.arm_time_step}")
    if not 0 <= args.vision_nice <= 19:
        raise ScenarioError(f"--vision-nice: must be in 0..19, got {args.vision_nice}")
    problem = check_priority(args.rt_priority, "--rt-priority")
    if problem:
        raise ScenarioError(problem)
    scenario = load(args)
    _camera(scenario, "deploy-vision")
    _check_url(args.lcm_url)
    _check_url(args.image_lcm_url, "--image-lcm-url")
    cmds = deploy_commands(args, scenario)
    procs = {}
    try:
        for name in ("arm-driver", "world-camera", "perceive"):
            # The vision processes below the control loops, as on a vision computer.
            lower = (lambda: os.nice(args.vision_nice)) if name != "arm-driver" else None
            procs[name] = subprocess.Popen(
                cmds[name], stdout=subprocess.PIPE, text=True, preexec_fn=lower
            )
            _log(f"deploy-vision: started {name} (pid {procs[name].pid})")
        time.sleep(1.0)
        _log("deploy-vision: planner: " + " ".join(cmds["simulate"][2:]))
        return subprocess.call(cmds["simulate"])
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        summaries = {}
        for name, p in procs.items():
            try:
                out, _ = p.communicate(timeout=30)
                lines = (out or "").strip().splitlines()
                summaries[name] = json.loads(lines[-1]) if lines else None
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()
            except json.JSONDecodeError:
                summaries[name] = None
        out_dir = Path(args.out)
        if out_dir.is_dir():  # the processes' own summaries beside the planner's
            (out_dir / "processes.json").write_text(json.dumps(summaries, indent=2) + "\n")


def _bus_args(p, *, images: bool, estimates: bool, arm: bool) -> None:
    p.add_argument("--lcm-url", default=DEFAULT_URL, help="LCM URL (default %(default)s)")
    if images:
        p.add_argument(
            "--image-lcm-url",
            default=IMAGE_LCM_URL,
            help="the camera's bus, apart from the arm's (default %(default)s)",
        )
        p.add_argument("--image-channel", default=IMAGE_CHANNEL)
    if estimates:
        p.add_argument("--estimate-channel", default=ESTIMATE_CHANNEL)
    if arm:
        p.add_argument("--status-channel", default="IIWA_STATUS")
        p.add_argument("--command-channel", default="IIWA_COMMAND")


def add_subcommand(subparsers) -> None:
    """Adds ``world-camera``, ``perceive`` and ``deploy-vision``."""
    w = subparsers.add_parser("world-camera", help="render the simulated camera onto an LCM bus")
    add_scenario_args(w)
    _bus_args(w, images=True, estimates=False, arm=True)
    w.add_argument("--duration", type=float, default=None, help="stop after SECONDS")
    w.set_defaults(func=cmd_world_camera)
    p = subparsers.add_parser("perceive", help="camera images in, estimates out, on LCM")
    add_scenario_args(p)
    _bus_args(p, images=True, estimates=True, arm=False)
    p.add_argument("--duration", type=float, default=None, help="stop after SECONDS")
    p.set_defaults(func=cmd_perceive)
    d = subparsers.add_parser(
        "deploy-vision", help="arm-driver + world-camera + perceive + the planner, on one bus"
    )
    add_scenario_args(d)
    add_out_arg(d)
    _bus_args(d, images=True, estimates=False, arm=False)
    d.add_argument(
        "--arm-time-step",
        type=float,
        default=0.001,
        help="the arm driver's plant step (s); 0.004 on a loaded machine (docs/PERCEPTION.md)",
    )
    d.add_argument(
        "--vision-nice",
        type=int,
        default=5,
        help="niceness added to world-camera and perceive (default %(default)s)",
    )
    d.add_argument(
        "--rt-priority",
        type=int,
        default=50,
        help="SCHED_FIFO priority of the arm driver's and the planner's 1 kHz loops "
        "(default %(default)s; 0: normal scheduling; without CAP_SYS_NICE the loops say so "
        "in one line and run at normal priority; docs/HARDWARE.md)",
    )
    d.set_defaults(func=cmd_deploy_vision)
