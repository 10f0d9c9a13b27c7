"""The planner's numeric core compiled with numba (``PlannerParams.backend: compiled``).

:func:`plan_core` has the signature and results of the numpy reference
:func:`stap_drake.core.plan_core` (see that module for the arguments); the
tests compare the two on random inputs. The reference composes
:mod:`stap_drake.laws`; this module writes the same formulas as loops over
the (small) arrays, so that a period costs about a microsecond instead of
the ~60 numpy calls of the reference. Two differences in how, not what:

- the DLS inverse is never formed: ``J* r = W^-1 J^T A^-1 r`` with
  ``A = J W^-1 J^T + lambda^2 I`` solved by a Cholesky factorisation (``A`` is
  symmetric positive definite for ``lambda^2 > 0``);
- ``beta`` uses ``J* alpha - J* (J n) = J* (alpha - J n)`` (one solve).

``cache=True`` keeps the machine code in ``__pycache__``: the first run in a
fresh checkout compiles (a few seconds), later processes load it.
"""

from __future__ import annotations

import math

import numpy as np

from stap_drake.core import (
    AVOID_DAMPER,
    AVOID_NONE,
    AVOID_PASSING,
    DAMPER_BOX_MIN_WIDTH,
    DAMPER_FILTER_HOLD,
    DAMPER_FILTER_MIN_WIDTH,
    DAMPING_ERROR_SCALED,
    DAMPING_VARIABLE,
    ERROR_DAMPING_FLOOR,
    F_AVOID_BLOCK_ROWS,
    F_AVOIDANCE,
    F_DAMPER_FILTER,
    F_DAMPING,
    F_ESCAPE_BOX,
    F_ESCAPE_TRUST_REGION,
    F_INTEGRAL_ANTI_WINDUP,
    F_JOINT_LIMIT_RELAXATION,
    F_JOINT_LIMIT_WEIGHTING,
    F_LAW,
    F_LIMIT_SHAPING,
    F_NULL_SPACE_DAMPING,
    F_S_FUNCTION_ON_OUTPUT,
    G_AVOID_SPEED,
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
    LAW_FIXED_PROPORTION,
    LAW_STA_TANH,
)
from stap_drake.numerics.escape import (
    _avoidance_velocity,
    _damper_qp,
    _escape_null_task,
    _passing_velocity,
)
from stap_drake.numerics.jit import njit
from stap_drake.numerics.laws import LIMIT_MARGIN
from stap_drake.numerics.linalg import (
    _clip,
    _dls_apply,
    _joint_centering_velocity,
    _joint_limit_weights,
    _norm,
    _variable_damping,
)
from stap_drake.numerics.shaping import _upper_acceleration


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
    out,
):
    """:func:`plan_core` writing its results into ``out`` (length ``N + 6 s + 1``);
    ``v_ref`` (s) as :func:`stap_drake.core.plan_core`'s (zeros: none).

    Layout of ``out``: ``alpha`` (N), then ``beta``, ``u``, ``v``, ``zdot``,
    ``wdot``, ``qdot_cmd`` (s each), then ``varrho``. Returning seven arrays
    from numba costs far more than the maths (each is boxed into a new numpy
    object: ~10x the rest of the call); one caller-owned buffer avoids that.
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
        winv = 1.0 / _joint_limit_weights(q, q_lo, q_hi, qdot, flags[F_JOINT_LIMIT_RELAXATION])
    else:
        winv = np.ones(s)
    if flags[F_DAMPING] == DAMPING_ERROR_SCALED:
        ratio = max(_norm(alpha) / gains[G_EPSILON], ERROR_DAMPING_FLOOR)
        task_lambda_sq = np.full(n, lambda_sq * min(1.0, ratio))
    elif flags[F_DAMPING] == DAMPING_VARIABLE:
        task_lambda_sq = _variable_damping(
            Js, winv, gains[G_ROW_SCALE : G_ROW_SCALE + n], gains[G_DAMP_MAX], gains[G_DAMP_SIGMA]
        )
    else:
        task_lambda_sq = np.full(n, lambda_sq)

    urgency = 0.0
    damper = flags[F_AVOIDANCE] == AVOID_DAMPER
    # Damper form: r k escape rows, then k damper rows (core.plan_core).
    k_d = min(max(int(round(gamma)), 0), J_obs.shape[0]) if damper else 0  # core.damper_rows
    m_e = J_obs.shape[0] - k_d
    if flags[F_AVOIDANCE] == AVOID_PASSING or damper:
        if damper:
            gamma = 0.0
        if flags[F_ESCAPE_BOX]:
            ibox = np.empty(s)
            for j in range(s):
                ibox[j] = gains[G_AVOID_SPEED] / min(gains[G_AVOID_SPEED], v_max[j])
        else:
            ibox = np.empty(0)
        v, gamma, urgency = _passing_velocity(
            J_obs[:m_e].copy(),
            xdot_obs[:m_e].copy(),
            lambda_sq,
            Js,
            task_lambda_sq,
            winv,
            gamma,
            gains[G_AVOID_SPEED],
            flags[F_ESCAPE_TRUST_REGION] != 0,
            ibox,
        )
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
    if gains[G_CENTERING_SPEED] > 0.0:
        v_null += _joint_centering_velocity(Js, winv, q, q_lo, q_hi, gains[G_CENTERING_SPEED])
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
    if flags[F_AVOIDANCE] == AVOID_PASSING and gamma * (1.0 - urgency) > 0.0:
        beta += (gamma * (1.0 - urgency)) * _escape_null_task(
            J_obs, Js, lambda_sq, task_lambda_sq, winv, r
        )
    if damper and k_d > 0:
        # beta = eta_d (q_nom - qdot) with null-space damping: the QP corrects q_nom.
        # core.damper_box
        lo_q, hi_q = -v_max.copy(), v_max.copy()
        horizon = gains[G_DAMPER_HORIZON]
        if horizon > 0.0:
            for j in range(s):
                lo_q[j] = max(lo_q[j], qdot[j] - a_max[j] * horizon)
                hi_q[j] = min(hi_q[j], qdot[j] + a_max[j] * horizon)
                lo_q[j] = min(lo_q[j], hi_q[j] - DAMPER_BOX_MIN_WIDTH)
        d, _, _ = _damper_qp(
            Js, winv, qdot + beta / eta_d, J_obs[m_e:].copy(), xdot_obs[m_e:].copy(), lo_q, hi_q
        )
        beta += eta_d * d

    total = _norm(alpha) + _norm(v + v_ref)
    varrho = total / (eta_d * (total + gains[G_EPSILON]))
    law = flags[F_LAW]
    u = np.zeros(s)
    zdot = np.zeros(s)
    wdot = np.zeros(s)
    qdot_cmd = np.empty(s)
    if law == LAW_FIXED_PROPORTION:
        for j in range(s):
            qdot_cmd[j] = gains[G_FIXED_GAIN] * beta[j]
        _store(out, alpha, beta, u, v, zdot, wdot, qdot_cmd, varrho)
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
        # acceleration_bounds (laws), per joint
        a_m = a_max[j]
        d_hi = max(q_hi[j] - q_d[j] - LIMIT_MARGIN, 0.0)
        d_lo = max(q_d[j] - q_lo[j] - LIMIT_MARGIN, 0.0)
        hi = max(_upper_acceleration(d_hi, qdot_cmd[j], v_max[j], a_m, tau, period), -a_m)
        lo = min(-_upper_acceleration(d_lo, -qdot_cmd[j], v_max[j], a_m, tau, period), a_m)
        width = 1e-3 * a_m
        if hi - lo < width:
            if qdot_cmd[j] >= 0.0:
                lo = max(hi - width, -a_m)
                hi = lo + width
            else:
                hi = min(lo + width, a_m)
                lo = hi - width
        # soft_saturate (laws)
        x = u[j] / eta_d
        mid = 0.5 * (hi + lo)
        half = 0.5 * (hi - lo)
        t = math.tanh((x - mid) / half)
        y = mid + half * t
        y = _clip(y, np.nextafter(lo, hi), np.nextafter(hi, lo))
        wdot[j] = eta_d * y
        band_lo[j] = lo
        band_hi[j] = hi
        # z_anti_windup (core): integrate only what gets through the saturation.
        if anti_windup and sw * (x - mid) > 0.0:
            zdot[j] = sw * (1.0 - t * t)
    if shaping and damper and flags[F_DAMPER_FILTER] and k_d > 0:
        # core.damper_filter: the dampers held by the next planned velocity.
        c = varrho * eta_d if s_on_output else 1.0
        if c > 0.0:
            h = period * c
            lo_x = np.empty(s)
            hi_x = np.empty(s)
            x_nom = np.empty(s)
            for j in range(s):
                lo_x[j] = max(qdot_cmd[j] + h * band_lo[j], -v_max[j])
                hi_x[j] = min(qdot_cmd[j] + h * band_hi[j], v_max[j])
                lo_x[j] = min(lo_x[j], hi_x[j] - DAMPER_FILTER_MIN_WIDTH)
                x_nom[j] = qdot_cmd[j] + h * wdot[j] / eta_d
            d, _, _ = _damper_qp(
                Js, winv, x_nom, J_obs[m_e:].copy(), xdot_obs[m_e:].copy(), lo_x, hi_x
            )
            for j in range(s):
                wdot[j] = eta_d * _clip(wdot[j] / eta_d + d[j] / h, band_lo[j], band_hi[j])
                if zdot[j] * d[j] < 0.0:
                    zdot[j] *= 1.0 - math.tanh(abs(d[j] / h) / (DAMPER_FILTER_HOLD * a_max[j]))
    _store(out, alpha, beta, u, v, zdot, wdot, qdot_cmd, varrho)


@njit(cache=True)
def _store(out, alpha, beta, u, v, zdot, wdot, qdot_cmd, varrho):
    n, s = alpha.shape[0], beta.shape[0]
    out[:n] = alpha
    out[n : n + s] = beta
    out[n + s : n + 2 * s] = u
    out[n + 2 * s : n + 3 * s] = v
    out[n + 3 * s : n + 4 * s] = zdot
    out[n + 4 * s : n + 5 * s] = wdot
    out[n + 5 * s : n + 6 * s] = qdot_cmd
    out[n + 6 * s] = varrho


def split_output(out, n: int, s: int):
    """The results in ``out`` (see :func:`plan_core_into`) as :func:`plan_core` returns them."""
    return (
        out[:n],
        out[n : n + s],
        out[n + s : n + 2 * s],
        out[n + 2 * s : n + 3 * s],
        float(out[n + 6 * s]),
        out[n + 3 * s : n + 4 * s],
        out[n + 4 * s : n + 5 * s],
        out[n + 5 * s : n + 6 * s],
    )


def plan_core(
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
    v_ref=None,
):
    """Compiled :func:`stap_drake.core.plan_core` (same arguments and results)."""
    n, s = J.shape
    out = np.empty(n + 6 * s + 1)
    v_ref = np.zeros(s) if v_ref is None else np.asarray(v_ref, dtype=float)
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
        out,
    )
    return split_output(out, n, s)


class PlanCore:
    """:func:`plan_core` for a caller that runs it every period: a reused output buffer.

    Same arguments and results as :func:`plan_core`; the results are views of
    one fresh copy of the buffer, so they stay valid after the next call.
    """

    def __init__(self):
        self._out = np.empty(0)

    def __call__(self, *args):
        n, s = args[1].shape
        if self._out.size != n + 6 * s + 1:
            self._out = np.empty(n + 6 * s + 1)
        if len(args) == 18:  # no v_ref
            args = (*args, np.zeros(s))
        elif args[18] is None:
            args = (*args[:18], np.zeros(s))
        plan_core_into(*args, self._out)
        return split_output(self._out.copy(), n, s)


def warm_up() -> None:
    """Compiles (or loads from the cache) :func:`plan_core_into` now, not in the first period.

    A real-time loop must not pay the one-time cost (seconds to compile, a
    fraction of a second to load the cache) inside its first deadline.
    """
    from stap_drake.core import NUM_FLAGS, NUM_GAINS

    s, n = 2, 2
    gains = np.ones(NUM_GAINS)
    flags = np.zeros(NUM_FLAGS, dtype=np.int64)
    flags[F_AVOIDANCE] = AVOID_NONE
    v = np.zeros(s)
    # The planner passes z, w and q_d as read-only views of its Context: that
    # signature (numba compiles one per read-only/writable pattern) is the one
    # to have ready; other callers (tests, benchmarks) load theirs on first use.
    frozen = np.zeros(s)
    frozen.setflags(write=False)
    for state in (frozen,):
        plan_core_into(
            np.zeros(n),
            np.ones((n, s)),
            np.zeros(n),
            np.ones(n),
            v,
            v,
            state,
            state,
            state,
            -np.ones(s),
            np.ones(s),
            np.ones(s),
            np.ones(s),
            np.zeros((0, s)),
            np.zeros(0),
            0.0,
            gains,
            flags,
            np.zeros(s),
            np.empty(n + 6 * s + 1),
        )
