"""The options the commands share: the scenario, the output folder, the executor.

Every command's bad input raises :class:`~stap_drake.errors.ScenarioError`
naming the option; :func:`stap_drake.cli.main` prints that one line and exits
with :data:`EXIT_BAD_INPUT`.
"""

import argparse
import concurrent.futures as cf

from stap_drake.errors import ScenarioError
from stap_drake.scenario import Scenario, load_scenario

EXIT_BAD_INPUT = 2
EXIT_HARDWARE = 3
#: The simulated plant failed during the run (``stap_drake.simulate.SimulationError``).
EXIT_SIMULATION = 4
#: ``--out`` of the commands that cache their runs.
CACHED_OUT_HELP = "output folder (runs are cached in OUT/runs/)"


def add_scenario_args(p: argparse.ArgumentParser) -> None:
    """The scenario file, its named entry and YAML overrides."""
    p.add_argument("scenario", help="scenario YAML file")
    p.add_argument("--scenario-name", default=None, help="named entry of the file")
    p.add_argument("--scenario-text", default=None, help="YAML overrides, e.g. '{duration_s: 5}'")


def add_out_arg(p: argparse.ArgumentParser, help: str = "output folder") -> None:
    """``--out`` (required); see :func:`stap_drake.cli.output.prepare_out`."""
    p.add_argument("--out", required=True, help=help)


def add_executor_args(p: argparse.ArgumentParser) -> None:
    """``--jobs`` and ``--dask-scheduler``: where the runs of a study or campaign go."""
    p.add_argument("--jobs", type=int, default=None, help="local worker processes (default: cores)")
    p.add_argument(
        "--dask-scheduler", default=None, metavar="ADDRESS", help="run on this Dask cluster"
    )


def load(args) -> Scenario:
    """The scenario named by :func:`add_scenario_args`' options."""
    return load_scenario(
        args.scenario, scenario_name=args.scenario_name, scenario_text=args.scenario_text
    )


def title(args) -> str:
    """The title of a study's tables and figures: the file and its overrides."""
    return f"{args.scenario}" + (f" with {args.scenario_text}" if args.scenario_text else "")


def check_executor_args(args) -> None:
    """The executor options argparse cannot check; raises ScenarioError naming the option."""
    if args.jobs is not None and args.jobs < 1:
        raise ScenarioError(f"--jobs: must be >= 1, got {args.jobs}")


def make_executor(args):
    """The executor named on the command line (None: run_study's process pool).

    Returns:
        ``(executor, Dask client or None)``.
    """
    check_executor_args(args)
    if args.dask_scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise ScenarioError(
                "--dask-scheduler: dask.distributed is not installed (pip install stap_drake[dask])"
            ) from None
        try:
            client = Client(args.dask_scheduler, timeout=10)
        except Exception as e:
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise ScenarioError(
                f"--dask-scheduler: cannot connect to {args.dask_scheduler}: {first}"
            ) from None
        return client.get_executor(), client
    if args.jobs is not None:
        import multiprocessing as mp

        return cf.ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn")), None
    return None, None


def with_executor(args, fn):
    """``fn(executor)`` on the command line's executor, closed afterwards."""
    executor, client = make_executor(args)
    try:
        return fn(executor)
    finally:
        if client is not None:
            client.close()
        elif executor is not None:
            executor.shutdown()
