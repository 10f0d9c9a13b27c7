"""The real-arm side of the hardware seam: an adapter over an LCM bus.

The adapter speaks Drake's conventional arm messages (``lcmt_iiwa_command`` on
``LcmHardware.command_channel``, ``lcmt_iiwa_status`` on
``LcmHardware.status_channel``; both carry any joint count) and exports the
same ports as the simulated backend (``stap_drake.hardware``)::

    arm.position ──> CommandGuard ──> IiwaCommandSender ──> CommandGate ──> LcmPublisherSystem
    arm.velocity ──┘     ^  ^
                         │  └──────────────────── status_valid ─────────┐
    LcmSubscriberSystem ──> StatusGate ──> IiwaStatusReceiver ──> arm.position_measured, ...
                                └──> arm.status_valid, arm.status_age_s

Drake's ``IiwaStatusReceiver`` outputs zeros before the first message, holds
the last message forever and aborts the process on a message whose joint
count differs. :class:`StatusGate` stands in front of it: only messages with
the right joint count, finite values and an advancing time stamp get through,
and it runs the watchdog (``arm.status_valid`` drops to 0 when no valid
message arrived for ``status_timeout_s``). :class:`CommandGuard` is the last
guard before the bus: commands are finite, inside the URDF limits and within
``max_command_jump_rad`` of the measured position, and nothing but an empty
``lcmt_iiwa_command`` (``num_joints = 0``, "no command") is published before
the first valid status. ``lcmt_iiwa_command`` has no velocity field, so
``arm.velocity`` is checked but not sent; a driver derives its velocity
feed-forward from successive positions (as ``stap-drake arm-driver`` does).

The modules:

- :mod:`~stap_drake.hardware.lcm.status`: decoding and checking a status
  message, :func:`~stap_drake.hardware.lcm.status.wait_for_first_status` and
  the :class:`~stap_drake.hardware.lcm.status.StatusGate`;
- :mod:`~stap_drake.hardware.lcm.command`: the ``CommandGuard`` and the
  ``CommandGate``;
- :mod:`~stap_drake.hardware.lcm.factory`: the adapter's diagram
  (``make_lcm_hardware_interface``) and a run's hooks: ``make_lcm_run_hooks``
  waits for the first valid status and seeds the gate with it
  (``seed_first_status``), so the planner starts from the real position; run
  it paced in real time, since the watchdog counts in the diagram's clock.
  ``summarize_status_age`` and ``hardware_counters`` measure a run;
- :mod:`~stap_drake.hardware.lcm.deadline`: the ``DeadlineMonitor`` of a paced
  run.

See docs/HARDWARE.md.
"""
