"""``python -m stap_drake.cli``: the same as ``stap-drake``."""

import sys

from stap_drake.cli import main

sys.exit(main())
