"""``stap-drake arm-driver``: a second process that plays the robot on an LCM bus.

- :mod:`~stap_drake.hardware.arm_driver.arm`: the simulated arm and what it
  does on the bus (:class:`~stap_drake.hardware.arm_driver.arm.ArmDriver`,
  with the status faults it can inject);
- :mod:`~stap_drake.hardware.arm_driver.process`: the command (its options,
  its checks, the real-time loop and the signals that stop it).
"""
