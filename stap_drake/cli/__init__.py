"""``stap-drake`` command line: simulate, compare, sweep, crossings, arm-driver, and the
vision processes (world-camera, perceive, deploy-vision)."""

import argparse
import sys

from stap_drake.cli.options import EXIT_BAD_INPUT, EXIT_HARDWARE, EXIT_SIMULATION
from stap_drake.errors import ScenarioError, SimulationError
from stap_drake.hardware.lcm.status import HardwareError


def build_parser() -> argparse.ArgumentParser:
    """The ``stap-drake`` parser: one subcommand per module of this package."""
    from stap_drake.cli import simulate

    parser = argparse.ArgumentParser(prog="stap-drake", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    simulate.add_subcommand(sub)
    try:
        from stap_drake.cli import arm_driver

        arm_driver.add_subcommand(sub)
    except ImportError:
        pass
    try:
        from stap_drake.cli import compare, sweep

        compare.add_subcommand(sub)
        sweep.add_subcommand(sub)
    except ImportError:
        pass
    from stap_drake.cli import crossings, vision

    crossings.add_subcommand(sub)
    vision.add_subcommand(sub)
    return parser


def main(argv=None) -> int:
    """Runs one command; bad input is one line on stderr and exit status 2."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ScenarioError as e:
        print(f"stap-drake: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except HardwareError as e:
        print(f"stap-drake: hardware error: {e}", file=sys.stderr)
        return EXIT_HARDWARE
    except SimulationError as e:
        print(f"stap-drake: simulation error: {e}", file=sys.stderr)
        return EXIT_SIMULATION
    except KeyboardInterrupt:
        print("stap-drake: interrupted", file=sys.stderr)
        return 130
