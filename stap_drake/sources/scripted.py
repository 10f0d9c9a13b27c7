"""Scripted sources: the scenario's motions (:mod:`stap_drake.sources.motion`) on the
ports the planner reads, from Drake's primitives wherever they can give them
(:class:`PrimitiveSource`) and from Python where they cannot (:class:`ScriptedSource`,
:class:`AttitudeSource`).
"""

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
from stap_drake.sources.motion import AttitudeFn, MotionFn, position_part, waypoint_spline


class _OncePerTime:
    """A function of time alone, evaluated once per time: the last time's value is
    reused, so a pair of ports (pose and velocity) costs one evaluation (the ports copy
    the value out)."""

    def __init__(self, fn):
        self._fn = fn
        self._t, self._value = None, None

    def __call__(self, t: float):
        if t != self._t:
            self._value = self._fn(t)
            self._t = t
        return self._value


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
        self._target_at = _OncePerTime(MotionFn(target.motion))
        self._obstacles = [MotionFn(o.motion) for o in obstacles]
        self._radii = [float(o.shape.radius_m) for o in obstacles]
        n = motion_size(target.motion)
        self.DeclareVectorOutputPort("target_pose", n, self._calc_pose)
        self.DeclareVectorOutputPort("target_velocity", n, self._calc_velocity)
        self.DeclareVectorOutputPort(
            "obstacles", OBSTACLE_STRIDE * len(obstacles), self._calc_obstacles
        )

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


class AttitudeSource(LeafSystem):
    """The attitude part of a spatial motion (:class:`AttitudeFn`): its rotation vector
    and angular velocity, for a :class:`PrimitiveSource` whose position part Drake's
    primitives give.

    .. pydrake_system::

        name: AttitudeSource
        output_ports:
        - rotation_vector
        - angular_velocity

    Args:
        motion: a spatial (6-vector) motion.
    """

    def __init__(self, motion):
        super().__init__()
        self._at = _OncePerTime(AttitudeFn(motion))
        self.DeclareVectorOutputPort("rotation_vector", 3, self._calc_rotation)
        self.DeclareVectorOutputPort("angular_velocity", 3, self._calc_angular_velocity)

    def _calc_rotation(self, context, output: BasicVector):
        output.SetFromVector(self._at(context.get_time())[0])

    def _calc_angular_velocity(self, context, output: BasicVector):
        output.SetFromVector(self._at(context.get_time())[1])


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


def _spatial_position_trajectory(motion) -> PiecewisePolynomial | None:
    """The position part of a moving spatial pose as :func:`primitive_trajectory` gives
    it (the values of :class:`MotionFn`'s position part), or None: not a spatial pose,
    or a circle."""
    if motion_size(motion) != 6 or isinstance(motion, Static | Circle):
        return None
    return primitive_trajectory(position_part(motion))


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
    put together by a ``Multiplexer``. Only a circle keeps a
    :class:`ScriptedSource` for its own signal, and a moving spatial pose an
    :class:`AttitudeSource` for its attitude (its position is polynomial). So a scene of static,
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
        elif (position := _spatial_position_trajectory(target.motion)) is not None:
            # A spatial pose whose position is polynomial: Python only for the attitude.
            split = self._trajectory(builder, "target_position", position, [3, 3])
            attitude = builder.AddNamedSystem("target_attitude", AttitudeSource(target.motion))
            self._python_parts += 1
            for k, (name, port) in enumerate(
                (("target_pose", "rotation_vector"), ("target_velocity", "angular_velocity"))
            ):
                both = builder.AddNamedSystem(name, Multiplexer([3, 3]))
                builder.Connect(split.get_output_port(k), both.get_input_port(0))
                builder.Connect(attitude.GetOutputPort(port), both.get_input_port(1))
                builder.ExportOutput(both.get_output_port(0), name)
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
