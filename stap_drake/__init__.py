"""stap_drake: the STAP real-time planner on Drake (see README.md)."""

import os

# One BLAS thread. The planner's arrays are 3 to 7 wide and never gain from
# threaded BLAS; OpenBLAS's worker threads instead spin after every small call,
# taking the second core from the arm-driver process in a 1 kHz run. Set before
# numpy is imported (an explicit setting of the user's is kept).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
