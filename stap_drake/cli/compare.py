"""``stap-drake compare``: every law on the same scenario."""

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
from stap_drake.experiments.study.compare import compare
from stap_drake.experiments.study.params import parse_laws


def cmd_compare(args) -> int:
    """``stap-drake compare``: every law on the same scenario."""
    base = load(args)
    laws = parse_laws(args.laws)
    check_executor_args(args)
    prepare_out(args.out)
    _, table = with_executor(
        args, lambda ex: compare(base, laws, args.out, executor=ex, title=title(args))
    )
    print(table, end="")
    print(
        f"wrote {Path(args.out) / 'comparison.md'}, comparison.json, compare.png", file=sys.stderr
    )
    return 0


def add_subcommand(subparsers) -> None:
    """Adds ``compare`` to the ``stap-drake`` command line."""
    c = subparsers.add_parser("compare", help="run several laws on one scenario")
    add_scenario_args(c)
    add_out_arg(c, CACHED_OUT_HELP)
    add_executor_args(c)
    c.add_argument(
        "--laws",
        default="sta_tanh,sta_sign,fixed_proportion,drake_diffik",
        help="comma-separated laws (default: all)",
    )
    c.set_defaults(func=cmd_compare)
