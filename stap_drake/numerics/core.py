"""One period of the method after the Drake calls, compiled (the planner's numeric core).

:class:`~stap_drake.planner.StapPlanner` splits a period in two:

1. the Drake part: the end-effector pose and Jacobian from the MultibodyPlant,
   the task error and rows, the SceneGraph clearance queries of the avoidance term;
2. :func:`plan_core_into`: everything after those calls (the task and system errors
   ``alpha``/``beta`` with the weighted DLS inverse and the null-space term, the
   avoidance solve, the S-function, the law and limit shaping).

The formulas, with the paper's equations (``shared/paper/stap_paper.txt``):

- eq. 7: ``alpha = eta_p S e + eta_d S (xdot_t - J qdot)`` (``S`` scales task rows to
  the gains' units), ``Js = S J``;
- eq. 2 / 8: ``beta = n + (1 - gamma) J* (alpha - Js n)`` with ``J*`` the weighted DLS
  inverse (:func:`~stap_drake.numerics.linalg._dls_apply`) and ``n`` the null-space
  term: the avoidance velocity ``v`` (eq. 3; :mod:`stap_drake.numerics.escape`) as
  printed, or ``eta_d (v - qdot)`` with ``null_space_damping`` (``v`` is a joint
  velocity: compared with ``qdot`` on the task term's ``eta_d`` scale. With damping
  ``beta = 0`` leaves a steady task bias ``alpha = -lambda^2 (Js W^-1 Js^T)^-1 Js eta_d
  (v - qdot)``; ``damping: variable`` is zero away from singularities, and so is the
  bias);
- eqs. 10-11: ``u = k_a |beta|^1/2 sw + (k_r / 2) z``, ``zdot = sw``, ``sw = tanh(rho
  beta)`` or ``sgn(beta)``; ``wdot = u``;
- eq. 13: ``varrho = (|alpha| + |v|) / (eta_d (|alpha| + |v| + epsilon))``, and the
  planned velocity ``qdot_cmd = w varrho`` (as printed) or ``w / eta_d``
  (``s_function_on_output: false``, the robust change: the S-function leaves the
  output, so the velocity is the integral of the planned acceleration);
- limit shaping (:mod:`stap_drake.numerics.shaping`): ``wdot = eta_d
  sigma(u / eta_d)`` with ``sigma`` the soft saturation into the band that keeps
  ``q_d`` in its limits.

``damping: error_scaled`` (:func:`~stap_drake.numerics.linalg.error_scaled_damping`)
scales the damping with the error; ``singularity_damping_sigma`` keeps the variable
damping (:func:`~stap_drake.numerics.linalg._variable_damping`, with that threshold: zero
away from singularities), scaled with the error as ``error_scaled`` is, as a floor under
the constant damping; under ``error_scaled`` only beyond ``epsilon`` (full from 2
``epsilon``: scaled as for the constant damping it slowed the last hundredths of a
radian along a weak direction, and 2 of the 1010/1020 held-out family no longer
converged; without it an out-of-reach target swung the arm at 1.9 rad/s). Table 2's
``lambda^2 = 0.01`` mm^2 bounds a weak direction's gain by ``1 / (2 lambda)`` = 5 rad/s
per gain unit, so at the singular pose an out-of-reach target stretches the arm into,
``J* alpha`` of a 2 m error asks for hundreds of rad/s and flips sign across the
singularity: the joints swing through it at their speed limit (limit shaping bounds
them, nothing else does); with the floor they stop where ``J* alpha = 0``;
``integral_anti_windup``
(:func:`~stap_drake.numerics.shaping.integration_rate`) integrates ``z`` only with what
gets through the limit shaping.

The signature is fixed and generic in the number of task rows N and joints s;
scalar parameters travel in ``gains`` and ``flags`` (:mod:`stap_drake.numerics.params`).
:mod:`stap_drake.numerics.backend` calls it from Python, compiled or (``backend:
reference``) as plain Python for a debugger. ``cache=True`` keeps the machine code in
``__pycache__``: the first run in a fresh checkout compiles, later processes load it.
"""

from __future__ import annotations

import math

import numpy as np

from stap_drake.numerics.escape import (
    _avoidance_velocity,
    _damper_qp,
    damper_rows,
)
from stap_drake.numerics.jit import njit
from stap_drake.numerics.laws import s_function
from stap_drake.numerics.layout import (
    OUT_BETA,
    OUT_QDOT_CMD,
    OUT_QP_STATUS,
    OUT_STOP,
    OUT_U,
    OUT_V,
    OUT_VARRHO,
    OUT_WDOT,
    OUT_ZDOT,
    out_scalar_index,
    out_vector,
)
from stap_drake.numerics.linalg import (
    _clip,
    _dls_apply,
    _joint_centering_step,
    _joint_centering_velocity,
    _joint_limit_weights,
    _norm,
    _variable_damping,
    error_scaled_damping,
)
from stap_drake.numerics.params import (
    AVOID_DAMPER,
    DAMPER_BOX_MIN_WIDTH,
    DAMPER_FILTER_HOLD,
    DAMPER_FILTER_MIN_WIDTH,
    DAMPING_ERROR_SCALED,
    DAMPING_VARIABLE,
    F_AVOID_BLOCK_ROWS,
    F_AVOIDANCE,
    F_CENTERING_SETTLES,
    F_DAMPING,
    F_INTEGRAL_ANTI_WINDUP,
    F_JOINT_LIMIT_RELAXATION,
    F_JOINT_LIMIT_WEIGHTING,
    F_LAW,
    F_LIMIT_SHAPING,
    F_NULL_SPACE_DAMPING,
    F_PROTECTIVE_STOP,
    F_S_FUNCTION_ON_OUTPUT,
    G_AVOID_SPEED,
    G_CENTERING_RATE,
    G_CENTERING_SPEED,
    G_DAMP_MAX,
    G_DAMP_SIGMA,
    G_DAMPER_HORIZON,
    G_EPSILON,
    G_ETA_D,
    G_ETA_P,
    G_FIXED_GAIN,
    G_K_A,
    G_K_R,
    G_LAMBDA_SQ,
    G_LIMIT_TAU,
    G_PERIOD,
    G_RHO,
    G_ROW_SCALE,
    G_SINGULARITY_SIGMA,
    LAW_FIXED_PROPORTION,
    LAW_STA_TANH,
)
from stap_drake.numerics.qp import QP_OPTIMAL
from stap_drake.numerics.shaping import acceleration_band, integration_rate, soft_saturate_one
from stap_drake.numerics.stop import (
    PROTECTIVE_STOP_SLACK_M_S,
    inside_safety,
    no_safe_motion,
    protective_stop,
)


@njit(cache=True)
def damper_box(qdot, v_max, a_max, horizon):
    """The damper QP's joint velocity box: the speed limits and, with ``horizon > 0`` (s),
    what the acceleration limits reach from ``qdot`` in it (``lo <= hi`` always).

    A reference outside what the arm can reach soon is not followed soon: the dampers
    would then hold for the reference and not for the arm.
    """
    s = qdot.shape[0]
    lo_q, hi_q = -v_max.copy(), v_max.copy()
    if horizon > 0.0:
        for j in range(s):
            lo_q[j] = max(lo_q[j], qdot[j] - a_max[j] * horizon)
            hi_q[j] = min(hi_q[j], qdot[j] + a_max[j] * horizon)
            lo_q[j] = min(lo_q[j], hi_q[j] - DAMPER_BOX_MIN_WIDTH)
    return lo_q, hi_q


@njit(cache=True)
def damper_filter(
    Js, winv, qdot_cmd, wdot, eta_d, zdot, c, a_lo, a_hi, v_max, a_max, D, b, period, margin, tol
):
    """The dampers held by the planned velocity of the next period (``wdot``, ``zdot``
    filtered in place).

    The next planned velocity is ``qdot+ = qdot_cmd + dT c a``, with ``a = wdot / eta_d``
    the shaped acceleration of the period, in the limit-shaping band ``[a_lo, a_hi]``
    (``c = 1``; with ``s_function_on_output`` ``c`` is the S-function times ``eta_d``).
    The filter solves :func:`~stap_drake.numerics.escape._damper_qp` on ``qdot+``:

        ``min |Js d|^2 + mu |d|_W^2 + rho |sigma|^2``
        ``s.t. D (x_nom + d) + sigma >= b,  lo <= x_nom + d <= hi``

    with ``x_nom = qdot+`` and ``[lo, hi] = qdot_cmd + dT c [a_lo, a_hi]`` intersected
    with ``[-v_max, v_max]`` (so the joint position, speed and acceleration limits hold
    as without it; at least ``DAMPER_FILTER_MIN_WIDTH`` wide, since a box of 1e-6 rad/s
    made the QP's KKT system singular; the result is clipped into the band), and plans
    the acceleration of ``x_nom + d``. Where the correction opposes the law's push
    (``zdot d < 0``), ``z`` integrates less, down to nothing for a correction large
    against ``DAMPER_FILTER_HOLD a_max`` (conditional integration, made continuous:
    what the filter holds back is not wound up). ``d = 0`` wherever the dampers already
    hold at ``qdot+``. Skipped for ``c <= 0``. Returns :func:`no_safe_motion` of the
    solve (``margin``: ``d - d_s`` per row; ``tol``: its tolerance, task units/s) and
    the solve's status (:data:`stap_drake.numerics.qp.QP_OPTIMAL` when skipped).
    """
    if c <= 0.0:
        return False, QP_OPTIMAL
    s = qdot_cmd.shape[0]
    h = period * c
    lo_x = np.empty(s)
    hi_x = np.empty(s)
    x_nom = np.empty(s)
    for j in range(s):
        lo_x[j] = max(qdot_cmd[j] + h * a_lo[j], -v_max[j])
        hi_x[j] = min(qdot_cmd[j] + h * a_hi[j], v_max[j])
        lo_x[j] = min(lo_x[j], hi_x[j] - DAMPER_FILTER_MIN_WIDTH)
        x_nom[j] = qdot_cmd[j] + h * wdot[j] / eta_d
    d, sigma, status = _damper_qp(Js, winv, x_nom, D, b, lo_x, hi_x)
    for j in range(s):
        wdot[j] = eta_d * _clip(wdot[j] / eta_d + d[j] / h, a_lo[j], a_hi[j])
        if zdot[j] * d[j] < 0.0:
            zdot[j] *= 1.0 - math.tanh(abs(d[j] / h) / (DAMPER_FILTER_HOLD * a_max[j]))
    return no_safe_motion(D, sigma, x_nom + d, margin, tol), status


@njit(cache=True)
def plan_core_into(
    e,
    J,
    xdot_t,
    S,
    q,
    qdot,
    z,
    w,
    q_d,
    q_lo,
    q_hi,
    v_max,
    a_max,
    J_obs,
    xdot_obs,
    gamma,
    gains,
    flags,
    v_ref,
    damper_margin,
    out,
):
    """One period of the method after the Drake calls, results written into ``out``.

    Args:
        e: task error ``x_r - x`` (N; m and rad).
        J: task Jacobian (N x s; m/rad and rad/rad).
        xdot_t: target task velocity (N).
        S: per-row scaling of task coordinates to the gains' units (N;
            ``1 / task_length_unit_m`` on length rows, 1 on angle rows).
        q, qdot: measured joint positions and velocities (s).
        z, w: the two integrals (s each).
        q_d: the planned position (s).
        q_lo, q_hi, v_max, a_max: joint limits the planner respects (s each).
        J_obs, xdot_obs: the stacked avoidance rows of the close points (M x s, M;
            :mod:`stap_drake.numerics.escape`).
        gamma: the priority in [0, 1] (damper form: the number ``K`` of damper rows,
            all of ``J_obs``).
        gains, flags: from :func:`stap_drake.numerics.params.pack_params`.
        v_ref: a joint velocity the task asks of the null space (s; rad/s; zeros:
            none), added to the null-space velocity and counted with ``v`` in the
            S-function (the spatial task's ``joint_flip`` path).
        damper_margin: damper form: ``d - d_s`` (m) per damper row (NaN: not a pair's
            row; shorter than ``K``: the rest count as NaN). The protective stop's
            trigger (:func:`no_safe_motion`); no stop while any row is within its
            safety distance (the rows then demand the escape).
        out: the results (length :func:`out_size`, ``N + 6 s + 3``): ``alpha`` (N,
            in gain units), then ``beta``, ``u``, ``v``, ``zdot``, ``wdot``,
            ``qdot_cmd`` (s each), then ``varrho``, then 1.0 where the period commands
            a protective stop (damper form: no safe motion after a solve,
            :func:`no_safe_motion`; :func:`protective_stop`), else 0, then the worst
            status of the period's damper QPs (:mod:`stap_drake.numerics.qp`: 0
            optimal or none solved, 1 cut off at the iteration limit, 2 a singular
            KKT system; either way the point returned is feasible).
            Returning seven arrays from numba costs far more than the maths (each
            is boxed into a new numpy object: ~10x the rest of the call);
            one caller-owned buffer avoids that.
    """
    n, s = J.shape
    eta_p = gains[G_ETA_P]
    eta_d = gains[G_ETA_D]
    lambda_sq = gains[G_LAMBDA_SQ]
    Js = np.empty((n, s))
    alpha = np.empty(n)
    for i in range(n):
        jq = 0.0
        for j in range(s):
            Js[i, j] = S[i] * J[i, j]
            jq += J[i, j] * qdot[j]
        alpha[i] = eta_p * S[i] * e[i] + eta_d * S[i] * (xdot_t[i] - jq)
    if flags[F_JOINT_LIMIT_WEIGHTING]:
        if flags[F_JOINT_LIMIT_RELAXATION]:
            # Relaxed where the task moves a joint away from its nearer limit: the
            # unweighted DLS step of the error (the weights do not feed back into it).
            step = _dls_apply(Js, np.full(n, max(lambda_sq, 1e-12)), np.ones(s), alpha)
            winv = 1.0 / _joint_limit_weights(q, q_lo, q_hi, step, True)
        else:
            winv = 1.0 / _joint_limit_weights(q, q_lo, q_hi, qdot, False)  # qdot unread
    else:
        winv = np.ones(s)
    if flags[F_DAMPING] == DAMPING_ERROR_SCALED:
        task_lambda_sq = np.full(n, error_scaled_damping(lambda_sq, _norm(alpha), gains[G_EPSILON]))
    elif flags[F_DAMPING] == DAMPING_VARIABLE:
        task_lambda_sq = _variable_damping(
            Js, winv, gains[G_ROW_SCALE : G_ROW_SCALE + n], gains[G_DAMP_MAX], gains[G_DAMP_SIGMA]
        )
    else:
        task_lambda_sq = np.full(n, lambda_sq)
    if gains[G_SINGULARITY_SIGMA] > 0.0 and flags[F_DAMPING] != DAMPING_VARIABLE:
        # The kinematic singularity (unweighted): joints pinned at their limits weigh the
        # weighted Jacobian down without any singularity, and must not be damped for it.
        floor = _variable_damping(
            Js,
            np.ones(s),
            gains[G_ROW_SCALE : G_ROW_SCALE + n],
            gains[G_DAMP_MAX],
            gains[G_SINGULARITY_SIGMA],
        )
        # Scaled with the error as ``damping: error_scaled`` is: the floor is there for a
        # large error the arm cannot reduce, not for the last hundredths of a radian along
        # a weak direction of a reachable target.
        scale = error_scaled_damping(1.0, _norm(alpha), gains[G_EPSILON])
        if flags[F_DAMPING] == DAMPING_ERROR_SCALED:
            # Under error_scaled only beyond epsilon (full from 2 epsilon): the error
            # the arm cannot reduce is large; the last part of a reachable target's
            # approach (|alpha| < epsilon) keeps its undamped rate.
            scale = _clip(_norm(alpha) / gains[G_EPSILON] - 1.0, 0.0, 1.0)
        for i in range(n):
            task_lambda_sq[i] = max(task_lambda_sq[i], scale * floor[i])

    damper = flags[F_AVOIDANCE] == AVOID_DAMPER
    # Damper form: K damper rows and no escape (the QP corrects the task's motion).
    k_d = damper_rows(gamma, J_obs.shape[0]) if damper else 0
    m_e = J_obs.shape[0] - k_d
    if damper:
        gamma = 0.0
        v = np.zeros(s)
    else:
        v = _avoidance_velocity(
            J_obs,
            xdot_obs,
            lambda_sq,
            flags[F_AVOIDANCE],
            flags[F_AVOID_BLOCK_ROWS],
            gains[G_AVOID_SPEED],
        )
    # The null-space velocity: avoidance, plus the secondary objective (if on).
    v_null = v + v_ref
    if gains[G_CENTERING_SPEED] > 0.0 and gains[G_CENTERING_RATE] > 0.0:
        v_null += _joint_centering_step(
            Js, winv, q, q_lo, q_hi, gains[G_CENTERING_RATE], gains[G_CENTERING_SPEED]
        )
    elif gains[G_CENTERING_SPEED] > 0.0:
        # Settling: the gradient flow is slow along the self-motion (a time constant of
        # 7-20 s on iiwa14), so at the arrival it is far from its fixed point; faded
        # with the error it finishes when the task does.
        fade = 1.0
        if flags[F_CENTERING_SETTLES] and gains[G_EPSILON] > 0.0:
            fade = _clip(_norm(alpha) / gains[G_EPSILON], 0.0, 1.0)
        if fade > 0.0:
            v_null += fade * _joint_centering_velocity(
                Js, winv, q, q_lo, q_hi, gains[G_CENTERING_SPEED]
            )
    if flags[F_NULL_SPACE_DAMPING]:
        null_term = eta_d * (v_null - qdot)
    else:
        null_term = v_null
    # beta = null_term + (1 - gamma) J* (alpha - Js null_term)
    r = alpha.copy()
    for i in range(n):
        acc = 0.0
        for j in range(s):
            acc += Js[i, j] * null_term[j]
        r[i] -= acc
    beta = null_term + (1.0 - gamma) * _dls_apply(Js, task_lambda_sq, winv, r)
    # The protective stop's trigger (no stop while a row is within its safety distance:
    # those rows demand the escape, and it must go on).
    # Switched off (F_PROTECTIVE_STOP = 0): no shortfall is large enough.
    stop = False
    qp_status = QP_OPTIMAL
    tol = PROTECTIVE_STOP_SLACK_M_S * S[0] if flags[F_PROTECTIVE_STOP] else np.inf
    escaping = damper and inside_safety(damper_margin)
    if damper and k_d > 0:
        # beta = eta_d (q_nom - qdot) with null-space damping: the QP corrects q_nom.
        lo_q, hi_q = damper_box(qdot, v_max, a_max, gains[G_DAMPER_HORIZON])
        q_nom = qdot + beta / eta_d
        D = J_obs[m_e:].copy()
        d, sigma, qp_status = _damper_qp(Js, winv, q_nom, D, xdot_obs[m_e:].copy(), lo_q, hi_q)
        beta += eta_d * d
        stop = not escaping and no_safe_motion(D, sigma, q_nom + d, damper_margin, tol)

    varrho = s_function(_norm(alpha), _norm(v + v_ref), eta_d, gains[G_EPSILON])
    law = flags[F_LAW]
    u = np.zeros(s)
    zdot = np.zeros(s)
    wdot = np.zeros(s)
    qdot_cmd = np.empty(s)
    if law == LAW_FIXED_PROPORTION:
        for j in range(s):
            qdot_cmd[j] = gains[G_FIXED_GAIN] * beta[j]
        _store(out, alpha, beta, u, v, zdot, wdot, qdot_cmd, varrho, False, qp_status)
        return
    rho, k_a, k_r = gains[G_RHO], gains[G_K_A], gains[G_K_R]
    tau = gains[G_LIMIT_TAU]
    period = gains[G_PERIOD]
    s_on_output = flags[F_S_FUNCTION_ON_OUTPUT]
    shaping = flags[F_LIMIT_SHAPING]
    anti_windup = flags[F_INTEGRAL_ANTI_WINDUP]
    band_lo = np.empty(s)
    band_hi = np.empty(s)
    for j in range(s):
        if law == LAW_STA_TANH:
            sw = math.tanh(rho * beta[j])
        else:
            sw = np.sign(beta[j])
        u[j] = k_a * math.sqrt(abs(beta[j])) * sw + 0.5 * k_r * z[j]
        zdot[j] = sw
        qdot_cmd[j] = w[j] * varrho if s_on_output else w[j] / eta_d
        if not shaping:
            wdot[j] = u[j]
            continue
        lo, hi = acceleration_band(
            q_d[j], qdot_cmd[j], q_lo[j], q_hi[j], v_max[j], a_max[j], tau, period
        )
        x = u[j] / eta_d
        y, t = soft_saturate_one(x, lo, hi)
        wdot[j] = eta_d * y
        band_lo[j] = lo
        band_hi[j] = hi
        if anti_windup:
            zdot[j] = integration_rate(sw, x, lo, hi, t)
    if shaping and damper and k_d > 0:
        c = varrho * eta_d if s_on_output else 1.0
        short, filter_status = damper_filter(
            Js, winv, qdot_cmd, wdot, eta_d, zdot, c, band_lo, band_hi, v_max, a_max,
            J_obs[m_e:].copy(), xdot_obs[m_e:].copy(), period, damper_margin, tol,
        )  # fmt: skip
        stop = stop or (short and not escaping)
        qp_status = max(qp_status, filter_status)
    # No safe motion ahead: brake at the acceleration limits.
    if stop:
        c = varrho * eta_d if s_on_output else 1.0
        protective_stop(qdot_cmd, wdot, zdot, a_max, eta_d, c, period)
    _store(out, alpha, beta, u, v, zdot, wdot, qdot_cmd, varrho, stop, qp_status)


@njit(cache=True)
def _store(out, alpha, beta, u, v, zdot, wdot, qdot_cmd, varrho, stop, qp_status):
    n, s = alpha.shape[0], beta.shape[0]
    out[:n] = alpha
    out_vector(out, n, s, OUT_BETA)[:] = beta
    out_vector(out, n, s, OUT_U)[:] = u
    out_vector(out, n, s, OUT_V)[:] = v
    out_vector(out, n, s, OUT_ZDOT)[:] = zdot
    out_vector(out, n, s, OUT_WDOT)[:] = wdot
    out_vector(out, n, s, OUT_QDOT_CMD)[:] = qdot_cmd
    out[out_scalar_index(n, s, OUT_VARRHO)] = varrho
    out[out_scalar_index(n, s, OUT_STOP)] = 1.0 if stop else 0.0
    out[out_scalar_index(n, s, OUT_QP_STATUS)] = qp_status
