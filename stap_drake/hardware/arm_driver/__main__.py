"""``python -m stap_drake.hardware.arm_driver``: the same as ``stap-drake arm-driver``."""

import sys

from stap_drake.hardware.arm_driver.process import main

sys.exit(main())
