"""The numeric core's parameters: the layout of ``gains`` and ``flags``, the codes, the constants.

The period's core (:func:`stap_drake.numerics.core.plan_core_into`) has a fixed
signature, generic in the number of task rows N (2, 3 or 6) and joints s.
Scalar parameters travel in two small arrays, so that the compiled function
never recompiles for a new parameter set:

- ``gains`` (float64, ``NUM_GAINS``), indexed by the ``G_*`` constants;
- ``flags`` (int64, ``NUM_FLAGS``), indexed by the ``F_*`` constants.

Build both with :func:`pack_params`. numba compiles these module-level values
into the machine code (:mod:`stap_drake.numerics.jit` keys its cache by this file).
"""

from __future__ import annotations

import numpy as np

# Indices into ``gains``.
G_ETA_P = 0
G_ETA_D = 1
G_LAMBDA_SQ = 2
G_EPSILON = 3
G_K_A = 4
G_K_R = 5
G_RHO = 6
G_LIMIT_TAU = 7
G_FIXED_GAIN = 8
G_AVOID_SPEED = 9  # bound on the norm of v (rad/s), robust avoidance
G_PERIOD = 10  # the planner period dT the integration uses (s), for limit shaping
G_DAMP_MAX = 11  # variable damping: largest unit-free lambda^2
G_DAMP_SIGMA = 12  # variable damping: unit-free singular value where it starts
G_ROW_SCALE = 13  # variable damping: 6 slots, task units per unit-free unit, per task row
G_CENTERING_SPEED = 19  # joint centering in the null space: speed at a limit (rad/s), 0 = off
G_DAMPER_HORIZON = (
    20  # damper form: the QP's box is what a_max reaches from qdot in this (s), 0 = off
)
#: joint centering: 0 = the gradient projection; > 0 = the constrained Newton step at this
#: rate (1/s), its speed bounded by G_CENTERING_SPEED (linalg._joint_centering_step)
G_CENTERING_RATE = 21
#: the variable damping's threshold as a floor under constant / error-scaled damping
#: (unit-free smallest singular value; 0 = no floor)
G_SINGULARITY_SIGMA = 22
NUM_GAINS = 23

# Indices into ``flags``.
F_LAW = 0  # LAW_CODES
F_NULL_SPACE_DAMPING = 1
F_S_FUNCTION_ON_OUTPUT = 2
F_LIMIT_SHAPING = 3
F_JOINT_LIMIT_WEIGHTING = 4
F_AVOIDANCE = 5  # AVOID_*
F_AVOID_BLOCK_ROWS = 6  # rows per obstacle point (AVOID_SUMMED)
F_DAMPING = 7  # DAMPING_CODES
F_JOINT_LIMIT_RELAXATION = 8
F_INTEGRAL_ANTI_WINDUP = 9  # z integrates only what the limit shaping lets through
#: damper form: the protective stop (numerics.stop) may be commanded; 0 = never
F_PROTECTIVE_STOP = 10
#: The gradient centering fades with the task error (``joint_centering_settles``).
F_CENTERING_SETTLES = 11
NUM_FLAGS = 12

DAMPING_CODES = {"constant": 0, "variable": 1, "error_scaled": 2}
DAMPING_CONSTANT, DAMPING_VARIABLE, DAMPING_ERROR_SCALED = 0, 1, 2

LAW_CODES = {"sta_tanh": 0, "sta_sign": 1, "fixed_proportion": 2}
LAW_STA_TANH, LAW_STA_SIGN, LAW_FIXED_PROPORTION = 0, 1, 2

#: No avoidance term (``J_obs`` has no rows).
AVOID_NONE = 0
#: Robust form: one stacked DLS over all close points, then ``||v||`` bounded smoothly.
AVOID_STACKED = 1
#: Literal form (eq. 3 as printed): one DLS per point (``F_AVOID_BLOCK_ROWS`` rows), summed.
AVOID_SUMMED = 2
#: Damper form: a QP with one velocity damper per close point (hard, relaxed by a
#: penalised slack only where infeasible) and the joint speed box, correcting the task's
#: motion (docs/AVOIDANCE.md). ``J_obs`` holds the ``K`` damper rows, and the ``gamma``
#: argument carries ``K`` (the form has no priority).
AVOID_DAMPER = 4
#: Damper form: in the QP's cost ``|Js d|^2 + mu |d|_W^2`` over the correction ``d`` of the
#: nominal joint velocity, ``mu`` is this times the task Jacobian's mean squared singular
#: value (weighted): moving the end effector costs 1 / DAMPER_NULL_WEIGHT (400) times what
#: the same joint speed costs in the task's null space.
DAMPER_NULL_WEIGHT = 0.05**2
#: Damper form: the slack ``sigma`` of an infeasible damper (task units/s) costs
#: ``DAMPER_SLACK_WEIGHT / 2 sigma^2``, against ``|Js d|^2 / 2`` for the task (same units).
DAMPER_SLACK_WEIGHT = 1e6
#: Damper QP: the least width of a joint's velocity box (rad/s); equal bounds would both
#: be active at once and make the KKT system singular.
DAMPER_BOX_MIN_WIDTH = 1e-9
#: Damper filter: the least width of a joint's box in the filter's QP (rad/s, 1 rad/s^2
#: over a 1 ms period); the filtered acceleration is clipped into the band afterwards.
DAMPER_FILTER_MIN_WIDTH = 1e-3
#: Damper filter: ``z`` integrates ``1 - tanh(|d a| / (this a_max))`` of its
#: rate where the filter's acceleration correction ``d a`` opposes it (continuous in
#: ``d a``: a correction of 10 % of ``a_max`` stops it three quarters).
DAMPER_FILTER_HOLD = 0.1
#: Damper form: iteration limit of the active-set QP (it ends within 2 s + 2 k + a few).
DAMPER_QP_MAX_ITER = 60
#: Regularisation of the (otherwise undamped) inverse of the null-space joint centering
#: (:func:`stap_drake.numerics.linalg._joint_centering_velocity`), task units squared
#: (mm^2, rad^2): it only keeps the projector finite at a singularity.
CENTERING_EPS = 1e-6

#: ``damping: error_scaled``: the smallest fraction of ``lambda^2`` kept (at zero error a
#: singular arm's damped system stays invertible: never a NaN).
ERROR_DAMPING_FLOOR = 1e-3


def pack_params(params, switches: dict, avoidance_mode: int, block_rows: int, row_scale=None):
    """``(gains, flags)`` arrays for the period's core from planner parameters.

    Args:
        params: the planner's parameters (a ``PlannerParams``; read by attribute).
        switches: ``params.resolved()`` (the three robust switches).
        avoidance_mode: one of the ``AVOID_*`` codes.
        block_rows: rows of ``J_obs`` per obstacle point (2 planar, 3 spatial).
        row_scale: per task row (N <= 6), task units per unit-free unit, for
            ``damping: variable`` and the singularity floor (see
            :func:`stap_drake.numerics.linalg._variable_damping`); None: 1 on every row.

    Returns:
        ``gains`` (float64) and ``flags`` (int64).
    """
    gains = np.zeros(NUM_GAINS)
    gains[G_ETA_P] = params.eta_p
    gains[G_ETA_D] = params.eta_d
    gains[G_LAMBDA_SQ] = params.lambda_sq
    gains[G_EPSILON] = params.epsilon
    gains[G_K_A] = params.k_a
    gains[G_K_R] = params.k_r
    gains[G_RHO] = params.rho
    gains[G_LIMIT_TAU] = params.limit_shaping_tau_s
    gains[G_FIXED_GAIN] = params.fixed_proportion_gain
    gains[G_AVOID_SPEED] = params.max_avoidance_speed_rad_s
    gains[G_PERIOD] = params.period_s
    gains[G_DAMP_MAX] = params.damping_lambda_max_sq
    gains[G_DAMP_SIGMA] = params.damping_sigma_threshold
    gains[G_CENTERING_SPEED] = params.joint_centering_speed_rad_s
    gains[G_DAMPER_HORIZON] = params.damper_accel_horizon_s
    gains[G_CENTERING_RATE] = params.joint_centering_rate_per_s
    gains[G_SINGULARITY_SIGMA] = params.singularity_damping_sigma
    # Without row scales the rows count as unit-free (no division by zero in the
    # variable damping or its singularity floor).
    gains[G_ROW_SCALE : G_ROW_SCALE + 6] = 1.0
    if row_scale is not None:
        gains[G_ROW_SCALE : G_ROW_SCALE + len(row_scale)] = row_scale
    flags = np.zeros(NUM_FLAGS, dtype=np.int64)
    flags[F_LAW] = LAW_CODES[params.law]
    flags[F_NULL_SPACE_DAMPING] = bool(switches["null_space_damping"])
    flags[F_S_FUNCTION_ON_OUTPUT] = bool(switches["s_function_on_output"])
    flags[F_LIMIT_SHAPING] = bool(switches["limit_shaping"])
    flags[F_JOINT_LIMIT_WEIGHTING] = bool(params.joint_limit_weighting)
    flags[F_AVOIDANCE] = avoidance_mode
    flags[F_AVOID_BLOCK_ROWS] = block_rows
    flags[F_DAMPING] = DAMPING_CODES[params.damping]
    flags[F_JOINT_LIMIT_RELAXATION] = bool(params.joint_limit_relaxation)
    flags[F_INTEGRAL_ANTI_WINDUP] = bool(params.integral_anti_windup)
    flags[F_PROTECTIVE_STOP] = bool(params.damper_protective_stop)
    flags[F_CENTERING_SETTLES] = bool(params.joint_centering_settles)
    return gains, flags
