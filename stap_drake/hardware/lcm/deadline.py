"""Counts the controller periods of a paced run that started late."""

import time

import numpy as np
from pydrake.systems.framework import LeafSystem


class DeadlineMonitor(LeafSystem):
    """Counts controller periods that started late against the wall clock.

    .. pydrake_system::

        name: deadline_monitor

    Every ``period_s`` of simulated time it compares the wall time elapsed
    since its first tick with the simulated time elapsed (divided by
    ``realtime_rate``). A tick that starts more than one period late means the
    previous period's command went out after its deadline. Only meaningful in
    a run paced with ``Simulator.set_target_realtime_rate``. The lateness of
    every tick goes into a histogram (``LATENESS_BIN_S`` wide bins up to
    ``LATENESS_MAX_S``, then one overflow bin), from which :meth:`summary`
    gives percentiles.

    Args:
        period_s: the controller (planner) period.
        realtime_rate: the target real-time rate of the run.
    """

    #: Width and range of the lateness histogram, s.
    LATENESS_BIN_S = 10e-6
    LATENESS_MAX_S = 0.02
    #: Late episodes (runs of consecutive late ticks) recorded with their times.
    EPISODES = 512

    # [ticks, missed, max_lateness_s, wall0, t0, episodes, open, histogram..., episodes
    # as (wall_start_s, sim_start_s, late_ticks, max_lateness_s)...]
    def __init__(self, period_s: float, *, realtime_rate: float = 1.0):
        super().__init__()
        self.set_name("deadline_monitor")
        if not realtime_rate > 0:
            raise ValueError(f"realtime_rate: must be > 0, got {realtime_rate}")
        self._period = period_s
        self._rate = realtime_rate
        self._bins = int(round(self.LATENESS_MAX_S / self.LATENESS_BIN_S)) + 1
        self._ep0 = 7 + self._bins
        self._stats = self.DeclareDiscreteState(self._ep0 + 4 * self.EPISODES)
        self.DeclarePeriodicDiscreteUpdateEvent(
            period_sec=period_s, offset_sec=0.0, update=self._tick
        )

    def _tick(self, context, discrete_state):
        # In place: the discrete state handed to an update starts as a copy of the
        # Context's, and copying the histogram out and back would cost more than
        # the tick itself.
        x = discrete_state.get_mutable_value(self._stats)
        wall = time.perf_counter()
        if x[0] == 0:
            x[3], x[4] = wall, context.get_time()
        else:
            lateness = (wall - x[3]) - (context.get_time() - x[4]) / self._rate
            x[2] = max(x[2], lateness)
            if lateness > self._period:
                x[1] += 1
                self._record_late(x, wall, context.get_time(), lateness)
            else:
                x[6] = 0.0
            k = min(max(int(lateness / self.LATENESS_BIN_S), 0), self._bins - 1)
            x[7 + k] += 1
        x[0] += 1

    def _record_late(self, x, wall, t, lateness):
        """A late tick opens an episode or extends the open one."""
        n = int(x[5])
        if x[6] == 0.0:
            if n >= self.EPISODES:
                return
            e = self._ep0 + 4 * n
            x[e : e + 4] = (wall, t, 0.0, 0.0)
            x[5], x[6] = n + 1, 1.0
            n += 1
        e = self._ep0 + 4 * (n - 1)
        x[e + 2] += 1
        x[e + 3] = max(x[e + 3], lateness)

    def late_episodes(self, context) -> np.ndarray:
        """Runs of consecutive late ticks so far, one row each (the first
        ``EPISODES``): ``wall_start_s`` (``time.perf_counter``, the monotonic
        clock, comparable across processes), ``sim_start_s``, ``late_ticks`` and
        ``max_lateness_s``."""
        x = context.get_discrete_state(self._stats).value()
        n = int(x[5])
        return np.array(x[self._ep0 : self._ep0 + 4 * n]).reshape(n, 4)

    def summary(self, context) -> dict:
        """``{"planner_periods", "missed_deadlines", "missed_deadline_share",
        "max_lateness_s", "lateness_p50_s", "lateness_p99_s", "lateness_p999_s",
        "late_episodes"}`` so far.

        Percentiles are upper edges of histogram bins (10 us resolution; early
        ticks count as on time); the first tick, which sets the clocks, is not
        counted in them. ``late_episodes``: :meth:`late_episodes` as records
        ``{"wall_start_s", "sim_start_s", "late_ticks", "max_lateness_s"}``.
        """
        x = context.get_discrete_state(self._stats).value()
        hist = x[7 : self._ep0]
        n = hist.sum()
        out = {
            "planner_periods": int(x[0]),
            "missed_deadlines": int(x[1]),
            "missed_deadline_share": float(x[1] / max(x[0] - 1, 1)),
            "max_lateness_s": float(x[2]),
            "late_episodes": [
                {
                    "wall_start_s": float(wall),
                    "sim_start_s": float(sim),
                    "late_ticks": int(ticks),
                    "max_lateness_s": float(late),
                }
                for wall, sim, ticks, late in self.late_episodes(context)
            ],
        }
        cum = np.cumsum(hist)
        for name, q in (
            ("lateness_p50_s", 0.5),
            ("lateness_p99_s", 0.99),
            ("lateness_p999_s", 0.999),
        ):
            k = int(np.searchsorted(cum, q * n)) if n else 0
            out[name] = float((k + 1) * self.LATENESS_BIN_S) if n else 0.0
            if k >= self._bins - 1:  # in the overflow bin: at least the range
                out[name] = max(float(x[2]), self.LATENESS_MAX_S)
        return out
