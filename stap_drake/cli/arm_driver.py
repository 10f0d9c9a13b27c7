"""``stap-drake arm-driver``: play the robot on an LCM bus (``stap_drake.hardware.arm_driver``)."""

from stap_drake.hardware.arm_driver import process as arm_driver


def add_subcommand(subparsers) -> None:
    """Adds ``arm-driver`` to the ``stap-drake`` command line (its options are the driver's)."""
    d = subparsers.add_parser("arm-driver", help="play the robot on an LCM bus")
    arm_driver.add_arguments(d)
    d.set_defaults(func=arm_driver.run)
