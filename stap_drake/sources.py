"""Scripted sources: where the target and the obstacles are, and how fast they move.

Each motion of :mod:`stap_drake.scenario` becomes a function ``t -> (p, v)``
whose velocity is the exact time derivative of its position.

A spatial pose ``[x, y, z, rx, ry, rz]`` (position, then rotation vector)
moves its position as a 3-vector does and its attitude as
:class:`AttitudeFn` says; its velocity is ``[v (3), w (3)]`` with ``w`` the
angular velocity in the world frame (consistent with the attitude error of
:mod:`stap_drake.task`), not the rate of the rotation vector.
"""

import dataclasses

import numpy as np
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource
from pydrake.trajectories import PiecewisePolynomial

from stap_drake.planner import OBSTACLE_STRIDE
from stap_drake.scenario import Circle, ConstantVelocity, Static, Waypoints
from stap_drake.task.rotation import rotation_matrix, rotation_vector


def motion_size(motion) -> int:
    """Number of coordinates a motion moves (3 planar/obstacle, 6 spatial pose)."""
    if isinstance(motion, Static):
        return len(motion.position)
    if isinstance(motion, ConstantVelocity):
        return len(motion.start)
    if isinstance(motion, Waypoints):
        return len(motion.points[0])
    return len(motion.center)


def _position_part(motion):
    """The motion with its vectors cut to their first three entries."""
    if isinstance(motion, Static):
        return dataclasses.replace(motion, position=list(motion.position[:3]))
    if isinstance(motion, ConstantVelocity):
        return dataclasses.replace(
            motion, start=list(motion.start[:3]), velocity=list(motion.velocity[:3])
        )
    if isinstance(motion, Waypoints):
        return dataclasses.replace(motion, points=[list(p[:3]) for p in motion.points])
    return dataclasses.replace(motion, center=list(motion.center[:3]))


class AttitudeFn:
    """Attitude (rotation vector) and angular velocity of a spatial motion.

    - ``Static``, ``Circle``: the attitude is held (``position[3:]``, ``center[3:]``).
    - ``ConstantVelocity``: ``velocity[3:]`` is a constant angular velocity
      ``w`` (world frame): ``R(t) = exp(w tau) R_0``.
    - ``Waypoints``: from each waypoint's attitude to the next along the
      geodesic ``R(t) = exp(s(u) log(R_k+1 R_k^T)) R_k``, with the smoothstep
      ``s(u) = 3u^2 - 2u^3`` over the segment, so the angular velocity
      ``s'(u) log(...) / T_k`` is continuous and zero at each waypoint.
    """

    def __init__(self, motion):
        self._m = motion
        if isinstance(motion, Static | Circle):
            held = motion.position if isinstance(motion, Static) else motion.center
            self._held = rotation_vector(rotation_matrix(held[3:]))
        elif isinstance(motion, ConstantVelocity):
            self._R0 = rotation_matrix(motion.start[3:])
            self._w = np.asarray(motion.velocity[3:], dtype=float)
        elif isinstance(motion, Waypoints):
            self._times = np.asarray(motion.times_s, dtype=float)
            self._Rs = [rotation_matrix(p[3:]) for p in motion.points]
            self._deltas = [
                rotation_vector(b @ a.T) for a, b in zip(self._Rs, self._Rs[1:], strict=False)
            ]

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        m = self._m
        zero = np.zeros(3)
        if isinstance(m, Static | Circle):
            return self._held.copy(), zero
        tau = max(0.0, t - m.start_time_s)
        if isinstance(m, ConstantVelocity):
            R = rotation_matrix(self._w * tau) @ self._R0
            return rotation_vector(R), (self._w.copy() if t > m.start_time_s else zero)
        times = self._times
        if tau <= times[0]:
            return rotation_vector(self._Rs[0]), zero
        if tau >= times[-1]:
            return rotation_vector(self._Rs[-1]), zero
        k = int(np.searchsorted(times, tau, side="right") - 1)
        T = times[k + 1] - times[k]
        u = (tau - times[k]) / T
        s, s_dot = 3 * u**2 - 2 * u**3, (6 * u - 6 * u**2) / T
        delta = self._deltas[k]
        R = rotation_matrix(s * delta) @ self._Rs[k]
        return rotation_vector(R), s_dot * delta


class MotionFn:
    """Position and velocity of one scripted motion as functions of time.

    A 6-vector motion is a spatial pose: its first three entries move as a
    3-vector motion does, the rotation vector as :class:`AttitudeFn` says.
    """

    def __init__(self, motion):
        self._m = motion
        self._spatial = motion_size(motion) == 6
        if self._spatial:
            self._pos = MotionFn(_position_part(motion))
            self._att = AttitudeFn(motion)
            return
        if isinstance(motion, Waypoints):
            times = np.asarray(motion.times_s, dtype=float)
            points = np.asarray(motion.points, dtype=float).T
            zero = np.zeros(points.shape[0])
            self._pp = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
                times, points, zero, zero
            )
            self._dpp = self._pp.derivative(1)

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        m = self._m
        if self._spatial:
            (p, v), (r, w) = self._pos(t), self._att(t)
            return np.concatenate([p, r]), np.concatenate([v, w])
        if isinstance(m, Static):
            p = np.asarray(m.position, dtype=float)
            return p.copy(), np.zeros_like(p)
        tau = max(0.0, t - m.start_time_s)
        if isinstance(m, ConstantVelocity):
            v = np.asarray(m.velocity, dtype=float)
            moving = t > m.start_time_s
            return np.asarray(m.start, dtype=float) + v * tau, v if moving else 0.0 * v
        if isinstance(m, Waypoints):
            tc = np.clip(tau, self._pp.start_time(), self._pp.end_time())
            v = self._dpp.value(tc).ravel()
            if tau <= self._pp.start_time() or tau >= self._pp.end_time():
                v = np.zeros_like(v)
            return self._pp.value(tc).ravel(), v
        if isinstance(m, Circle):
            return _circle(m, tau)
        raise TypeError(f"unknown motion {type(m).__name__}")


def _circle(m: Circle, tau: float):
    """Circle whose angular speed ramps with a C1 smoothstep over ``ramp_s``.

    The circle lies in the xy plane, or, for a 3-D centre with another
    ``normal``, in the plane through the centre perpendicular to it (phase 0
    on the direction of world x projected into that plane, or of world y).
    """
    omega = 2.0 * np.pi / m.period_s
    T = m.ramp_s
    if T > 0 and tau < T:
        s = tau / T
        # theta(tau) = omega * integral of smoothstep(3s^2 - 2s^3) dt
        theta = omega * T * (s**3 - 0.5 * s**4)
        theta_dot = omega * (3 * s**2 - 2 * s**3)
    else:
        theta = omega * (T * 0.5 + (tau - T)) if T > 0 else omega * tau
        theta_dot = omega
    a = m.phase_rad + theta
    c = np.asarray(m.center, dtype=float)
    n = np.asarray(m.normal, dtype=float)
    if len(c) == 3 and (n[0] != 0.0 or n[1] != 0.0):
        n = n / np.linalg.norm(n)
        ex = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = ex - np.dot(ex, n) * n
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        r = m.radius_m
        p = c + r * (np.cos(a) * e1 + np.sin(a) * e2)
        v = r * theta_dot * (-np.sin(a) * e1 + np.cos(a) * e2)
        return p, v
    p = c.copy()
    p[0] += m.radius_m * np.cos(a)
    p[1] += m.radius_m * np.sin(a)
    v = np.zeros_like(c)
    v[0] = -m.radius_m * np.sin(a) * theta_dot
    v[1] = m.radius_m * np.cos(a) * theta_dot
    return p, v


class ScriptedSource(LeafSystem):
    """Target pose/velocity and obstacle states from the scenario's scripts.

    .. pydrake_system::

        name: ScriptedSource
        output_ports:
        - target_pose
        - target_velocity
        - obstacles

    ``obstacles`` holds ``OBSTACLE_STRIDE`` numbers per obstacle:
    ``p_WO`` (3), ``v_WO`` (3), bounding radius.

    ``target_pose`` and ``target_velocity`` have as many entries as the
    target's motion: 3 (planar ``(x, y, phi)``) or 6 (spatial
    ``(p, rotation vector)`` and ``(v, w)``).

    Args:
        target: a ``TargetSpec``.
        obstacles: a list of ``ObstacleSpec``.
    """

    def __init__(self, target, obstacles):
        super().__init__()
        self._target = MotionFn(target.motion)
        self._obstacles = [MotionFn(o.motion) for o in obstacles]
        self._radii = [float(o.shape.radius_m) for o in obstacles]
        n = motion_size(target.motion)
        self.DeclareVectorOutputPort("target_pose", n, self._calc_pose)
        self.DeclareVectorOutputPort("target_velocity", n, self._calc_velocity)
        self.DeclareVectorOutputPort(
            "obstacles", OBSTACLE_STRIDE * len(obstacles), self._calc_obstacles
        )

    def _calc_pose(self, context, output: BasicVector):
        output.SetFromVector(self._target(context.get_time())[0])

    def _calc_velocity(self, context, output: BasicVector):
        output.SetFromVector(self._target(context.get_time())[1])

    def _calc_obstacles(self, context, output: BasicVector):
        t = context.get_time()
        rows = [
            np.concatenate([*fn(t), [r]])
            for fn, r in zip(self._obstacles, self._radii, strict=True)
        ]
        output.SetFromVector(np.concatenate(rows) if rows else np.zeros(0))


class StaticSource(Diagram):
    """:class:`ScriptedSource` for a scene where nothing moves, from Drake primitives.

    .. pydrake_system::

        name: StaticSource
        output_ports:
        - target_pose
        - target_velocity
        - obstacles

    Three ``ConstantVectorSource`` systems with the values the scripted source
    gives at every time (zero velocities): no Python runs per period.

    Args:
        target: a ``TargetSpec`` whose motion is ``Static``.
        obstacles: ``ObstacleSpec`` whose motions are all ``Static``.
    """

    def __init__(self, target, obstacles):
        super().__init__()
        if not is_static(target, obstacles):
            raise ValueError("StaticSource: every motion must be !Static")
        builder = DiagramBuilder()
        pose, velocity = MotionFn(target.motion)(0.0)
        rows = [
            np.r_[np.asarray(o.motion.position, dtype=float), np.zeros(3), o.shape.radius_m]
            for o in obstacles
        ]
        values = {
            "target_pose": pose,
            "target_velocity": velocity,
            "obstacles": np.concatenate(rows) if rows else np.zeros(0),
        }
        for name, value in values.items():
            constant = builder.AddNamedSystem(name, ConstantVectorSource(value))
            builder.ExportOutput(constant.get_output_port(), name)
        builder.BuildInto(self)
        self.set_name("StaticSource")


def is_static(target, obstacles) -> bool:
    """True when the target and every obstacle hold still (``!Static`` motions)."""
    return isinstance(target.motion, Static) and all(
        isinstance(o.motion, Static) for o in obstacles
    )


def make_scripted_source(target, obstacles):
    """The scripted source of a scene: :class:`StaticSource` where nothing moves,
    else :class:`ScriptedSource` (same ports, same values)."""
    if is_static(target, obstacles):
        return StaticSource(target, obstacles)
    return ScriptedSource(target, obstacles)
