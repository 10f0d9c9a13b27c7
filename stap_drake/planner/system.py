"""The STAP planner as a Drake LeafSystem.

State, by kind (all of it in the Context):

- continuous ``[z, w]`` (2s): ``z`` integrates the switching term of the
  super-twisting law, ``w`` integrates ``u`` (eqs. 11-12);
- discrete ``q_d`` and ``qdot_d`` (s each), updated every ``period_s`` by
  eq. 14 and published through state output ports (``position_command``,
  ``velocity_command``), so the commands have no direct feedthrough from the
  measured state;
- discrete ``held`` ``[zdot, wdot, mode, fresh]`` (2s + 2): the derivatives
  of ``[z, w]`` that the period's one evaluation of the maths found, held
  over the period (``DoCalcTimeDerivatives`` returns them, as a controller
  holds its computed rates between samples); ``mode``: 0 = not yet seeded
  (waiting for a first valid status), 1 = planning, 2 = holding (stale or
  invalid status/inputs); ``fresh`` = 1 right after a seed or a resume
  (nothing planned yet to integrate);
- discrete ``diagnostics`` (``DiagnosticsLayout``): what that one evaluation
  found, published through a state output port, so a logger reads it
  without evaluating anything.
- discrete task state (``TaskSpace.state_size``, only where the task keeps
  one): the latched axis of the limit-aware attitude branch
  (``attitude_branch: limit_aware``) or the joint wrap's progress
  (``attitude_branch: joint_wrap``, ``joint_flip``), :mod:`stap_drake.task.spatial`; zeros
  after a seed or a hold.

One periodic (unrestricted) update every ``period_s`` evaluates the method's
maths exactly once. At ``t_k`` it reads the bus sample taken at ``t_(k-1)``,
when ``q_d`` took its current value, and the continuous ``[z, w](t_k)``. The
evaluation gives ``[zdot, wdot]``, held for ``[t_k, t_(k+1)]``; the
simulator's integrator carries ``[z, w]`` to ``t_(k+1)`` with them (exact for
any scheme, the rates being constant over the period). The commands for that
period come from the value the integral reaches at its end,
``w(t_(k+1)) = w(t_k) + period * wdot``: ``qdot_d = w(t_(k+1)) / eta_d`` and
``q_d + period * qdot_d`` (the semi-implicit Euler step that
:func:`laws.acceleration_bounds` is derived for). The update is unrestricted,
so Drake applies it before the plant's and the bus's discrete updates of the
same instant.

Two forms are selectable (``PlannerParams.form``):

``literal``
    eqs. 1-14 as printed: ``beta = J* alpha + (I - J* J) v``,
    ``w' = u``, ``qdot_d = varrho w``.
``robust`` (default)
    three changes, each switchable on its own for measurement:

    1. *null-space damping*: ``beta = J* alpha + (I - J* J)(v - eta_d qdot)``.
       The paper replaces ``eta_d J* J qddot`` by ``eta_d qddot`` (it assumes
       ``J* J = I``); adding the null-space part of ``-eta_d qdot`` to the
       system error makes ``d beta / d qddot = -eta_d I`` hold exactly, so
       the super-twisting law also drives the null-space velocity to zero and
       the redundant joints stop drifting.
    2. *S-function off the output*: ``qdot_d = w / eta_d``, i.e. ``varrho``
       held at its saturation value ``1 / eta_d``. The literal
       ``qdot_d = varrho w`` shrinks the loop gain near the target and the
       error cycles; with ``w = eta_d qdot_d`` the identity ``u = eta_d qddot``
       of eq. 9 is exact.
    3. *limit shaping* (the anti-windup): the planned acceleration
       ``u / eta_d`` passes through a smooth S-shaped saturation into an
       interval that respects acceleration, velocity and position limits
       before it is integrated, so ``w`` cannot wind up. The interval is
       derived for this discrete integration (period and lag included, see
       :func:`laws.acceleration_bounds`), so the commands never need clipping.
"""

import math
import sys
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import LeafSystem

from stap_drake import core, laws
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.task import ATTITUDE_BRANCHES, TaskSpace, make_task

MODE_UNSEEDED, MODE_PLANNING, MODE_HOLDING = 0.0, 1.0, 2.0

#: The damping of the DLS inverse (``PlannerParams.damping``).
DAMPINGS = ("constant", "variable", "error_scaled")

#: Values of ``PlannerParams.backend``.
BACKENDS = ("compiled", "reference")
#: The task state of a task without one (the compiled period's argument).
_NO_STATE = np.zeros(0)


@dataclass
class PlannerParams:
    """Planner parameters.

    Gains act on task coordinates whose lengths are expressed in
    ``task_length_unit_m`` (default millimetres: the paper's Table 2 behaves
    as published only in mm; see README). Angles are in rad, time in s.
    """

    law: str = "sta_tanh"
    form: str = "robust"
    k_a: float = 25.0
    k_r: float = 1.0
    rho: float = 15.0
    eta_p: float = 0.05
    eta_d: float = 0.05
    #: The paper's constant damping ``lambda^2`` (``damping: constant``), in task units
    #: squared: mm^2 on the position rows and rad^2 on the attitude row alike, so its
    #: effect depends on the length unit (Table 2's 0.01 barely damps the mm rows).
    lambda_sq: float = 0.01
    #: ``constant`` (default, the paper's ``J W^-1 J^T + lambda^2 I``), ``variable``:
    #: unit-free per-row damping that is zero away from singularities and rises to
    #: ``damping_lambda_max_sq`` at one (``laws.variable_damping``; Nakamura/Chiaverini),
    #: or ``error_scaled``: ``lambda^2 min(1, |alpha| / epsilon)``, the constant damping
    #: while the error is large and vanishing with it (``core.error_scaled_damping``;
    #: on in ``diagrams/iiwa_static.yaml``).
    damping: str = "constant"
    #: ``variable`` damping: the largest unit-free ``lambda^2`` (at a singularity).
    damping_lambda_max_sq: float = 0.01
    #: ``variable`` damping: the unit-free smallest singular value below which it starts.
    damping_sigma_threshold: float = 0.1
    #: ``variable`` damping: the length that makes position rows unit-free, m; 0 takes the
    #: arm's reach (distance of the end effector from the world origin at q = 0).
    characteristic_length_m: float = 0.0
    epsilon: float = 3.0
    #: Gain K of the fixed-proportion baseline ``qdot_d = K beta`` (1/s). 17.5 makes it
    #: converge in about 12 s on fig8, as the paper set its baselines (measured with
    #: ``stap-drake sweep diagrams/fig10.yaml --param fixed_proportion_gain=...``:
    #: K = 16, 17, 18 give 12.6, 12.2, 11.9 s; see docs/REPRODUCTION.md).
    fixed_proportion_gain: float = 17.5
    task_length_unit_m: float = 0.001
    period_s: float = 0.001
    joint_limit_weighting: bool = True
    #: Chan & Dubey's relaxation: a joint moving away from its nearer limit gets weight 1.
    joint_limit_relaxation: bool = False
    #: Time constant with which limit shaping steers a joint off a limit, s.
    limit_shaping_tau_s: float = 0.05
    #: Conditional integration of ``z`` against limit shaping (``core.z_anti_windup``):
    #: ``z`` stops winding up while a joint is held at a speed or position limit.
    #: Off by default (the planar figures' numbers); on in the iiwa scenarios.
    integral_anti_windup: bool = False
    #: Null-space joint centering (gradient projection, ``core.joint_centering_velocity``):
    #: the centering speed at a joint limit, rad/s; 0 (default) is off.
    joint_centering_speed_rad_s: float = 0.0
    #: The spatial task's attitude branch: ``shortest`` (default, the rotation vector of
    #: ``R_r R^T``, angle <= pi), ``limit_aware`` (the long way round where the short
    #: one would drive a joint into its limit), ``joint_wrap`` (the short one, and
    #: where the flange or base joint is blocked at a limit that the same pose one turn
    #: round is clear of, the target moved along that joint's orbit until it has gone
    #: round), or ``joint_flip`` (the joint wrap, and where two joints are blocked and no
    #: single wrap helps, a flip of a spherical triple, ``(q_a -+ pi, -q_b, q_c -+ pi)``,
    #: the same pose, tracked as a moving target); :mod:`stap_drake.task.spatial`.
    #: ``joint_flip`` is on in ``diagrams/iiwa_static.yaml``; no effect on the planar task.
    attitude_branch: str = "shortest"
    #: Fraction of the model's velocity/acceleration limits the planner may use.
    limit_fraction: float = 0.95
    #: Overrides of the three robust changes (None: follow ``form``).
    null_space_damping: bool | None = None
    s_function_on_output: bool | None = None
    limit_shaping: bool | None = None
    # Obstacle avoidance (eq. 3); see stap_drake.avoidance.
    avoidance: bool = True
    avoidance_form: str = "robust"
    #: Critical distance of eq. 3, m. Here ``d`` is the surface-to-surface distance
    #: between the obstacle and the arm's collision geometry (a SceneGraph query), not
    #: the paper's distance to the obstacle's centre: the paper's ``d_m`` is this plus
    #: the obstacle's radius.
    d_m_m: float = 0.08
    #: ||xdot_o|| = max(speed_factor * ||xdot_obs||, min_escape_speed), m/s.
    escape_speed_factor: float = 1.5
    min_escape_speed_m_s: float = 0.05
    #: Robust form: bound on ||v|| (rad/s) and on k_o.
    max_avoidance_speed_rad_s: float = 1.5
    max_avoidance_gain: float = 20.0
    #: Robust form: avoidance priority gamma rises from 0 at
    #: ``priority_fraction * d_m`` to 1 at contact.
    priority_fraction: float = 0.5
    #: Passing form: the gain acts on the distance the obstacle will have after
    #: this look-ahead at its closing speed (a time-to-contact gain), s.
    avoidance_horizon_s: float = 0.3
    #: Passing form: a contact closer than this (time at the closing speed) is imminent:
    #: the escape then also takes the joints the task keeps in its null space, s.
    avoidance_urgency_s: float = 0.15
    #: Passing form: bound on ``||v||`` (rad/s). Twice the robust form's: with the task kept
    #: in the escape's null space the escape has fewer joints to move the close point
    #: with, and 1.5 rad/s let the fastest tuning obstacles (0.18-0.2 m/s) through.
    passing_max_speed_rad_s: float = 3.0
    #: Passing form: the escape's bounded step. "trust_region" (round 4): the step of norm
    #: ``tanh``-bounded by ``passing_max_speed_rad_s`` that comes closest to the escape
    #: (Levenberg-Marquardt, ``core.trust_region_step``); "scaled" (round 3): the DLS
    #: solution scaled down to that norm (docs/AVOIDANCE.md, round 4).
    passing_escape: str = "trust_region"
    #: Passing form: what bounds the escape. "box" (round 5): every joint's speed,
    #: ``|v_j| <= min(passing_max_speed_rad_s, the joint's limit)`` (smoothly); "ball"
    #: (rounds 2-4): the Euclidean norm ``|v|``, which holds seven joints to
    #: ``3 / sqrt(7)`` rad/s each when they share the escape (docs/AVOIDANCE.md, round 5).
    passing_speed_bound: str = "box"
    #: Passing form: in the escape's least squares an error along a close point's contact
    #: normal costs this factor squared times one across it (1: rounds 2-4). Along the
    #: normal the error decides a collision, across it only how fast the obstacle passes.
    passing_normal_weight: float = 3.0
    #: Damper form (round 6; docs/AVOIDANCE.md). Its defaults are round 9 as frozen
    #: (docs/AVOIDANCE.md, "Round 9"); rounds 6-8 are overrides of them
    #: (``avoidance.ROUND6``, ``ROUND7``, ``ROUND8``). A close point closer than this gets a
    #: velocity damper in the QP, m.
    damper_influence_m: float = 0.15
    #: Damper form: the distance the damper holds the point at (its separation rate may
    #: not be negative there; inside it the point must move away), m (round 6: 0.01).
    #: Since round 9 the largest such distance (``damper_safety_min_m``) and the sweep
    #: dampers' margin.
    damper_safety_m: float = 0.015
    #: Damper form: ``xi``, the approach speed the damper allows at ``damper_influence_m``
    #: (falling linearly to 0 at ``damper_safety_m``), m/s.
    damper_speed_m_s: float = 0.1
    #: Damper form: the nominal null-space motion the QP corrects: "passing" (the passing
    #: form's escape in the task's null space, without its priority; round 6) or "none".
    damper_nominal: str = "none"
    #: Damper form: the QP's box is also what the acceleration limits reach from the
    #: measured joint velocity in this time (0: the speed limits only), s.
    damper_accel_horizon_s: float = 0.05
    #: Damper form, round 7 (docs/AVOIDANCE.md): the dampers also hold for the planned
    #: velocity of the next period, ``D (qdot_d + a dT) >= b``: the planned acceleration
    #: ``a`` is corrected by the same QP inside the limit-shaping band (a safety filter on
    #: what the arm is commanded, not only on the reference the super-twisting law follows).
    #: False: round 6.
    damper_filter: bool = True
    #: Damper form: which arm points get a damper: "closest" (round 6: the closest point
    #: of each obstacle) or "links" (round 7: the closest point of every link within
    #: ``damper_influence_m`` of each obstacle, so a damper does not jump between links).
    damper_pairs: str = "closest"
    #: Damper form: the approach speed a damper allows against the distance: "linear"
    #: (round 6: ``damper_speed_m_s`` at ``damper_influence_m``, 0 at ``damper_safety_m``)
    #: or "braking" (round 7: what the deceleration ``damper_brake_m_s2`` stops in
    #: the distance left to ``damper_safety_m``; ``avoidance.damper_allowance``).
    damper_profile: str = "braking"
    #: Damper form, braking profile: the deceleration of the approach it plans with, m/s^2.
    damper_brake_m_s2: float = 1.0
    #: Damper form (round 9; docs/AVOIDANCE.md): a contact damper's safety distance is
    #: ``min(damper_safety_m, d_0 + tau |v_o|)`` with the obstacle's speed ``|v_o|``
    #: (``avoidance.contact_safety``): the margin is what the obstacle covers in ``tau``;
    #: this is ``d_0``, m. Equal to ``damper_safety_m``: a fixed margin (round 8).
    damper_safety_min_m: float = 0.001
    #: Damper form (round 9): ``tau`` of ``damper_safety_min_m``, s.
    damper_safety_time_s: float = 0.1
    #: Damper form (round 8): sweep dampers clear each obstacle's path this far ahead
    #: of it (``avoidance.Avoidance._sweep_dampers``), s; 0: none (rounds 6 and 7).
    damper_sweep_horizon_s: float = 1.0
    #: Numeric core: "compiled" (numba, :mod:`stap_drake.kernel`) or "reference"
    #: (numpy, :mod:`stap_drake.core`); same results (see tests/test_kernel.py).
    backend: str = "compiled"

    def resolved(self) -> dict:
        """The three robust switches after applying ``form``."""
        robust = self.form == "robust"

        def pick(v, default):
            return default if v is None else bool(v)

        return dict(
            null_space_damping=pick(self.null_space_damping, robust),
            s_function_on_output=pick(self.s_function_on_output, not robust),
            limit_shaping=pick(self.limit_shaping, robust),
        )


class DiagnosticsLayout:
    """Names the entries of the planner's ``diagnostics`` output vector."""

    def __init__(self, num_joints: int, task_dim: int = 3):
        s, n = num_joints, task_dim
        names = [("alpha", n), ("beta", s), ("u", s), ("w", s), ("v", s)]
        names += [
            (k, 1)
            for k in (
                "varrho",
                "position_error_m",
                "attitude_error_rad",
                "k_o",
                "clearance_m",
                "mode",
                "fault",
            )
        ]
        self.slices = {}
        i = 0
        for name, size in names:
            self.slices[name] = (
                slice(i, i + size) if size > 1 or name in ("alpha", "beta", "u", "w", "v") else i
            )
            i += size
        self.size = i

    def get(self, data: np.ndarray, name: str) -> np.ndarray:
        """Entry ``name`` of a diagnostics vector (or of a (size, T) log)."""
        return data[self.slices[name]]


def _core_function(backend: str):
    """The numeric core for ``backend`` (the compiled one imports numba on first use)."""
    if backend == "compiled":
        from stap_drake import kernel

        kernel.warm_up()
        return kernel.PlanCore()
    return core.plan_core


@dataclass(slots=True)
class _Eval:
    """Everything the planner computes from one Context (cached)."""

    alpha: np.ndarray
    beta: np.ndarray
    u: np.ndarray
    v: np.ndarray
    varrho: float
    zdot: np.ndarray
    wdot: np.ndarray
    qdot_cmd: np.ndarray
    e_pos: float
    e_att: float
    k_o: float
    clearance: float
    valid: bool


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
        if params.law not in laws.LAWS:
            raise ValueError(f"planner.law: {params.law!r} is not one of {laws.LAWS}")
        if params.form not in ("robust", "literal"):
            raise ValueError(f"planner.form: {params.form!r} is not 'robust' or 'literal'")
        if params.damping not in DAMPINGS:
            raise ValueError(f"planner.damping: {params.damping!r} is not one of {DAMPINGS}")
        if params.attitude_branch not in ATTITUDE_BRANCHES:
            raise ValueError(
                f"planner.attitude_branch: {params.attitude_branch!r} is not one of"
                f" {ATTITUDE_BRANCHES}"
            )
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
        if params.backend not in BACKENDS:
            raise ValueError(f"planner.backend: {params.backend!r} is not one of {BACKENDS}")
        # The compiled kernel mirrors the reference core, every option included
        # (tests/test_kernel.py).
        self._core = _core_function(params.backend)
        if avoidance is None or num_obstacles == 0:
            mode, block = core.AVOID_NONE, 2
        else:
            mode, block = avoidance.core_mode, avoidance.block_rows
        self._gains, self._flags = core.pack_params(
            params, self._switches, mode, block, row_scale=self._row_scale
        )
        # Avoidance arrays of a period without obstacles: (J_obs, xdot_obs, k_o, clearance, gamma).
        self._no_avoidance = (np.zeros((0, s)), np.zeros(0), 0.0, np.inf, 0.0)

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

        self._fast = self._compiled_period(params)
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

    def _compiled_period(self, params: PlannerParams):
        """The arguments of :func:`stap_drake.period.period_step` that never change,
        or None where the period is not compiled end to end (``backend: reference``,
        or an arm without a serial chain, see :func:`stap_drake.task.chain.serial_chain`).
        """
        if params.backend != "compiled" or self.task.name not in ("planar", "spatial"):
            return None
        from stap_drake import period
        from stap_drake.task.chain import serial_chain

        chain = serial_chain(self.task.plant, self.task.frame_name)
        if chain is None:
            return None
        L, s = self.layout, self._s
        n = self.task.target_size
        # period_step writes the diagnostics in DiagnosticsLayout's order.
        if (L.slices["beta"].start, L.slices["fault"], L.size) != (n, n + 4 * s + 6, n + 4 * s + 7):
            raise RuntimeError("DiagnosticsLayout and stap_drake.period disagree")
        kind = period.TASK_PLANAR if self.task.name == "planar" else period.TASK_SPATIAL
        if getattr(self.task, "limit_aware", False):
            kind = period.TASK_SPATIAL_LIMIT_AWARE
        wrap = getattr(self.task, "wrap", None)
        if getattr(self.task, "joint_wrap", False):
            kind = period.TASK_SPATIAL_JOINT_WRAP
        else:
            wrap = None
        if wrap is None:  # no wrap joints (unused by the other task kinds)
            wrap = (
                -np.ones(2, dtype=np.int64),
                np.zeros((2, 3)),
                np.zeros((2, 3)),
                np.ones((2, 2)),
            )
        flip = getattr(self.task, "flip", None)
        if flip is None:  # no flip triples (joint_flip off)
            flip = (np.zeros((0, 3), dtype=np.int64), np.ones(s), np.ones(s), np.zeros(s))
        period.warm_up()
        self._period_step = period.period_step
        return (
            chain.A,
            chain.axis,
            chain.kind,
            chain.qidx,
            chain.T_E,
            kind,
            np.asarray(self.task.rows, dtype=np.int64),
            np.asarray(self.task.S, dtype=float),
            self._q_lo,
            self._q_hi,
            self._v_max,
            self._a_max,
            *wrap,
            *flip,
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

    def plan(self, q, qdot, x_r, xdot_r, z, w, q_d, obstacles, task_state=None) -> _Eval:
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
        after them is one call of the numeric core, :func:`stap_drake.core.plan_core`
        (numpy reference) or :func:`stap_drake.kernel.plan_core` (compiled), as
        ``PlannerParams.backend`` selects.
        """
        # ---- task block: error, Jacobian rows, feed-forward, unit scaling ----
        if task_state is None and self.task.state_size:
            task_state = np.zeros(self.task.state_size)
        tb = self.task.evaluate(q, x_r, xdot_r, task_state, qdot)
        e, J, xdot_t, S, e_pos, e_att = tb.e, tb.J, tb.xdot_r, tb.S, tb.e_pos, tb.e_att
        # ---- end of task block ----

        J_obs, xdot_obs, k_o, clearance, gamma = self._no_avoidance
        if self._avoidance is not None and self._num_obstacles > 0:
            obstacles = np.reshape(obstacles, (-1, OBSTACLE_STRIDE))
            rows_ = self._avoidance.rows(q, obstacles, qdot)
            J_obs, xdot_obs = rows_.J_obs, rows_.xdot_obs
            k_o, clearance, gamma = rows_.k_o, rows_.clearance, rows_.priority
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
        )
        alpha_full = np.zeros(self.task.target_size)
        alpha_full[: len(alpha)] = alpha
        return _Eval(
            alpha_full,
            beta,
            u,
            v,
            float(varrho),
            zdot,
            wdot,
            qdot_cmd,
            e_pos,
            e_att,
            k_o,
            clearance,
            True,
        )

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
        L = self.layout
        d = np.zeros(L.size)
        d[L.slices["position_error_m"]] = np.nan
        d[L.slices["attitude_error_rad"]] = np.nan
        d[L.slices["clearance_m"]] = -1.0
        d[L.slices["mode"]] = mode
        d[L.slices["fault"]] = 0.0 if mode == MODE_PLANNING else 1.0
        state.get_mutable_discrete_state(self._diag).set_value(d)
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
        # form) it never acts: laws.acceleration_bounds is derived for exactly this
        # update (tests/test_limit_safety.py); without shaping, or with the
        # S-function on the output, it may.
        qdot = np.minimum(np.maximum(qdot, -self._v_max), self._v_max)
        q_next = np.minimum(np.maximum(q_d + qdot * h, self._q_lo), self._q_hi)
        state.get_mutable_discrete_state(self._qdot_d).set_value(qdot)
        state.get_mutable_discrete_state(self._q_d).set_value(q_next)
        state.get_mutable_discrete_state(self._held).set_value(held_next)
        state.get_mutable_discrete_state(self._diag).set_value(self._diagnostics(ev, w))
        if task_state is not None:
            state.get_mutable_discrete_state(self._task_state).set_value(task_state)

    def _compiled_update(self, context, dv, held) -> int:
        """A planning period in one compiled call (:func:`stap_drake.period.period_step`).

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
        J_obs, xdot_obs, k_o, clearance, gamma = self._no_avoidance
        if self._avoidance is not None and self._num_obstacles > 0:
            if not (status[0] >= 0.5 and math.isfinite(xs.sum())):
                return 1
            obstacles = np.reshape(self._obstacles.Eval(context), (-1, OBSTACLE_STRIDE))
            s = self._s
            rows_ = self._avoidance.rows(xs[:s], obstacles, xs[s:])
            J_obs = np.ascontiguousarray(rows_.J_obs, dtype=float)
            xdot_obs = np.ascontiguousarray(rows_.xdot_obs, dtype=float)
            k_o, clearance, gamma = rows_.k_o, rows_.clearance, rows_.priority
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
        derivatives.SetFromVector(context.get_discrete_state(self._held).get_value()[: 2 * self._s])

    def _diagnostics(self, ev: _Eval, w) -> np.ndarray:
        L = self.layout
        d = np.empty(L.size)
        d[L.slices["alpha"]] = ev.alpha
        d[L.slices["beta"]] = ev.beta
        d[L.slices["u"]] = ev.u
        d[L.slices["w"]] = w
        d[L.slices["v"]] = ev.v
        d[L.slices["varrho"]] = ev.varrho
        d[L.slices["position_error_m"]] = ev.e_pos
        d[L.slices["attitude_error_rad"]] = ev.e_att
        d[L.slices["k_o"]] = ev.k_o
        d[L.slices["clearance_m"]] = ev.clearance if np.isfinite(ev.clearance) else -1.0
        d[L.slices["mode"]] = MODE_PLANNING
        d[L.slices["fault"]] = 0.0
        return d
