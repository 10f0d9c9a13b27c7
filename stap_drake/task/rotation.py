"""Rotation vectors (angle-axis ``theta k``) and back, well defined up to 180 deg.

The paper gives the spatial attitude as the equivalent angle-axis about the
base; a scenario writes it as the rotation vector ``[rx, ry, rz] = theta k``
(rad). Errors are always computed from rotation matrices, never as
differences of rotation vectors or of Euler angles.

The maps are compiled (numba): :func:`rotation_vector_into` and
:func:`rotation_matrix_into` are the one implementation, called by the compiled
planner period and, through :func:`rotation_vector` and :func:`rotation_matrix`,
by the Python code. The 3 x 3 products the compiled spatial task needs are here too
(no BLAS in compiled code).
"""

import math

import numpy as np

from stap_drake.numerics.jit import njit


def wrap_angle(a):
    """Wraps an angle (or array of angles) to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


#: Below this angle (rad) the maps use their first-order forms (no division by
#: ``sin theta`` or ``theta^2``). Both forms are accurate to rounding between 1e-12 and
#: 1e-8 (``theta / sin theta`` rounds to 1 there, and the ``theta^2`` terms are below
#: the entries' last bit); 1e-12 is the value the compiled planner period ran with.
_SMALL = 1e-12
#: Above ``pi - _NEAR_PI`` the axis is read from the symmetric part of R.
_NEAR_PI = 1e-3


@njit(cache=True)
def rotation_vector_into(R, out):
    """The rotation vector ``theta k`` of a rotation matrix ``R`` into ``out`` (3,).

    ``theta`` in [0, pi]. Near 180 deg the axis comes from the symmetric part of ``R``
    (accurate there) with the sign of the antisymmetric part; at exactly 180 deg both
    ``k`` and ``-k`` are the same rotation and the one whose largest component is
    positive is returned, so the choice is consistent.
    """
    c = min(1.0, max(-1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    wx = 0.5 * (R[2, 1] - R[1, 2])
    wy = 0.5 * (R[0, 2] - R[2, 0])
    wz = 0.5 * (R[1, 0] - R[0, 1])
    sin_t = math.sqrt(wx * wx + wy * wy + wz * wz)
    # atan2 of (sin, cos) is accurate at every angle (arccos is not near 0 and pi).
    theta = math.atan2(sin_t, c)
    if theta < _SMALL:
        out[0], out[1], out[2] = wx, wy, wz
        return
    if theta < math.pi - _NEAR_PI:
        f = theta / sin_t
        out[0], out[1], out[2] = f * wx, f * wy, f * wz
        return
    # Near pi: (R + R^T) / 2 - cos(theta) I = (1 - cos(theta)) k k^T.
    B = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            B[i, j] = 0.5 * (R[i, j] + R[j, i]) - (c if i == j else 0.0)
    i = 0
    for m in range(1, 3):
        if B[m, m] > B[i, i]:
            i = m
    d = math.sqrt(max(B[i, i], 1e-300) * (1.0 - c))
    k0, k1, k2 = B[0, i] / d, B[1, i] / d, B[2, i] / d
    nk = math.sqrt(k0 * k0 + k1 * k1 + k2 * k2)
    k0, k1, k2 = k0 / nk, k1 / nk, k2 / nk
    s = k0 * wx + k1 * wy + k2 * wz
    if abs(s) > 1e-12:
        sign = 1.0 if s > 0 else -1.0
    else:
        big = 0
        ak = (abs(k0), abs(k1), abs(k2))
        for m in range(1, 3):
            if ak[m] > ak[big]:
                big = m
        kb = (k0, k1, k2)[big]
        sign = -1.0 if kb < 0 else 1.0
    out[0], out[1], out[2] = theta * sign * k0, theta * sign * k1, theta * sign * k2


@njit(cache=True)
def rotation_matrix_into(r, R):
    """The rotation matrix of a rotation vector ``r`` (3,) into ``R`` (3, 3) (Rodrigues,
    ``I + a K + b K^2`` with ``K = [r]x``)."""
    x, y, z = r[0], r[1], r[2]
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < _SMALL:
        a, b = 1.0, 0.5
    else:
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / (theta * theta)
    R[0, 0] = 1.0 - b * (y * y + z * z)
    R[0, 1] = b * x * y - a * z
    R[0, 2] = b * x * z + a * y
    R[1, 0] = b * x * y + a * z
    R[1, 1] = 1.0 - b * (x * x + z * z)
    R[1, 2] = b * y * z - a * x
    R[2, 0] = b * x * z - a * y
    R[2, 1] = b * y * z + a * x
    R[2, 2] = 1.0 - b * (x * x + y * y)


@njit(cache=True)
def mat_vec(M, v):
    """``M v`` for a 3 x 3 ``M`` (no BLAS in the compiled code)."""
    out = np.empty(3)
    for i in range(3):
        out[i] = M[i, 0] * v[0] + M[i, 1] * v[1] + M[i, 2] * v[2]
    return out


@njit(cache=True)
def mat_mat_into(A, B, out):
    """``A B`` of 3 x 3 matrices into ``out``."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def cross_into(a, b, out):
    """``a x b`` of 3-vectors into ``out``."""
    out[0] = a[1] * b[2] - a[2] * b[1]
    out[1] = a[2] * b[0] - a[0] * b[2]
    out[2] = a[0] * b[1] - a[1] * b[0]


def rotation_vector(R) -> np.ndarray:
    """The rotation vector ``theta k`` of a rotation matrix (:func:`rotation_vector_into`).

    Args:
        R: a 3 x 3 rotation matrix.

    Returns:
        The rotation vector (3,), rad, ``theta`` in [0, pi].
    """
    out = np.empty(3)
    rotation_vector_into(np.ascontiguousarray(R, dtype=float), out)
    return out


def rotation_matrix(r) -> np.ndarray:
    """The rotation matrix of a rotation vector ``theta k`` (:func:`rotation_matrix_into`).

    Args:
        r: rotation vector (3,), rad.

    Returns:
        A 3 x 3 rotation matrix.
    """
    R = np.empty((3, 3))
    rotation_matrix_into(np.ascontiguousarray(r, dtype=float), R)
    return R


def attitude_error(r_target, R) -> np.ndarray:
    """Attitude error: the rotation vector of ``R_r R^T`` (world frame), rad.

    Args:
        r_target: target rotation vector (3,).
        R: current rotation matrix.
    """
    return rotation_vector(rotation_matrix(r_target) @ np.asarray(R).T)
