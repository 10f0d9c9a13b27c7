"""Real-time scheduling for the 1 kHz loops (the planner process and ``arm-driver``).

A control loop on a general-purpose Linux shares its cores with everything
else the machine runs. Under the default scheduler (``SCHED_OTHER``) another
process that wants the core gets its fair share of it, and a 1 ms period
misses its deadline whenever that share lands in the middle of the period. The
usual cure on a robot PC (ros2_control's controller manager, Franka's libfranka,
the KUKA FRI examples) is to run the loop thread under ``SCHED_FIFO`` at a
priority above the ordinary processes, with its memory locked so that a page
fault never stalls it. Both loops here sleep between periods (Drake's
``Simulator`` paces with ``sleep_until``; ``arm-driver`` blocks in
``HandleSubscriptions``), so a real-time priority takes the core only for the
period's work (about 0.4 ms of 1 ms in the planner process, ``benchmarks/``).
Linux's real-time throttling still leaves the other processes 5 % of each
second.

Setting a real-time policy needs ``CAP_SYS_NICE`` (root, or an
``rtprio`` limit in ``/etc/security/limits.conf``). Where it is not granted
the loop runs at its normal priority and :func:`realtime_scheduling` says so
in one line: a run without it is still correct, only less punctual.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import gc
import os
import sys

from stap_drake.hardware.config import check_priority

#: ``mlockall`` flags (``<sys/mman.h>``): the pages mapped now and those mapped later.
_MCL_CURRENT, _MCL_FUTURE = 1, 2


def freeze_heap() -> None:
    """Moves every object alive now out of the garbage collector's generations.

    Called once before a loop starts: everything built so far (pydrake's and
    numba's objects, the diagram) lives as long as the run, and a periodic
    full collection that scans it all stalls the loop for tens of ms, each a
    burst of missed deadlines. Frozen, a collection scans only what the loop
    itself allocates.
    """
    gc.collect()
    gc.freeze()


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def fifo_allowed() -> bool:
    """Whether this thread may take ``SCHED_FIFO`` (tried at priority 1, then restored)."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except PermissionError:
        return False
    os.sched_setscheduler(0, policy, param)
    return True


@contextlib.contextmanager
def realtime_scheduling(priority: int, *, who: str, log=sys.stderr):
    """Runs the body with the calling thread under ``SCHED_FIFO`` at ``priority``.

    Memory is locked (``mlockall``) for the same span. On exit the previous
    policy and priority come back and memory is unlocked, so a test or a
    benchmark that runs a loop in its own process is left as it was.

    Args:
        priority: 0 does nothing; otherwise a ``SCHED_FIFO`` priority
            (:func:`check_priority` gives the range).
        who: the name the one-line notices start with (``simulate``,
            ``arm-driver``).
        log: where the notices go.

    Yields:
        True when the real-time policy was granted, False otherwise.

    Raises:
        ValueError: ``priority`` is out of range.
    """
    problem = check_priority(priority, "realtime priority")
    if problem:
        raise ValueError(problem)
    if priority == 0:
        yield False
        return
    previous = (os.sched_getscheduler(0), os.sched_getparam(0))
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError as e:
        print(
            f"{who}: SCHED_FIFO priority {priority} not granted ({e.strerror}; needs "
            "CAP_SYS_NICE or an rtprio limit): running at normal priority",
            file=log,
        )
        yield False
        return
    libc = _libc()
    locked = libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0
    if not locked:
        err = ctypes.get_errno()
        print(f"{who}: memory not locked ({os.strerror(err)}): page faults may stall", file=log)
    print(
        f"{who}: loop under SCHED_FIFO priority {priority}" + (", memory locked" if locked else ""),
        file=log,
    )
    try:
        yield True
    finally:
        if locked:
            libc.munlockall()
        os.sched_setscheduler(0, previous[0], previous[1])
