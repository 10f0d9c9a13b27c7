"""Law comparisons: every law on the same scenario (paper Figs. 8-10)."""

from __future__ import annotations

import concurrent.futures as cf
import json
from pathlib import Path

from stap_drake.experiments.study.runs import run_study
from stap_drake.experiments.study.tables import markdown_table, record_row
from stap_drake.scenario import Scenario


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
    rows = [record_row(r, law=law) for law, r in zip(laws, records, strict=True)]
    doc = {"title": title, "rows": rows}
    (out / "comparison.json").write_text(json.dumps(doc, indent=2) + "\n")
    table = markdown_table(records, "law", laws)
    (out / "comparison.md").write_text(f"# Comparison: {title}\n\n{table}")
    from stap_drake.experiments.study.plots import plot_compare

    logs = {law: out / "runs" / r["key"] / "log.npz" for law, r in zip(laws, records, strict=True)}
    plot_compare({k: p for k, p in logs.items() if p.is_file()}, out / "compare.png", title=title)
    return rows, table
