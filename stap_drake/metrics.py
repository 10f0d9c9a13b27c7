"""Run metrics computed from the logs of one simulation (SI units)."""

import numpy as np

#: Position / attitude tolerances of "converged" (paper's Fig. 8 scale), m and rad.
POSITION_TOL_M = 1e-3
ATTITUDE_TOL_RAD = 0.01


def convergence_time(t, pos_err, att_err=None, pos_tol=POSITION_TOL_M, att_tol=ATTITUDE_TOL_RAD):
    """First time after which the errors stay below tolerance to the end, or None."""
    bad = pos_err >= pos_tol
    if att_err is not None:
        bad |= att_err >= att_tol
    if not np.any(bad):
        return float(t[0])
    last_bad = int(np.flatnonzero(bad)[-1])
    if last_bad + 1 >= len(t):
        return None
    return float(t[last_bad + 1])


def first_arrival_index(pos_err, tol=POSITION_TOL_M):
    """Index of the first sample with the position error below ``tol``, or None."""
    idx = np.flatnonzero(pos_err < tol)
    return int(idx[0]) if len(idx) else None


def path_length(p_xy) -> float:
    """Length of a polyline given as (T, 2) or (T, 3) points."""
    return float(np.sum(np.linalg.norm(np.diff(p_xy, axis=0), axis=1)))


def acceleration(t, qdot):
    """Finite-difference acceleration (T-1, s) of a velocity log (T, s)."""
    return np.diff(qdot, axis=0) / np.diff(t)[:, None]


def jerk_rms(t, qdot) -> float:
    """RMS over joints and samples of the planned jerk."""
    a = acceleration(t, qdot)
    j = np.diff(a, axis=0) / np.diff(t)[1:, None]
    return float(np.sqrt(np.mean(j**2))) if j.size else 0.0


def high_frequency_share(t, qdot, cutoff_hz: float = 5.0) -> float:
    """Share of the planned-acceleration signal energy above ``cutoff_hz``."""
    a = acceleration(t, qdot)
    if len(a) < 8:
        return 0.0
    dt = float(np.median(np.diff(t)))
    spec = np.abs(np.fft.rfft(a - a.mean(axis=0), axis=0)) ** 2
    f = np.fft.rfftfreq(len(a), dt)
    total = spec.sum()
    return float(spec[f > cutoff_hz].sum() / total) if total > 0 else 0.0


#: The end effector's first arrival within this of the target opens the tracking window, m.
TRACKING_ARRIVAL_M = 1e-2
#: ``tracking_within_tolerance``: the largest tracking RMS error of a moving target, m.
TRACKING_TOL_M = 5e-3


def target_moves(target) -> np.ndarray:
    """Per sample (T,), whether the target's position changed since the previous one."""
    k = 3 if target.shape[1] == 6 else 2  # position entries: spatial or planar
    return np.r_[False, np.linalg.norm(np.diff(target[:, :k], axis=0), axis=1) > 1e-9]


def tracking_window(pos_err, target) -> np.ndarray:
    """Per sample (T,), whether it counts in the tracking figures.

    From the end effector's first arrival within ``TRACKING_ARRIVAL_M`` of the target
    (the initial approach is not tracking) to the end; for a target that moves, only
    while it moves. (Until 2026-12-13 the window opened at the first arrival within
    1 mm, which in fig11 came only after the obstacles had gone and hid a drag of
    0.25 m.)
    """
    moving = target_moves(target)
    window = moving.copy() if moving.any() else np.ones(len(pos_err), dtype=bool)
    start = np.flatnonzero(pos_err < TRACKING_ARRIVAL_M)
    if len(start):
        window[: start[0]] = False
    else:
        window[:] = False
    return window


def summarize(t, q, qdot, qdot_d, ee, target, *, track_attitude=True) -> dict:
    """The tracking summary of one run.

    Args:
        t: sample times (T,).
        q, qdot: measured joint positions and velocities (T, s).
        qdot_d: planned joint velocities (T, s).
        ee: end-effector pose (T, 3) as planar (x, y, phi), or (T, 6) as
            spatial (position, rotation vector).
        target: target pose, same shape.
        track_attitude: whether the attitude error counts.

    The attitude error of a spatial pose is the angle of ``R_r R^T``; the
    path length is measured in the plane (planar) or in 3-D (spatial).
    ``converged`` and ``convergence_time_s`` are given for a static target,
    ``tracking_within_tolerance`` for a moving one, the attitude keys only
    when the attitude is tracked (docs/SCENARIOS.md lists every key).
    """
    from stap_drake.task import pose_errors

    pos_err, att_err = pose_errors(target, ee)
    k = 3 if ee.shape[1] == 6 else 2
    arrive = first_arrival_index(pos_err)
    a = acceleration(t, qdot_d)
    drift = None
    if arrive is not None:
        qa = q[arrive:]
        drift = float(np.max(qa.max(axis=0) - qa.min(axis=0)))
    window = tracking_window(pos_err, target)
    rms = float(np.sqrt(np.mean(pos_err[window] ** 2))) if window.any() else None
    out = {}
    if target_moves(target).any():
        out["tracking_within_tolerance"] = rms is not None and rms <= TRACKING_TOL_M
    else:
        t_conv = convergence_time(t, pos_err, att_err if track_attitude else None)
        out["converged"] = t_conv is not None
        out["convergence_time_s"] = t_conv
    if track_attitude:
        out["final_attitude_error_rad"] = float(att_err[-1])
    out.update(
        {
            "first_arrival_time_s": float(t[arrive]) if arrive is not None else None,
            "final_position_error_m": float(pos_err[-1]),
            "tracking_rms_error_m": rms,
            "tracking_max_error_m": float(np.max(pos_err[window])) if window.any() else None,
            "path_length_m": path_length(ee[:, :k]),
            "max_joint_speed_rad_s": float(np.max(np.abs(qdot))),
            "max_planned_joint_speed_rad_s": float(np.max(np.abs(qdot_d))),
            "max_joint_accel_rad_s2": float(np.max(np.abs(a))) if a.size else 0.0,
            "accel_total_variation_rad_s2": (
                float(np.sum(np.abs(np.diff(a, axis=0)))) if len(a) > 1 else 0.0
            ),
            "jerk_rms_rad_s3": jerk_rms(t, qdot_d),
            "accel_high_frequency_share": high_frequency_share(t, qdot_d),
            "null_space_drift_rad": drift,
            "sim_time_s": float(t[-1] - t[0]),
        }
    )
    return out


def target_reachable(target, origin, bound_m: float, summary: dict) -> bool | None:
    """``target_reachable``: False if some target sample lies beyond the arm's reach
    bound (``stap_drake.scenario.preflight.reach_bound``: no pose gets there), True if
    the run reached the target (``converged``, or ``tracking_within_tolerance`` for a
    moving one), else None (neither shown).

    Args:
        target: the logged target poses (T, 3) planar or (T, 6) spatial.
        origin: the first joint's position (3,), m.
        bound_m: the reach bound, m.
        summary: the run's summary so far (:func:`summarize`).
    """
    target = np.asarray(target, dtype=float)
    k = 3 if target.shape[1] == 6 else 2
    distance = np.linalg.norm(target[:, :k] - np.asarray(origin, dtype=float)[:k], axis=1)
    if len(distance) and float(np.max(distance)) > bound_m:
        return False
    if summary.get("converged") or summary.get("tracking_within_tolerance"):
        return True
    return None


#: The window before a first contact that :func:`contact_context` looks at, s.
CONTACT_WINDOW_S = 0.3
#: :func:`contact_context`: a joint above this share of its speed limit counts as at it.
CONTACT_SATURATION = 0.95


def contact_context(t, clearance, q, qdot_d, q_lo, q_hi, v_max, window_s=CONTACT_WINDOW_S):
    """What the joints were doing before the first contact: are the limits the cause?

    In the ``window_s`` before the first sample with ``clearance < 0``, the largest
    planned joint speed as a share of its limit, ``max_t,i |qdot_d,i| / v_max,i``
    (1: a joint ran at its speed limit, the arm could not move faster; well below 1:
    it could, and the avoidance did not ask it to), and the smallest distance of a
    measured joint to its position limits (0: a joint was at a limit).

    Args:
        t: sample times (T, s).
        clearance: true clearance (T, m).
        q, qdot_d: measured positions and planned velocities (T x s; rad, rad/s).
        q_lo, q_hi, v_max: the limits the planner respects (s each).
        window_s: the window's length, s.

    Returns:
        ``{"t_contact_s", "speed_share", "saturated_joints", "limit_margin_rad"}``
        (``saturated_joints``: the joints, from 1, above ``CONTACT_SATURATION`` of their
        speed limit in
        the window), or all None without a contact.
    """
    t = np.asarray(t, dtype=float)
    hit = np.flatnonzero(np.asarray(clearance) < 0.0)
    if not len(hit):
        keys = ("t_contact_s", "speed_share", "saturated_joints", "limit_margin_rad")
        return dict.fromkeys(keys)
    i1 = int(hit[0])
    i0 = int(np.searchsorted(t, t[i1] - window_s))
    share = np.abs(np.asarray(qdot_d)[i0 : i1 + 1]) / np.asarray(v_max, dtype=float)
    qw = np.asarray(q)[i0 : i1 + 1]
    margin = np.minimum(qw - np.asarray(q_lo), np.asarray(q_hi) - qw)
    saturated = np.flatnonzero(share.max(axis=0) > CONTACT_SATURATION)
    return {
        "t_contact_s": float(t[i1]),
        "speed_share": float(share.max()),
        "saturated_joints": [int(j) + 1 for j in saturated],
        "limit_margin_rad": float(margin.min()),
    }
