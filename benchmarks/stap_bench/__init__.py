"""The benchmarks behind ``benchmarks/run.py``, one module per thing measured.

``timing`` holds the timer and its statistics; ``cases`` the planner and Drake DIK
steps on fixed inputs (generated chains, obstacles beside the arm); ``steps`` the
per-step rows, the rounds interleaved with Drake's DIK, the breakdown and the
scaling; ``closed_loop`` the simulated scenarios against the arm alone and their
profiles; ``loop_budget`` where one period's CPU goes; ``lcm`` the real-time LCM
runs and the host's steal beside them; ``compile`` the kernel's compile and start
times; ``report`` the machine, the finite check, the markdown and the plot.
``benchmarks/run.py`` runs them in order and writes the results.
"""

from __future__ import annotations

import os
from pathlib import Path

# As stap_drake/__init__.py does for the CLI: one BLAS thread, set before numpy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

#: The repository (benchmarks/stap_bench/ is two folders below it).
REPO = Path(__file__).resolve().parent.parent.parent
FIG8 = REPO / "diagrams" / "fig8.yaml"
FIG11 = REPO / "diagrams" / "fig11.yaml"
