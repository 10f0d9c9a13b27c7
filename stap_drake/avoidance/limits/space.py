"""What the limits share: the arm's motion directions and its close points."""

from dataclasses import dataclass

import numpy as np

from stap_drake.avoidance.clearance import ClosestPoint


@dataclass(frozen=True)
class ArmSpace:
    """The directions the arm moves its points in, and the units of the rows.

    Attributes:
        B: orthonormal basis (3 x r) of the directions (``arm_motion_basis``); the
            rows are in it: r = 2 per point for the planar arm, 3 for a spatial one.
        P: ``B B^T``, the projector onto them.
        unit: the task's length unit (m); rows are in task units.
        s: number of arm joints.
    """

    B: np.ndarray
    P: np.ndarray
    unit: float
    s: int


@dataclass
class ClosePoint:
    """One obstacle's closest arm point, seen in the arm's directions (passing and
    damper forms).

    Attributes:
        cp: the clearance model's closest point.
        row: the obstacle's row ``[p_WO (3), v_WO (3), radius]``.
        J_m: ``B^T J_o`` (m/rad, r x s).
        n: the contact normal in the arm's directions (obstacle -> arm, r).
        n_hat: ``n`` normalised.
        u: the obstacle's velocity relative to the arm point (r, m/s).
        closing: its closing speed along ``n_hat`` (>= 0, m/s).
        d_eff: the distance left after ``avoidance_horizon_s`` at that speed (m).
        has_damper: the point gets a contact damper (damper form, within
            ``damper_influence_m``).
        escape: the point gets escape rows.
    """

    cp: ClosestPoint
    row: np.ndarray
    J_m: np.ndarray
    n: np.ndarray
    n_hat: np.ndarray
    u: np.ndarray
    closing: float
    d_eff: float
    has_damper: bool
    escape: bool


def close_points(model, space: ArmSpace, p, q, obstacles_rows, qdot, reach, dampers):
    """The close points of the passing form (``dampers``: of the damper form).

    Args:
        model: the clearance model.
        space: the arm's directions.
        p: the planner parameters.
        q, obstacles_rows: joint positions (rad) and one row per obstacle.
        qdot: joint velocities (rad/s).
        reach: how far the query looks (m).
        dampers: the damper form (contact dampers within ``damper_influence_m``).

    Returns:
        ``(points, clearance)``: the :class:`ClosePoint` of every obstacle with an arm
        point within ``reach`` that gets rows (a damper or an escape), in obstacle
        order, and the smallest signed distance (m, inf without any).
    """
    B = space.B
    found = model.closest_points(q, obstacles_rows, reach)
    ds = [cp.distance for cp in found if cp is not None]
    clearance = min(ds) if ds else np.inf
    out = []
    for cp, row in zip(found, obstacles_rows, strict=True):
        if cp is None:
            continue
        J_m = B.T @ model.point_jacobian(cp)  # m/rad, r x s
        n = B.T @ cp.n_away_W
        n_hat = n / max(np.linalg.norm(n), 1e-12)
        # The obstacle's velocity relative to the arm point, and its closing speed.
        u = B.T @ row[3:6] - J_m @ qdot
        closing = max(0.0, float(u @ n_hat))
        d_eff = cp.distance - closing * p.avoidance_horizon_s
        has_damper = dampers and cp.distance < p.damper_influence_m
        escape = d_eff < p.d_m_m and not (dampers and p.damper_nominal == "none")
        if has_damper or escape:
            out.append(ClosePoint(cp, row, J_m, n, n_hat, u, closing, d_eff, has_damper, escape))
    return out, clearance
