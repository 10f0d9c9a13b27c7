"""Studies over many runs: law comparisons and parameter sweeps (paper Figs. 5, 8-10).

Both commands describe each run as a set of overrides of one base scenario
(``{"planner.law": "sta_sign"}``, ``{"planner.k_a": 5.0}``), run them on any
``concurrent.futures.Executor`` (a local process pool by default, a Dask
cluster with ``--dask-scheduler``) and cache each run's result as
``DIR/runs/<key>.json``, the key naming the overrides and hashing the base
scenario and the code (package version plus a hash of the package source and
models, :func:`code_id`), so a re-run skips what is already done by the same
code and the table's ``from cache`` column says which results were reused.
A run that fails is a row of the table with its error, never an exception of
the study.

::

    stap-drake compare diagrams/fig8.yaml --laws sta_tanh,sta_sign,fixed_proportion,drake_diffik \\
        --out DIR
    stap-drake sweep diagrams/fig5.yaml --param k_a=1,5,10,20 --out DIR
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import dataclasses
import functools
import hashlib
import importlib.metadata
import json
import os
import re
import sys
from pathlib import Path

from stap_drake.progress import Progress
from stap_drake.scenario import Scenario, ScenarioError, load_scenario

#: Metric columns of the tables: (summary key, header, scale).
METRICS = (
    ("converged", "converged", None),
    ("convergence_time_s", "t_conv (s)", 1.0),
    ("path_length_m", "path (mm)", 1e3),
    ("max_joint_speed_rad_s", "max qdot (rad/s)", 1.0),
    ("max_joint_accel_rad_s2", "max qddot_d (rad/s^2)", 1.0),
    ("accel_total_variation", "accel TV (rad/s^2)", 1.0),
    ("jerk_rms_rad_s3", "jerk RMS (rad/s^3)", 1.0),
    ("accel_high_frequency_share", "HF share >5 Hz", 1.0),
    ("final_position_error_m", "final e_p (mm)", 1e3),
    ("final_attitude_error_rad", "final e_phi (rad)", 1.0),
    ("null_space_drift_rad", "null drift (rad)", 1.0),
)
#: Columns shown only when some run reports them (obstacles, moving targets).
OBSTACLE_METRICS = (
    ("min_clearance_m", "min clearance (mm)", 1e3),
    ("collided", "collided", None),
    ("time_within_critical_distance_s", "t within d_m (s)", 1.0),
    ("tracking_rms_error_m", "tracking RMS (mm)", 1e3),
)


# ------------------------------------------------------------------ parameters
def resolve_param(base: Scenario, name: str) -> str:
    """The dotted scenario path of a parameter name.

    A bare name is a planner field (``k_a`` -> ``planner.k_a``) or else a
    top-level scenario field (``duration_s``); a dotted name is used as given.

    Raises:
        ScenarioError: the name is unknown or not a number/string/bool field.
    """
    planner_fields = {f.name for f in dataclasses.fields(base.planner)}
    top_fields = {f.name for f in dataclasses.fields(base)}
    if "." in name:
        path = name
    elif name in planner_fields:
        path = f"planner.{name}"
    elif name in top_fields:
        path = name
    else:
        raise ScenarioError(f"--param: unknown parameter {name!r}")
    obj = base
    for part in path.split("."):
        if not dataclasses.is_dataclass(obj) or part not in {
            f.name for f in dataclasses.fields(obj)
        }:
            raise ScenarioError(f"--param: unknown parameter {name!r}")
        obj = getattr(obj, part)
    if obj is not None and not isinstance(obj, bool | int | float | str):
        raise ScenarioError(f"--param: {name!r} is not a scalar parameter")
    return path


def _parse_value(text: str, current, name: str):
    text = text.strip()
    if isinstance(current, bool):
        if text.lower() not in ("true", "false"):
            raise ScenarioError(f"--param: {name}: expected true/false, got {text!r}")
        return text.lower() == "true"
    if isinstance(current, str):
        if not text:
            raise ScenarioError(f"--param: {name}: empty value")
        return text
    try:
        return float(text)
    except ValueError:
        raise ScenarioError(f"--param: {name}: {text!r} is not a number") from None


def parse_param(base: Scenario, spec: str) -> tuple[str, list]:
    """Parses ``NAME=V1,V2,...`` into ``(dotted path, values)``.

    Raises:
        ScenarioError: malformed spec, unknown name, or a value of the wrong type.
    """
    name, sep, values = spec.partition("=")
    name = name.strip()
    if not sep or not name or not values.strip():
        raise ScenarioError(f"--param: expected NAME=V1,V2,..., got {spec!r}")
    path = resolve_param(base, name)
    current = base
    for part in path.split("."):
        current = getattr(current, part)
    parsed = [_parse_value(v, current, name) for v in values.split(",")]
    return path, parsed


def parse_laws(text: str) -> list[str]:
    """Parses ``--laws a,b,c``; raises ScenarioError on an unknown or repeated law."""
    from stap_drake.numerics.laws import ALL_LAWS

    laws = [w.strip() for w in text.split(",") if w.strip()]
    if not laws:
        raise ScenarioError("--laws: expected a comma-separated list of laws")
    for law in laws:
        if law not in ALL_LAWS:
            raise ScenarioError(f"--laws: {law!r} is not one of {', '.join(ALL_LAWS)}")
    if len(set(laws)) != len(laws):
        raise ScenarioError("--laws: a law is listed twice")
    return laws


def _nested(overrides: dict) -> dict:
    out: dict = {}
    for path, value in overrides.items():
        node = out
        *parents, leaf = path.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return out


def apply_overrides(base: Scenario, overrides: dict) -> Scenario:
    """A new, validated scenario: ``base`` with dotted-path ``overrides`` (base unchanged).

    Raises:
        ScenarioError: the result is not a valid scenario.
    """
    from stap_drake.scenario import override_scenario

    text = json.dumps(_nested(overrides))
    return override_scenario(base, text, where=text)


def source_digest(package_dir: str | Path | None = None) -> str:
    """SHA-256 of the code a run's result depends on: the package's Python source and models.

    Args:
        package_dir: the package folder (default: this installed ``stap_drake``).

    Returns:
        The hex digest; it changes with any edit of a ``.py`` file of the
        package or of a file in the model folder, not with where they live.
    """
    from stap_drake.models import models_dir

    root = Path(__file__).resolve().parent if package_dir is None else Path(package_dir)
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


# ------------------------------------------------------------------ tables
def _fmt(value, scale) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool) or scale is None:
        return "yes" if value is True else "no" if value is False else str(value)
    v = value * scale
    return f"{v:.4g}" if abs(v) >= 1e-3 or v == 0 else f"{v:.2e}"


def metric_columns(records: list[dict]):
    """The metric columns to show (obstacle ones only if some run reports them)."""
    cols = list(METRICS)
    for key, header, scale in OBSTACLE_METRICS:
        if any(r["summary"] and r["summary"].get(key) is not None for r in records):
            cols.append((key, header, scale))
    return cols


def markdown_table(records: list[dict], label: str, labels: list[str]) -> str:
    """A markdown table with one row per record (failed runs show their error).

    The ``from cache`` column says which results were reused from an earlier
    run of the same code rather than computed now.
    """
    cols = metric_columns(records)
    head = [label, "status", "from cache", *(h for _, h, _ in cols)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for lab, r in zip(labels, records, strict=True):
        cached = "yes" if r.get("cached") else "no"
        if r["status"] != "ok":
            err = (r["error"] or "").replace("|", "/")
            cells = [lab, f"failed: {err}", cached] + ["-"] * len(cols)
        else:
            cells = [lab, "ok", cached] + [_fmt(r["summary"].get(k), s) for k, _, s in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _row(record: dict, **extra) -> dict:
    row = dict(extra)
    row.update(
        status=record["status"],
        error=record["error"],
        run=record["key"],
        cached=bool(record.get("cached")),
        code=record.get("code"),
    )
    row.update(record["summary"] or {})
    return row


# ------------------------------------------------------------------ commands
def _load(args) -> Scenario:
    return load_scenario(
        args.scenario, scenario_name=args.scenario_name, scenario_text=args.scenario_text
    )


def _executor_args_ok(args) -> None:
    if args.jobs is not None and args.jobs < 1:
        raise ScenarioError(f"--jobs: must be >= 1, got {args.jobs}")


def _executor(args):
    """The executor named on the command line (None: run_study's process pool)."""
    _executor_args_ok(args)
    if args.dask_scheduler:
        try:
            from distributed import Client
        except ImportError:
            raise ScenarioError(
                "--dask-scheduler: dask.distributed is not installed (pip install stap_drake[dask])"
            ) from None
        try:
            client = Client(args.dask_scheduler, timeout=10)
        except Exception as e:
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise ScenarioError(
                f"--dask-scheduler: cannot connect to {args.dask_scheduler}: {first}"
            ) from None
        return client.get_executor(), client
    if args.jobs is not None:
        import multiprocessing as mp

        return cf.ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn")), None
    return None, None


def compare(
    base: Scenario,
    laws: list[str],
    out_dir: str | Path,
    *,
    executor: cf.Executor | None = None,
    progress: bool = True,
    title: str = "",
) -> tuple[list[dict], str]:
    """Runs each law on ``base``; writes comparison.json, comparison.md, compare.png.

    Each run also keeps its summary.json, log.npz and plots.png in ``out_dir/runs/<key>/``.

    Args:
        base: the scenario.
        laws: law names (see :func:`parse_laws`).
        out_dir: output folder.
        executor: where to run (default: a local process pool).
        progress: print a progress bar on stderr.
        title: title of the table and the figure.

    Returns:
        ``(rows, markdown table)``; one row per law, in order.
    """
    records = run_study(
        base,
        [{"planner.law": law} for law in laws],
        out_dir,
        executor=executor,
        keep_files=True,
        progress=progress,
    )
    out = Path(out_dir)
    rows = [_row(r, law=law) for law, r in zip(laws, records, strict=True)]
    doc = {"title": title, "rows": rows}
    (out / "comparison.json").write_text(json.dumps(doc, indent=2) + "\n")
    table = markdown_table(records, "law", laws)
    (out / "comparison.md").write_text(f"# Comparison: {title}\n\n{table}")
    from stap_drake.study_plots import plot_compare

    logs = {law: out / "runs" / r["key"] / "log.npz" for law, r in zip(laws, records, strict=True)}
    plot_compare({k: p for k, p in logs.items() if p.is_file()}, out / "compare.png", title=title)
    return rows, table


def sweep(
    base: Scenario,
    sweeps: list[tuple[str, list]],
    out_dir: str | Path,
    *,
    executor: cf.Executor | None = None,
    progress: bool = True,
    title: str = "",
) -> tuple[list[dict], str]:
    """Sweeps each parameter with the others at ``base``'s values (paper Fig. 5).

    Writes sweep.json, sweep.md and sweep.png (path length against each parameter).

    Args:
        base: the scenario.
        sweeps: ``(dotted path, values)`` pairs (see :func:`parse_param`).
        out_dir: output folder.
        executor: where to run (default: a local process pool).
        progress: print a progress bar on stderr.
        title: title of the tables and the figure.

    Returns:
        ``(rows, markdown text)``; one row per (parameter, value), in order.
    """
    if len({p for p, _ in sweeps}) != len(sweeps):
        raise ScenarioError("--param: a parameter is swept twice")
    labels = [(path, v) for path, values in sweeps for v in values]
    records = run_study(
        base,
        [{p: v} for p, v in labels],
        out_dir,
        executor=executor,
        keep_files=False,
        progress=progress,
    )
    out = Path(out_dir)
    rows = [_row(r, param=p, value=v) for (p, v), r in zip(labels, records, strict=True)]
    doc = {"title": title, "rows": rows}
    (out / "sweep.json").write_text(json.dumps(doc, indent=2) + "\n")
    parts = [f"# Sweep: {title}", ""]
    for path, _ in sweeps:
        idx = [i for i, (p, _) in enumerate(labels) if p == path]
        parts.append(f"## {path}\n")
        parts.append(
            markdown_table(
                [records[i] for i in idx], path.split(".")[-1], [str(labels[i][1]) for i in idx]
            )
        )
    text = "\n".join(parts)
    (out / "sweep.md").write_text(text)
    from stap_drake.study_plots import plot_sweep

    plot_sweep(rows, [p for p, _ in sweeps], out / "sweep.png", title=title)
    return rows, text


def _title(args) -> str:
    return f"{args.scenario}" + (f" with {args.scenario_text}" if args.scenario_text else "")


def _with_executor(args, fn):
    executor, client = _executor(args)
    try:
        return fn(executor)
    finally:
        if client is not None:
            client.close()
        elif executor is not None:
            executor.shutdown()


def cmd_compare(args) -> int:
    """``stap-drake compare``: every law on the same scenario."""
    from stap_drake.cli import prepare_out

    base = _load(args)
    laws = parse_laws(args.laws)
    _executor_args_ok(args)
    prepare_out(args.out)
    _, table = _with_executor(
        args, lambda ex: compare(base, laws, args.out, executor=ex, title=_title(args))
    )
    print(table, end="")
    print(
        f"wrote {Path(args.out) / 'comparison.md'}, comparison.json, compare.png", file=sys.stderr
    )
    return 0


def cmd_sweep(args) -> int:
    """``stap-drake sweep``: one parameter at a time, the others at the scenario's values."""
    from stap_drake.cli import prepare_out

    base = _load(args)
    sweeps = [parse_param(base, spec) for spec in args.param]
    if len({p for p, _ in sweeps}) != len(sweeps):
        raise ScenarioError("--param: a parameter is swept twice")
    _executor_args_ok(args)
    prepare_out(args.out)
    _, text = _with_executor(
        args, lambda ex: sweep(base, sweeps, args.out, executor=ex, title=_title(args))
    )
    print(text, end="")
    print(f"wrote {Path(args.out) / 'sweep.md'}, sweep.json, sweep.png", file=sys.stderr)
    return 0


def _common(p: argparse.ArgumentParser):
    p.add_argument("scenario", help="scenario YAML file")
    p.add_argument("--scenario-name", default=None, help="named entry of the file")
    p.add_argument("--scenario-text", default=None, help="YAML overrides, e.g. '{duration_s: 5}'")
    p.add_argument("--out", required=True, help="output folder (runs are cached in OUT/runs/)")
    p.add_argument("--jobs", type=int, default=None, help="local worker processes (default: cores)")
    p.add_argument(
        "--dask-scheduler", default=None, metavar="ADDRESS", help="run on this Dask cluster"
    )


def add_subcommands(subparsers) -> None:
    """Adds ``compare`` and ``sweep`` to the ``stap-drake`` command line."""
    c = subparsers.add_parser("compare", help="run several laws on one scenario")
    _common(c)
    c.add_argument(
        "--laws",
        default="sta_tanh,sta_sign,fixed_proportion,drake_diffik",
        help="comma-separated laws (default: all)",
    )
    c.set_defaults(func=cmd_compare)
    s = subparsers.add_parser("sweep", help="sweep parameters one at a time (paper Fig. 5)")
    _common(s)
    s.add_argument(
        "--param",
        action="append",
        required=True,
        metavar="NAME=V1,V2,...",
        help="parameter and values, e.g. k_a=1,5,10,20 (repeatable)",
    )
    s.set_defaults(func=cmd_sweep)
