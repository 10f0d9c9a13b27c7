"""Closest points between the arm and spherical obstacles, compiled.

The avoidance needs, every period and per obstacle, the arm point closest to
it, the signed distance, the normal and that point's Jacobian. SceneGraph's
pairwise query gives the first three for any shapes; around it, the Python
of writing the configuration, evaluating the query and reading each pair
back costs ~100 us per obstacle (``benchmarks/``). For the case every
shipped scenario is in, spherical obstacles against an arm made of
capsules, cylinders and spheres, the distances have closed forms, which
this module evaluates in numba on the serial chain of
:mod:`stap_drake.task.chain` (the poses of the arm's bodies and its joint
axes), Jacobians included.

A sphere of centre ``c`` and radius ``r_o`` against, in the geometry's frame G:

- a capsule of radius ``r`` about the segment ``z in [-h, h]``: the closest
  axis point ``a = (0, 0, clamp(c_z, -h, h))``, ``d = |c - a| - r - r_o``;
- a cylinder of radius ``r``, ``z in [-h, h]``: outside, ``q`` the point of
  the solid closest to ``c`` (side, cap or rim), ``d = |c - q| - r_o``; with
  ``c`` inside, ``d = -min(r - rho, h - |c_z|) - r_o`` through the nearer face;
- a sphere of radius ``r``: ``d = |c - o| - r - r_o``.

The normal ``n`` points from the obstacle towards the arm; the witness on the
arm is the arm surface point along ``-n`` from its deepest point, on the
obstacle ``c + r_o n``. The Jacobian of the arm witness ``p`` has, for each
joint before its body, ``a x (p - o)`` (revolute) or ``a`` (prismatic).

:class:`stap_drake.avoidance.clearance.ClearanceModel` uses this when every obstacle
is a sphere and every arm geometry is one of the three shapes on a body of
the chain; otherwise it asks SceneGraph. ``tests/test_clearance.py`` checks
that both give the same closest points.
"""

from __future__ import annotations

import math

import numpy as np

from stap_drake.numerics.jit import njit
from stap_drake.task.chain import add_point_jacobian, chain_frames, compose

GEOM_SPHERE, GEOM_CAPSULE, GEOM_CYLINDER = 0, 1, 2


@njit(cache=True)
def _sphere_vs(kind, r, h, cG, r_o, qG, nG):
    """Signed distance of a sphere (centre ``cG`` in G, radius ``r_o``) from one arm
    shape; writes the arm witness ``qG`` and the normal ``nG`` (obstacle -> arm) in G."""
    x, y, z = cG[0], cG[1], cG[2]
    if kind == GEOM_CYLINDER:
        rho = math.hypot(x, y)
        if rho > 0.0:
            ux, uy = x / rho, y / rho
        else:
            ux, uy = 1.0, 0.0
        inside = rho <= r and abs(z) <= h
        if inside:
            side, cap = r - rho, h - abs(z)
            sz = 1.0 if z >= 0.0 else -1.0
            if side < cap:
                qG[0], qG[1], qG[2] = r * ux, r * uy, z
                nG[0], nG[1], nG[2] = -ux, -uy, 0.0
                return -side - r_o
            qG[0], qG[1], qG[2] = x, y, sz * h
            nG[0], nG[1], nG[2] = 0.0, 0.0, -sz
            return -cap - r_o
        rr = min(rho, r)
        qG[0], qG[1], qG[2] = rr * ux, rr * uy, min(max(z, -h), h)
        dx, dy, dz = qG[0] - x, qG[1] - y, qG[2] - z
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        nG[0], nG[1], nG[2] = dx / dist, dy / dist, dz / dist
        return dist - r_o
    # Capsule (segment on z in [-h, h]) or sphere (h = 0).
    az = min(max(z, -h), h) if kind == GEOM_CAPSULE else 0.0
    dx, dy, dz = -x, -y, az - z
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    if dist > 0.0:
        nG[0], nG[1], nG[2] = dx / dist, dy / dist, dz / dist
    else:  # the centre on the axis: any direction across it
        nG[0], nG[1], nG[2] = 1.0, 0.0, 0.0
    qG[0] = -r * nG[0]
    qG[1] = -r * nG[1]
    qG[2] = az - r * nG[2]
    return dist - r - r_o


@njit(cache=True)
def _geometry_frames(q, A, axis, kind, qidx, geo_k, geo_XMB, geo_XBG):
    """The chain's joint axes and origins and every arm geometry's body and shape pose
    in the world: ``(a_W, o_W, X_WB, X_WG)``."""
    K = A.shape[0]
    T_M = np.empty((K, 4, 4))
    a_W = np.empty((K, 3))
    o_W = np.empty((K, 3))
    chain_frames(q, A, axis, kind, qidx, T_M, a_W, o_W)
    G = geo_k.shape[0]
    X_WB = np.empty((G, 4, 4))
    X_WG = np.empty((G, 4, 4))
    for g in range(G):
        k = geo_k[g]
        if k < 0:
            X_WB[g] = geo_XMB[g]
        else:
            compose(T_M[k], geo_XMB[g], X_WB[g])
        compose(X_WB[g], geo_XBG[g], X_WG[g])
    return a_W, o_W, X_WB, X_WG


@njit(cache=True)
def _sphere_vs_world(X, centre, radius, kind, r, h, qW, nW, scratch):
    """:func:`_sphere_vs` for a shape at the world pose ``X``: writes the arm witness
    ``qW`` and the normal ``nW`` in the world and returns the signed distance
    (``scratch``: a 3 x 3 work array, so that the loops over pairs do not allocate)."""
    cG, qG, nG = scratch[0], scratch[1], scratch[2]
    d0, d1, d2 = centre[0] - X[0, 3], centre[1] - X[1, 3], centre[2] - X[2, 3]
    for j in range(3):
        cG[j] = X[0, j] * d0 + X[1, j] * d1 + X[2, j] * d2
    d = _sphere_vs(kind, r, h, cG, radius, qG, nG)
    for j in range(3):
        qW[j] = X[j, 0] * qG[0] + X[j, 1] * qG[1] + X[j, 2] * qG[2] + X[j, 3]
        nW[j] = X[j, 0] * nG[0] + X[j, 1] * nG[1] + X[j, 2] * nG[2]
    return d


@njit(cache=True)
def _point_jacobian(last, p, qidx, kind, a_W, o_W, out):
    """Adds to ``out`` (3 x s) the Jacobian of the world point ``p`` on the body after
    the chain's joints ``0..last`` (:func:`stap_drake.task.chain.add_point_jacobian`)."""
    add_point_jacobian(last, p, qidx, kind, a_W, o_W, out, 0)


@njit(cache=True)
def sphere_clearance(
    q,
    A,
    axis,
    kind,
    qidx,
    geo_k,
    geo_XMB,
    geo_XBG,
    geo_kind,
    geo_r,
    geo_h,
    centres,
    radii,
    max_distance,
    out_d,
    out_g,
    out_pA,
    out_pB,
    out_n,
    out_J,
    out_xB,
    out_pBA,
):
    """Per obstacle (row of ``centres``, ``radii``) the closest arm geometry.

    Writes, per obstacle i: ``out_d[i]`` the signed distance (inf if no
    geometry is within ``max_distance``), ``out_g[i]`` the geometry's index
    (-1: none; ties go to the lower index), the witnesses ``out_pA`` (arm) and
    ``out_pB`` (obstacle) and normal ``out_n`` in the world, ``out_J[i]`` the
    3 x s Jacobian of the arm witness, ``out_xB`` the x axis of its body in
    the world and ``out_pBA`` the witness in the body's frame.
    """
    s = q.shape[0]
    a_W, o_W, X_WB, X_WG = _geometry_frames(q, A, axis, kind, qidx, geo_k, geo_XMB, geo_XBG)
    G = geo_k.shape[0]
    m = centres.shape[0]
    qW = np.empty(3)
    nW = np.empty(3)
    work = np.empty((3, 3))
    for i in range(m):
        best = np.inf
        best_g = -1
        bq = np.empty(3)
        bn = np.empty(3)
        for g in range(G):
            d = _sphere_vs_world(
                X_WG[g], centres[i], radii[i], geo_kind[g], geo_r[g], geo_h[g], qW, nW, work
            )
            if d <= max_distance and d < best:
                best, best_g = d, g
                bq[:] = qW
                bn[:] = nW
        out_d[i] = best
        out_g[i] = best_g
        out_J[i] = 0.0
        if best_g < 0:
            continue
        XB = X_WB[best_g]
        for j in range(3):
            out_pA[i, j] = bq[j]
            out_n[i, j] = bn[j]
            out_pB[i, j] = centres[i, j] + radii[i] * bn[j]
            out_xB[i, j] = XB[j, 0]
        for j in range(3):
            out_pBA[i, j] = (
                XB[0, j] * (bq[0] - XB[0, 3])
                + XB[1, j] * (bq[1] - XB[1, 3])
                + XB[2, j] * (bq[2] - XB[2, 3])
            )
        _point_jacobian(geo_k[best_g], bq, qidx, kind, a_W, o_W, out_J[i])
    return s


@njit(cache=True)
def _escape(n, axis, p_A, row, P, out):
    """:func:`stap_drake.avoidance.directions.escape_direction` into ``out``; False where it
    would need its last resort (an SVD), which the caller then computes."""
    nn = np.empty(3)
    for i in range(3):
        nn[i] = P[i, 0] * n[0] + P[i, 1] * n[1] + P[i, 2] * n[2]
    norm = math.sqrt(nn[0] ** 2 + nn[1] ** 2 + nn[2] ** 2)
    if norm > 0.3:
        for i in range(3):
            out[i] = nn[i] / norm
        return True
    la = max(math.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2), 1e-12)
    a = axis / la
    Q = np.empty((3, 3))  # P (I - a a^T)
    for i in range(3):
        for j in range(3):
            Q[i, j] = P[i, j] - (P[i, 0] * a[0] + P[i, 1] * a[1] + P[i, 2] * a[2]) * a[j]
    side = np.empty(3)
    for i in range(3):
        side[i] = (
            Q[i, 0] * (p_A[0] - row[0]) + Q[i, 1] * (p_A[1] - row[1]) + Q[i, 2] * (p_A[2] - row[2])
        )
    ns = math.sqrt(side[0] ** 2 + side[1] ** 2 + side[2] ** 2)
    if ns > 1e-6:
        for i in range(3):
            out[i] = side[i] / ns
        return True
    w = np.empty(3)
    for i in range(3):
        w[i] = Q[i, 0] * row[3] + Q[i, 1] * row[4] + Q[i, 2] * row[5]
    nw = math.sqrt(w[0] ** 2 + w[1] ** 2 + w[2] ** 2)
    if nw > 1e-12:
        for i in range(3):
            out[i] = -w[i] / nw
        return True
    return False


@njit(cache=True)
def stacked_rows(
    d, g, p_A, n, J, x_B, rows, B, P, unit, d_m, robust, max_gain, priority_fraction,
    speed_factor, min_speed, J_out, x_out, scalars,
):  # fmt: skip
    """The robust and literal forms' :meth:`stap_drake.avoidance.forms.Avoidance.rows`
    on the arrays of :func:`sphere_clearance`.

    Writes the close points' stacked rows into ``J_out`` ((r m) x s) and
    ``x_out`` (r m), and ``scalars = [k_o max, clearance, priority]``; returns
    the number of close points, or -1 where an escape direction needs the
    reference's last resort (the caller then uses the reference).
    """
    m = d.shape[0]
    r = B.shape[1]
    s = J.shape[2]
    clearance = np.inf
    for i in range(m):
        if g[i] >= 0:
            clearance = min(clearance, d[i])
    count = 0
    k_max = 0.0
    priority = 0.0
    e = np.empty(3)
    for i in range(m):
        if g[i] < 0 or d[i] >= d_m:
            continue
        di = d[i]
        if robust:
            k_lit = (d_m / max(di, 1e-9)) ** 2 - 1.0 if di > 0 else np.inf
            k_o = max_gain * math.tanh(k_lit / max_gain)
            frac = min(max(1.0 - di / (priority_fraction * d_m), 0.0), 1.0)
            priority = max(priority, frac * frac)
        else:
            k_o = (d_m / max(di, 1e-9)) ** 2 - 1.0
        if not _escape(n[i], x_B[i], p_A[i], rows[i], P, e):
            return -1
        v = math.sqrt(rows[i, 3] ** 2 + rows[i, 4] ** 2 + rows[i, 5] ** 2)
        speed = max(speed_factor * v, min_speed)
        for a in range(r):
            x_out[count * r + a] = k_o * (
                (B[0, a] * speed * e[0] + B[1, a] * speed * e[1] + B[2, a] * speed * e[2]) / unit
            )
            for j in range(s):
                J_out[count * r + a, j] = (
                    B[0, a] * J[i, 0, j] + B[1, a] * J[i, 1, j] + B[2, a] * J[i, 2, j]
                ) / unit
        count += 1
        k_max = max(k_max, k_o)
    scalars[0] = k_max
    scalars[1] = clearance
    scalars[2] = priority
    return count


@njit(cache=True)
def sphere_pairs(
    q,
    A,
    axis,
    kind,
    qidx,
    geo_k,
    geo_XMB,
    geo_XBG,
    geo_kind,
    geo_r,
    geo_h,
    centres,
    radii,
    max_distance,
    out_d,
    out_pA,
    out_n,
    out_J,
):
    """Every (obstacle, arm geometry) pair: :func:`sphere_clearance` without the minimum.

    Writes, per obstacle i and arm geometry g: ``out_d[i, g]`` the signed distance (inf
    beyond ``max_distance``), the arm witness ``out_pA[i, g]`` and the normal
    ``out_n[i, g]`` (obstacle -> arm) in the world and ``out_J[i, g]`` the 3 x s
    Jacobian of the arm witness (zero beyond ``max_distance``). Each pair's distance,
    witness and normal are continuous in ``q`` and the obstacle's centre wherever the
    centre is off the shape's axis, so rows built on them do not jump where the pair
    closest to an obstacle changes.
    """
    a_W, o_W, X_WB, X_WG = _geometry_frames(q, A, axis, kind, qidx, geo_k, geo_XMB, geo_XBG)
    G = geo_k.shape[0]
    m = centres.shape[0]
    qW = np.empty(3)
    nW = np.empty(3)
    work = np.empty((3, 3))
    for i in range(m):
        for g in range(G):
            d = _sphere_vs_world(
                X_WG[g], centres[i], radii[i], geo_kind[g], geo_r[g], geo_h[g], qW, nW, work
            )
            out_J[i, g] = 0.0
            if not d <= max_distance:
                out_d[i, g] = np.inf
                continue
            out_d[i, g] = d
            for j in range(3):
                out_pA[i, g, j] = qW[j]
                out_n[i, g, j] = nW[j]
            _point_jacobian(geo_k[g], qW, qidx, kind, a_W, o_W, out_J[i, g])
    return G
