"""Scripted sources: where the target and the obstacles are, and how fast they move.

Each motion of :mod:`stap_drake.sources.config` becomes a function ``t -> (p, v)``
whose velocity is the exact time derivative of its position.

A spatial pose ``[x, y, z, rx, ry, rz]`` (position, then rotation vector)
moves its position as a 3-vector does and its attitude as
:class:`AttitudeFn` says; its velocity is ``[v (3), w (3)]`` with ``w`` the
angular velocity in the world frame (consistent with the attitude error of
:mod:`stap_drake.task`), not the rate of the rotation vector.
"""

import dataclasses

import numpy as np
from pydrake.polynomial import Polynomial
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import (
    ConstantVectorSource,
    Demultiplexer,
    Multiplexer,
    TrajectorySource,
)
from pydrake.trajectories import PiecewisePolynomial

from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.sources.config import Circle, ConstantVelocity, Static, Waypoints, motion_size
from stap_drake.task.rotation import rotation_matrix, rotation_vector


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
            self._pos = MotionFn(_position_part(motion))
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
        self._last_t, self._last = None, None
        self._obstacles = [MotionFn(o.motion) for o in obstacles]
        self._radii = [float(o.shape.radius_m) for o in obstacles]
        n = motion_size(target.motion)
        self.DeclareVectorOutputPort("target_pose", n, self._calc_pose)
        self.DeclareVectorOutputPort("target_velocity", n, self._calc_velocity)
        self.DeclareVectorOutputPort(
            "obstacles", OBSTACLE_STRIDE * len(obstacles), self._calc_obstacles
        )

    def _target_at(self, t: float):
        """The target's ``(pose, velocity)`` at ``t``, computed once for both ports: the
        script is a function of time alone, so the last time's pair is reused (the ports
        copy it out)."""
        if t != self._last_t:
            self._last = self._target(t)
            self._last_t = t
        return self._last

    def _calc_pose(self, context, output: BasicVector):
        output.SetFromVector(self._target_at(context.get_time())[0])

    def _calc_velocity(self, context, output: BasicVector):
        output.SetFromVector(self._target_at(context.get_time())[1])

    def _calc_obstacles(self, context, output: BasicVector):
        t = context.get_time()
        rows = [
            np.concatenate([*fn(t), [r]])
            for fn, r in zip(self._obstacles, self._radii, strict=True)
        ]
        output.SetFromVector(np.concatenate(rows) if rows else np.zeros(0))


#: End of the open-ended linear segment of a ``!ConstantVelocity`` trajectory, s after
#: its start (the motion goes on for ever; a simulation never gets that far).
_OPEN_END_S = 1.0e9


def primitive_trajectory(motion) -> PiecewisePolynomial | None:
    """A moving ``motion`` as a Drake trajectory whose value and first derivative are
    the scripted position and velocity, or None where it is not polynomial in time.

    (``!Static`` needs no trajectory: :class:`PrimitiveSource` gives it as
    constants.) ``!ConstantVelocity`` is a straight line from its
    start time on; ``!Waypoints`` :func:`waypoint_spline` and then a hold. Fed
    to a ``TrajectorySource`` (``zero_derivatives_beyond_limits``: at rest
    before the start) it gives :class:`MotionFn`'s numbers bit for bit: the
    same polynomials, evaluated on the same breaks.
    A circle and a moving spatial pose (the attitude moves on SO(3)) are not
    polynomials: None.

    Args:
        motion: a motion of :mod:`stap_drake.sources.config`.
    """
    if motion_size(motion) != 3:
        return None
    if isinstance(motion, ConstantVelocity):
        p0 = np.asarray(motion.start, dtype=float)
        v = np.asarray(motion.velocity, dtype=float)
        t0 = float(motion.start_time_s)
        segment = np.array([[Polynomial([p0[i], v[i]])] for i in range(3)])
        return PiecewisePolynomial([segment], [t0, t0 + _OPEN_END_S])
    if isinstance(motion, Waypoints):
        spline = waypoint_spline(motion)
        # At rest after the last point, from its time on (the script's v = 0 there).
        end = spline.end_time()
        hold = PiecewisePolynomial.ZeroOrderHold(
            [end, end + _OPEN_END_S], np.repeat(spline.value(end), 2, axis=1)
        )
        spline.ConcatenateInTime(hold)
        return spline
    return None


class PrimitiveSource(Diagram):
    """:class:`ScriptedSource` built from Drake primitives wherever they can do it.

    .. pydrake_system::

        name: PrimitiveSource
        output_ports:
        - target_pose
        - target_velocity
        - obstacles

    A motion that is polynomial in time (see :func:`primitive_trajectory`)
    becomes a ``ConstantVectorSource`` (``!Static``) or a ``TrajectorySource``
    giving position and velocity; each obstacle's row ``[p, v, radius]`` is
    put together by a ``Multiplexer``. Only a circle or a moving spatial pose
    keeps a :class:`ScriptedSource` for its own signal. So a scene of static,
    constant-velocity and waypoint motions (fig8, fig11, iiwa_static, the
    crossing campaigns) runs no Python per period in its source. Values are
    the script's, bit for bit.

    Args:
        target: a ``TargetSpec``.
        obstacles: a list of ``ObstacleSpec``.
    """

    def __init__(self, target, obstacles):
        super().__init__()
        builder = DiagramBuilder()
        self._python_parts = 0
        n = motion_size(target.motion)
        traj = None if isinstance(target.motion, Static) else primitive_trajectory(target.motion)
        if isinstance(target.motion, Static):
            pose, velocity = MotionFn(target.motion)(0.0)
            for name, value in (("target_pose", pose), ("target_velocity", velocity)):
                constant = builder.AddNamedSystem(name, ConstantVectorSource(value))
                builder.ExportOutput(constant.get_output_port(), name)
        elif traj is not None:
            split = self._trajectory(builder, "target", traj, [n, n])
            builder.ExportOutput(split.get_output_port(0), "target_pose")
            builder.ExportOutput(split.get_output_port(1), "target_velocity")
        else:
            script = builder.AddNamedSystem("target", ScriptedSource(target, []))
            self._python_parts += 1
            for name in ("target_pose", "target_velocity"):
                builder.ExportOutput(script.GetOutputPort(name), name)
        if not obstacles:
            empty = builder.AddNamedSystem("obstacles", ConstantVectorSource(np.zeros(0)))
            builder.ExportOutput(empty.get_output_port(), "obstacles")
        else:
            rows = builder.AddNamedSystem(
                "obstacles", Multiplexer([OBSTACLE_STRIDE] * len(obstacles))
            )
            for i, o in enumerate(obstacles):
                builder.Connect(self._row(builder, target, o), rows.get_input_port(i))
            builder.ExportOutput(rows.get_output_port(0), "obstacles")
        builder.BuildInto(self)
        self.set_name("PrimitiveSource")

    @property
    def python_parts(self) -> int:
        """How many of its signals still run Python per period (0: none)."""
        return self._python_parts

    @staticmethod
    def _trajectory(builder, name, traj, sizes):
        source = builder.AddNamedSystem(name, TrajectorySource(traj, output_derivative_order=1))
        split = builder.AddNamedSystem(f"{name}_split", Demultiplexer(sizes))
        builder.Connect(source.get_output_port(), split.get_input_port())
        return split

    def _row(self, builder, target, o):
        """The output port giving obstacle ``o``'s row ``[p (3), v (3), radius]``
        (``target``: only for a :class:`ScriptedSource` of ``o``, whose target ports
        nothing reads)."""
        radius = float(o.shape.radius_m)
        if isinstance(o.motion, Static):
            row = np.r_[np.asarray(o.motion.position, dtype=float), np.zeros(3), radius]
            return builder.AddNamedSystem(o.name, ConstantVectorSource(row)).get_output_port()
        traj = primitive_trajectory(o.motion)
        if traj is None:
            self._python_parts += 1
            script = builder.AddNamedSystem(o.name, ScriptedSource(target, [o]))
            return script.GetOutputPort("obstacles")
        source = builder.AddNamedSystem(o.name, TrajectorySource(traj, output_derivative_order=1))
        r = builder.AddNamedSystem(f"{o.name}_radius", ConstantVectorSource([radius]))
        row = builder.AddNamedSystem(f"{o.name}_row", Multiplexer([6, 1]))
        builder.Connect(source.get_output_port(), row.get_input_port(0))
        builder.Connect(r.get_output_port(), row.get_input_port(1))
        return row.get_output_port(0)


def make_scripted_source(target, obstacles):
    """The scripted source of a scene: a :class:`PrimitiveSource` (same ports, the
    script's values, Python only for the signals Drake's primitives cannot give)."""
    return PrimitiveSource(target, obstacles)
