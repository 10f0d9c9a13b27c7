"""A study's markdown tables and its rows of results."""

#: Metric columns of the tables: (summary key, header, scale).
METRICS = (
    ("converged", "converged", None),
    ("convergence_time_s", "t_conv (s)", 1.0),
    ("path_length_m", "path (mm)", 1e3),
    ("max_joint_speed_rad_s", "max qdot (rad/s)", 1.0),
    ("max_joint_accel_rad_s2", "max qddot_d (rad/s^2)", 1.0),
    ("accel_total_variation_rad_s2", "accel TV (rad/s^2)", 1.0),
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


def record_row(record: dict, **extra) -> dict:
    """One row of a study's JSON: ``extra``, the run's status and cache key, its summary."""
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
