"""Perception vs scripted truth on the seeded crossing family (docs/PERCEPTION.md).

:func:`run_campaign` runs each crossing of
:func:`stap_drake.experiments.crossings.families.make_crossings` once with the
scripted truth and once per camera set-up (30 and 15 frames/s, 0 and 50 ms
latency); :func:`summarize_rows` makes one table row per set-up. Collisions,
clearance and tracking error are measured against the truth in every case.
``python -m stap_drake.cli.perception_campaign`` is its command line.
"""

import dataclasses
from multiprocessing import Pool

import numpy as np

#: Camera set-ups of the campaign: (label, frame rate Hz, latency s); None = scripted.
SETUPS = (
    ("scripted", None, None),
    ("camera 30 Hz, 0 ms", 30.0, 0.0),
    ("camera 30 Hz, 50 ms", 30.0, 0.05),
    ("camera 15 Hz, 0 ms", 15.0, 0.0),
    ("camera 15 Hz, 50 ms", 15.0, 0.05),
)
#: "Recovered": back within this of the target at the end (RECOVERY_S after the pass).
RECOVERED_M = 0.005


def with_setup(scenario, rate_hz, latency_s, **camera):
    """``scenario`` seen through a camera at ``rate_hz`` with ``latency_s`` (None: scripted)."""
    from stap_drake.perception import Camera, Scripted

    if rate_hz is None:
        return dataclasses.replace(scenario, perception=Scripted())
    cam = Camera(frame_rate_hz=rate_hz, latency_s=latency_s, **camera)
    return dataclasses.replace(scenario, perception=cam)


def run_one(args) -> dict:
    """One crossing under one set-up; a row of metrics (all against the truth)."""
    from stap_drake.simulate import run_scenario

    index, scenario, label = args
    r = run_scenario(scenario, None, progress=False, log_period_s=0.002)
    log = r["log"]
    err = np.linalg.norm(log["target_pose"][:, :2] - log["ee_pose"][:, :2], axis=1)
    row = {
        "setup": label,
        "index": index,
        "collided": bool(r["collided"]),
        "min_clearance_m": float(r["min_clearance_m"]),
        "max_tracking_error_m": float(err.max()),
        "final_tracking_error_m": float(err[-1]),
        "recovered": bool(err[-1] < RECOVERED_M),
        "finite": bool(np.isfinite(log["q_d"]).all()),
        "wall_time_s": float(r["wall_time_s"]),
    }
    for key in (
        "estimate_error_rms_mm",
        "detection_rate",
        "obstacle_estimate_error_rms_mm",
        "obstacle_estimate_error_max_mm",
        "obstacle_detection_rate",
        "end_to_end_latency_mean_s",
    ):
        if key in r:
            row[key] = float(r[key])
    return row


def summarize_rows(rows) -> dict:
    """One table row per set-up from the per-crossing rows."""
    out = {}
    for label, *_ in SETUPS:
        rs = [r for r in rows if r["setup"] == label]
        if not rs:
            continue
        s = {
            "crossings": len(rs),
            "collisions": sum(r["collided"] for r in rs),
            "worst_clearance_mm": 1e3 * min(r["min_clearance_m"] for r in rs),
            "median_clearance_mm": 1e3 * float(np.median([r["min_clearance_m"] for r in rs])),
            "max_tracking_error_mm": 1e3 * max(r["max_tracking_error_m"] for r in rs),
            "median_final_error_mm": 1e3
            * float(np.median([r["final_tracking_error_m"] for r in rs])),
            "recovered": sum(r["recovered"] for r in rs),
            "all_finite": all(r["finite"] for r in rs),
        }
        for key in ("obstacle_estimate_error_rms_mm", "obstacle_detection_rate"):
            if key in rs[0]:
                s[key] = float(np.mean([r[key] for r in rs]))
        if "obstacle_estimate_error_max_mm" in rs[0]:
            s["obstacle_estimate_error_max_mm"] = max(
                r["obstacle_estimate_error_max_mm"] for r in rs
            )
        out[label] = s
    return out


def run_campaign(n: int, seed: int, workers: int = 1) -> list[dict]:
    """Every crossing of the family ``(n, seed)`` under every set-up of :data:`SETUPS`.

    Args:
        n: crossings in the family.
        seed: seed of the family.
        workers: processes to run on (1: in this process).

    Returns:
        One row per (set-up, crossing), set-up by set-up (see :func:`run_one`).
    """
    from stap_drake.experiments.crossings.families import make_crossings

    crossings = make_crossings(n, seed)
    jobs = [
        (i, with_setup(s, rate, lat), label)
        for label, rate, lat in SETUPS
        for i, s in enumerate(crossings)
    ]
    if workers > 1:
        with Pool(workers) as pool:
            return pool.map(run_one, jobs, chunksize=1)
    return [run_one(j) for j in jobs]
