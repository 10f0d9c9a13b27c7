"""Rotation vectors (angle-axis ``theta k``) and back, well defined up to 180 deg.

The paper gives the spatial attitude as the equivalent angle-axis about the
base; a scenario writes it as the rotation vector ``[rx, ry, rz] = theta k``
(rad). Errors are always computed from rotation matrices, never as
differences of rotation vectors or of Euler angles.
"""

import math

import numpy as np


def wrap_angle(a):
    """Wraps an angle (or array of angles) to (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2.0 * np.pi)


#: Below this angle (rad) the series forms are used (no division by sin).
_SMALL = 1e-8
#: Above ``pi - _NEAR_PI`` the axis is read from the symmetric part of R.
_NEAR_PI = 1e-3


def rotation_vector(R) -> np.ndarray:
    """The rotation vector ``theta k`` of a rotation matrix, ``theta`` in [0, pi].

    Near 180 deg the axis comes from the symmetric part of ``R`` (accurate
    there) with the sign of the antisymmetric part; at exactly 180 deg both
    ``k`` and ``-k`` are the same rotation and the one whose largest
    component is positive is returned, so the choice is consistent.

    Args:
        R: a 3 x 3 rotation matrix.

    Returns:
        The rotation vector (3,), rad.
    """
    R = np.asarray(R, dtype=float)
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    c = min(1.0, max(-1.0, 0.5 * (r00 + r11 + r22 - 1.0)))
    # sin(theta) k, from the antisymmetric part.
    wx, wy, wz = 0.5 * (r21 - r12), 0.5 * (r02 - r20), 0.5 * (r10 - r01)
    sin_t = math.sqrt(wx * wx + wy * wy + wz * wz)
    # atan2 of (sin, cos) is accurate at every angle (arccos is not near 0 and pi).
    theta = math.atan2(sin_t, c)
    if theta < _SMALL:
        return np.array([wx, wy, wz])  # theta k to first order
    if theta < math.pi - _NEAR_PI:
        f = theta / sin_t
        return np.array([f * wx, f * wy, f * wz])
    # Near pi: (R + R^T) / 2 - cos(theta) I = (1 - cos(theta)) k k^T.
    B = 0.5 * (R + R.T) - c * np.eye(3)
    i = int(np.argmax(np.diag(B)))
    k = B[:, i] / math.sqrt(max(B[i, i], 1e-300) * (1.0 - c))
    k /= np.linalg.norm(k)
    s = float(k[0] * wx + k[1] * wy + k[2] * wz)
    if abs(s) > 1e-12:
        k = k if s > 0 else -k
    elif k[int(np.argmax(np.abs(k)))] < 0:
        k = -k
    return theta * k


def rotation_matrix(r) -> np.ndarray:
    """The rotation matrix of a rotation vector ``theta k`` (Rodrigues).

    Args:
        r: rotation vector (3,), rad.

    Returns:
        A 3 x 3 rotation matrix.
    """
    x, y, z = (float(v) for v in r)
    theta = math.sqrt(x * x + y * y + z * z)
    if theta < _SMALL:
        a, b = 1.0, 0.5
    else:
        a, b = math.sin(theta) / theta, (1.0 - math.cos(theta)) / (theta * theta)
    # I + a K + b K^2 with K = [r]x and K^2 = r r^T - theta^2 I.
    return np.array(
        [
            [1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y],
            [b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x],
            [b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)],
        ]
    )


def attitude_error(r_target, R) -> np.ndarray:
    """Attitude error: the rotation vector of ``R_r R^T`` (world frame), rad.

    Args:
        r_target: target rotation vector (3,).
        R: current rotation matrix.
    """
    return rotation_vector(rotation_matrix(r_target) @ np.asarray(R).T)
