"""A crossing campaign's table: figures per law and the crossings that collided."""

from __future__ import annotations

import numpy as np

from stap_drake.metrics import CONTACT_SATURATION, CONTACT_WINDOW_S


def summarize_rows(rows: list[dict]) -> dict:
    """Campaign figures over the rows of one law (failed runs counted apart)."""
    ok = [r for r in rows if r is not None]
    if not ok:
        return {"runs": 0}

    def med(key):
        v = [r[key] for r in ok if r.get(key) is not None]
        return float(np.median(v)) if v else None

    rec = [r["recovery_time_s"] for r in ok if r["recovery_time_s"] is not None]
    return {
        "runs": len(ok),
        "collisions": int(sum(r["collided"] for r in ok)),
        # The avoidability oracle's verdicts on the collisions (None: not judged).
        **{
            f"{name}_collisions": int(sum(r["collided"] and r.get("avoidable") == v for r in ok))
            for name, v in (("avoidable", True), ("unavoidable", False), ("unknown", "unknown"))
        },
        "unjudged_collisions": int(sum(r["collided"] and r.get("avoidable") is None for r in ok)),
        "worst_clearance_m": float(min(r["min_clearance_m"] for r in ok)),
        "recovered": int(sum(r["recovered"] for r in ok)),
        "recovered_share": float(np.mean([r["recovered"] for r in ok])),
        # Runs that ended before a full RECOVERY_S window after the pass (counted as not
        # recovered: nothing says they were).
        "no_window": int(sum(r["error_after_recovery_m"] is None for r in ok)),
        # Runs that went on past the family's duration to have that window (runs.py).
        "extended": int(sum(r.get("extended_to_s") is not None for r in ok)),
        "median_recovery_time_s": float(np.median(rec)) if rec else None,
        "median_max_error_m": med("max_tracking_error_m"),
        "max_max_error_m": float(max(r["max_tracking_error_m"] for r in ok)),
        "median_accel_total_variation": med("accel_total_variation"),
        "max_joint_accel_rad_s2": float(max(r["max_joint_accel_rad_s2"] for r in ok)),
        "median_step_time_s": med("step_time_s"),
        "median_jerk_rms_rad_s3": med("jerk_rms_rad_s3"),
        # Per run: median and p99 of its simulator steps; here their medians over runs.
        "median_step_median_s": med("step_time_median_s"),
        "median_step_p99_s": med("step_time_p99_s"),
        "all_finite": bool(all(r["finite"] for r in ok)),
    }


def markdown(summaries: dict, title: str) -> str:
    """The campaign table: one row per law."""
    head = (
        "| law | runs | collisions | worst clearance (mm) | back within 5 mm 2 s after "
        "| median recovery (s) | median max error (mm) | worst max error (mm) "
        "| median accel TV (rad/s^2) | median jerk RMS (rad/s^3) "
        "| step median / p99 (ms) |"
    )
    lines = [f"# Crossings: {title}", "", head, "|" + "---|" * 11]

    def f(v, scale=1.0, fmt="{:.1f}"):
        return "-" if v is None else fmt.format(v * scale)

    for law, s in summaries.items():
        if not s.get("runs"):
            lines.append(f"| {law} | 0 | - | - | - | - | - | - | - | - | - |")
            continue
        lines.append(
            f"| {law} | {s['runs']} | {s['collisions']}{_verdicts(s)} "
            f"| {f(s['worst_clearance_m'], 1e3)} "
            f"| {s['recovered']}/{s['runs']} ({100 * s['recovered_share']:.0f} %"
            f"{f'; {nw} without a window' if (nw := s.get('no_window')) else ''}"
            f"{f'; {ne} run on for one' if (ne := s.get('extended')) else ''}) "
            f"| {f(s['median_recovery_time_s'], 1, '{:.2f}')} "
            f"| {f(s['median_max_error_m'], 1e3)} | {f(s['max_max_error_m'], 1e3)} "
            f"| {f(s['median_accel_total_variation'], 1, '{:.4g}')} "
            f"| {f(s.get('median_jerk_rms_rad_s3'), 1, '{:.4g}')} "
            f"| {_step_cell(s)} |"
        )
    if len([s for s in summaries.values() if s.get("runs")]) > 1:
        lines.append(best_row(summaries))
    return "\n".join(lines) + "\n"


#: The planner's own laws; every other law in a campaign is a peer.
PLANNER_LAWS = ("sta_tanh", "sta_sign", "fixed_proportion")


def best_row(summaries: dict) -> str:
    """The table's last row: the law that wins each column (ties named together).

    Collisions count as a share of the runs and the worst clearance over every law;
    back within 5 mm, the errors, the acceleration and the jerk only among the laws that
    avoid at least one crossing (an arm that never moves has no error and no jerk); the
    step by its median. A peer's win is marked "a peer wins".
    """
    ran = {law: s for law, s in summaries.items() if s.get("runs")}
    moving = {law: s for law, s in ran.items() if s["collisions"] < s["runs"]}

    def win(pool, value, lowest=True):
        vals = {law: value(s) for law, s in pool.items() if value(s) is not None}
        if not vals:
            return "-"
        best = min(vals.values()) if lowest else max(vals.values())
        laws = [law for law, v in vals.items() if abs(v - best) <= 1e-12 * max(1.0, abs(best))]
        cell = ", ".join(laws) + (" (tie)" if len(laws) > 1 else "")
        return f"**{cell} (a peer wins)**" if not set(laws) & set(PLANNER_LAWS) else cell

    cells = [
        "best",
        "-",
        win(ran, lambda s: s["collisions"] / s["runs"]),
        win(ran, lambda s: s["worst_clearance_m"], lowest=False),
        win(moving, lambda s: s["recovered_share"], lowest=False),
        "-",
        win(moving, lambda s: s["median_max_error_m"]),
        win(moving, lambda s: s["max_max_error_m"]),
        win(moving, lambda s: s["median_accel_total_variation"]),
        win(moving, lambda s: s.get("median_jerk_rms_rad_s3")),
        win(ran, lambda s: s.get("median_step_median_s")),
    ]
    return "| " + " | ".join(cells) + " |"


def _verdicts(s: dict) -> str:
    """The oracle's verdicts on a law's collisions, for its table cell ("" without any)."""
    if not s.get("collisions"):
        return ""
    parts = [
        f"{s.get(f'{k}_collisions', 0)} {k}"
        for k in ("avoidable", "unavoidable", "unknown", "unjudged")
        if s.get(f"{k}_collisions", 0)
    ]
    return f" ({', '.join(parts)})"


def _verdict_line(r: dict) -> str:
    o = r.get("oracle")
    if not o:
        return ""
    return f"; avoidable: {o['avoidable']} ({o['reason']})"


def _step_cell(s: dict) -> str:
    """Median and p99 of the simulator steps where they were timed, else the mean step."""
    med, p99 = s.get("median_step_median_s"), s.get("median_step_p99_s")
    if med is None or p99 is None:
        mean = s.get("median_step_time_s")
        return "-" if mean is None else f"{1e3 * mean:.2f} (mean)"
    return f"{1e3 * med:.2f} / {1e3 * p99:.2f}"


def collision_lines(rows_by_law: dict) -> str:
    """Markdown list of the crossings that collided, with what the joints did before.

    A planned joint speed at its limit before the contact says the arm could not move
    faster there; a share well below 1, that the avoidance did not ask it to.
    """
    lines = []
    for law, rows in rows_by_law.items():
        for r in rows:
            c = r.get("contact") or {}
            if not r["collided"] or c.get("t_contact_s") is None:
                continue
            sat = ", ".join(str(j) for j in c["saturated_joints"]) or "none"
            above = f"above {CONTACT_SATURATION:g}"
            lines.append(
                f"- {law} #{r['index']}, {r['speed_m_s']:.3f} m/s: "
                f"{1e3 * r['min_clearance_m']:.1f} mm, first contact at {c['t_contact_s']:.2f} s; "
                f"in the {CONTACT_WINDOW_S:g} s before, the fastest planned joint at "
                f"{c['speed_share']:.2f} of its speed limit ({above}: {sat}), "
                f"the closest joint {c['limit_margin_rad']:.3f} rad from a position limit"
                + _verdict_line(r)
            )
    if not lines:
        return ""
    return "\nCollisions:\n\n" + "\n".join(lines) + "\n"
