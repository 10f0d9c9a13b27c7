"""``stap-drake sweep``: one parameter at a time, the others at the scenario's values."""

import sys
from pathlib import Path

from stap_drake.cli.options import (
    CACHED_OUT_HELP,
    add_executor_args,
    add_out_arg,
    add_scenario_args,
    check_executor_args,
    load,
    title,
    with_executor,
)
from stap_drake.cli.output import prepare_out
from stap_drake.errors import ScenarioError
from stap_drake.experiments.study.params import parse_param
from stap_drake.experiments.study.sweep import sweep


def cmd_sweep(args) -> int:
    """``stap-drake sweep``: one parameter at a time, the others at the scenario's values."""
    base = load(args)
    sweeps = [parse_param(base, spec) for spec in args.param]
    if len({p for p, _ in sweeps}) != len(sweeps):
        raise ScenarioError("--param: a parameter is swept twice")
    check_executor_args(args)
    prepare_out(args.out)
    _, text = with_executor(
        args, lambda ex: sweep(base, sweeps, args.out, executor=ex, title=title(args))
    )
    print(text, end="")
    print(f"wrote {Path(args.out) / 'sweep.md'}, sweep.json, sweep.png", file=sys.stderr)
    return 0


def add_subcommand(subparsers) -> None:
    """Adds ``sweep`` to the ``stap-drake`` command line."""
    s = subparsers.add_parser("sweep", help="sweep parameters one at a time (paper Fig. 5)")
    add_scenario_args(s)
    add_out_arg(s, CACHED_OUT_HELP)
    add_executor_args(s)
    s.add_argument(
        "--param",
        action="append",
        required=True,
        metavar="NAME=V1,V2,...",
        help="parameter and values, e.g. k_a=1,5,10,20 (repeatable)",
    )
    s.set_defaults(func=cmd_sweep)
