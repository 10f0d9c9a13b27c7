"""The arm's own pairs of shapes, compiled: the distance between two capsule axes on the
serial chain and the Jacobian of their closest material points (the self-collision
dampers, :mod:`stap_drake.avoidance.limits.selfcollision`)."""

from __future__ import annotations

import math

import numpy as np

from stap_drake.avoidance.spheres import _geometry_frames, _point_jacobian
from stap_drake.numerics.jit import njit


@njit(cache=True)
def _segment_params(p0, p1, q0, q1):
    """The parameters ``(s, t)`` in [0, 1] of the closest points of the segments
    ``[p0, p1]`` and ``[q0, q1]`` (:func:`stap_drake.avoidance.limits.selfcollision.
    segment_closest`, compiled)."""
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = d1 @ d1
    e = d2 @ d2
    f = d2 @ r
    eps = 1e-18
    if a <= eps and e <= eps:
        return 0.0, 0.0
    if a <= eps:
        return 0.0, min(max(f / e, 0.0), 1.0)
    c = d1 @ r
    if e <= eps:
        return min(max(-c / a, 0.0), 1.0), 0.0
    b = d1 @ d2
    den = a * e - b * b
    s = min(max((b * f - c * e) / den, 0.0), 1.0) if den > eps else 0.0
    t = (b * s + f) / e
    if t < 0.0:
        t = 0.0
        s = min(max(-c / a, 0.0), 1.0)
    elif t > 1.0:
        t = 1.0
        s = min(max((b - c) / a, 0.0), 1.0)
    return s, t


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
    ends = np.empty((geo_k.shape[0], 2, 3))
    for g in range(geo_k.shape[0]):
        for j in range(3):
            ends[g, 0, j] = X_WG[g, j, 3] - geo_h[g] * X_WG[g, j, 2]
            ends[g, 1, j] = X_WG[g, j, 3] + geo_h[g] * X_WG[g, j, 2]
    xa = np.empty(3)
    xb = np.empty(3)
    Jb = np.empty((3, q.shape[0]))
    for k in range(pairs.shape[0]):
        a, b = pairs[k, 0], pairs[k, 1]
        s, t = _segment_params(ends[a, 0], ends[a, 1], ends[b, 0], ends[b, 1])
        for j in range(3):
            xa[j] = (1.0 - s) * ends[a, 0, j] + s * ends[a, 1, j]
            xb[j] = (1.0 - t) * ends[b, 0, j] + t * ends[b, 1, j]
        gap = xa - xb
        dist = math.sqrt(gap @ gap)
        if dist > 1e-12:
            for j in range(3):
                out_n[k, j] = gap[j] / dist
        else:
            out_n[k, 0], out_n[k, 1], out_n[k, 2] = 1.0, 0.0, 0.0
        out_d[k] = dist - geo_r[a] - geo_r[b]
        out_J[k] = 0.0
        if not out_d[k] <= max_distance:
            continue
        _point_jacobian(geo_k[a], xa, qidx, kind, a_W, o_W, out_J[k])
        Jb[:] = 0.0
        _point_jacobian(geo_k[b], xb, qidx, kind, a_W, o_W, Jb)
        out_J[k] -= Jb
    return pairs.shape[0]
