"""What the limits share: the arm's motion directions and its close points."""

from dataclasses import dataclass

import numpy as np

from stap_drake.avoidance.clearance import ClosestPoint
from stap_drake.avoidance.limits.braking import BIAS_STEP_S, second_difference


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
    """One obstacle's closest arm point within ``damper_influence_m``, seen in the arm's
    directions (damper form).

    Attributes:
        cp: the clearance model's closest point.
        row: the obstacle's row ``[p_WO (3), v_WO (3), radius]``.
        J_m: ``B^T J_o`` (m/rad, r x s).
        n_hat: the contact normal in the arm's directions (obstacle -> arm, r), normalised.
        bias: ``qdot^T H_d qdot``, the part of the distance's second derivative the
            joint accelerations do not set (m/s^2; 0 where not computed).
    """

    cp: ClosestPoint
    row: np.ndarray
    J_m: np.ndarray
    n_hat: np.ndarray
    bias: float = 0.0


def close_points(model, space: ArmSpace, p, q, obstacles_rows, reach):
    """The close points of the damper form: those within ``damper_influence_m``.

    Args:
        model: the clearance model.
        space: the arm's directions.
        p: the planner parameters.
        q, obstacles_rows: joint positions (rad) and one row per obstacle.
        reach: how far the query looks (m).

    Returns:
        ``(points, clearance)``: the :class:`ClosePoint` of every obstacle with an arm
        point within ``damper_influence_m`` (and ``reach``), in obstacle order, and the
        smallest signed distance (m, inf without any).
    """
    B = space.B
    found = model.closest_points(q, obstacles_rows, reach)
    ds = [cp.distance for cp in found if cp is not None]
    clearance = min(ds) if ds else np.inf
    out = []
    for cp, row in zip(found, obstacles_rows, strict=True):
        if cp is None or not cp.distance < p.damper_influence_m:
            continue
        J_m = B.T @ model.point_jacobian(cp)  # m/rad, r x s
        n = B.T @ cp.n_away_W
        n_hat = n / max(np.linalg.norm(n), 1e-12)
        out.append(ClosePoint(cp, row, J_m, n_hat))
    return out, clearance


def pair_points(model, space: ArmSpace, p, q, obstacles_rows, reach, qdot=None):
    """The close pairs of the damper form: every (obstacle, arm geometry) pair within
    ``damper_influence_m``, each with its own witness, normal and Jacobian.

    One row per pair (Faverjon and Tournassoud; Kanehiro et al. 2008) constrains
    every link an obstacle is near, not only the closest: where an obstacle sits in
    the crook between two links, both are held, and the rows do not switch from one
    link to the other as the closest pair changes (:func:`close_points` keeps the
    closest pair alone).

    Args:
        model: the clearance model.
        space: the arm's directions.
        p: the planner parameters.
        q, obstacles_rows: joint positions (rad) and one row per obstacle.
        reach: how far the query looks (m).
        qdot: the measured joint velocities: with them each point's ``bias`` (the
            distance's second difference along ``qdot``, the obstacle held; pairs
            matched by obstacle and body); None: 0.

    Returns:
        ``(points, clearance)``: the :class:`ClosePoint` of every pair within
        ``damper_influence_m`` (obstacle, then geometry order) and the smallest signed
        distance over all pairs within ``reach`` (m, inf without any).
    """
    B = space.B
    rows = np.asarray(obstacles_rows, dtype=float)
    shifted = None
    if qdot is not None and np.any(qdot):
        h = BIAS_STEP_S
        shifted = [
            {(i, int(cp.body_index)): cp.distance for i, cp in model.pair_points(x, rows, reach)}
            for x in (q - h * qdot, q + h * qdot)
        ]
    found = model.pair_points(q, rows, reach)  # last: the model keeps this configuration
    clearance = min((cp.distance for _, cp in found), default=np.inf)
    out = []
    for i, cp in found:
        if not cp.distance < p.damper_influence_m:
            continue
        J_m = B.T @ model.point_jacobian(cp)  # m/rad, r x s
        n = B.T @ cp.n_away_W
        n_hat = n / max(np.linalg.norm(n), 1e-12)
        bias = 0.0
        key = (i, int(cp.body_index))
        if shifted is not None and key in shifted[0] and key in shifted[1]:
            bias = second_difference(shifted[0][key], cp.distance, shifted[1][key], BIAS_STEP_S)
        out.append(ClosePoint(cp, rows[i], J_m, n_hat, bias))
    return out, clearance
