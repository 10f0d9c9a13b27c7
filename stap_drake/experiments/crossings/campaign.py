"""A crossing campaign: every crossing of a family with every law, and what it writes."""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

from stap_drake.experiments.crossings.families import CAMPAIGN_AVOIDANCE, CrossingFamily
from stap_drake.experiments.crossings.plots import plot_campaign
from stap_drake.experiments.crossings.report import collision_lines, markdown, summarize_rows
from stap_drake.experiments.crossings.runs import run_crossing
from stap_drake.experiments.study.runs import run_study


def campaign(
    family: CrossingFamily,
    laws: list[str],
    out_dir,
    *,
    executor=None,
    progress: bool = True,
    oracle: bool = True,
) -> tuple[dict, str]:
    """Runs every crossing of ``family`` with every law; writes the three outputs.

    Runs are cached in ``out_dir/runs/`` as by :func:`stap_drake.experiments.study.runs.run_study`.
    With ``oracle`` every collided row gets the avoidability oracle's verdict
    (:mod:`stap_drake.experiments.crossings.oracle`), judged once per crossing and logged
    motion (``out_dir/oracle/``: laws that leave the arm alike share it).

    Returns:
        ``(document written to crossings.json, markdown table)``.
    """
    off = {} if oracle else {"oracle": False}
    params = [{"index": i, "law": law, **off} for law in laws for i in range(family.n)]
    runner = functools.partial(run_crossing, oracle_dir=str(Path(out_dir) / "oracle"))
    records = run_study(
        family, params, out_dir, executor=executor, progress=progress, runner=runner
    )
    rows_by_law = {law: [] for law in laws}
    failures = []
    for p, r in zip(params, records, strict=True):
        if r["status"] == "ok":
            rows_by_law[p["law"]].append({"index": p["index"], **r["summary"]})
        else:
            failures.append({**p, "error": r["error"]})
    return write_campaign(dataclasses.asdict(family), rows_by_law, failures, out_dir)


def write_campaign(family: dict, rows_by_law: dict, failures: list, out_dir) -> tuple[dict, str]:
    """Writes a campaign's crossings.json, crossings.md and crossings.png.

    Args:
        family: the family, as a dict (``dataclasses.asdict`` of a :class:`CrossingFamily`).
        rows_by_law: each law's rows (one per crossing that ran).
        failures: the runs that failed (``law``, ``index``, ``error``).
        out_dir: where to write.

    Returns:
        ``(document written to crossings.json, markdown table)``.
    """
    summaries = {law: summarize_rows(rows) for law, rows in rows_by_law.items()}
    lo, hi = family["speed_range"]
    override = family.get("override")
    title = (
        f"{family['n']} crossings, seed {family['seed']}, {family['obstacles']} obstacle(s), "
        f"{lo:g}-{hi:g} m/s"
        f"{', moving target' if family.get('moving_target') else ''}, {family['model']}"
        f", {CAMPAIGN_AVOIDANCE}{f' then {override}' if override else ''}"
    )
    doc = {
        "title": title,
        "family": family,
        "summaries": summaries,
        "failures": failures,
        "rows": rows_by_law,
    }
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "crossings.json").write_text(json.dumps(doc, indent=2) + "\n")
    table = markdown(summaries, title)
    if failures:
        table += (
            f"\n{len(failures)} run(s) failed: "
            + "; ".join(f"{f['law']} #{f['index']}: {f['error']}" for f in failures[:5])
            + "\n"
        )
    table += collision_lines(rows_by_law)
    (out / "crossings.md").write_text(table)
    plot_campaign(rows_by_law, out / "crossings.png", title=title)
    return doc, table


def merge_campaigns(in_dirs: list, out_dir) -> tuple[dict, str]:
    """One campaign's outputs from campaigns of the same family with different laws (e.g.
    run on different days, or with the oracle for some laws only).

    Raises:
        ScenarioError: a folder without crossings.json, families that differ, or a law
            in two folders.
    """
    from stap_drake.errors import ScenarioError

    family, rows_by_law, failures = None, {}, []
    for d in in_dirs:
        path = Path(d) / "crossings.json"
        try:
            doc = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise ScenarioError(f"{path}: not a campaign's crossings.json ({e})") from None
        if family is not None and doc["family"] != family:
            raise ScenarioError(f"{path}: another family ({doc['family']} vs {family})")
        family = doc["family"]
        for law, rows in doc["rows"].items():
            if law in rows_by_law:
                raise ScenarioError(f"{path}: law {law!r} is in two of the campaigns")
            rows_by_law[law] = rows
        failures += doc.get("failures", [])
    if family is None:
        raise ScenarioError("no campaign folders to merge")
    return write_campaign(family, rows_by_law, failures, out_dir)
