"""Scripted motions: where the target and the obstacles are, and how fast they move.

Each motion of :mod:`stap_drake.sources.config` becomes a function ``t -> (p, v)``
(:class:`MotionFn`) whose velocity is the exact time derivative of its position;
:mod:`stap_drake.sources.scripted` gives them on a system's ports.

A spatial pose ``[x, y, z, rx, ry, rz]`` (position, then rotation vector)
moves its position as a 3-vector does and its attitude as
:class:`AttitudeFn` says; its velocity is ``[v (3), w (3)]`` with ``w`` the
angular velocity in the world frame (consistent with the attitude error of
:mod:`stap_drake.task`), not the rate of the rotation vector.
"""

import dataclasses

import numpy as np
from pydrake.trajectories import PiecewisePolynomial

from stap_drake.sources.config import Circle, ConstantVelocity, Static, Waypoints, motion_size
from stap_drake.task.rotation import rotation_matrix, rotation_vector


def position_part(motion):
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

    The motion's kind is dispatched once, here, as in :class:`MotionFn`.
    """

    def __init__(self, motion):
        self._m = motion
        if isinstance(motion, Static | Circle):
            held = motion.position if isinstance(motion, Static) else motion.center
            self._held = rotation_vector(rotation_matrix(held[3:]))
            self._call = self._static
        elif isinstance(motion, ConstantVelocity):
            self._R0 = rotation_matrix(motion.start[3:])
            self._w = np.asarray(motion.velocity[3:], dtype=float)
            self._call = self._constant_velocity
        elif isinstance(motion, Waypoints):
            self._times = np.asarray(motion.times_s, dtype=float)
            self._Rs = [rotation_matrix(p[3:]) for p in motion.points]
            self._deltas = [
                rotation_vector(b @ a.T) for a, b in zip(self._Rs, self._Rs[1:], strict=False)
            ]
            self._call = self._waypoints

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        return self._call(t)

    def _static(self, t):
        return self._held.copy(), np.zeros(3)

    def _constant_velocity(self, t):
        m = self._m
        R = rotation_matrix(self._w * max(0.0, t - m.start_time_s)) @ self._R0
        return rotation_vector(R), (self._w.copy() if t > m.start_time_s else np.zeros(3))

    def _waypoints(self, t):
        tau = max(0.0, t - self._m.start_time_s)
        times = self._times
        if tau <= times[0]:
            return rotation_vector(self._Rs[0]), np.zeros(3)
        if tau >= times[-1]:
            return rotation_vector(self._Rs[-1]), np.zeros(3)
        k = int(np.searchsorted(times, tau, side="right") - 1)
        T = times[k + 1] - times[k]
        u = (tau - times[k]) / T
        s, s_dot = 3 * u**2 - 2 * u**3, (6 * u - 6 * u**2) / T
        delta = self._deltas[k]
        R = rotation_matrix(s * delta) @ self._Rs[k]
        return rotation_vector(R), s_dot * delta


def waypoint_spline(motion: Waypoints) -> PiecewisePolynomial:
    """The C2 cubic spline of a ``!Waypoints`` motion on absolute times
    (``start_time_s + times_s``), at rest at both ends."""
    times = float(motion.start_time_s) + np.asarray(motion.times_s, dtype=float)
    points = np.asarray(motion.points, dtype=float).T
    zero = np.zeros(points.shape[0])
    return PiecewisePolynomial.CubicWithContinuousSecondDerivatives(times, points, zero, zero)


class MotionFn:
    """Position and velocity of one scripted motion as functions of time.

    A 6-vector motion is a spatial pose: its first three entries move as a
    3-vector motion does, the rotation vector as :class:`AttitudeFn` says.
    What does not change with time (the motion's kind, its vectors as arrays, a
    circle's plane) is worked out once here; a call evaluates only what moves.
    """

    def __init__(self, motion):
        self._m = motion
        if motion_size(motion) == 6:
            self._pos = MotionFn(position_part(motion))
            self._att = AttitudeFn(motion)
            self._call = self._spatial
        elif isinstance(motion, Static):
            self._p = np.asarray(motion.position, dtype=float)
            self._call = self._static
        elif isinstance(motion, ConstantVelocity):
            self._p = np.asarray(motion.start, dtype=float)
            self._v = np.asarray(motion.velocity, dtype=float)
            self._call = self._constant_velocity
        elif isinstance(motion, Waypoints):
            self._pp = waypoint_spline(motion)
            self._dpp = self._pp.derivative(1)
            self._call = self._waypoints
        elif isinstance(motion, Circle):
            self._circle = _CircleFn(motion)
            self._call = self._circle
        else:
            raise TypeError(f"unknown motion {type(motion).__name__}")

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        return self._call(t)

    def _spatial(self, t):
        (p, v), (r, w) = self._pos(t), self._att(t)
        return np.concatenate([p, r]), np.concatenate([v, w])

    def _static(self, t):
        return self._p.copy(), np.zeros_like(self._p)

    def _constant_velocity(self, t):
        # Right-continuous, as Drake's trajectories are: moving from the start on.
        if t < self._m.start_time_s:
            return self._p.copy(), 0.0 * self._v
        return self._p + self._v * (t - self._m.start_time_s), self._v.copy()

    def _waypoints(self, t):
        # Held at rest outside the spline's times (its end velocities are zero).
        pp = self._pp
        tc = min(max(t, pp.start_time()), pp.end_time())
        v = self._dpp.value(tc).ravel()
        if t < pp.start_time() or t >= pp.end_time():
            v = np.zeros_like(v)
        return pp.value(tc).ravel(), v


class _CircleFn:
    """Circle whose angular speed ramps with a C1 smoothstep over ``ramp_s``.

    The circle lies in the xy plane, or, for a 3-D centre with another
    ``normal``, in the plane through the centre perpendicular to it (phase 0
    on the direction of world x projected into that plane, or of world y).
    """

    def __init__(self, m: Circle):
        self._start, self._phase = m.start_time_s, m.phase_rad
        self._omega = 2.0 * np.pi / m.period_s
        self._T, self._r = m.ramp_s, m.radius_m
        self._c = np.asarray(m.center, dtype=float)
        n = np.asarray(m.normal, dtype=float)
        # The circle's plane: (e1, e2), or None for the xy plane.
        self._plane = None
        if len(self._c) == 3 and (n[0] != 0.0 or n[1] != 0.0):
            n = n / np.linalg.norm(n)
            ex = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            e1 = ex - np.dot(ex, n) * n
            e1 /= np.linalg.norm(e1)
            self._plane = (e1, np.cross(n, e1))

    def __call__(self, t: float):
        tau = max(0.0, t - self._start)
        omega, T, r = self._omega, self._T, self._r
        if T > 0 and tau < T:
            s = tau / T
            # theta(tau) = omega * integral of smoothstep(3s^2 - 2s^3) dt
            theta = omega * T * (s**3 - 0.5 * s**4)
            theta_dot = omega * (3 * s**2 - 2 * s**3)
        else:
            theta = omega * (T * 0.5 + (tau - T)) if T > 0 else omega * tau
            theta_dot = omega
        a = self._phase + theta
        cos_a, sin_a = np.cos(a), np.sin(a)
        c = self._c
        if self._plane is not None:
            e1, e2 = self._plane
            p = c + r * (cos_a * e1 + sin_a * e2)
            v = r * theta_dot * (-sin_a * e1 + cos_a * e2)
            return p, v
        p = c.copy()
        p[0] += r * cos_a
        p[1] += r * sin_a
        v = np.zeros_like(c)
        v[0] = -r * sin_a * theta_dot
        v[1] = r * cos_a * theta_dot
        return p, v
