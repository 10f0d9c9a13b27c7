"""Escape directions: where a close arm point is pushed, and the arm's directions.

:func:`arm_motion_basis` finds the directions the arm moves its points in (the
plane z = 0 for the planar arm, R^3 for a spatial one); the limits get their rows
in that basis ``B``. :func:`escape_direction` is eq. 3's ``xdot_o`` direction,
:func:`passing_direction` the passing form's.
"""

import numpy as np

from stap_drake.avoidance.clearance import ClearanceModel, ClosestPoint
from stap_drake.ports import OBSTACLE_STRIDE


def escape_metric(n, weight) -> np.ndarray:
    """The passing form's metric on one close point's escape rows.

    The escape is the least-squares step ``min |A v - x|^2`` over the stacked
    point rows (within the speed bound). That measures an error along the
    contact normal ``n`` and one across it alike, but they are not alike: along
    ``n`` the error decides whether the point approaches the obstacle, across it
    only how fast the obstacle passes. Where a point's rows move it well in one
    direction only (the task held, a short lever to the base) the closest step to a
    lateral escape ``x`` can move the point *into* the obstacle. The metric
    ``|R (A v - x)|^2`` with

        ``R = I + (weight - 1) n n^T``

    costs an error along ``n`` ``weight^2`` times one across it; the planner
    applies ``R`` to the point's rows and demand (``R A``, ``R x``), so the core's
    solve is unchanged. ``weight = 1`` weighs both alike.

    Args:
        n: unit contact normal (motion-space coordinates, r).
        weight: ``passing_normal_weight`` (>= 1).

    Returns:
        ``R`` (r x r, symmetric, eigenvalues ``weight`` along ``n`` and 1 across).
    """
    return np.eye(len(n)) + (float(weight) - 1.0) * np.outer(n, n)


def anchors_side(L, anchors) -> np.ndarray:
    """``sum_i L x_i / |L x_i|`` over the anchors' offsets ``x_i`` from the obstacle
    (``L``: the projector across its path): points to the side of the path where the
    chain's root and end effector are; short (below 0.2 for two anchors) where they
    lie on both sides. An anchor on the path adds nothing."""
    a = np.zeros(L.shape[0])
    for x in anchors:
        lx = L @ x
        if np.linalg.norm(lx) > 1e-9:
            a += lx / np.linalg.norm(lx)
    return a


def passing_direction(n, u, anchors, d, d_m, min_speed=1e-3):
    """Escape direction that lets the obstacle pass (``passing`` form), or None.

    Across the relative velocity ``u`` (the obstacle's, relative to the arm
    point), towards the side of the obstacle's path where the chain's anchors
    (its root and its end effector) are: the chain can be cleared from the
    path on that side without moving the anchors. Blended with the contact
    normal by how head-on the obstacle comes, and back to the normal near
    contact (``d < d_m / 4``).

    Args:
        n: contact normal, obstacle to arm (motion-space coordinates).
        u: obstacle velocity relative to the arm point (same coordinates), m/s.
        anchors: anchor positions minus the obstacle centre.
        d: signed distance, m.
        d_m: critical distance, m.
        min_speed: below this relative speed the normal is used.

    Returns:
        A unit vector, or None if the normal has no part the arm can move along.
    """
    nn = np.linalg.norm(n)
    if nn < 0.3:
        return None
    n = n / nn
    su = np.linalg.norm(u)
    if su < min_speed:
        return n
    uh = u / su
    L = np.eye(len(u)) - np.outer(uh, uh)
    side = L @ anchors_side(L, anchors)
    if np.linalg.norm(side) < 0.2:
        # Anchors on both sides of the path: the normal's side across it.
        side = L @ n if np.linalg.norm(L @ n) > 0.1 else n
    side = side / np.linalg.norm(side)
    head = max(0.0, float(uh @ n))  # 1: the obstacle comes straight at the point
    near = float(np.clip(d / (0.25 * d_m), 0.0, 1.0))
    w = head * near
    e = w * side + (1.0 - w) * n
    ne = np.linalg.norm(e)
    return e / ne if ne > 0.1 else n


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
