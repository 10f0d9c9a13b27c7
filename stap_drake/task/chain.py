"""The arm's kinematics compiled: a serial chain read from the MultibodyPlant.

The planner needs, every period, the end-effector pose ``X_WE`` and the
geometric Jacobian of the EE frame's origin. Asking the plant for them costs
two context writes and three Python-to-C++ calls (~20 us, more than the whole
compiled maths); this module reads the chain's constant transforms and joint
axes from the plant once, at construction, and evaluates the same kinematics
in compiled code (numba, ``cache=True``).

The plant stays the model: nothing here is typed in by hand, and
``tests/test_chain.py`` checks pose and Jacobian against
``CalcPoseInWorld``/``CalcJacobianSpatialVelocity`` on every shipped arm and on
generated chains. Arms whose path from the world to the EE frame has any
joint other than revolute, prismatic or weld (a floating base, a ball joint)
have no chain (:func:`serial_chain` returns None) and the planner keeps
asking the plant.

The chain, from the world to the EE frame, for actuated joints k = 0..K-1::

    X_WE = A_0 X_FM,0(q_i0) A_1 X_FM,1(q_i1) ... A_K-1 X_FM,K-1(q_iK-1) T_E

``A_k`` folds the constant transforms between joint k-1's mobilizer frame
``M`` and joint k's frame ``F`` (``X_MC`` of the previous joint, any weld
joints on the way, and ``X_PF``); ``X_FM`` is a rotation about (revolute) or
a translation along (prismatic) the joint's axis, expressed in ``F``.

The Jacobian columns, in Drake's ``[w; v]`` order, of joint k with world
axis ``a`` and world origin ``o`` (of its frame ``F``): revolute
``[a; a x (p_WE - o)]``, prismatic ``[0; a]``; joints off the chain give zero
columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant

from stap_drake.numerics.jit import njit

KIND_REVOLUTE, KIND_PRISMATIC = 0, 1


@dataclass(frozen=True)
class SerialChain:
    """The constant data of a serial chain (see the module docstring).

    Attributes:
        A: (K, 4, 4) homogeneous transforms before each actuated joint.
        axis: (K, 3) unit joint axes, in the joint's frame F.
        kind: (K,) ``KIND_REVOLUTE`` or ``KIND_PRISMATIC``.
        qidx: (K,) index of the joint's position in q.
        T_E: (4, 4) from the last joint's frame M to the EE frame.
        num_positions: size of q.
        bodies: body index -> ``(k, X_MB)`` for every body on the path: ``k``
            the last actuated joint before the body (-1: none, ``X_MB`` is then
            ``X_WB``), ``X_MB`` the constant transform from that joint's
            frame M to the body frame.
    """

    A: np.ndarray
    axis: np.ndarray
    kind: np.ndarray
    qidx: np.ndarray
    T_E: np.ndarray
    num_positions: int
    bodies: dict


def _homogeneous(X) -> np.ndarray:
    return np.asarray(X.GetAsMatrix4(), dtype=float)


def serial_chain(plant: MultibodyPlant, ee_frame: str) -> SerialChain | None:
    """The chain from the world to ``ee_frame``, or None if it is not a serial
    chain of revolute, prismatic and weld joints.

    Args:
        plant: a finalized plant.
        ee_frame: name of the end-effector frame.

    Returns:
        A :class:`SerialChain` or None.
    """
    frame_E = plant.GetFrameByName(ee_frame)
    inboard = {}
    for j in plant.GetJointIndices():
        joint = plant.get_joint(j)
        inboard[int(joint.child_body().index())] = joint
    world = int(plant.world_body().index())
    body = int(frame_E.body().index())
    path = []  # joints from the EE body up to the world
    while body != world:
        joint = inboard.get(body)
        if joint is None:  # a free body: floating base
            return None
        path.append(joint)
        body = int(joint.parent_body().index())
    path.reverse()

    A, axes, kinds, qidx = [], [], [], []
    pending = np.eye(4)  # constant transform since the last actuated joint's M frame
    # Per body on the path: (index of the last actuated joint before it, -1 for
    # none, and the constant X_MB from that joint's M frame, or the world, to it).
    bodies = {world: (-1, np.eye(4))}
    for joint in path:
        X_PF = _homogeneous(joint.frame_on_parent().GetFixedPoseInBodyFrame())
        X_CM = _homogeneous(joint.frame_on_child().GetFixedPoseInBodyFrame())
        X_MC = np.linalg.inv(X_CM)
        kind = joint.type_name()
        if kind == "weld":
            pending = pending @ X_PF @ _homogeneous(joint.X_FM()) @ X_MC
            bodies[int(joint.child_body().index())] = (len(A) - 1, pending.copy())
            continue
        if kind == "revolute":
            axis, k = np.asarray(joint.revolute_axis(), dtype=float), KIND_REVOLUTE
        elif kind == "prismatic":
            axis, k = np.asarray(joint.translation_axis(), dtype=float), KIND_PRISMATIC
        else:
            return None
        A.append(pending @ X_PF)
        axes.append(axis / np.linalg.norm(axis))
        kinds.append(k)
        qidx.append(joint.position_start())
        pending = X_MC
        bodies[int(joint.child_body().index())] = (len(A) - 1, pending.copy())
    T_E = pending @ _homogeneous(frame_E.GetFixedPoseInBodyFrame())
    K = len(A)
    return SerialChain(
        A=np.ascontiguousarray(np.reshape(A, (K, 4, 4)), dtype=float),
        axis=np.ascontiguousarray(np.reshape(axes, (K, 3)), dtype=float),
        kind=np.asarray(kinds, dtype=np.int64),
        qidx=np.asarray(qidx, dtype=np.int64),
        T_E=np.ascontiguousarray(T_E, dtype=float),
        num_positions=plant.num_positions(),
        bodies=bodies,
    )


@njit(cache=True)
def compose(T, X, out):
    """``out = T X`` for homogeneous 4 x 4 transforms (the last row is [0 0 0 1])."""
    for i in range(3):
        for j in range(4):
            acc = T[i, 0] * X[0, j] + T[i, 1] * X[1, j] + T[i, 2] * X[2, j]
            if j == 3:
                acc += T[i, 3]
            out[i, j] = acc
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@njit(cache=True)
def _joint_motion(kind, a, theta, X):
    """``X_FM`` of one joint: rotation by ``theta`` about unit axis ``a`` (Rodrigues),
    or translation by ``theta`` along it."""
    for i in range(4):
        for j in range(4):
            X[i, j] = 1.0 if i == j else 0.0
    if kind == 1:
        X[0, 3] = a[0] * theta
        X[1, 3] = a[1] * theta
        X[2, 3] = a[2] * theta
        return
    c, s = math.cos(theta), math.sin(theta)
    t = 1.0 - c
    x, y, z = a[0], a[1], a[2]
    X[0, 0] = c + t * x * x
    X[0, 1] = t * x * y - s * z
    X[0, 2] = t * x * z + s * y
    X[1, 0] = t * x * y + s * z
    X[1, 1] = c + t * y * y
    X[1, 2] = t * y * z - s * x
    X[2, 0] = t * x * z - s * y
    X[2, 1] = t * y * z + s * x
    X[2, 2] = c + t * z * z


@njit(cache=True)
def chain_kinematics(q, A, axis, kind, qidx, T_E, X_WE, J6):
    """Pose of the EE frame and the Jacobian of its origin, into ``X_WE``, ``J6``.

    Args:
        q: joint positions (s,).
        A, axis, kind, qidx, T_E: a :class:`SerialChain`'s arrays.
        X_WE: (4, 4) output, the EE pose in the world.
        J6: (6, s) output, ``[w; v]`` rows (Drake's spatial-velocity order),
            columns d/dq.
    """
    K = A.shape[0]
    T_M = np.empty((K, 4, 4))
    aW = np.empty((K, 3))
    oW = np.empty((K, 3))
    chain_frames(q, A, axis, kind, qidx, T_M, aW, oW)
    if K > 0:
        compose(T_M[K - 1], T_E, X_WE)
    else:
        X_WE[:, :] = T_E
    J6[:, :] = 0.0
    for k in range(K):
        if kind[k] != KIND_PRISMATIC:
            c = qidx[k]
            J6[0, c] += aW[k, 0]
            J6[1, c] += aW[k, 1]
            J6[2, c] += aW[k, 2]
    add_point_jacobian(K - 1, X_WE[:3, 3], qidx, kind, aW, oW, J6, 3)


@njit(cache=True)
def add_point_jacobian(last, p, qidx, kind, a_W, o_W, out, row):
    """Adds to ``out[row : row + 3]`` (columns d/dq) the translational Jacobian of the
    world point ``p`` on the body after the chain's joints ``0..last``: ``a x (p - o)``
    for a revolute joint, ``a`` for a prismatic one (``a_W``, ``o_W``: the joints' world
    axes and origins, :func:`chain_frames`)."""
    for k in range(last + 1):
        c = qidx[k]
        ax, ay, az = a_W[k, 0], a_W[k, 1], a_W[k, 2]
        if kind[k] == KIND_PRISMATIC:
            out[row, c] += ax
            out[row + 1, c] += ay
            out[row + 2, c] += az
        else:
            rx, ry, rz = p[0] - o_W[k, 0], p[1] - o_W[k, 1], p[2] - o_W[k, 2]
            out[row, c] += ay * rz - az * ry
            out[row + 1, c] += az * rx - ax * rz
            out[row + 2, c] += ax * ry - ay * rx


@njit(cache=True)
def chain_frames(q, A, axis, kind, qidx, T_M, a_W, o_W):
    """The pose of every actuated joint's frame M, and its world axis and origin.

    Args:
        q: joint positions (s,).
        A, axis, kind, qidx: a :class:`SerialChain`'s arrays.
        T_M: (K, 4, 4) output, ``X_WM`` of joint k (after its motion).
        a_W: (K, 3) output, joint k's unit axis in the world.
        o_W: (K, 3) output, the origin of joint k's frame F in the world.
    """
    K = A.shape[0]
    T = np.eye(4)
    tmp = np.empty((4, 4))
    Xj = np.empty((4, 4))
    for k in range(K):
        compose(T, A[k], tmp)
        a = axis[k]
        for i in range(3):
            a_W[k, i] = tmp[i, 0] * a[0] + tmp[i, 1] * a[1] + tmp[i, 2] * a[2]
            o_W[k, i] = tmp[i, 3]
        _joint_motion(kind[k], a, q[qidx[k]], Xj)
        compose(tmp, Xj, T)
        T_M[k] = T
