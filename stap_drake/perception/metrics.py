"""What the camera cost: estimate errors against the truth, detection rate, latency."""

import numpy as np

from stap_drake.ports import OBSTACLE_STRIDE


def perception_metrics(
    camera, series: dict, counts: dict, *, track_attitude: bool, num_obstacles: int
) -> dict:
    """Summary entries of a camera run.

    Args:
        camera: the run's ``Camera`` config.
        series: the logged series: ``target_pose`` and ``obstacles`` are the
            truth, ``target_estimate``, ``obstacles_estimate`` and
            ``perception_status`` what the planner was given.
        counts: the tracker's frame and detection counts.
        track_attitude: whether the planar target's attitude was tracked.
        num_obstacles: obstacles in the run.

    Returns:
        Flat summary entries, lengths in mm as their names say.
    """
    from stap_drake.kinematics import wrap_angle

    cam = camera
    t = series["t"]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    truth, est = series["target_pose"], series["target_estimate"]
    status = np.atleast_2d(series["perception_status"])
    k = 3 if truth.shape[1] == 6 else 2  # position coordinates: spatial or planar
    err = np.linalg.norm(est[:, :k] - truth[:, :k], axis=1)
    frames = max(1, counts["frames"])
    if hasattr(cam, "estimate_channel"):  # !Lcm: a perception process on a bus
        ages = np.asarray(counts["estimate_age_at_receipt_s"] or [0.0])
        duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
        out = {
            "perception": "lcm",
            "perception_estimate_rate_hz": counts["frames"] / duration if duration else None,
            "perception_estimates_rejected": counts["rejected"],
            "perception_stale_time_s": float(counts["stale_time_s"]),
            # Capture (the camera's wall stamp) to arrival in the planner.
            "estimate_age_at_receipt_mean_s": float(np.mean(ages)),
            "estimate_age_at_receipt_max_s": float(np.max(ages)),
        }
    else:
        out = {
            "perception": "camera",
            "perception_filter": cam.filter,
            "perception_frame_rate_hz": float(cam.frame_rate_hz),
            "perception_latency_s": float(cam.latency_s),
        }
    used = status[:, 1] < 1e5  # the target's age once it has been seen
    age = status[used, 1] if used.any() else np.zeros(1)
    out |= {
        "perception_frames": counts["frames"],
        "detection_rate": counts["target_detected"] / frames,
        "estimate_error_rms_mm": float(1e3 * np.sqrt(np.mean(err**2))),
        "estimate_error_max_mm": float(1e3 * np.max(err)),
        # Age of the information the planner acted on: capture to use, including
        # the configured latency and the hold between frames.
        "end_to_end_latency_mean_s": float(np.mean(age)),
        "end_to_end_latency_max_s": float(np.max(age)),
        "perception_flagged_time_s": float(np.sum(status[:, 0] < 0.5) * dt),
        "estimate_finite": bool(
            all(np.isfinite(series[k]).all() for k in series if k.endswith("_estimate"))
        ),
    }
    if k == 3:
        out["perception_attitude"] = "scripted"  # the depth camera measures positions only
    elif track_attitude:
        out["attitude_detection_rate"] = counts["attitude_detected"] / frames
        out["estimate_attitude_error_max_rad"] = float(
            np.max(np.abs(wrap_angle(est[:, 2] - truth[:, 2])))
        )
    if num_obstacles:
        n = num_obstacles
        tr = series["obstacles"].reshape(len(t), n, OBSTACLE_STRIDE)
        es = series["obstacles_estimate"].reshape(len(t), n, OBSTACLE_STRIDE)
        e = np.linalg.norm(es[:, :, :3] - tr[:, :, :3], axis=2)
        out["obstacle_detection_rate"] = float(np.sum(counts["obstacles_detected"]) / (n * frames))
        out["obstacle_estimate_error_rms_mm"] = float(1e3 * np.sqrt(np.mean(e**2)))
        out["obstacle_estimate_error_max_mm"] = float(1e3 * np.max(e))
        out["obstacle_radius_growth_max_mm"] = float(1e3 * np.max(es[:, :, 6] - tr[:, :, 6]))
    return out
