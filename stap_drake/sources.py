"""Scripted sources: where the target and the obstacles are, and how fast they move.

Each motion of :mod:`stap_drake.scenario` becomes a function ``t -> (p, v)``
whose velocity is the exact time derivative of its position.
"""

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem
from pydrake.trajectories import PiecewisePolynomial

from stap_drake.planner import OBSTACLE_STRIDE
from stap_drake.scenario import Circle, ConstantVelocity, Static, Waypoints


class MotionFn:
    """Position and velocity of one scripted motion as functions of time."""

    def __init__(self, motion):
        self._m = motion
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
    """Circle whose angular speed ramps with a C1 smoothstep over ``ramp_s``."""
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

    Args:
        target: a ``TargetSpec``.
        obstacles: a list of ``ObstacleSpec``.
    """

    def __init__(self, target, obstacles):
        super().__init__()
        self._target = MotionFn(target.motion)
        self._obstacles = [MotionFn(o.motion) for o in obstacles]
        self._radii = [float(o.shape.radius_m) for o in obstacles]
        self.DeclareVectorOutputPort("target_pose", 3, self._calc_pose)
        self.DeclareVectorOutputPort("target_velocity", 3, self._calc_velocity)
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
