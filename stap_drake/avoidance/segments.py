"""The arm's own pairs of shapes, compiled: the distance between two capsule axes on the
serial chain and the Jacobian of their closest material points (the self-collision
dampers, :mod:`stap_drake.avoidance.limits.selfcollision`)."""

from __future__ import annotations

import math

import numpy as np

from stap_drake.avoidance.spheres import _geometry_frames, _point_jacobian
from stap_drake.numerics.jit import njit


@njit(cache=True)
def _segment_params(ends, a, b):
    """The parameters ``(s, t)`` in [0, 1] of the closest points of the axes of shapes
    ``a`` and ``b`` (rows of :func:`axis_ends`): :func:`stap_drake.avoidance.limits.
    selfcollision.segment_closest`, compiled, on scalars (no temporaries)."""
    d1x, d1y, d1z = (
        ends[a, 1, 0] - ends[a, 0, 0],
        ends[a, 1, 1] - ends[a, 0, 1],
        ends[a, 1, 2] - ends[a, 0, 2],
    )
    d2x, d2y, d2z = (
        ends[b, 1, 0] - ends[b, 0, 0],
        ends[b, 1, 1] - ends[b, 0, 1],
        ends[b, 1, 2] - ends[b, 0, 2],
    )
    rx, ry, rz = (
        ends[a, 0, 0] - ends[b, 0, 0],
        ends[a, 0, 1] - ends[b, 0, 1],
        ends[a, 0, 2] - ends[b, 0, 2],
    )
    a_ = d1x * d1x + d1y * d1y + d1z * d1z
    e = d2x * d2x + d2y * d2y + d2z * d2z
    f = d2x * rx + d2y * ry + d2z * rz
    eps = 1e-18
    if a_ <= eps and e <= eps:
        return 0.0, 0.0
    if a_ <= eps:
        return 0.0, min(max(f / e, 0.0), 1.0)
    c = d1x * rx + d1y * ry + d1z * rz
    if e <= eps:
        return min(max(-c / a_, 0.0), 1.0), 0.0
    bb = d1x * d2x + d1y * d2y + d1z * d2z
    den = a_ * e - bb * bb
    s = min(max((bb * f - c * e) / den, 0.0), 1.0) if den > eps else 0.0
    t = (bb * s + f) / e
    if t < 0.0:
        t = 0.0
        s = min(max(-c / a_, 0.0), 1.0)
    elif t > 1.0:
        t = 1.0
        s = min(max((bb - c) / a_, 0.0), 1.0)
    return s, t


@njit(cache=True)
def axis_ends(X_WG, geo_h):
    """The two ends (world) of every arm shape's axis: ``(G, 2, 3)`` (a sphere's are its
    centre twice)."""
    ends = np.empty((X_WG.shape[0], 2, 3))
    for g in range(X_WG.shape[0]):
        for j in range(3):
            ends[g, 0, j] = X_WG[g, j, 3] - geo_h[g] * X_WG[g, j, 2]
            ends[g, 1, j] = X_WG[g, j, 3] + geo_h[g] * X_WG[g, j, 2]
    return ends


@njit(cache=True)
def segment_gap(ends, a, b, xa, xb, n):
    """The distance between the axes of shapes ``a`` and ``b`` (rows of
    :func:`axis_ends`): writes their closest points ``xa``, ``xb`` and the unit normal
    ``n`` (b -> a; x where the axes meet) and returns ``|xa - xb|`` (m)."""
    s, t = _segment_params(ends, a, b)
    for j in range(3):
        xa[j] = (1.0 - s) * ends[a, 0, j] + s * ends[a, 1, j]
        xb[j] = (1.0 - t) * ends[b, 0, j] + t * ends[b, 1, j]
    dist = math.sqrt((xa[0] - xb[0]) ** 2 + (xa[1] - xb[1]) ** 2 + (xa[2] - xb[2]) ** 2)
    if dist > 1e-12:
        for j in range(3):
            n[j] = (xa[j] - xb[j]) / dist
    else:
        n[0], n[1], n[2] = 1.0, 0.0, 0.0
    return dist


@njit(cache=True)
def self_clearance(
    q, A, axis, kind, qidx, geo_k, geo_XMB, geo_XBG, geo_r, geo_h, pairs, max_distance,
    out_d, out_n, out_J,
):  # fmt: skip
    """Per pair ``(a, b)`` of arm geometries (rows of ``pairs``; capsules, cylinders as
    capsules, spheres as capsules of length 0) the signed distance ``out_d`` between
    them, the normal ``out_n`` (b -> a, world) and ``out_J`` the 3 x s Jacobian
    ``J_a - J_b`` of the closest material points (zero beyond ``max_distance``)."""
    a_W, o_W, X_WB, X_WG = _geometry_frames(q, A, axis, kind, qidx, geo_k, geo_XMB, geo_XBG)
    ends = axis_ends(X_WG, geo_h)
    xa = np.empty(3)
    xb = np.empty(3)
    Jb = np.empty((3, q.shape[0]))
    for k in range(pairs.shape[0]):
        a, b = pairs[k, 0], pairs[k, 1]
        out_d[k] = segment_gap(ends, a, b, xa, xb, out_n[k]) - geo_r[a] - geo_r[b]
        out_J[k] = 0.0
        if not out_d[k] <= max_distance:
            continue
        _point_jacobian(geo_k[a], xa, qidx, kind, a_W, o_W, out_J[k])
        Jb[:] = 0.0
        _point_jacobian(geo_k[b], xb, qidx, kind, a_W, o_W, Jb)
        out_J[k] -= Jb
    return pairs.shape[0]


@njit(cache=True)
def segment_frames(q, A, axis, kind, qidx, geo_k, geo_XMB, geo_XBG, geo_h, out_p, out_J):
    """Every arm shape's axis ends (world, ``out_p``: G x 2 x 3) and their translational
    Jacobians (``out_J``: G x 2 x 3 x s), for :meth:`ClearanceModel.arm_segments`."""
    a_W, o_W, _, X_WG = _geometry_frames(q, A, axis, kind, qidx, geo_k, geo_XMB, geo_XBG)
    ends = axis_ends(X_WG, geo_h)
    for g in range(geo_k.shape[0]):
        for e in range(2):
            out_p[g, e] = ends[g, e]
            out_J[g, e] = 0.0
            _point_jacobian(geo_k[g], ends[g, e], qidx, kind, a_W, o_W, out_J[g, e])
