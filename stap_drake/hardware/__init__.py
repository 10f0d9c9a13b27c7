"""The hardware seam: one factory, simulated arm or real arm, same ports.

- :mod:`stap_drake.hardware.config`: the two backends' configurations
  (``SimHardware``, ``LcmHardware``) and their one check;
- :mod:`stap_drake.hardware.sim`: the factory (:func:`make_hardware_interface`),
  the controller plant, and the simulated backend (a discrete MultibodyPlant
  with PD joint drivers);
- :mod:`stap_drake.hardware.lcm`: the LCM backend, an adapter onto a
  real arm's ``lcmt_iiwa_*`` bus (status gate, command guard, deadline
  monitor);
- :mod:`stap_drake.hardware.arm_driver`: ``stap-drake arm-driver``, a second
  process that plays the arm on LCM (with fault injection);
- :mod:`stap_drake.hardware.lcm_run`: the CLI's glue for LCM runs;
- :mod:`stap_drake.hardware.realtime`: real-time scheduling of the loops.
"""

# The factory's names (from :mod:`~stap_drake.hardware.sim`), resolved on first use, so
# that importing ``stap_drake.hardware.config`` (which runs this file first) builds no system.
__all__ = [
    "PORT_NAMES_IN",
    "PORT_NAMES_OUT",
    "SimHardwareInterface",
    "make_controller_plant",
    "make_hardware_interface",
]


def __getattr__(name: str):
    # Resolved on first use, so that importing hardware.config runs no system.
    if name in __all__:
        from stap_drake.hardware import sim

        return getattr(sim, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
