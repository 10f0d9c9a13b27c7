"""Self-collision dampers: a velocity damper per pair of the arm's own shapes.

The pairs are the arm's capsules (cylinders as capsules, spheres as capsules of length
0: :meth:`ClearanceModel.arm_segments`) on different bodies that SceneGraph's collision
filters do not exclude (MultibodyPlant filters the bodies a joint connects, the adjacent
links), less those already within the safety distance in the zero configuration or
in the first configuration the avoidance sees (a model's overlapping neighbours: its
shapes were drawn to touch there, or a bent wrist overlaps its neighbours' capsules:
the iiwa14's start posture in diagrams/iiwa_moving.yaml has one such pair at
-8.4 mm). Per pair the
closest points ``p_a``, ``p_b`` of the two axes give ``d = |p_a - p_b| - r_a - r_b``, the
normal ``n = (p_a - p_b) / |p_a - p_b|`` (b -> a) and the separation rate
``d' = n^T (J_a - J_b) qdot``, with ``J_a``, ``J_b`` the Jacobians of the two material
points (on a rigid axis, the ends' Jacobians interpolated). The row is the contact
damper's with the other link as the obstacle:

    n^T (J_a - J_b) qdot >= -allowance(d),

with the fixed safety distance ``damper_safety_m`` (both sides are the arm's own: no
obstacle speed to grow with).
"""

import numpy as np

from stap_drake.avoidance.limits import braking
from stap_drake.avoidance.limits.contact import RowBuilder


def segment_closest(p0, p1, q0, q1):
    """The closest points of the segments ``[p0, p1]`` and ``[q0, q1]``: their parameters
    ``(s, t)`` in [0, 1] (Ericson, Real-Time Collision Detection, 5.1.9)."""
    d1, d2, r = p1 - p0, q1 - q0, p0 - q0
    a, e, f = float(d1 @ d1), float(d2 @ d2), float(d2 @ r)
    eps = 1e-18
    if a <= eps and e <= eps:
        return 0.0, 0.0
    if a <= eps:
        return 0.0, min(max(f / e, 0.0), 1.0)
    c = float(d1 @ r)
    if e <= eps:
        return min(max(-c / a, 0.0), 1.0), 0.0
    b = float(d1 @ d2)
    den = a * e - b * b
    s = min(max((b * f - c * e) / den, 0.0), 1.0) if den > eps else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        t, s = 0.0, min(max(-c / a, 0.0), 1.0)
    elif t > 1.0:
        t, s = 1.0, min(max((b - c) / a, 0.0), 1.0)
    return s, t


def pair_geometry(seg_a, seg_b):
    """``(d, n, J)`` of two arm shapes ``(p_W (2 x 3), J_W (2 x 3 x s), radius)``: the
    signed distance (m), the unit normal b -> a (world) and ``J_a - J_b`` (3 x s) of the
    closest material points."""
    (pa, Ja, ra), (pb, Jb, rb) = seg_a, seg_b
    s, t = segment_closest(pa[0], pa[1], pb[0], pb[1])
    xa = (1.0 - s) * pa[0] + s * pa[1]
    xb = (1.0 - t) * pb[0] + t * pb[1]
    gap = xa - xb
    dist = float(np.linalg.norm(gap))
    n = gap / dist if dist > 1e-12 else np.array([1.0, 0.0, 0.0])
    J = (1.0 - s) * Ja[0] + s * Ja[1] - (1.0 - t) * Jb[0] - t * Jb[1]
    return dist - ra - rb, n, J


def self_pairs(model, p) -> list:
    """The pairs the dampers watch (module docstring): :meth:`ClearanceModel.self_pair_ids`
    less those within ``damper_safety_m`` in the zero configuration."""
    ids = model.self_pair_ids()
    d, _, _ = model.self_clearance(np.zeros(model.plant.num_positions(model.arm)), ids)
    return [pair for pair, dist in zip(ids, d, strict=True) if dist > p.damper_safety_m]


def apart_at(model, pairs, q, p) -> list:
    """The ``pairs`` farther apart than ``damper_safety_m`` at the configuration ``q``
    (the first one the avoidance sees: pairs within it there are the model's own
    overlaps in that posture, as MoveIt drops the pairs in contact in its default
    state)."""
    d, _, _ = model.self_clearance(q, pairs)
    return [pair for pair, dist in zip(pairs, d, strict=True) if dist > p.damper_safety_m]


def self_dampers(model, pairs, q, space, p, band=None, qdot=None):
    """The self-collision dampers: rows ``(G, h)`` of ``G qdot >= h`` (task units).

    Args:
        model: the clearance model.
        pairs: the watched pairs (:func:`self_pairs`).
        q: the joint positions (rad).
        space: the arm's directions (:class:`.space.ArmSpace`).
        p: the planner parameters.
        band, qdot: the joints' acceleration band and velocities: with
            ``damper_brake: capacity`` the braking barrier of :mod:`.braking` (no
            obstacle acceleration: both sides are the arm's); None: the constant profile.

    Returns:
        ``(G, h, clearance, (d, d_s, closing))``: one row per pair within
        ``damper_influence_m`` (scaled by its :func:`.contact.danger_weight`), the
        smallest distance over the watched pairs (m, inf without any), and per row the
        pair's distance, safety distance (m) and closing speed (m/s).
    """
    B = space.B
    d, n, J = model.self_clearance(q, pairs, p.damper_influence_m)
    rows = RowBuilder(space, p, band, qdot)
    bias = np.zeros(len(d))
    if rows.capacity_mode:
        step = braking.BIAS_STEP_S
        d_minus = model.self_clearance(q - step * qdot, pairs, 0.0)[0]
        d_plus = model.self_clearance(q + step * qdot, pairs, 0.0)[0]
        bias = braking.second_difference(d_minus, d, d_plus, step)
    for k in np.nonzero(d < p.damper_influence_m)[0]:
        n_hat = B.T @ n[k]
        n_hat = n_hat / max(np.linalg.norm(n_hat), 1e-12)
        rows.add(n_hat @ (B.T @ J[k]), d[k], 0.0, 0.0, bias[k], own=True)
    return rows.G, rows.h, float(d.min()) if len(d) else np.inf, rows.info
