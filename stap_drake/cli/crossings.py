"""``stap-drake crossings``: a seeded campaign of obstacle crossings."""

import dataclasses
import sys
from pathlib import Path

import numpy as np

from stap_drake.cli.options import (
    CACHED_OUT_HELP,
    add_executor_args,
    add_out_arg,
    check_executor_args,
    with_executor,
)
from stap_drake.cli.output import prepare_out
from stap_drake.errors import ScenarioError
from stap_drake.experiments.crossings.campaign import campaign, merge_campaigns
from stap_drake.experiments.crossings.families import CrossingFamily, family_scenarios
from stap_drake.experiments.study.params import parse_laws


def _print_table(table: str, out) -> int:
    """The table on stdout, the files written on stderr; the exit code."""
    print(table, end="")
    print(f"wrote {Path(out) / 'crossings.md'}, crossings.json, crossings.png", file=sys.stderr)
    return 0


def cmd_crossings(args) -> int:
    """``stap-drake crossings``: a seeded crossing campaign.

    Every option is checked before the first run (bad input exits 2 naming it).
    """
    if args.n < 1:
        raise ScenarioError(f"--n: must be >= 1, got {args.n}")
    lo, hi = args.speed
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 < lo <= hi):
        raise ScenarioError(f"--speed: expected 0 < MIN <= MAX (m/s), got {lo:g} {hi:g}")
    if args.obstacles not in (1, 2):
        raise ScenarioError(f"--obstacles: must be 1 or 2, got {args.obstacles}")
    laws = parse_laws(args.laws)
    check_executor_args(args)
    family = CrossingFamily(
        n=args.n,
        seed=args.seed,
        speed_range=(float(lo), float(hi)),
        obstacles=args.obstacles,
        moving_target=args.moving_target,
        model=args.model,
        ee_frame=args.ee_frame,
        override=args.override,
    )
    # A bad --model, --ee-frame or --override fails here, once, before --out is made.
    family_scenarios(dataclasses.replace(family, n=1))
    prepare_out(args.out)
    _, table = with_executor(
        args, lambda ex: campaign(family, laws, args.out, executor=ex, oracle=args.oracle == "on")
    )
    return _print_table(table, args.out)


def cmd_crossings_merge(args) -> int:
    """``stap-drake crossings-merge``: one table from campaigns of one family."""
    prepare_out(args.out)
    _, table = merge_campaigns(args.dirs, args.out)
    return _print_table(table, args.out)


def add_subcommand(subparsers) -> None:
    """Adds ``crossings`` and ``crossings-merge`` to the ``stap-drake`` command line."""
    m = subparsers.add_parser(
        "crossings-merge",
        help="one table, json and plot from crossing campaigns of the same family "
        "with different laws",
    )
    m.add_argument("dirs", nargs="+", metavar="DIR", help="the campaigns' --out folders")
    add_out_arg(m)
    m.set_defaults(func=cmd_crossings_merge)
    c = subparsers.add_parser("crossings", help="a seeded campaign of obstacle crossings")
    c.add_argument("--n", type=int, default=20, help="crossings in the family")
    c.add_argument("--seed", type=int, default=0, help="seed of the family")
    c.add_argument(
        "--speed",
        type=float,
        nargs=2,
        default=[0.03, 0.10],
        metavar=("MIN", "MAX"),
        help="obstacle speeds, m/s",
    )
    c.add_argument("--obstacles", type=int, default=1, help="obstacles per crossing (1 or 2)")
    c.add_argument("--moving-target", action="store_true", help="the target moves on a circle")
    c.add_argument(
        "--model",
        default="planar7",
        help="arm model: a shipped name (planar7, iiwa14), a URDF/SDF path or a package:// URL",
    )
    c.add_argument(
        "--ee-frame",
        default=None,
        help="the model's end-effector frame (default: ee); the lines cross its own links",
    )
    c.add_argument("--laws", default="sta_tanh", help="comma-separated laws (e.g. drake_diks)")
    c.add_argument(
        "--override",
        default=None,
        help="YAML overrides for every crossing, after the campaign's damper form, e.g. "
        "'{planner: {avoidance_form: robust}}'",
    )
    c.add_argument(
        "--oracle",
        choices=("on", "off"),
        default="on",
        help="judge every collision with the avoidability oracle (rows' 'avoidable'; "
        "a few seconds to a minute per collision)",
    )
    add_out_arg(c, CACHED_OUT_HELP)
    add_executor_args(c)
    c.set_defaults(func=cmd_crossings)
