"""The STAP planner as a Drake LeafSystem, :class:`StapPlanner` (its state, period and
forms: :mod:`stap_drake.planner`)."""

import math
import sys

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import LeafSystem

from stap_drake.numerics import laws
from stap_drake.numerics.params import AVOID_NONE, pack_params
from stap_drake.planner.compiled import PeriodRows, period_arguments
from stap_drake.planner.config import PlannerParams, check_planner
from stap_drake.planner.diagnostics import (
    MODE_HOLDING,
    MODE_PLANNING,
    MODE_UNSEEDED,
    DiagnosticsLayout,
    Evaluation,
)
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.task import TaskSpace, make_task

#: The task state of a task without one (the compiled period's argument).
_NO_STATE = np.zeros(0)


def _core_function(backend: str):
    """The numeric core for ``backend`` (compiled, or the same code uncompiled)."""
    from stap_drake.numerics.backend import plan_core_function

    return plan_core_function(backend)


class StapPlanner(LeafSystem):
    """Real-time joint angular-acceleration planner (the paper's method).

    .. pydrake_system::

        name: StapPlanner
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

    ``measured_state`` is ``[q; qdot]`` of the arm; ``target_pose`` and
    ``target_velocity`` are sized by the task space (:mod:`stap_drake.task`):
    planar ``(x, y, phi)`` and its rate (3), or spatial ``(p, rotation
    vector)`` and ``(v, w)``, the angular velocity (6), in m, rad, s;
    ``obstacles`` holds ``OBSTACLE_STRIDE`` numbers per obstacle; a
    ``status_valid`` below 0.5 makes the planner hold position.

    Args:
        plant: a finalized plant of the arm alone (the controller model).
        params: planner parameters.
        num_obstacles: number of obstacles on the ``obstacles`` input.
        avoidance: an object with ``compute(q, obstacles) -> (v, k_o, d_min)``
            giving the joint-space avoidance velocity (see
            ``stap_drake.avoidance``), or None.
        track_attitude: track the attitude rows of the task (else position only).
        ee_frame: name of the end-effector frame.
        task: the task space; by default :func:`stap_drake.task.make_task`
            picks planar or spatial from the arm.
    """

    def __init__(
        self,
        plant: MultibodyPlant,
        params: PlannerParams,
        *,
        num_obstacles: int = 0,
        avoidance=None,
        track_attitude: bool = True,
        ee_frame: str = "ee",
        task: TaskSpace | None = None,
    ):
        super().__init__()
        # The baselines' laws replace this system (stap_drake.baselines): not accepted here.
        check_planner(params, laws=laws.LAWS)
        self._p = params
        self._switches = params.resolved()
        if task is None:
            task = make_task(
                plant,
                ee_frame,
                track_attitude=track_attitude,
                task_length_unit_m=params.task_length_unit_m,
                attitude_branch=params.attitude_branch,
                period_s=params.period_s,
            )
        self.task = task
        self._avoidance = avoidance
        s = self._s = plant.num_positions()
        self._num_obstacles = num_obstacles
        self._q_lo = plant.GetPositionLowerLimits()
        self._q_hi = plant.GetPositionUpperLimits()
        self._v_max = params.limit_fraction * plant.GetVelocityUpperLimits()
        self._a_max = params.limit_fraction * plant.GetAccelerationUpperLimits()
        if not (np.all(np.isfinite(self._v_max)) and np.all(np.isfinite(self._a_max))):
            raise ValueError("the arm model must declare finite velocity and acceleration limits")
        n = task.target_size
        self.layout = DiagnosticsLayout(s, n)
        reach = params.characteristic_length_m or float(
            np.linalg.norm(task.ee_position(np.zeros(s)))
        )
        # Task units per unit-free unit, for variable damping: the reach on position rows.
        self._row_scale = task.row_scale(reach)
        # backend "reference" runs the same functions uncompiled (tests/test_kernel.py).
        self._core = _core_function(params.backend)
        if avoidance is None or num_obstacles == 0:
            mode, block = AVOID_NONE, 2
        else:
            mode, block = avoidance.core_mode, avoidance.block_rows
        self._gains, self._flags = pack_params(
            params, self._switches, mode, block, row_scale=self._row_scale
        )
        # Avoidance arrays of a period without obstacles: (J_obs, xdot_obs, k_o, clearance, gamma).
        # No rows: J_obs, xdot_obs, k_o, clearance, gamma, damper margins (no stop).
        self._no_avoidance = (np.zeros((0, s)), np.zeros(0), 0.0, np.inf, 0.0, np.zeros(0))

        self._measured = self.DeclareVectorInputPort("measured_state", 2 * s)
        self._target_pose = self.DeclareVectorInputPort("target_pose", n)
        self._target_vel = self.DeclareVectorInputPort("target_velocity", n)
        self._obstacles = self.DeclareVectorInputPort("obstacles", OBSTACLE_STRIDE * num_obstacles)
        self._status = self.DeclareVectorInputPort("status_valid", 1)

        self._q_d = self.DeclareDiscreteState(s)
        self._qdot_d = self.DeclareDiscreteState(s)
        # [z, w]: the two integrals of the law (eqs. 11-12), continuous.
        self.DeclareContinuousState(2 * s)
        # [zdot (s), wdot (s), mode, fresh]: the rates of [z, w] held over the period;
        # fresh = 1: seeded or resumed, no step to integrate yet.
        self._held = self.DeclareDiscreteState(2 * s + 2)
        self._diag = self.DeclareDiscreteState(self.layout.size)
        # The task's memory between periods (the limit-aware attitude branch's latch).
        self._task_state = self.DeclareDiscreteState(task.state_size) if task.state_size else None

        #: The constant arguments of the compiled period, or None (see
        #: :func:`stap_drake.planner.compiled.period_arguments`).
        self._fast = None
        #: The avoidance's rows as the compiled period reads them (None: no avoidance).
        self._rows = None
        if avoidance is not None and num_obstacles > 0:
            self._rows = PeriodRows(avoidance, s)
        if params.backend == "compiled":
            self._fast = period_arguments(
                task, self.layout, self._q_lo, self._q_hi, self._v_max, self._a_max
            )
        if self._fast is not None:
            from stap_drake.planner.period import period_step

            self._period_step = period_step
        #: Periods that ended in a numeric error and held instead (see ``_update``).
        self.numeric_errors = 0

        self.DeclareStateOutputPort("position_command", self._q_d)
        self.DeclareStateOutputPort("velocity_command", self._qdot_d)
        self.DeclareStateOutputPort("diagnostics", self._diag)
        # Unrestricted: Drake applies it before the discrete updates of the same
        # instant, so the plant steps with the commands computed here.
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(
            period_sec=params.period_s, offset_sec=0.0, update=self._update
        )

    # ---------------------------------------------------------------- maths
    def integrals(self, context) -> np.ndarray:
        """``[z, w]`` (2s) of ``context`` (the continuous state)."""
        return context.get_continuous_state_vector().CopyToVector()

    def mode(self, context) -> float:
        """``MODE_UNSEEDED``, ``MODE_PLANNING`` or ``MODE_HOLDING``."""
        return context.get_discrete_state(self._held).get_value()[2 * self._s]

    def _inputs_valid(self, context, xs, x_r, xdot_r) -> bool:
        """The status is valid and the measured state and target are finite."""
        # One finiteness test: a sum is finite only if every term is (a sum of huge
        # finite values that overflows also counts as invalid).
        return self._status.Eval(context)[0] >= 0.5 and math.isfinite(
            xs.sum() + x_r.sum() + xdot_r.sum()
        )

    def plan(self, q, qdot, x_r, xdot_r, z, w, q_d, obstacles, task_state=None) -> Evaluation:
        """The method's maths for one period, on numpy arrays (no Context).

        Args:
            q, qdot: measured joint positions and velocities.
            x_r, xdot_r: target pose and velocity (sized by the task).
            z, w: the two integrals (z of the switching term, w of u).
            q_d: the planned position (discrete state).
            obstacles: the ``obstacles`` input (flat), or None without avoidance.
            task_state: the task's discrete state (``task.state_size``), updated in
                place; None: a fresh one (zeros).

        Returns:
            The evaluation every output and event of the planner reads.

        The Drake calls (kinematics, clearance queries) run here; the maths
        after them is one call of the numeric core,
        :func:`stap_drake.numerics.core.plan_core_into` (compiled, or uncompiled), as
        ``PlannerParams.backend`` selects.
        """
        # ---- task block: error, Jacobian rows, feed-forward, unit scaling ----
        if task_state is None and self.task.state_size:
            task_state = np.zeros(self.task.state_size)
        tb = self.task.evaluate(q, x_r, xdot_r, task_state, qdot)
        e, J, xdot_t, S, e_pos, e_att = tb.e, tb.J, tb.xdot_r, tb.S, tb.e_pos, tb.e_att
        # ---- end of task block ----

        J_obs, xdot_obs, k_o, clearance, gamma, margin = self._no_avoidance
        if self._avoidance is not None and self._num_obstacles > 0:
            obstacles = np.reshape(obstacles, (-1, OBSTACLE_STRIDE))
            rows_ = self._avoidance.rows(q, obstacles, qdot)
            J_obs, xdot_obs = rows_.J_obs, rows_.xdot_obs
            k_o, clearance, gamma = rows_.k_o, rows_.clearance, rows_.priority
            margin = rows_.margin
        alpha, beta, u, v, varrho, zdot, wdot, qdot_cmd = self._core(
            e,
            J,
            xdot_t,
            S,
            q,
            qdot,
            z,
            w,
            q_d,
            self._q_lo,
            self._q_hi,
            self._v_max,
            self._a_max,
            J_obs,
            xdot_obs,
            gamma,
            self._gains,
            self._flags,
            tb.v_ref,
            margin,
        )
        alpha_full = np.zeros(self.task.target_size)
        alpha_full[: len(alpha)] = alpha
        core = self._core
        return Evaluation(
            alpha_full, beta, u, v, float(varrho), zdot, wdot, qdot_cmd, e_pos, e_att, k_o,
            clearance, True, bool(getattr(core, "protective_stop", False)),
            int(getattr(core, "qp_status", 0)),
        )  # fmt: skip

    # ---------------------------------------------------------------- events
    def _initialize(self, context, state):
        s = self._s
        xs = self._measured.Eval(context)
        ok = self._status.Eval(context)[0] >= 0.5 and np.all(np.isfinite(xs[:s]))
        if ok:
            self._start(state, MODE_PLANNING, np.clip(xs[:s], self._q_lo, self._q_hi))
        else:
            mode = self.mode(context)
            self._start(state, MODE_UNSEEDED if mode == MODE_UNSEEDED else MODE_HOLDING)

    def _start(self, state, mode, q_d=None):
        """At rest with unwound integrals in ``mode``; q_d kept unless given (a seed).

        Seeded or holding, there is no planned step to integrate at the next update.
        """
        s = self._s
        if q_d is not None:
            state.get_mutable_discrete_state(self._q_d).set_value(q_d)
        state.get_mutable_discrete_state(self._qdot_d).set_value(np.zeros(s))
        state.get_mutable_continuous_state().SetFromVector(np.zeros(2 * s))
        held = np.zeros(2 * s + 2)
        held[2 * s], held[2 * s + 1] = mode, 1.0
        state.get_mutable_discrete_state(self._held).set_value(held)
        diag = state.get_mutable_discrete_state(self._diag)
        diag.set_value(self.layout.at_rest(mode, diag.get_value()))
        if self._task_state is not None:
            state.get_mutable_discrete_state(self._task_state).set_value(
                np.zeros(self.task.state_size)
            )

    def _update(self, context, state):
        """One period (:meth:`_plan_period`). A numeric error in the maths (a division by
        zero or a singular solve in the compiled kernel or the numpy core) does not end
        the run: the planner holds at the ``q_d`` it had (from the Context, which the
        update does not change), at rest, as for a non-finite result, and plans again at
        the next period (``MODE_HOLDING`` resumes). It is reported once on stderr."""
        try:
            self._plan_period(context, state)
        except (ArithmeticError, np.linalg.LinAlgError) as exc:
            if self.numeric_errors == 0:  # the first one
                print(
                    f"stap_drake planner: numeric error at t = {context.get_time():.3f} s "
                    f"({type(exc).__name__}: {exc}); holding, then planning again",
                    file=sys.stderr,
                )
            self.numeric_errors += 1
            self._start(state, MODE_HOLDING, context.get_discrete_state(self._q_d).get_value())

    def _plan_period(self, context, state):
        """One period: one evaluation of the maths, its rates held, the new commands.

        The bus sample the planner reads at ``t_k`` was taken at ``t_(k-1)``,
        when ``q_d`` took its current value: one evaluation of the maths on
        them and on ``[z, w](t_k)`` gives the rates of ``[z, w]``, held for
        ``[t_k, t_(k+1)]`` (the integrator carries the continuous state with
        them) and, from ``w(t_(k+1)) = w(t_k) + period * wdot``, the commands
        ``qdot_d = w(t_(k+1)) / eta_d`` and ``q_d + period * qdot_d`` that the
        arm follows from ``t_k``. (Forms with ``qdot_d = varrho w`` or
        ``K beta`` read ``varrho``/``beta`` off the same evaluation.)
        """
        s, p = self._s, self._p
        if self._fast is not None:
            # The state handed to an unrestricted update starts as a copy of the
            # Context's: read the discrete state from it and write it in place.
            dv = state.get_mutable_discrete_state()
            held = dv.get_mutable_value(self._held)
            if held[2 * s] == MODE_PLANNING and held[2 * s + 1] == 0.0:
                if self._compiled_update(context, dv, held) == 0:
                    return
        else:
            held = context.get_discrete_state(self._held).get_value()
        mode, fresh = held[2 * s], held[2 * s + 1]
        xs = self._measured.Eval(context)
        x_r = self._target_pose.Eval(context)
        xdot_r = self._target_vel.Eval(context)
        if not self._inputs_valid(context, xs, x_r, xdot_r):
            self._start(state, MODE_UNSEEDED if mode == MODE_UNSEEDED else MODE_HOLDING)
            return
        if mode == MODE_UNSEEDED:
            # First valid status: seed q_d at the measurement.
            self._start(state, MODE_PLANNING, np.clip(xs[:s], self._q_lo, self._q_hi))
            return
        if mode == MODE_HOLDING:
            # Resume from the commanded hold position (not the measurement), at rest.
            self._start(state, MODE_PLANNING)
            return
        if fresh:
            # Seeded or resumed at the last update: nothing planned yet to integrate;
            # the commands and [z, w] stay at rest for this period.
            held_next = np.zeros(2 * s + 2)
            held_next[2 * s] = mode
            state.get_mutable_discrete_state(self._held).set_value(held_next)
            return
        q_d = context.get_discrete_state(self._q_d).get_value()
        obstacles = self._obstacles.Eval(context) if self._num_obstacles else None
        zw = context.get_continuous_state_vector().CopyToVector()
        # Read-only, as q_d (a Context view) is: the compiled kernel then always runs the
        # one specialization it warmed up (kernel.warm_up). numba picks among compiled
        # specializations by argument type, and two of them may round differently in
        # the last bit; fig11 is sensitive enough to flip on that.
        zw.setflags(write=False)
        z, w = zw[:s], zw[s:]
        task_state = None
        if self._task_state is not None:
            task_state = context.get_discrete_state(self._task_state).get_value().copy()
        ev = self.plan(xs[:s], xs[s:], x_r, xdot_r, z, w, q_d, obstacles, task_state)
        h = p.period_s
        held_next = np.empty(2 * s + 2)
        held_next[:s] = ev.zdot
        held_next[s : 2 * s] = ev.wdot
        held_next[2 * s], held_next[2 * s + 1] = MODE_PLANNING, 0.0
        # Where the held rates carry the integral by the end of the period.
        w_next = w + h * ev.wdot
        if p.law == "fixed_proportion":
            qdot = p.fixed_proportion_gain * ev.beta
        elif self._switches["s_function_on_output"]:
            qdot = ev.varrho * w_next
        else:
            qdot = w_next / p.eta_d
        if not (np.isfinite(held_next).all() and np.isfinite(qdot).all()):
            # Never integrate or command a non-finite value: hold at q_d.
            self._start(state, MODE_HOLDING)
            return
        # Last-resort guard: the command stays inside the model's velocity and
        # position limits. With limit shaping on and qdot_d = w / eta_d (robust
        # form) it never acts: shaping.acceleration_band is derived for exactly this
        # update (tests/test_limit_safety.py); without shaping, or with the
        # S-function on the output, it may.
        qdot = np.minimum(np.maximum(qdot, -self._v_max), self._v_max)
        q_next = np.minimum(np.maximum(q_d + qdot * h, self._q_lo), self._q_hi)
        state.get_mutable_discrete_state(self._qdot_d).set_value(qdot)
        state.get_mutable_discrete_state(self._q_d).set_value(q_next)
        state.get_mutable_discrete_state(self._held).set_value(held_next)
        diag = state.get_mutable_discrete_state(self._diag)
        diag.set_value(self.layout.planning(ev, w, diag.get_value()))
        if task_state is not None:
            state.get_mutable_discrete_state(self._task_state).set_value(task_state)

    def _compiled_update(self, context, dv, held) -> int:
        """A planning period in one compiled call (:func:`stap_drake.planner.period.period_step`).

        Returns its ``STEP_*`` code: 0 when the new state is written; otherwise
        nothing is written and ``_update`` handles the invalid input or the
        non-finite result as the reference path does (it holds).
        """
        xs = self._measured.Eval(context)
        x_r = self._target_pose.Eval(context)
        xdot_r = self._target_vel.Eval(context)
        status = self._status.Eval(context)
        zw = context.get_continuous_state_vector().CopyToVector()
        q_d = dv.get_mutable_value(self._q_d)
        J_obs, xdot_obs, k_o, clearance, gamma, margin = self._no_avoidance
        if self._rows is not None:
            rows = self._rows(xs, self._obstacles.Eval(context)) if status[0] >= 0.5 else None
            if rows is None:
                return 1
            J_obs, xdot_obs, k_o, clearance, gamma, margin = rows
        task_state = (
            dv.get_mutable_value(self._task_state) if self._task_state is not None else _NO_STATE
        )
        return self._period_step(
            xs,
            x_r,
            xdot_r,
            status,
            zw,
            q_d,
            task_state,
            *self._fast,
            J_obs,
            xdot_obs,
            margin,
            float(gamma),
            float(k_o),
            float(clearance),
            self._gains,
            self._flags,
            q_d,
            dv.get_mutable_value(self._qdot_d),
            held,
            dv.get_mutable_value(self._diag),
        )

    def DoCalcTimeDerivatives(self, context, derivatives):
        # The rates the period's evaluation found (zero while seeding or holding).
        # (get_discrete_state().get_value(i): no BasicVector wrapper, at every step.)
        held = context.get_discrete_state().get_value(self._held)
        derivatives.SetFromVector(held[: 2 * self._s])
