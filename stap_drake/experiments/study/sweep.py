"""Parameter sweeps: one parameter at a time, the others at the scenario's values (Fig. 5)."""

from __future__ import annotations

import concurrent.futures as cf
import json
from pathlib import Path

from stap_drake.errors import ScenarioError
from stap_drake.experiments.study.runs import run_study
from stap_drake.experiments.study.tables import markdown_table, record_row
from stap_drake.scenario import Scenario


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
    rows = [record_row(r, param=p, value=v) for (p, v), r in zip(labels, records, strict=True)]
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
    from stap_drake.experiments.study.plots import plot_sweep

    plot_sweep(rows, [p for p, _ in sweeps], out / "sweep.png", title=title)
    return rows, text
