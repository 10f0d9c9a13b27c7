"""Escape directions: where a close arm point is pushed, and the arm's directions.

:func:`arm_motion_basis` finds the directions the arm moves its points in (the
plane z = 0 for the planar arm, R^3 for a spatial one); the limits get their rows
in that basis ``B``. :func:`escape_direction` is eq. 3's ``xdot_o`` direction.
"""

import numpy as np

from stap_drake.avoidance.clearance import ClearanceModel, ClosestPoint
from stap_drake.ports import OBSTACLE_STRIDE


def motion_projector(J: np.ndarray, rtol: float = 1e-6) -> np.ndarray:
    """3 x 3 orthogonal projector onto the range of a translational Jacobian ``J`` (3 x k).

    Args:
        J: translational Jacobian(s), stacked side by side (any length unit).
        rtol: singular values below ``rtol`` times the largest count as zero.

    Returns:
        ``U_r U_r^T`` with ``U_r`` the left singular vectors of the kept values.
    """
    U, sv, _ = np.linalg.svd(np.asarray(J, dtype=float), full_matrices=False)
    if sv.size == 0 or sv[0] <= 0.0:
        return np.zeros((3, 3))
    U_r = U[:, sv > rtol * sv[0]]
    return U_r @ U_r.T


def arm_motion_basis(model: ClearanceModel, seed: int = 0) -> np.ndarray:
    """Orthonormal basis (3 x r) of the directions the arm moves its points in.

    The range of the translational Jacobians of every arm body's origin (side
    by side) at a random configuration inside the joint limits (generic, so
    not singular): the plane z = 0 for the planar arm (r = 2), all of R^3 for
    a spatial one. A range spanned by coordinate axes gets those axes exactly
    (so the planar arm's maths is its x, y rows, without round-off).

    Args:
        model: the clearance model (its plant holds the arm).
        seed: seed of the configuration.

    Returns:
        The 3 x r basis ``B``; ``B B^T`` projects onto the range.
    """
    plant, arm = model.plant, model.arm
    lo = np.maximum(plant.GetPositionsFromArray(arm, plant.GetPositionLowerLimits()), -np.pi)
    hi = np.minimum(plant.GetPositionsFromArray(arm, plant.GetPositionUpperLimits()), np.pi)
    q = np.random.default_rng(seed).uniform(0.9 * lo + 0.1 * hi, 0.1 * lo + 0.9 * hi)
    model.set_configuration(q, np.zeros((model.num_obstacles, OBSTACLE_STRIDE)))
    blocks = [
        model.point_jacobian(ClosestPoint(0.0, None, None, index, np.zeros(3), None, None))
        for index in plant.GetBodyIndices(arm)
    ]
    P = motion_projector(np.hstack(blocks))
    rank = int(round(np.trace(P)))
    axes = [i for i in range(3) if abs(P[i, i] - 1.0) < 1e-9]
    if len(axes) == rank and np.allclose(
        P, np.diag([float(i in axes) for i in range(3)]), atol=1e-9
    ):
        return np.eye(3)[:, axes]
    U, _, _ = np.linalg.svd(P)
    return U[:, :rank]


def escape_direction(cp: ClosestPoint, row, P: np.ndarray) -> np.ndarray:
    """Unit 3-D direction that takes the arm point away from the obstacle.

    Normally the contact normal ``n`` (obstacle -> arm) projected onto the
    directions the arm moves in (``P``, from :func:`arm_motion_basis`; for
    the planar arm the normal's in-plane part). When that projection is
    small (the normal points where the arm cannot go: an obstacle above the
    planar arm, or centred on a link's axis), the push is perpendicular to
    the link inside those directions, on the obstacle's far side, or else
    opposite to the obstacle's velocity. The DLS inverse of the point's
    Jacobian then finds the joint motion that comes closest to it.

    Args:
        cp: the closest point.
        row: the obstacle's row ``[p_WO (3), v_WO (3), radius]``.
        P: 3 x 3 projector onto the directions the arm can move in.

    Returns:
        A unit 3-vector in world coordinates (zero only if ``P`` is zero).
    """
    n = P @ cp.n_away_W
    if np.linalg.norm(n) > 0.3:
        return n / np.linalg.norm(n)
    a = cp.axis_W / max(np.linalg.norm(cp.axis_W), 1e-12)
    # Movable directions perpendicular to the link.
    Q = P @ (np.eye(3) - np.outer(a, a))
    side = Q @ (cp.p_WA - row[:3])
    if np.linalg.norm(side) > 1e-6:
        return side / np.linalg.norm(side)
    w = Q @ row[3:6]
    if np.linalg.norm(w) > 1e-12:
        return -w / np.linalg.norm(w)
    U, sv, _ = np.linalg.svd(Q)
    return U[:, 0] if sv[0] > 1e-9 else np.zeros(3)
