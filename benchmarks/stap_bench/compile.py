"""Compile and start times: the planner and avoidance of fig11 built in fresh
processes, with an empty numba cache, with a warm one, and on the uncompiled
reference backend."""

from __future__ import annotations

import os
import subprocess
import sys

from stap_bench import FIG11, REPO

_COMPILE_PROBE = """
import time
from pathlib import Path
from stap_drake.hardware import make_controller_plant
from stap_drake.scenario import load_scenario
scenario = load_scenario(Path("{fig11}"))
scenario.planner.backend = "{backend}"
plant = make_controller_plant(scenario.model)
t0 = time.perf_counter()
# Everything compiled a run loads: the period (kinematics, task block, core) and the
# avoidance (closed-form clearance, stacked rows).
from stap_drake.avoidance.forms import make_avoidance
from stap_drake.planner import StapPlanner
avoidance = make_avoidance(scenario.planner, scenario.model, scenario.obstacles, scenario.ee_frame)
StapPlanner(plant, scenario.planner, num_obstacles=len(scenario.obstacles), avoidance=avoidance)
print(time.perf_counter() - t0)
"""


def probe_start(backend: str, cache_dir: str) -> float:
    """Seconds to build fig11's planner and avoidance in a fresh process on ``backend``,
    with ``cache_dir`` as numba's cache (empty string: the package's own)."""
    env = dict(os.environ)
    if cache_dir:
        env["NUMBA_CACHE_DIR"] = cache_dir
    else:
        env.pop("NUMBA_CACHE_DIR", None)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    code = _COMPILE_PROBE.format(backend=backend, fig11=FIG11)
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    return float(proc.stdout.strip().splitlines()[-1])


def bench_compile(fresh_cache: bool = True) -> dict:
    """Planner and avoidance construction (fig11) in fresh processes: compiled backend
    with an empty numba cache (first run: compiles), again (cached), and the uncompiled
    reference (the planner's numerics uncompiled; the avoidance's closed forms still load).

    ``fresh_cache=False`` (``--smoke``) skips the empty cache, whose compile is most of
    the smoke run's time (105 s of about 200 on a 2-core machine): the cached start and
    the reference are measured in the package's own cache, and ``first_run_compile_s``
    is None.
    """
    import tempfile

    def starts(cache):
        first = probe_start("compiled", cache)  # compiles into an empty cache
        second = probe_start("compiled", cache)
        return first, second, probe_start("reference", cache)

    if fresh_cache:
        with tempfile.TemporaryDirectory() as cache:
            first, second, reference = starts(cache)
    else:
        # The package's own cache: the first probe fills it where it is cold.
        _, second, reference = starts(os.environ.get("NUMBA_CACHE_DIR", ""))
        first = None
    return {
        "first_run_compile_s": first,
        "cached_start_s": second,
        "reference_start_s": reference,
        "cached_start_added_s": second - reference,
    }
