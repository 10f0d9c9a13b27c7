"""The world model's bodies: the arm (welded) and one free body per obstacle.

One function adds them to a plant, for two users: the clearance queries
(:class:`stap_drake.avoidance.clearance.ClearanceModel`, SceneGraph signed
distances between the arm's and the obstacles' collision geometry) and the
visualisation (:mod:`stap_drake.scene`: Meshcat shows the measured arm and the
obstacles). The obstacles are free bodies whose poses are set from their rows;
nothing in this plant is simulated.
"""

import numpy as np
from pydrake.geometry import Box as DrakeBox
from pydrake.geometry import Capsule as DrakeCapsule
from pydrake.geometry import Cylinder as DrakeCylinder
from pydrake.geometry import Sphere as DrakeSphere
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.plant import CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import SpatialInertia

from stap_drake.models import add_arm
from stap_drake.sources.config import Capsule, Cylinder

OBSTACLE_RGBA = np.array([0.85, 0.25, 0.2, 0.8])


def obstacle_geometry(spec):
    """The Drake shape of an obstacle's ``shape`` field and its pose in the obstacle's body.

    Args:
        spec: a scenario ``Sphere``, ``Cylinder`` (axis world z) or ``Capsule``
            (axis ``spec.axis``).

    Returns:
        ``(shape, X_BG)``: a ``pydrake.geometry`` shape and a ``RigidTransform`` (the
        body never rotates, so ``X_BG`` fixes the axis in the world).
    """
    if isinstance(spec, Capsule):
        axis = np.asarray(spec.axis, dtype=float)
        R = RotationMatrix.MakeFromOneVector(axis / np.linalg.norm(axis), 2)
        return DrakeCapsule(spec.radius_m, spec.length_m), RigidTransform(R, np.zeros(3))
    if isinstance(spec, Cylinder):
        return DrakeCylinder(spec.radius_m, spec.length_m), RigidTransform()
    return DrakeSphere(spec.radius_m), RigidTransform()


def populate_scene(plant: MultibodyPlant, model: str, obstacles):
    """Adds the arm (welded) and one free body per obstacle to ``plant``.

    Args:
        plant: the plant to add to (not yet finalized).
        model: the arm's model name (``Scenario.model``).
        obstacles: the obstacle specs (``Scenario.obstacles``): names and shapes.

    Returns:
        ``(arm_instance, obstacle_bodies)``.
    """
    arm = add_arm(plant, model)
    bodies = []
    for o in obstacles:
        instance = plant.AddModelInstance(f"obstacle_{o.name}")
        body = plant.AddRigidBody(
            o.name, instance, SpatialInertia.SolidSphereWithMass(1.0, o.shape.radius_m)
        )
        shape, X_BG = obstacle_geometry(o.shape)
        plant.RegisterVisualGeometry(body, X_BG, shape, o.name, OBSTACLE_RGBA)
        plant.RegisterCollisionGeometry(body, X_BG, shape, o.name, CoulombFriction(0.5, 0.5))
        bodies.append(body)
    return arm, bodies


def arm_indices(plant: MultibodyPlant, arm, kind: str) -> list:
    """The indices of the arm's joints' ``kind`` ("positions" or "velocities") in the
    full (arm + obstacles) plant, in joint order."""
    out = []
    for ji in plant.GetJointIndices(arm):
        joint = plant.get_joint(ji)
        if kind == "positions":
            start, count = joint.position_start(), joint.num_positions()
        else:
            start, count = joint.velocity_start(), joint.num_velocities()
        out.extend(range(start, start + count))
    return out


#: The rotation taking a capsule's axis (z) onto a box's x, y or z axis.
_AXIS_ROTATIONS = (
    RotationMatrix.MakeYRotation(0.5 * np.pi),
    RotationMatrix.MakeXRotation(-0.5 * np.pi),
    RotationMatrix(),
)


def capsule_of(shape, X_BG, boxes: bool = True):
    """An arm shape's axis and radius ``(X_BC, half_length, radius)`` in its body's frame
    (the axis along the z of ``X_BC``), or None for a shape without one.

    A capsule and a cylinder are themselves, a sphere has length 0. With ``boxes`` a box
    is bounded by the cylinder round its longest edge through its centre, as long as
    that edge, with the half diagonal of the other two edges as its radius: the box lies
    inside it, so a distance to that cylinder is a lower bound on the distance to the
    box, short of it by at most the half diagonal less the half edge (0.41 of it for a
    square section) on the side faces and exact on the end faces. The compiled query
    takes it as that cylinder; the self-collision and sweep rows take every cylinder as
    the capsule through its end circles' centres.
    """
    if isinstance(shape, DrakeCapsule | DrakeCylinder):
        return X_BG, 0.5 * shape.length(), shape.radius()
    if isinstance(shape, DrakeSphere):
        return X_BG, 0.0, shape.radius()
    if boxes and isinstance(shape, DrakeBox):
        size = np.array([shape.width(), shape.depth(), shape.height()])
        k = int(np.argmax(size))
        rest = np.delete(size, k)
        X_BC = X_BG @ RigidTransform(_AXIS_ROTATIONS[k], np.zeros(3))
        return X_BC, 0.5 * size[k], 0.5 * float(np.hypot(*rest))
    return None


def arm_shapes(arm_ids, geometry_body, inspector) -> list:
    """The arm's shapes as capsules (:func:`capsule_of`: a cylinder, or a box's bounding
    one, as the capsule through its end circles' centres) as ``(body, ends
    (3 x 2) in the body, radius, geometry id)``.

    In model order (bodies, then geometry ids): the QP sees the rows built on them in a
    fixed order whatever the order of ``arm_ids``.
    """
    out = []
    for gid in sorted(arm_ids, key=lambda g: g.get_value()):
        body, X_BG = geometry_body[gid]
        capsule = capsule_of(inspector.GetShape(gid), X_BG)
        if capsule is None:
            continue
        X_BC, half, radius = capsule
        ends = np.column_stack([X_BC @ [0.0, 0.0, -half], X_BC @ [0.0, 0.0, half]])
        out.append((body, ends, radius, gid))
    out.sort(key=lambda e: int(e[0].index()))
    return out
