"""Timing: wall times of a call (``time.perf_counter_ns``, microseconds) and their
median, p99 and max, after a warm-up; the clock every per-call row uses."""

from __future__ import annotations

import time

import numpy as np


def _timed_samples(fn, n: int, before=None) -> np.ndarray:
    """``n`` wall times of ``fn()`` (us; ``before(i)`` untimed)."""
    samples = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        if before is not None:
            before(i)
        t0 = clock()
        fn()
        samples[i] = clock() - t0
    return samples / 1e3


def _stats(us: np.ndarray) -> dict:
    return {
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(np.max(us)),
        "n": int(us.size),
    }


def time_calls(fn, n: int, warmup: int, before=None) -> dict:
    """Median, p99 and max of ``fn()`` in microseconds (``before()`` is not timed)."""
    _timed_samples(fn, warmup, before)
    return _stats(_timed_samples(fn, n, before))
