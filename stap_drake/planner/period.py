"""One planner period compiled end to end (``PlannerParams.backend: compiled``).

:func:`period_step` is everything :meth:`stap_drake.planner.StapPlanner._update`
does in a planning period, after the Context has been read and before it is
written: the input check, the kinematics (:mod:`stap_drake.task.chain`), the
task block (pose error, Jacobian rows, feed-forward, scaling; planar or
spatial, with the spatial task's attitude branch or joint wrap), the numeric
core (:func:`stap_drake.numerics.core.plan_core_into`), the command step and the
diagnostics. The planner's Python is then a handful of Context reads and
writes around one compiled call, which is what lets a
period cost a fraction of Drake's differential-IK step (``benchmarks/``).

The spatial task's pieces are the task package's compiled functions
(:mod:`stap_drake.task.rotation`, :mod:`stap_drake.task.branches`,
:mod:`stap_drake.task.wrap`), which the Python task calls too; ``backend:
reference`` runs the Python task (Drake's kinematics), the core uncompiled
(:mod:`stap_drake.numerics.backend`) and the planner's ``_update``, and
``tests/test_period.py`` compares the two.
"""

from __future__ import annotations

import math

import numpy as np

from stap_drake.numerics.core import plan_core_into
from stap_drake.numerics.jit import njit
from stap_drake.numerics.layout import (
    OUT_BETA,
    OUT_QP_STATUS,
    OUT_STOP,
    OUT_VARRHO,
    OUT_WDOT,
    OUT_ZDOT,
    out_scalar_index,
    out_size,
    out_vector,
)
from stap_drake.numerics.params import (
    F_LAW,
    F_S_FUNCTION_ON_OUTPUT,
    G_ETA_D,
    G_FIXED_GAIN,
    G_PERIOD,
    LAW_FIXED_PROPORTION,
)
from stap_drake.task.branches import choose_attitude_branch
from stap_drake.task.chain import chain_kinematics
from stap_drake.task.rotation import rotation_matrix_into, rotation_vector_into
from stap_drake.task.wrap import joint_wrap

#: Task kinds: planar, spatial (shortest attitude branch), spatial with the
#: limit-aware attitude branch (:func:`stap_drake.task.branches.choose_attitude_branch`),
#: spatial with the joint wrap (:func:`stap_drake.task.wrap.joint_wrap`).
TASK_PLANAR, TASK_SPATIAL, TASK_SPATIAL_LIMIT_AWARE, TASK_SPATIAL_JOINT_WRAP = 0, 1, 2, 3

#: Results of :func:`period_step`.
STEP_OK, STEP_INVALID_INPUT, STEP_NOT_FINITE = 0, 1, 2


@njit(cache=True)
def _wrap(a):
    """``stap_drake.kinematics.wrap_angle``: to (-pi, pi]."""
    return math.pi - np.mod(math.pi - a, 2.0 * math.pi)


@njit(cache=True)
def task_block(
    task_kind,
    X_WE,
    J6,
    x_r,
    e_full,
    J_full,
    q,
    q_lo,
    q_hi,
    task_state,
    xdot,
    wrap_idx,
    wrap_axis,
    wrap_point,
    wrap_rate,
    h,
    flip_triples,
    flip_v,
    flip_a,
    q_mid,
    A,
    axis,
    kind,
    qidx,
    T_E,
    qdot,
    v_ref,
):
    """Full pose error and task-ordered Jacobian rows; returns ``(e_pos, e_att)``.

    Planar: ``x = (p_x, p_y, atan2(R_10, R_00))``, error ``x_r - x`` with the
    angle wrapped, rows ``(v_x, v_y, w_z)`` of ``[w; v]``. Spatial: error
    ``(p_r - p, log(R_r R^T))``, rows ``(v; w)``; with the limit-aware branch
    the attitude part may then be the long rotation vector
    (:func:`choose_attitude_branch`, its latch ``task_state``), or, with the
    joint wrap, the error of and twist towards a virtual target
    (:func:`joint_wrap`; ``xdot``, the target's twist, updated in place);
    ``e_pos`` and ``e_att`` are the real target's, the short angle either way.
    """
    s = J6.shape[1]
    if task_kind == TASK_PLANAR:
        e_full[0] = x_r[0] - X_WE[0, 3]
        e_full[1] = x_r[1] - X_WE[1, 3]
        e_full[2] = _wrap(x_r[2] - math.atan2(X_WE[1, 0], X_WE[0, 0]))
        for j in range(s):
            J_full[0, j] = J6[3, j]
            J_full[1, j] = J6[4, j]
            J_full[2, j] = J6[2, j]
        return math.hypot(e_full[0], e_full[1]), abs(e_full[2])
    R_r = np.empty((3, 3))
    rotation_matrix_into(x_r[3:6], R_r)
    E = np.empty((3, 3))  # R_r R^T
    for i in range(3):
        for j in range(3):
            E[i, j] = R_r[i, 0] * X_WE[j, 0] + R_r[i, 1] * X_WE[j, 1] + R_r[i, 2] * X_WE[j, 2]
    for i in range(3):
        e_full[i] = x_r[i] - X_WE[i, 3]
    rotation_vector_into(E, e_full[3:6])
    for j in range(s):
        for i in range(3):
            J_full[i, j] = J6[3 + i, j]
            J_full[3 + i, j] = J6[i, j]
    e_pos = math.sqrt(e_full[0] ** 2 + e_full[1] ** 2 + e_full[2] ** 2)
    e_att = math.sqrt(e_full[3] ** 2 + e_full[4] ** 2 + e_full[5] ** 2)
    if task_kind == TASK_SPATIAL_LIMIT_AWARE:
        choose_attitude_branch(e_full, J_full, q, q_lo, q_hi, task_state)
    elif task_kind == TASK_SPATIAL_JOINT_WRAP:
        joint_wrap(
            X_WE,
            R_r,
            x_r,
            xdot,
            e_full,
            J_full,
            q,
            q_lo,
            q_hi,
            task_state,
            wrap_idx,
            wrap_axis,
            wrap_point,
            wrap_rate,
            h,
            flip_triples,
            flip_v,
            flip_a,
            q_mid,
            A,
            axis,
            kind,
            qidx,
            T_E,
            qdot,
            v_ref,
        )
    return e_pos, e_att


@njit(cache=True)
def period_step(
    xs,
    x_r,
    xdot_r,
    status,
    zw,
    q_d,
    task_state,
    A,
    axis,
    kind,
    qidx,
    T_E,
    task_kind,
    rows,
    S,
    q_lo,
    q_hi,
    v_max,
    a_max,
    wrap_idx,
    wrap_axis,
    wrap_point,
    wrap_rate,
    flip_triples,
    flip_v,
    flip_a,
    q_mid,
    J_obs,
    xdot_obs,
    damper_margin,
    gamma,
    k_o,
    clearance,
    gains,
    flags,
    q_d_out,
    qdot_d_out,
    held_out,
    diag_out,
):
    """One planning period (see the module docstring); returns a ``STEP_*`` code.

    Inputs as the planner reads them (``xs = [q; qdot]``, ``zw = [z; w]``;
    ``task_state``: the task's discrete state, updated in place, empty for a
    task without one); the chain arrays of a :class:`stap_drake.task.chain.SerialChain`; the task's
    kind, tracked ``rows`` and scaling ``S``; the avoidance rows of the period
    (with the damper rows' ``d - d_s``, ``damper_margin``) and their ``k_o``,
    ``clearance`` (diagnostics only); the core's ``gains`` and ``flags``. Writes
    ``q_d_out``, ``qdot_d_out``, ``held_out`` (``[zdot, wdot, mode = 1, fresh = 0]``)
    and ``diag_out`` (the planner's ``DiagnosticsLayout``) only when it returns
    ``STEP_OK``; ``q_d_out`` may be ``q_d`` itself.
    """
    s = q_d.shape[0]
    n_full = x_r.shape[0]
    if status[0] < 0.5:
        return STEP_INVALID_INPUT
    total = 0.0
    for i in range(2 * s):
        total += xs[i]
    for i in range(n_full):
        total += x_r[i] + xdot_r[i]
    if not math.isfinite(total):
        return STEP_INVALID_INPUT
    q = xs[:s]
    qdot = xs[s:]
    z = zw[:s]
    w = zw[s:]

    X_WE = np.empty((4, 4))
    J6 = np.empty((6, s))
    chain_kinematics(q, A, axis, kind, qidx, T_E, X_WE, J6)
    e_full = np.empty(n_full)
    J_full = np.empty((n_full, s))
    xdot_full = xdot_r.copy()
    v_ref = np.zeros(s)
    e_pos, e_att = task_block(
        task_kind,
        X_WE,
        J6,
        x_r,
        e_full,
        J_full,
        q,
        q_lo,
        q_hi,
        task_state,
        xdot_full,
        wrap_idx,
        wrap_axis,
        wrap_point,
        wrap_rate,
        gains[G_PERIOD],
        flip_triples,
        flip_v,
        flip_a,
        q_mid,
        A,
        axis,
        kind,
        qidx,
        T_E,
        xs[s:],
        v_ref,
    )
    n = rows.shape[0]
    e = np.empty(n)
    J = np.empty((n, s))
    xdot_t = np.empty(n)
    for i in range(n):
        e[i] = e_full[rows[i]]
        xdot_t[i] = xdot_full[rows[i]]
        for j in range(s):
            J[i, j] = J_full[rows[i], j]

    out = np.empty(out_size(n, s))
    plan_core_into(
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
    )
    beta = out_vector(out, n, s, OUT_BETA)
    zdot = out_vector(out, n, s, OUT_ZDOT)
    wdot = out_vector(out, n, s, OUT_WDOT)
    varrho = out[out_scalar_index(n, s, OUT_VARRHO)]
    h = gains[G_PERIOD]
    eta_d = gains[G_ETA_D]
    qdot = np.empty(s)
    finite = 0.0
    for j in range(s):
        w_next = w[j] + h * wdot[j]
        if flags[F_LAW] == LAW_FIXED_PROPORTION:
            qdot[j] = gains[G_FIXED_GAIN] * beta[j]
        elif flags[F_S_FUNCTION_ON_OUTPUT]:
            qdot[j] = varrho * w_next
        else:
            qdot[j] = w_next / eta_d
        finite += zdot[j] + wdot[j] + qdot[j]
    if not math.isfinite(finite):
        return STEP_NOT_FINITE
    # The planner's last-resort guard (see StapPlanner._update).
    for j in range(s):
        v = min(max(qdot[j], -v_max[j]), v_max[j])
        qdot_d_out[j] = v
        q_d_out[j] = min(max(q_d[j] + v * h, q_lo[j]), q_hi[j])
        held_out[j] = zdot[j]
        held_out[s + j] = wdot[j]
    held_out[2 * s] = 1.0
    held_out[2 * s + 1] = 0.0
    # DiagnosticsLayout: alpha (n_full), beta, u, w, v (s each), varrho,
    # position_error_m, attitude_error_rad, k_o, clearance_m, mode, fault,
    # protective_stop, damper_qp_status, damper_qp_failures (a running count: its
    # previous value is the state's, diag_out itself).
    for i in range(n_full):
        diag_out[i] = out[i] if i < n else 0.0
    o = n_full
    for j in range(s):
        diag_out[o + j] = beta[j]
        diag_out[o + s + j] = out[n + s + j]
        diag_out[o + 2 * s + j] = w[j]
        diag_out[o + 3 * s + j] = out[n + 2 * s + j]
    o += 4 * s
    diag_out[o] = varrho
    diag_out[o + 1] = e_pos
    diag_out[o + 2] = e_att
    diag_out[o + 3] = k_o
    diag_out[o + 4] = clearance if math.isfinite(clearance) else -1.0
    diag_out[o + 5] = 1.0
    diag_out[o + 6] = 0.0
    diag_out[o + 7] = out[out_scalar_index(n, s, OUT_STOP)]
    qp_status = out[out_scalar_index(n, s, OUT_QP_STATUS)]
    diag_out[o + 8] = qp_status
    diag_out[o + 9] += 1.0 if qp_status != 0.0 else 0.0
    return STEP_OK


def warm_up() -> None:
    """Compiles (or loads from the cache) :func:`period_step` for the argument types
    the planner passes, so that the first period does not pay for it."""
    from stap_drake.numerics.params import NUM_FLAGS, NUM_GAINS
    from stap_drake.planner.diagnostics import DiagnosticsLayout

    s, n = 2, 3
    f = np.zeros
    period_step(
        f(2 * s),
        f(n),
        f(n),
        np.ones(1),
        f(2 * s),
        f(s),
        f(0),
        np.tile(np.eye(4), (s, 1, 1)),
        np.tile(np.array([0.0, 0.0, 1.0]), (s, 1)),
        np.zeros(s, dtype=np.int64),
        np.arange(s, dtype=np.int64),
        np.eye(4),
        TASK_PLANAR,
        np.arange(n, dtype=np.int64),
        np.ones(n),
        -np.ones(s),
        np.ones(s),
        np.ones(s),
        np.ones(s),
        -np.ones(2, dtype=np.int64),
        f((2, 3)),
        f((2, 3)),
        np.ones((2, 2)),
        np.zeros((0, 3), dtype=np.int64),
        np.ones(s),
        np.ones(s),
        f(s),
        f((0, s)),
        f(0),
        f(0),
        0.0,
        0.0,
        np.inf,
        np.ones(NUM_GAINS),
        np.zeros(NUM_FLAGS, dtype=np.int64),
        f(s),
        f(s),
        f(2 * s + 2),
        f(DiagnosticsLayout(s, n).size),
    )
