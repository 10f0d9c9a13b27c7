"""Real-time scheduling of the 1 kHz loops (issue 9): granted, refused, restored.

What the priority buys (deadlines kept with the machine loaded) is measured in
``benchmarks/run.py``, never asserted in a timed test.
"""

import io
import os
import subprocess
import sys

import pytest

from stap_drake.hardware.config import check_priority
from stap_drake.hardware.realtime import fifo_allowed, realtime_scheduling


def test_priority_zero_changes_nothing():
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    log = io.StringIO()
    with realtime_scheduling(0, who="t", log=log) as granted:
        assert not granted
        assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
    assert log.getvalue() == ""


def test_out_of_range_priority_is_refused_in_one_line():
    assert check_priority(0, "x") is None and check_priority(50, "x") is None
    for bad in (-1, 100, 2.5, True):
        problem = check_priority(bad, "hardware.realtime_priority")
        assert problem.startswith("hardware.realtime_priority: ") and "\n" not in problem
    with pytest.raises(ValueError, match="realtime priority"):
        with realtime_scheduling(100, who="t"):
            pass


def test_fifo_inside_and_the_previous_policy_after():
    before = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    log = io.StringIO()
    with realtime_scheduling(20, who="loop", log=log) as granted:
        inside = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    after = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
    assert after == before
    if fifo_allowed():
        assert granted and inside == (os.SCHED_FIFO, 20)
        assert log.getvalue().startswith("loop: loop under SCHED_FIFO priority 20")
    else:  # an unprivileged machine: the loop runs, and says why it is not real time
        assert not granted and inside == before
        assert "not granted" in log.getvalue() and log.getvalue().count("\n") == 1


def test_arm_driver_runs_its_loop_under_the_priority():
    """The CLI option reaches the loop (a 0.2 s run on an in-process bus)."""
    proc = subprocess.run(
        [sys.executable, "-m", "stap_drake.hardware.arm_driver", "--lcm-url", "memq://"]
        + ["--duration", "0.2", "--rt-priority", "10"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    expected = "SCHED_FIFO priority 10" if fifo_allowed() else "not granted"
    assert f"arm-driver: loop under {expected}" in proc.stderr or expected in proc.stderr
