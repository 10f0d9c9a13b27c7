"""Bounding spheres for the clearance model's culling: an obstacle whose spheres are all
farther from the arm's than the query's reach cannot hold a pair within it."""

import numpy as np
from pydrake.geometry import Box, Capsule, Cylinder, Ellipsoid, Sphere

from stap_drake.numerics.jit import njit


def widening(rows, radii, out=None) -> np.ndarray:
    """Per obstacle, how much its row's radius exceeds its geometry's ``radii`` (m, >= 0).

    A perception source reports an uncertain obstacle with a larger radius
    (``perception``'s margins); every clearance query measures against the geometry
    grown by this much, a Minkowski sum with a ball: the signed distance falls by it
    and the obstacle's witness point moves out along the normal. ``rows``: one
    ``[p_WO (3), v_WO (3), radius]`` row per obstacle; ``out``: a buffer to fill.
    :func:`widening_into` is the same on arrays, for compiled callers.
    """
    rows = np.asarray(rows, dtype=float)
    if out is None:
        out = np.empty(rows.shape[0])
    return widening_into(rows, np.asarray(radii, dtype=float), out)


@njit(cache=True)
def widening_into(rows, radii, out):
    """:func:`widening` into ``out`` (a NaN radius stays NaN); returns ``out``."""
    for i in range(rows.shape[0]):
        grown = rows[i, 6] - radii[i]
        out[i] = 0.0 if grown < 0.0 else grown
    return out


def bounding_radius(shape) -> float:
    """Radius of a sphere about the geometry's origin that holds ``shape`` (inf: unknown)."""
    if isinstance(shape, Sphere):
        return shape.radius()
    if isinstance(shape, Capsule):
        return 0.5 * shape.length() + shape.radius()
    if isinstance(shape, Cylinder):
        return float(np.hypot(0.5 * shape.length(), shape.radius()))
    if isinstance(shape, Box):
        return 0.5 * float(np.linalg.norm([shape.width(), shape.depth(), shape.height()]))
    if isinstance(shape, Ellipsoid):
        return max(shape.a(), shape.b(), shape.c())
    return np.inf


def arm_bounding_radius(plant, arm, arm_ids, inspector) -> float:
    """Radius of a sphere about the world origin holding the arm's geometry in any configuration.

    Along the chain from the world to a body, each revolute or weld joint
    keeps the child's origin within ``|p_PF| + |p_CM|`` (its frames' offsets)
    of the parent's: the sum over the chain plus the geometry's own sphere
    bounds every point. Any other joint type (or a floating arm): inf.
    """
    joint_of_child = {}
    for ji in plant.GetJointIndices(arm):
        joint = plant.get_joint(ji)
        if joint.type_name() not in ("revolute", "weld"):
            return np.inf
        joint_of_child[joint.child_body().index()] = joint
    world = plant.world_body().index()

    def reach(body_index) -> float:
        total = 0.0
        while body_index != world:
            joint = joint_of_child.get(body_index)
            if joint is None:
                return np.inf
            total += np.linalg.norm(joint.frame_on_parent().GetFixedPoseInBodyFrame().translation())
            total += np.linalg.norm(joint.frame_on_child().GetFixedPoseInBodyFrame().translation())
            body_index = joint.parent_body().index()
        return total

    radius = 0.0
    for gid in arm_ids:
        body = plant.GetBodyFromFrameId(inspector.GetFrameId(gid))
        X_BG = inspector.GetPoseInFrame(gid)
        radius = max(
            radius,
            reach(body.index())
            + np.linalg.norm(X_BG.translation())
            + bounding_radius(inspector.GetShape(gid)),
        )
    return float(radius)
