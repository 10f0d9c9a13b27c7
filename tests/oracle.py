"""An independent, formula-level oracle of the planner's maths, in plain numpy.

Written from the paper (``shared/paper/stap_paper.txt``, sections II-IV) and
``shared/DESIGN.md`` section 1, not from the compiled code: every quantity is one
array expression of its formula, every inverse formed explicitly
(``np.linalg.inv``, ``eigvalsh``), where the compiled core factors by Cholesky and
sums in loops. The tests compare :mod:`stap_drake.numerics` against it.

Covered: eq. 2 (weighted damped least squares and its null space), eq. 3 (the
avoidance velocity, literal and stacked with its smooth bound), eqs. 7-8 (``alpha``,
``beta``), eqs. 10-11 (super-twisting, sign or tanh), eq. 13 (the S-function), and
the robust changes: null-space damping, the S-function off the output, limit shaping
(the braking-curve band and the soft saturation), joint-limit weights (Chan & Dubey),
variable damping (also as the singularity floor under the other two; under error-scaled
beyond epsilon only), error-scaled damping, joint centering (the gradient projection,
settling or not, and the constrained Newton step) and conditional integration.
The damper QP is checked against daqp
(``tests/test_qp.py``), not here.
"""

import numpy as np

BRAKE_FRACTION, LIMIT_MARGIN = 0.998, 1e-9


def dls_inverse(J, lambda_sq, weights=None):
    """Eq. 2: ``J* = W^-1 J^T (J W^-1 J^T + diag(lambda^2))^-1`` (s x N)."""
    J = np.asarray(J, float)
    Winv = np.diag(np.ones(J.shape[1]) if weights is None else 1.0 / np.asarray(weights))
    lam = np.broadcast_to(np.asarray(lambda_sq, float), (J.shape[0],))
    return Winv @ J.T @ np.linalg.inv(J @ Winv @ J.T + np.diag(lam))


def null_projector(J, lambda_sq, weights=None):
    """Eq. 2's null-space map ``I - J* J``."""
    return np.eye(np.shape(J)[1]) - dls_inverse(J, lambda_sq, weights) @ J


def joint_limit_weights(q, lo, hi, qdot=None):
    """``w_i = 1 + |dH/dq_i|``, ``H = sum (hi - lo)^2 / (4 (hi - q)(q - lo))`` (Chan & Dubey),
    relaxed to 1 where ``qdot`` (a direction) moves away from the nearer limit; distances
    floored, gradient capped."""
    span = hi - lo
    d_hi, d_lo = np.maximum(hi - q, 1e-6 * span), np.maximum(q - lo, 1e-6 * span)
    grad = span**2 * (d_lo - d_hi) / (4.0 * d_hi**2 * d_lo**2)
    pen = np.minimum(np.abs(grad), 1e6)
    if qdot is not None:
        pen = np.where(grad * qdot < 0.0, 0.0, pen)
    return 1.0 + pen


def relaxation_step(Js, alpha, lambda_sq):
    """The direction the weights relax on: the unweighted DLS step of ``alpha``,
    ``Js^T (Js Js^T + lambda^2 I)^-1 alpha`` (``lambda^2`` floored at 1e-12)."""
    return Js.T @ np.linalg.solve(Js @ Js.T + max(lambda_sq, 1e-12) * np.eye(len(alpha)), alpha)


def variable_damping(J, weights, row_scale, lambda_max_sq, sigma_threshold):
    """``lambda_n^2 = lambda_max^2 (1 - (sigma_min / sigma_t)^2)`` below the threshold, else 0,
    of the unit-free ``diag(1 / r) J W^-1/2``; returned as ``lambda_n^2 r_i^2`` per row."""
    r = np.asarray(row_scale, float)
    Jn = (J / r[:, None]) / np.sqrt(weights)
    sigma_sq = max(np.linalg.eigvalsh(Jn @ Jn.T)[0], 0.0)
    lam = lambda_max_sq * (1.0 - sigma_sq / sigma_threshold**2)
    return max(lam, 0.0) * r * r


def error_scaled_damping(lambda_sq, norm_alpha, epsilon, floor=1e-3):
    """``lambda^2 min(1, max(|alpha| / epsilon, floor))``."""
    return lambda_sq * min(1.0, max(norm_alpha / epsilon, floor))


def bounded(v, max_speed):
    """``v`` scaled to norm ``max_speed tanh(|v| / max_speed)``."""
    nv = np.linalg.norm(v)
    return v * (max_speed * np.tanh(nv / max_speed) / nv) if nv > 1e-12 else v


def avoidance_velocity(J_obs, xdot_obs, lambda_sq, summed, rows, max_speed):
    """Eq. 3: ``v = sum_i J_oi* xdot_oi`` per point (literal), or one stacked DLS bounded."""
    if summed:
        parts = [
            dls_inverse(J_obs[r : r + rows], lambda_sq) @ xdot_obs[r : r + rows]
            for r in range(0, J_obs.shape[0], rows)
        ]
        return np.sum(parts, axis=0) if parts else np.zeros(J_obs.shape[1])
    if J_obs.shape[0] == 0:
        return np.zeros(J_obs.shape[1])
    return bounded(dls_inverse(J_obs, lambda_sq) @ xdot_obs, max_speed)


def centering_velocity(Js, weights, q, lo, hi, speed, eps=1e-6):
    """Gradient projection (Liegeois): ``P v_c``, ``v_c = -speed 2 (q - qbar) / (hi - lo)``."""
    v_c = -speed * (2.0 * q - (hi + lo)) / (hi - lo)
    return null_projector(Js, eps, weights) @ v_c


def centering_step(Js, weights, q, lo, hi, rate, speed, eps=1e-6):
    """The constrained Newton step of ``H = sum (q - qbar)^2 / Delta`` on ``Js dq = 0``:
    ``-rate P_D (q - qbar)`` with ``P_D`` the projector weighted by ``D = diag(2 / Delta)``,
    scaled down so that no joint exceeds ``speed``; the metric also carries the joint-limit
    weights."""
    d = 2.0 / (hi - lo) * weights
    v = -rate * null_projector(Js, eps, d) @ (q - (hi + lo) / 2.0)
    top = np.max(np.abs(v))
    return v * (speed / top) if top > speed else v


def braking_band(q, qdot, lo, hi, v_max, a_max, tau, dT):
    """Limit shaping's band: the braking curve ``V(d) = sqrt((B dT)^2 + 2 B d) - B dT``
    (and ``v_max``) approached with lag ``tau``, per side; widened to ``1e-3 a_max``."""
    B = BRAKE_FRACTION * a_max

    def upper(d, v):
        V = np.minimum(v_max - LIMIT_MARGIN, np.sqrt((B * dT) ** 2 + 2 * B * d) - B * dT)
        return np.minimum(np.where(V >= v, (V - v) / max(tau, dT), (V - v) / dT), a_max)

    a_hi = np.maximum(upper(np.maximum(hi - q - LIMIT_MARGIN, 0.0), qdot), -a_max)
    a_lo = np.minimum(-upper(np.maximum(q - lo - LIMIT_MARGIN, 0.0), -qdot), a_max)
    width = 1e-3 * a_max
    narrow, up = a_hi - a_lo < width, qdot >= 0.0
    new_lo = np.where(up, np.maximum(a_hi - width, -a_max), np.minimum(a_lo + width, a_max) - width)
    return np.where(narrow, new_lo, a_lo), np.where(narrow, new_lo + width, a_hi)


def soft_saturate(x, lo, hi):
    """``m + h tanh((x - m) / h)``, ``m``/``h`` the band's middle and half-width."""
    m, h = (hi + lo) / 2, (hi - lo) / 2
    return np.clip(m + h * np.tanh((x - m) / h), np.nextafter(lo, hi), np.nextafter(hi, lo))


def plan_core(e, J, xdot_t, S, q, qdot, z, w, q_d, lo, hi, v_max, a_max, J_obs, xdot_obs,
              gamma, o, v_ref=None):  # fmt: skip
    """One period after the Drake calls; ``o`` a dict of the options (see :func:`options`).

    Returns ``(alpha, beta, u, v, varrho, zdot, wdot, qdot_cmd)``.
    """
    s = q.size
    v_ref = np.zeros(s) if v_ref is None else v_ref
    Js = np.diag(S) @ J
    alpha = o["eta_p"] * S * e + o["eta_d"] * S * (xdot_t - J @ qdot)  # eq. 7
    W = np.ones(s)
    if o["weighting"]:
        step = relaxation_step(Js, alpha, o["lambda_sq"]) if o["relaxation"] else None
        W = joint_limit_weights(q, lo, hi, step)
    lam_t = np.full(J.shape[0], o["lambda_sq"])
    if o["damping"] == "error_scaled":
        lam_t[:] = error_scaled_damping(o["lambda_sq"], np.linalg.norm(alpha), o["epsilon"])
    elif o["damping"] == "variable":
        lam_t = variable_damping(Js, W, o["row_scale"], o["damp_max"], o["damp_sigma"])
    if o["damping"] != "variable" and o["singularity_sigma"] > 0.0:
        floor = variable_damping(
            Js, np.ones(s), o["row_scale"], o["damp_max"], o["singularity_sigma"]
        )
        scale = error_scaled_damping(1.0, np.linalg.norm(alpha), o["epsilon"])
        if o["damping"] == "error_scaled":  # beyond epsilon only, full from 2 epsilon
            scale = float(np.clip(np.linalg.norm(alpha) / o["epsilon"] - 1.0, 0.0, 1.0))
        lam_t = np.maximum(lam_t, scale * floor)
    J_star = dls_inverse(Js, lam_t, W)
    summed = o["avoidance"] == "literal"
    v = avoidance_velocity(J_obs, xdot_obs, o["lambda_sq"], summed, o["rows"], o["avoid_speed"])
    v_null = v + v_ref
    if o["centering"] > 0.0 and o["centering_rate"] > 0.0:
        v_null = v_null + centering_step(Js, W, q, lo, hi, o["centering_rate"], o["centering"])
    elif o["centering"] > 0.0:
        fade = 1.0  # the settling gradient projection: faded with the task error
        if o["centering_settles"] and o["epsilon"] > 0.0:
            fade = min(np.linalg.norm(alpha) / o["epsilon"], 1.0)
        v_null = v_null + fade * centering_velocity(Js, W, q, lo, hi, o["centering"])
    n_term = o["eta_d"] * (v_null - qdot) if o["null_space_damping"] else v_null
    T = (1.0 - gamma) * J_star  # eq. 8 with the priority gamma
    beta = T @ alpha + n_term - T @ Js @ n_term
    total = np.linalg.norm(alpha) + np.linalg.norm(v + v_ref)
    varrho = total / (o["eta_d"] * (total + o["epsilon"]))  # eq. 13
    if o["law"] == "fixed_proportion":
        zeros = np.zeros(s)
        return alpha, beta, zeros, v, varrho, zeros, zeros, o["fixed_gain"] * beta
    sw = np.tanh(o["rho"] * beta) if o["law"] == "sta_tanh" else np.sign(beta)  # eqs. 10-11
    u = o["k_a"] * np.sqrt(np.abs(beta)) * sw + 0.5 * o["k_r"] * z
    zdot, wdot = sw, u
    qdot_cmd = w * varrho if o["s_on_output"] else w / o["eta_d"]
    if o["shaping"]:
        a_lo, a_hi = braking_band(q_d, qdot_cmd, lo, hi, v_max, a_max, o["tau"], o["period"])
        x = u / o["eta_d"]
        wdot = o["eta_d"] * soft_saturate(x, a_lo, a_hi)
        if o["anti_windup"]:  # conditional integration, made smooth
            m, h = (a_hi + a_lo) / 2, (a_hi - a_lo) / 2
            zdot = np.where(sw * (x - m) > 0.0, sw * (1.0 - np.tanh((x - m) / h) ** 2), sw)
    return alpha, beta, u, v, varrho, zdot, wdot, qdot_cmd


def options(p, switches, avoidance, rows, row_scale):
    """The oracle's options from a ``PlannerParams`` (by attribute, as the user sets them)."""
    return dict(
        eta_p=p.eta_p, eta_d=p.eta_d, lambda_sq=p.lambda_sq, epsilon=p.epsilon, k_a=p.k_a,
        k_r=p.k_r, rho=p.rho, tau=p.limit_shaping_tau_s, period=p.period_s, law=p.law,
        fixed_gain=p.fixed_proportion_gain, weighting=p.joint_limit_weighting,
        relaxation=p.joint_limit_relaxation, damping=p.damping, row_scale=row_scale,
        damp_max=p.damping_lambda_max_sq, damp_sigma=p.damping_sigma_threshold,
        centering=p.joint_centering_speed_rad_s, anti_windup=p.integral_anti_windup,
        centering_rate=p.joint_centering_rate_per_s, singularity_sigma=p.singularity_damping_sigma,
        centering_settles=p.joint_centering_settles,
        null_space_damping=switches["null_space_damping"],
        s_on_output=switches["s_function_on_output"], shaping=switches["limit_shaping"],
        avoidance=avoidance, rows=rows, avoid_speed=p.max_avoidance_speed_rad_s,
    )  # fmt: skip
