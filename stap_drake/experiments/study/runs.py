"""A study's runs: their cache keys, one run, and many runs on an executor."""

from __future__ import annotations

import concurrent.futures as cf
import functools
import hashlib
import importlib.metadata
import json
import os
import re
from pathlib import Path

import stap_drake
from stap_drake.experiments.study.params import apply_overrides
from stap_drake.progress import Progress
from stap_drake.scenario import Scenario


def source_digest(package_dir: str | Path | None = None) -> str:
    """SHA-256 of the code a run's result depends on: the package's Python source and models.

    Args:
        package_dir: the package folder (default: this installed ``stap_drake``).

    Returns:
        The hex digest; it changes with any edit of a ``.py`` file of the
        package or of a file in the model folder, not with where they live.
    """
    from stap_drake.models import models_dir

    root = Path(stap_drake.__file__).resolve().parent if package_dir is None else Path(package_dir)
    files = [(f"pkg/{f.relative_to(root).as_posix()}", f) for f in sorted(root.rglob("*.py"))]
    models = models_dir()
    files += [(f"models/{f.relative_to(models).as_posix()}", f) for f in sorted(models.rglob("*"))]
    h = hashlib.sha256()
    for name, f in files:
        if f.is_file() and "__pycache__" not in f.parts:
            h.update(name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()


@functools.cache
def code_id() -> str:
    """``<package version>+<source digest>``: cached runs are reused only by the same code."""
    try:
        version = importlib.metadata.version("stap_drake")
    except importlib.metadata.PackageNotFoundError:
        version = "unknown"
    return f"{version}+{source_digest()[:12]}"


def run_key(base: Scenario, overrides: dict, code: str | None = None) -> str:
    """File-name key of a run: readable overrides plus a hash of the whole run.

    Args:
        base: the base scenario.
        overrides: the run's dotted-path overrides.
        code: the code's identity (default: :func:`code_id`), so a code change
            never returns a stale cached result.

    Returns:
        ``<overrides slug>-<10 hex digits>``.
    """
    code = code_id() if code is None else code
    slug = "_".join(f"{p.split('.')[-1]}={v}" for p, v in sorted(overrides.items())) or "base"
    slug = re.sub(r"[^A-Za-z0-9_.=+-]", "-", slug)[:80]
    digest = hashlib.sha256(
        (code + "\n" + repr(base) + json.dumps(overrides, sort_keys=True)).encode()
    )
    return f"{slug}-{digest.hexdigest()[:10]}"


# ------------------------------------------------------------------ running
def run_one(base: Scenario, overrides: dict, out_dir: str | None = None) -> dict:
    """Runs one scenario variant; never raises (a failure is a record).

    Args:
        base: the base scenario.
        overrides: dotted-path overrides, e.g. ``{"planner.k_a": 5.0}``.
        out_dir: where run_scenario writes its files (log.npz, plots.png), or None.

    Returns:
        ``{"params", "status" ("ok"/"failed"), "error", "summary"}``.
    """
    record = {"params": dict(overrides), "status": "failed", "error": None, "summary": None}
    try:
        from stap_drake.simulate import run_scenario

        scenario = apply_overrides(base, overrides)
        summary = run_scenario(scenario, out_dir, progress=False)
        summary.pop("log", None)
        record.update(status="ok", summary=summary)
    except Exception as e:  # a failed run is reported, not lost
        lines = str(e).strip().splitlines()
        record["error"] = f"{type(e).__name__}: {lines[0] if lines else ''}"
    return record


def run_study(
    base: Scenario,
    param_sets: list[dict],
    out_dir: str | Path,
    *,
    executor: cf.Executor | None = None,
    keep_files: bool = False,
    progress: bool = True,
    code: str | None = None,
    runner=None,
) -> list[dict]:
    """Runs every parameter set (skipping cached ones) and returns their records in order.

    Args:
        base: the base scenario.
        param_sets: one dict of dotted-path overrides per run.
        out_dir: study folder; results are cached in ``out_dir/runs/<key>.json``.
        executor: where to run (default: a local process pool over all cores).
        keep_files: also keep each run's log.npz and plots.png in ``runs/<key>/``.
        progress: show progress on stderr (see :mod:`stap_drake.progress`).
        code: identity of the code (default: :func:`code_id`, the package
            version plus a hash of its source); a cached run is reused only
            if it was made by the same code.
        runner: ``runner(base, params, out_dir) -> record``, one run that never
            raises (default :func:`run_one`; it must be picklable, and
            ``base`` too: a Scenario, or e.g. a crossing family).

    Returns:
        One record per parameter set, with ``key`` and ``cached`` added.
    """
    runner = run_one if runner is None else runner
    code = code_id() if code is None else code
    runs = Path(out_dir) / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    records: list[dict | None] = [None] * len(param_sets)
    todo = []
    for i, ps in enumerate(param_sets):
        key = run_key(base, ps, code)
        cache = runs / f"{key}.json"
        files_ok = not keep_files or (runs / key / "log.npz").is_file()
        if cache.is_file() and files_ok:
            try:
                rec = json.loads(cache.read_text())
                if rec.get("status") == "ok":
                    records[i] = {**rec, "key": key, "cached": True}
                    continue
            except (OSError, ValueError):
                pass  # unreadable cache: run again
        todo.append((i, key))

    own = executor is None and bool(todo)
    if own:
        import multiprocessing as mp

        # spawn: a fresh interpreter per worker, no forked Drake/matplotlib state.
        executor = cf.ProcessPoolExecutor(
            max_workers=min(len(todo), os.cpu_count() or 1), mp_context=mp.get_context("spawn")
        )
    done, failed, bar = len(param_sets) - len(todo), 0, None
    try:
        futures = {}
        for i, key in todo:
            out = str(runs / key) if keep_files else None
            futures[executor.submit(runner, base, param_sets[i], out)] = (i, key)
        if progress and param_sets:
            bar = Progress(len(param_sets), "runs", "runs")
            bar.update_to(done)
        for fut in cf.as_completed(futures):
            i, key = futures[fut]
            try:
                rec = fut.result()
            except Exception as e:  # the worker itself died (e.g. a crashed process)
                rec = {
                    "params": dict(param_sets[i]),
                    "status": "failed",
                    "error": f"{type(e).__name__}: {e}",
                    "summary": None,
                }
            rec = {**rec, "code": code}
            (runs / f"{key}.json").write_text(json.dumps(rec, indent=2, sort_keys=True) + "\n")
            records[i] = {**rec, "key": key, "cached": False}
            done += 1
            failed += rec["status"] != "ok"
            if bar is not None:
                bar.update_to(done, f"{failed} failed" if failed else "")
    finally:
        if own:
            executor.shutdown()
        if bar is not None:
            bar.close()
    return records
