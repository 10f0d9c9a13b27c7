"""The real-time runs over LCM: a scenario at 1 kHz against ``arm-driver`` in a
second process (with and without status faults, under SCHED_FIFO or normal
scheduling), each in a fresh planner process, with the host's steal time sampled
beside it and lined up with the late episodes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from stap_bench import FIG8, REPO
from stap_drake.hardware.realtime import fifo_allowed
from stap_drake.scenario import load_scenario

#: Status faults of the "with faults" LCM run (arm-driver options): lost, doubled and
#: reordered messages, a 5 ms delay on every message, a 0.3 s pause and NaN positions.
LCM_FAULTS = ("--drop", "0.1", "--duplicate", "0.05", "--reorder", "0.05", "--delay-s", "0.005")


#: SCHED_FIFO priority of both loops in the real-time LCM runs (0: normal scheduling).
LCM_PRIORITY = 50


def bench_lcm(
    duration_s: float, faults: bool, priority: int = LCM_PRIORITY, scenario_path=FIG8
) -> dict:
    """A scenario (fig8 unless told) over LCM at 1 kHz, real time, against
    ``arm-driver`` in a second process.

    ``priority``: both loops under SCHED_FIFO at this priority (memory locked), as
    on a robot PC (:mod:`stap_drake.hardware.realtime`); 0: normal scheduling.
    """
    import uuid

    from stap_drake.hardware.lcm.factory import make_lcm_run_hooks
    from stap_drake.simulate import run_scenario

    port = 21000 + os.getpid() % 2000 * 2 + int(faults)
    url = f"udpm://239.255.76.67:{port}?ttl=0"
    from stap_drake.hardware.lcm.factory import loopback_works

    if not loopback_works(url):
        return {"skipped": "LCM multicast does not loop back here (ip route 239.0.0.0/8 dev lo)"}
    suffix = uuid.uuid4().hex[:8]
    cmd_ch, st_ch = f"IIWA_COMMAND_{suffix}", f"IIWA_STATUS_{suffix}"
    text = (
        f"{{duration_s: {duration_s}, hardware: !LcmHardware {{lcm_url: '{url}', "
        f"command_channel: {cmd_ch}, status_channel: {st_ch}, "
        f"realtime_priority: {priority}}}}}"
    )
    scenario = load_scenario(Path(scenario_path), scenario_text=text)
    lcm, wait_and_seed = make_lcm_run_hooks(scenario.hardware)
    extra = list(LCM_FAULTS) if faults else []
    if faults:
        extra += ["--pause", f"{0.3 * duration_s}", "0.3", "--nan", f"{0.6 * duration_s}", "0.1"]
    drivers = []

    def before_start(built, context):
        env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        q0 = [str(v) for v in scenario.q0_deg]
        drivers.append(
            subprocess.Popen(
                [sys.executable, "-m", "stap_drake.hardware.arm_driver", "--lcm-url", url]
                + ["--command-channel", cmd_ch, "--status-channel", st_ch]
                + ["--duration", str(duration_s + 30.0), "--q0-deg", *q0, *extra]
                + ["--rt-priority", str(priority)],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env=env,
                cwd=REPO,
            )
        )
        wait_and_seed(built, context)

    try:
        summary = run_scenario(
            scenario, None, realtime=1.0, lcm=lcm, before_start=before_start, progress=False
        )
        # CPU the planner process used per period in the loop: the margin a 1 ms
        # period leaves, independent of what else the machine runs.
        cpu_per_period_us = summary["cpu_time_s"] / (duration_s * 1e3) * 1e6
    finally:
        for d in drivers:
            d.terminate()
            try:
                d.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                d.kill()
                d.communicate()
    keys = (
        "planner_periods",
        "missed_deadlines",
        "missed_deadline_share",
        "max_lateness_s",
        "lateness_p50_s",
        "lateness_p99_s",
        "lateness_p999_s",
        "stale_time_s",
        "rejected_messages",
        "status_age_p99_s",
        "late_episodes",
        "min_clearance_m",
        "collided",
        "tracking_rms_error_m",
    )
    out = {k: summary.get(k) for k in keys}
    out.update(duration_s=duration_s, faults=" ".join(extra) if faults else "none")
    out["scenario"] = Path(scenario_path).stem
    out["avoidance_form"] = scenario.planner.avoidance_form if scenario.obstacles else None
    out["realtime_priority"] = priority
    out["granted"] = fifo_allowed() if priority else False
    out["planner_process_cpu_per_period_us"] = cpu_per_period_us
    return out


def bench_lcm_in_process_of_its_own(
    duration_s: float, faults: bool, priority: int = LCM_PRIORITY, scenario_path=FIG8
) -> dict:
    """:func:`bench_lcm` in a fresh planner process, as a user runs the planner.

    Run inside this process after the other benchmarks, the same measurement
    missed up to 6.8 % of its deadlines where a fresh process missed 0.015 %
    (same faults, same machine, minutes apart): the harness's own history
    (its heap, the profiled runs) is not what a planner process carries.
    """
    bench = str(Path(__file__).resolve().parent.parent)  # benchmarks/, where run.py is
    code = (
        f"import json, sys; sys.path.insert(0, {bench!r}); import run; "
        f"print(json.dumps(run.bench_lcm({float(duration_s)}, {bool(faults)}, {int(priority)},"
        f" {str(scenario_path)!r})))"
    )
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    with HostSteal() as steal:
        proc = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO
        )
    if proc.returncode != 0:
        raise RuntimeError(f"LCM benchmark process failed: {proc.stderr.strip()[-2000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out.update(steal.result())
    episodes = out.pop("late_episodes", [])
    out.update(steal.around_late_episodes(episodes))
    return out


class HostSteal:
    """CPU time the hypervisor took from this virtual machine while the block ran.

    Linux counts it in the ``steal`` column of ``/proc/stat`` (all CPUs, in
    1/100 s): time a virtual CPU was ready to run and the host ran something
    else. A vCPU stolen for 20 ms stalls whatever runs on it, whatever its
    priority inside the guest. Sampled every 50 ms by a thread of this (idle)
    harness process, beside the LCM run in its own process.
    """

    def __init__(self, period_s: float = 0.05):
        self._period = period_s
        self._samples: list[tuple[float, int]] = []
        self._stop = False

    @staticmethod
    def _read() -> int | None:
        try:
            with open("/proc/stat") as f:
                fields = f.readline().split()
            return int(fields[8]) if len(fields) > 8 else None
        except OSError:
            return None

    def _run(self):
        while not self._stop:
            value = self._read()
            if value is not None:
                self._samples.append((time.monotonic(), value))
            time.sleep(self._period)

    def __enter__(self):
        import threading

        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop = True
        self._thread.join()

    def result(self) -> dict:
        if len(self._samples) < 2:
            return {"host_steal": "not available (/proc/stat has no steal column)"}
        (t0, s0), (t1, s1) = self._samples[0], self._samples[-1]
        windows = [b[1] - a[1] for a, b in zip(self._samples, self._samples[1:], strict=False)]
        return {
            "host_steal_share": (s1 - s0) * 0.01 / max(t1 - t0, 1e-9),
            "host_steal_max_in_50ms_ms": 10.0 * max(windows),
        }

    def around_late_episodes(self, episodes) -> dict:
        """Steal in the sampling windows where the run fell late, against all windows.

        ``episodes``: summary.json's ``late_episodes`` records (``wall_start_s`` on
        the monotonic clock, as the samples; ``late_ticks``). An
        episode is charged the larger steal of the window it started in and the
        one before (a stall at the end of a window shows as lateness in the next).
        """
        if len(self._samples) < 3 or not len(episodes):
            return {}
        times = np.array([t for t, _ in self._samples])
        steal_ms = 10.0 * np.diff([v for _, v in self._samples])
        charged, ticks = [], []
        for episode in episodes:
            wall, n = episode["wall_start_s"], episode["late_ticks"]
            k = int(np.searchsorted(times, wall)) - 1
            if 0 <= k < steal_ms.size:
                charged.append(max(steal_ms[k], steal_ms[k - 1] if k else 0.0))
                ticks.append(n)
        if not charged:
            return {}
        charged, ticks = np.array(charged), np.array(ticks)
        heavy = float(np.percentile(steal_ms, 90))
        # The same charge for any instant: the share of time charged as heavy.
        pair = np.maximum(steal_ms, np.r_[0.0, steal_ms[:-1]])
        return {
            "late_episodes": int(len(episodes)),
            "late_episode_window_steal_median_ms": float(np.median(charged)),
            "all_windows_steal_median_ms": float(np.median(steal_ms)),
            "steal_heavy_window_ms": heavy,
            "missed_ticks_in_steal_heavy_windows_share": float(
                ticks[charged >= heavy].sum() / max(ticks.sum(), 1)
            ),
            "time_in_steal_heavy_windows_share": float(np.mean(pair >= heavy)),
        }
