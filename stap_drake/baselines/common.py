"""What the baselines share: the planner's limits, the command integrator, the diagram."""

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector, Diagram, DiagramBuilder, LeafSystem

from stap_drake.planner import MODE_HOLDING, MODE_PLANNING, DiagnosticsLayout, PlannerParams
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.task import TaskSpace, make_task


def planner_limits(plant: MultibodyPlant, params: PlannerParams):
    """Position, velocity and acceleration limits as the planner uses them."""
    v_max = params.limit_fraction * plant.GetVelocityUpperLimits()
    a_max = params.limit_fraction * plant.GetAccelerationUpperLimits()
    if not (np.all(np.isfinite(v_max)) and np.all(np.isfinite(a_max))):
        raise ValueError("the arm model must declare finite velocity and acceleration limits")
    return plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits(), v_max, a_max


class _CommandIntegrator(LeafSystem):
    """Integrates a requested joint velocity within the planner's limits.

    Every period: ``v = clip(v_request, v_prev - a_max dt, v_prev + a_max dt)``,
    then ``|v| <= v_max`` and ``q + v dt`` inside the position limits
    (approached at no more than the deceleration allows). An invalid status
    or target holds the command at rest, as the planner does.
    """

    def __init__(self, task: TaskSpace, plant, params: PlannerParams, layout):
        super().__init__()
        s = plant.num_positions()
        self._task, self._s, self._dt, self.layout = task, s, params.period_s, layout
        self._q_lo, self._q_hi, self._v_max, self._a_max = planner_limits(plant, params)
        self._measured = self.DeclareVectorInputPort("measured_state", 2 * s)
        self._target = self.DeclareVectorInputPort("target_pose", task.target_size)
        self._status = self.DeclareVectorInputPort("status_valid", 1)
        self._request = self.DeclareVectorInputPort("v_request", s)
        self._q = self.DeclareDiscreteState(s)
        self._v = self.DeclareDiscreteState(s)
        self._mode = self.DeclareDiscreteState(1)
        self.DeclareStateOutputPort("position_command", self._q)
        self.DeclareStateOutputPort("velocity_command", self._v)
        self.DeclareVectorOutputPort("diagnostics", layout.size, self._calc_diagnostics)
        self.DeclareInitializationDiscreteUpdateEvent(self._seed)
        self.DeclarePeriodicDiscreteUpdateEvent(params.period_s, 0.0, self._update)

    def _valid(self, context) -> bool:
        return bool(self._status.Eval(context)[0] >= 0.5) and bool(
            np.all(np.isfinite(self._target.Eval(context)))
            and np.all(np.isfinite(self._measured.Eval(context)))
        )

    def _seed(self, context, state):
        q = np.clip(self._measured.Eval(context)[: self._s], self._q_lo, self._q_hi)
        state.get_mutable_vector(self._q).SetFromVector(q)
        state.get_mutable_vector(self._v).SetFromVector(np.zeros(self._s))
        state.get_mutable_vector(self._mode).SetFromVector([MODE_PLANNING])

    def _update(self, context, state):
        q = context.get_discrete_state(self._q).get_value()
        v_prev = context.get_discrete_state(self._v).get_value()
        if not self._valid(context):
            state.get_mutable_vector(self._v).SetFromVector(np.zeros(self._s))
            state.get_mutable_vector(self._mode).SetFromVector([MODE_HOLDING])
            return
        v = np.asarray(self._request.Eval(context), dtype=float)
        if not np.all(np.isfinite(v)):
            v = np.zeros(self._s)
        dt = self._dt
        v = np.clip(v, v_prev - self._a_max * dt, v_prev + self._a_max * dt)
        # Position limits: the velocity that still stops at the limit.
        room_hi = np.maximum(self._q_hi - q, 0.0)
        room_lo = np.maximum(q - self._q_lo, 0.0)
        v_hi = np.minimum(self._v_max, np.sqrt(2.0 * self._a_max * room_hi))
        v_lo = -np.minimum(self._v_max, np.sqrt(2.0 * self._a_max * room_lo))
        v = np.clip(v, v_lo, v_hi)
        state.get_mutable_vector(self._v).SetFromVector(v)
        state.get_mutable_vector(self._q).SetFromVector(np.clip(q + v * dt, self._q_lo, self._q_hi))
        state.get_mutable_vector(self._mode).SetFromVector([MODE_PLANNING])

    def _calc_diagnostics(self, context, output: BasicVector):
        L = self.layout
        d = np.zeros(L.size)
        q = self._measured.Eval(context)[: self._s]
        task = self._task
        e_pos, e_att = task.error_norms(task.full_error(self._target.Eval(context), task.pose(q)))
        valid = self._valid(context)
        d[L.slices["position_error_m"]] = e_pos
        d[L.slices["attitude_error_rad"]] = e_att
        d[L.slices["clearance_m"]] = -1.0
        d[L.slices["mode"]] = MODE_PLANNING if valid else MODE_HOLDING
        d[L.slices["fault"]] = 0.0 if valid else 1.0
        output.SetFromVector(d)


class VelocitySource(LeafSystem):
    """A baseline's velocity source: what :meth:`BaselinePlanner._add_velocity_source` connects.

    Inputs ``target_pose`` (and ``obstacles`` where it reads them), ``q_cmd`` and
    ``v_cmd``, output ``v_request``, computed by the subclass's ``_calc``.
    """

    def _declare_source_ports(self, task: TaskSpace, s: int, num_obstacles: int | None = None):
        """Declares the ports (``obstacles`` only when ``num_obstacles`` is given)."""
        self._target = self.DeclareVectorInputPort("target_pose", task.target_size)
        if num_obstacles is not None:
            self._obs = self.DeclareVectorInputPort("obstacles", OBSTACLE_STRIDE * num_obstacles)
        self._q = self.DeclareVectorInputPort("q_cmd", s)
        self._v = self.DeclareVectorInputPort("v_cmd", s)
        self.DeclareVectorOutputPort("v_request", s, self._calc)

    def _inputs(self, context):
        """``(q_cmd, v_cmd, target_pose)`` of ``context``."""
        return self._q.Eval(context), self._v.Eval(context), self._target.Eval(context)

    def _calc(self, context, output: BasicVector):
        raise NotImplementedError


class _Sink(LeafSystem):
    """Vector inputs that are read by nothing."""

    def __init__(self, sizes):
        super().__init__()
        for i, n in enumerate(sizes):
            self.DeclareVectorInputPort(f"u{i}", n)


class BaselinePlanner(Diagram):
    """A Drake differential-IK baseline in the planner's slot.

    .. pydrake_system::

        name: planner
        input_ports:
        - measured_state
        - target_pose
        - target_velocity
        - obstacles
        - status_valid
        output_ports:
        - position_command
        - velocity_command
        - diagnostics

    ``target_velocity`` is accepted and unused (and ``obstacles`` too by
    ``drake_diffik``). In ``diagnostics`` only the errors, ``mode`` and
    ``fault`` are filled (the rest is zero; ``clearance_m`` is -1, "not
    computed"). A baseline is a subclass that makes its velocity source
    (:meth:`_make_velocity_source`), or adds and connects it itself
    (:meth:`_add_velocity_source`).

    Args:
        plant: a finalized plant of the arm alone.
        params: planner parameters (``period_s``, ``limit_fraction`` and, for
            ``drake_diks``, ``d_m_m`` as the collision influence distance).
        num_obstacles: number of obstacles on the ``obstacles`` input.
        track_attitude: track ``phi`` as well as ``(x, y)``.
        ee_frame: name of the end-effector frame.
    """

    def __init__(
        self,
        plant: MultibodyPlant,
        params: PlannerParams,
        *,
        num_obstacles: int = 0,
        track_attitude: bool = True,
        ee_frame: str = "ee",
    ):
        super().__init__()
        s = plant.num_positions()
        self._s = s
        # Read by the velocity source hooks, which are called while this builds.
        self._num_obstacles = num_obstacles
        self._track_attitude = track_attitude
        self._ee_frame = ee_frame
        task_out = make_task(plant, ee_frame, track_attitude=track_attitude)
        self.task = task_out
        n = task_out.target_size
        self.layout = DiagnosticsLayout(s, n)
        builder = DiagramBuilder()
        integrator = builder.AddNamedSystem(
            "command_integrator",
            _CommandIntegrator(task_out, plant, params, self.layout),
        )
        q_cmd = integrator.GetOutputPort("position_command")
        v_cmd = integrator.GetOutputPort("velocity_command")
        target_sink, obstacles_sink = self._add_velocity_source(
            builder,
            plant,
            params,
            q_cmd=q_cmd,
            v_cmd=v_cmd,
            v_request=integrator.GetInputPort("v_request"),
        )
        used_obstacles = obstacles_sink is not None
        builder.ExportInput(integrator.GetInputPort("measured_state"), "measured_state")
        builder.ExportInput(integrator.GetInputPort("target_pose"), "target_pose")
        builder.ConnectInput("target_pose", target_sink)
        builder.ExportInput(integrator.GetInputPort("status_valid"), "status_valid")
        sink = builder.AddNamedSystem(
            "unused_inputs",
            _Sink([n] + ([] if used_obstacles else [OBSTACLE_STRIDE * num_obstacles])),
        )
        builder.ExportInput(sink.get_input_port(0), "target_velocity")
        if used_obstacles:
            builder.ExportInput(obstacles_sink, "obstacles")
        else:
            builder.ExportInput(sink.get_input_port(1), "obstacles")
        builder.ExportOutput(q_cmd, "position_command")
        builder.ExportOutput(v_cmd, "velocity_command")
        builder.ExportOutput(integrator.GetOutputPort("diagnostics"), "diagnostics")
        builder.BuildInto(self)
        self.set_name("planner")

    def _add_velocity_source(self, builder, plant, params, *, q_cmd, v_cmd, v_request):
        """Adds the systems that request a joint velocity, connected to the integrator.

        By default: the system of :meth:`_make_velocity_source` (kept as
        ``velocity_source``), its ``q_cmd`` / ``v_cmd`` inputs on the commands and
        its ``v_request`` output on the integrator.

        Args:
            builder: the baseline's builder.
            plant, params: as for the constructor.
            q_cmd, v_cmd: the integrator's command outputs.
            v_request: the integrator's ``v_request`` input, to connect.

        Returns:
            ``(target_pose, obstacles)``: the inputs that take the target pose and
            the obstacles (None when the source ignores them).
        """
        task = make_task(plant, self._ee_frame, track_attitude=self._track_attitude)
        name, system = self._make_velocity_source(plant, params, task)
        source = builder.AddNamedSystem(name, system)
        self.velocity_source = source
        builder.Connect(q_cmd, source.GetInputPort("q_cmd"))
        builder.Connect(v_cmd, source.GetInputPort("v_cmd"))
        builder.Connect(source.GetOutputPort("v_request"), v_request)
        obstacles = source.GetInputPort("obstacles") if source.HasInputPort("obstacles") else None
        return source.GetInputPort("target_pose"), obstacles

    def _make_velocity_source(self, plant, params, task: TaskSpace):
        """The system that requests a joint velocity, for :meth:`_add_velocity_source`.

        Args:
            plant, params: as for the constructor.
            task: a task space of its own for the source.

        Returns:
            ``(name, system)``: the system's name and a :class:`VelocitySource`.
        """
        raise NotImplementedError

    def num_joints(self) -> int:
        return self._s


class ModelBaselinePlanner(BaselinePlanner):
    """A :class:`BaselinePlanner` whose velocity source builds on the arm model and obstacles.

    Args:
        plant, params: as for :class:`BaselinePlanner`.
        model: the arm model (the source builds its collision model from it).
        obstacles: the obstacle specs (their names and shapes; the first
            ``num_obstacles`` are on the ``obstacles`` input).
        **kwargs: the keyword arguments of :class:`BaselinePlanner`.
    """

    def __init__(
        self, plant: MultibodyPlant, params: PlannerParams, *, model: str, obstacles=(), **kwargs
    ):
        # Read by the velocity source hooks, which the base class calls while it builds.
        self._model = model
        self._obstacle_specs = list(obstacles)
        super().__init__(plant, params, **kwargs)

    def _obstacles_on_input(self) -> list:
        """The obstacle specs of the obstacles on the ``obstacles`` input."""
        return self._obstacle_specs[: self._num_obstacles]
