"""Numerical checks of the compiled maths (stap_drake.numerics): DLS inverse, weights,
S-function, shaping, STA.

Every tolerance says why it is what it is. Random matrices are seeded.
"""

import compiled
import numpy as np
import pytest

from stap_drake.hardware import make_controller_plant
from stap_drake.kinematics import ArmKinematics
from stap_drake.numerics import laws, shaping

RNG_SEED = 20240611


def _random_full_row_rank(rng, n=3, s=7):
    J = rng.normal(size=(n, s))
    assert np.linalg.matrix_rank(J) == n
    return J


@pytest.fixture(scope="module")
def arm_jacobian_mm():
    """The planar7 task Jacobian at the fig8 start, lengths in mm (as the planner scales it)."""
    kin = ArmKinematics(make_controller_plant())
    _, J = kin.pose_and_jacobian(np.radians([-1.0, 5, 8, 10, 10, 20, 20]))
    return np.diag([1e3, 1e3, 1.0]) @ J


def _jacobians(arm_jacobian_mm):
    rng = np.random.default_rng(RNG_SEED)
    return [_random_full_row_rank(rng) for _ in range(5)] + [arm_jacobian_mm]


# ------------------------------------------------------------------ DLS inverse
def test_dls_with_zero_damping_is_moore_penrose(arm_jacobian_mm):
    for J in _jacobians(arm_jacobian_mm):
        J_star = compiled.dls_inverse(J, 0.0)
        pinv = np.linalg.pinv(J)
        # Both are backward stable; the difference is O(cond(J)^2 * eps) relative,
        # cond <= ~1e3 here, so 1e-9 relative leaves two orders of margin.
        assert np.linalg.norm(J_star - pinv) <= 1e-9 * np.linalg.norm(pinv)
        # Penrose conditions for a full-row-rank J: J J* = I (1e-10: same rounding argument).
        np.testing.assert_allclose(J @ J_star, np.eye(J.shape[0]), atol=1e-10)


def test_dls_J_Jstar_tends_to_identity_with_exact_rate(arm_jacobian_mm):
    for J in _jacobians(arm_jacobian_mm):
        sigma_min = np.linalg.svd(J, compute_uv=False).min()
        errors = []
        for lambda_sq in (1e-1, 1e-3, 1e-5, 1e-7, 1e-9):
            err = np.linalg.norm(J @ compiled.dls_inverse(J, lambda_sq) - np.eye(3), 2)
            # I - J J* = U diag(lambda^2 / (sigma_i^2 + lambda^2)) U^T, so the 2-norm is
            # exactly lambda^2 / (sigma_min^2 + lambda^2); 1e-9 relative + 1e-13 absolute covers
            # rounding (cond^2 eps) at the smallest damping.
            expected = lambda_sq / (sigma_min**2 + lambda_sq)
            assert err == pytest.approx(expected, rel=1e-9, abs=1e-13)
            errors.append(err)
        assert all(b < a for a, b in zip(errors, errors[1:], strict=False))
        assert errors[-1] < 1e-8


def test_weighted_dls_with_unit_weights_equals_unweighted(arm_jacobian_mm):
    for J in _jacobians(arm_jacobian_mm):
        for lambda_sq in (0.0, 0.01, 3.0):
            a = compiled.dls_inverse(J, lambda_sq)
            b = compiled.dls_inverse(J, lambda_sq, weights=np.ones(J.shape[1]))
            # Same floating-point operations (dividing by 1.0 is exact): equal to 1e-14 relative.
            assert np.linalg.norm(a - b) <= 1e-14 * np.linalg.norm(a)


def test_weighted_dls_matches_its_closed_form():
    rng = np.random.default_rng(RNG_SEED + 1)
    J = _random_full_row_rank(rng)
    w = rng.uniform(1.0, 50.0, size=7)
    Winv = np.diag(1.0 / w)
    for lambda_sq in (0.0, 0.01, 3.0):
        expected = Winv @ J.T @ np.linalg.inv(J @ Winv @ J.T + lambda_sq * np.eye(3))
        got = compiled.dls_inverse(J, lambda_sq, weights=w)
        # Explicit inverse vs solve, cond(J W^-1 J^T) < 1e4 here: 1e-10 relative.
        assert np.linalg.norm(got - expected) <= 1e-10 * np.linalg.norm(expected)


@pytest.mark.parametrize("lambda_sq", [0.01, 0.5, 3.0])
def test_dls_solution_satisfies_normal_equations_of_damped_cost(lambda_sq):
    """dq = J* e minimises ||J dq - e||^2 + lambda^2 dq^T W dq (W = I or the weights)."""
    rng = np.random.default_rng(RNG_SEED + 2)
    J = _random_full_row_rank(rng)
    e = rng.normal(size=3)
    for w in (None, rng.uniform(1.0, 20.0, size=7)):
        W = np.eye(7) if w is None else np.diag(w)
        dq = compiled.dls_inverse(J, lambda_sq, weights=w) @ e
        # Gradient of the (strictly convex) cost: 2 (J^T (J dq - e) + lambda^2 W dq) = 0.
        residual = J.T @ (J @ dq - e) + lambda_sq * W @ dq
        assert np.linalg.norm(residual) <= 1e-12 * (np.linalg.norm(J.T @ e) + 1.0)

        def cost(x, W=W):
            return np.sum((J @ x - e) ** 2) + lambda_sq * x @ W @ x

        # And it is the minimum: every random step increases the cost.
        c0 = cost(dq)
        for _ in range(20):
            assert cost(dq + 1e-3 * rng.normal(size=7)) > c0


# ------------------------------------------------------------------ the Proposition
def test_proposition_orthogonal_at_zero_damping(arm_jacobian_mm):
    rng = np.random.default_rng(RNG_SEED + 3)
    for J in _jacobians(arm_jacobian_mm):
        J_star = compiled.dls_inverse(J, 0.0)
        P = np.eye(7) - J_star @ J
        for _ in range(10):
            a = J_star @ rng.normal(size=3)
            b = P @ rng.normal(size=7)
            # Paper's Proposition: exactly orthogonal; in floating point to ~cond * eps,
            # cond <= ~1e3 here, so 1e-12 relative to |a||b|.
            assert abs(a @ b) <= 1e-12 * np.linalg.norm(a) * np.linalg.norm(b)
            # "Linearly independent": neither vector vanishes for generic alpha, v.
            assert np.linalg.norm(a) > 0 and np.linalg.norm(b) > 1e-6


def _orthogonality_bound(J, lambda_sq):
    """max_i sigma_i lambda^2 / (sigma_i^2 + lambda^2)^2 and its maximising index.

    With J = U S V^T: J* = V diag(s/(s^2+l^2)) U^T and I - J* J = V diag(l^2/(s^2+l^2)) V^T
    on the row space (identity on the null space, which J* never reaches), so
    (J* alpha)^T (I - J* J) v = sum_i s_i l^2/(s_i^2+l^2)^2 (u_i.alpha)(v_i.v)
    <= max_i [s_i l^2/(s_i^2+l^2)^2] |alpha| |v|,  attained by alpha = u_k, v = v_k.
    """
    U, S, Vt = np.linalg.svd(J)
    g = S * lambda_sq / (S**2 + lambda_sq) ** 2
    k = int(np.argmax(g))
    return float(g[k]), U[:, k], Vt[k]


def test_proposition_approximately_orthogonal_with_damping(arm_jacobian_mm):
    rng = np.random.default_rng(RNG_SEED + 4)
    for J in _jacobians(arm_jacobian_mm):
        sigma_min = np.linalg.svd(J, compute_uv=False).min()
        # Damping values below sigma_min (the regime of the paper's Table 2 on this arm:
        # lambda^2 = 0.01 against sigma_min ~ 1 in mm/rad units).
        lambda_sqs = [(f * sigma_min) ** 2 for f in (1e-3, 1e-2, 0.1, 0.3, 0.5)]
        worst = []
        for lambda_sq in lambda_sqs:
            J_star = compiled.dls_inverse(J, lambda_sq)
            P = np.eye(7) - J_star @ J
            bound, u_k, v_k = _orthogonality_bound(J, lambda_sq)
            for _ in range(20):
                alpha, v = rng.normal(size=3), rng.normal(size=7)
                ip = (J_star @ alpha) @ (P @ v)
                # 1e-9 relative slack for rounding of the product.
                norms = np.linalg.norm(alpha) * np.linalg.norm(v)
                assert abs(ip) <= bound * norms * (1 + 1e-9)
                # And the paper-level bound on compiled.dls_inverse itself (not on the helper):
                # |<J* a, (I - J*J) v>| <= lambda^2 / sigma_min^3 |a||v|.
                assert abs(ip) <= lambda_sq / sigma_min**3 * norms * (1 + 1e-9)
            # The bound is tight (attained by the singular pair), so it is not vacuous.
            ip_worst = (J_star @ u_k) @ (P @ v_k)
            assert abs(ip_worst) == pytest.approx(bound, rel=1e-8)
            worst.append(abs(ip_worst))
        # Small for small damping and growing with lambda (for lambda < sigma_min).
        assert all(b > a for a, b in zip(worst, worst[1:], strict=False))
        assert worst[0] < 1e-6 / sigma_min


# ------------------------------------------------------------------ joint-limit weights
LO, HI = -2.9670597283903604, 2.9670597283903604


def test_joint_limit_weight_is_one_at_mid_range():
    w = compiled.joint_limit_weights([0.0, 0.5], [LO, 0.0], [HI, 1.0])
    # dH/dq vanishes at the centre exactly (d_lo == d_hi): 1e-12 for rounding of the centre.
    np.testing.assert_allclose(w, 1.0, atol=1e-12)


@pytest.mark.parametrize("side", [+1, -1])
def test_joint_limit_weight_large_and_finite_near_and_past_limit(side):
    limit = HI if side > 0 else LO
    approach = [limit - side * d for d in (1.0, 0.3, 0.1, 0.01, 1e-3, 1e-5)]
    beyond = [limit, limit + side * 1e-9, limit + side * 0.1, limit + side * 10.0]
    q = np.array(approach + beyond)
    w = compiled.joint_limit_weights(q, np.full_like(q, LO), np.full_like(q, HI))
    assert np.all(np.isfinite(w))
    assert np.all(w >= 1.0)
    # Monotone growth while approaching the limit (strict until the 1e6 cap is reached).
    n = len(approach)
    assert np.all(np.diff(w[:n]) >= 0)
    below_cap = w[:n] < 1e6
    assert np.all(np.diff(w[:n][below_cap]) > 0) and below_cap.sum() >= 4
    # 1 mm (1e-3 rad) from a limit the joint is penalised heavily (analytic ~ span^2/(4 d^2)
    # = 8.8e6 before the 1e6 cap), on or past the limit it is at the cap, never inf/NaN.
    assert w[n - 2] > 1e5
    assert np.all(w[n:] >= 1e5)
    assert np.all(w[n:] <= 1e6 + 1.0)


# ------------------------------------------------------------------ S-function (eq. 13)
def test_s_function_limits_and_monotonicity():
    eta_d, eps = 0.05, 3.0
    assert laws.s_function(0.0, 0.0, eta_d, eps) == 0.0
    # varrho = 1/eta_d * s/(s + eps): relative gap to 1/eta_d is eps/(s + eps) = 3e-9 at s=1e9.
    big = laws.s_function(1e9, 0.0, eta_d, eps)
    assert big == pytest.approx(1.0 / eta_d, rel=4e-9)
    assert big < 1.0 / eta_d
    # ||v|| counts like ||alpha||.
    assert laws.s_function(1.0, 2.0, eta_d, eps) == pytest.approx(
        laws.s_function(3.0, 0.0, eta_d, eps), rel=1e-15
    )
    s = np.concatenate([[0.0], np.logspace(-6, 6, 400)])
    vals = np.array([laws.s_function(x, 0.0, eta_d, eps) for x in s])
    assert np.all(np.diff(vals) > 0)
    assert np.all((vals >= 0) & (vals < 1.0 / eta_d))
    # Small-error slope: varrho ~ s / (eta_d eps), the throttling of DESIGN.md section 5.
    assert laws.s_function(1e-6, 0.0, eta_d, eps) == pytest.approx(1e-6 / (eta_d * eps), rel=1e-6)


# ------------------------------------------------------------------ soft saturation
def test_soft_saturate_strictly_inside_and_unit_slope_at_centre():
    rng = np.random.default_rng(RNG_SEED + 5)
    lo = rng.uniform(-10.0, 0.0, size=20_000)
    hi = lo + rng.uniform(1e-3, 10.0, size=lo.size)
    for x in (
        rng.uniform(-100.0, 100.0, size=lo.size),
        np.full(lo.size, 1e6),
        np.full(lo.size, -1e6),
        np.full(lo.size, np.inf),
        np.full(lo.size, -np.inf),
    ):
        y = compiled.soft_saturate(x, lo, hi)
        assert np.all(np.isfinite(y))
        assert np.all(y > lo) and np.all(y < hi)
    # Monotone.
    xs = np.linspace(-50.0, 50.0, 10_001)
    y = compiled.soft_saturate(xs, -2.0, 3.0)
    assert np.all(np.diff(y) >= 0) and y[-1] > y[0]
    # Slope 1 at the centre: central difference, h = 1e-5 gives O(h^2) = 1e-10 truncation
    # (tanh''' ~ 1/half^2) and ~1e-11 rounding, so 1e-8.
    mid, h = 0.5, 1e-5
    slope = (
        compiled.soft_saturate(mid + h, -2.0, 3.0) - compiled.soft_saturate(mid - h, -2.0, 3.0)
    ) / (2 * h)
    assert slope == pytest.approx(1.0, abs=1e-8)
    assert compiled.soft_saturate(mid, -2.0, 3.0) == pytest.approx(mid, abs=1e-15)


# ------------------------------------------------------------------ acceleration bounds
def test_acceleration_bounds_never_empty_within_limits_and_contain_braking():
    rng = np.random.default_rng(RNG_SEED + 6)
    n = 50_000
    v_max, a_max, tau = 0.95 * 3.0, 0.95 * 20.0, 0.05
    q = rng.uniform(LO - 0.5, HI + 0.5, size=n)
    # Include the over-speed corner, where both ends of the interval clip at the same bound.
    qdot = rng.uniform(-5.0 * v_max, 5.0 * v_max, size=n)
    q[:10], qdot[:10] = 0.0, np.array([30.0, -30.0, 3.0, -3.0, 0.0, 1e3, -1e3, 2.9, -2.9, 6.0])
    dT = 1e-3
    a_lo, a_hi = compiled.acceleration_bounds(q, qdot, LO, HI, v_max, a_max, tau, period_s=dT)
    assert np.all(a_lo < a_hi)
    # The documented contract -a_max <= a_lo < a_hi <= a_max; 1e-12 for rounding only.
    assert np.all(a_lo >= -a_max - 1e-12)
    assert np.all(a_hi <= a_max + 1e-12)
    # Braking (to rest at the shaping time constant, or at least at the deceleration
    # B = BRAKE_FRACTION a_max the braking curve plans with) is always allowed, wherever
    # the joint is and however fast it moves.
    brake = np.minimum(np.abs(qdot) / tau, shaping.BRAKE_FRACTION * a_max)
    assert np.all(np.where(qdot > 0, a_lo <= -brake + 1e-12, a_hi >= brake - 1e-12))
    # Moving fast towards a limit, the interval excludes speeding up.
    i = np.flatnonzero((q > HI - 0.01) & (q < HI) & (qdot > v_max))
    assert len(i) > 0 and np.all(a_hi[i] < 0)


# ------------------------------------------------------------------ super-twisting
def _simulate_scalar(law, k_a, *, k_r=1.0, rho=15.0, x0=1.0, T=20.0, dt=1e-4):
    """x' = -u + A(t), u = k_a |x|^1/2 sw(x) + (k_r/2) z, z' = sw(x); explicit Euler.

    ``k_a`` may be an array: one independent scalar system per entry.
    """
    k_a = np.asarray(k_a, dtype=float)
    n = int(round(T / dt))
    t = np.arange(n) * dt
    A = PERTURBATION_AMPLITUDE * np.sin(PERTURBATION_OMEGA * t)
    x, z = np.full(k_a.shape, x0), np.zeros(k_a.shape)
    xs = np.empty((n,) + k_a.shape)
    for i in range(n):
        sw = laws.switching(x, law, rho)
        u = laws.super_twisting(x, z, k_a, k_r, sw)
        x = x + dt * (-u + A[i])
        z = z + dt * sw
        xs[i] = x
    return t, xs


#: A(t) = a sin(w t): bounded (0.2) and Lipschitz with L = a w = 0.2 < k_r / 2 = 0.5, the
#: classic super-twisting requirement for the integral term to cancel the perturbation.
PERTURBATION_AMPLITUDE, PERTURBATION_OMEGA = 0.2, 1.0


@pytest.fixture(scope="module")
def sta_runs():
    gains = (25.0, 0.01)
    runs = {}
    for law in ("sta_tanh", "sta_sign"):
        t, xs = _simulate_scalar(law, gains)
        runs.update({(law, k_a): (t, xs[:, j]) for j, k_a in enumerate(gains)})
    return runs


def test_tanh_sta_converges_to_boundary_layer_under_lipschitz_perturbation(sta_runs):
    t, x = sta_runs[("sta_tanh", 25.0)]
    tail = np.abs(x[t > 15.0])
    # To cancel A the integral z must move at |z'| = 2|A'|/k_r <= 2L/k_r; z' = tanh(rho x),
    # so the error settles in |x| <~ atanh(2L/k_r)/rho = 0.028 (the tanh boundary layer).
    L = PERTURBATION_AMPLITUDE * PERTURBATION_OMEGA
    layer = np.arctanh(2 * L / 1.0) / 15.0
    assert tail.max() < layer
    # It gets there quickly from |x0| = 1 (finite-time reaching, well under a second here).
    assert t[np.argmax(np.abs(x) < layer)] < 1.0


def test_sign_sta_is_more_accurate_than_tanh_but_both_converge(sta_runs):
    t, x_sign = sta_runs[("sta_sign", 25.0)]
    _, x_tanh = sta_runs[("sta_tanh", 25.0)]
    tail_sign = np.abs(x_sign[t > 15.0]).max()
    tail_tanh = np.abs(x_tanh[t > 15.0]).max()
    # Classic STA is exact up to discretisation: O(dt^2)-small accuracy band, dt = 1e-4
    # (1e-4 leaves margin over the measured ~2e-6).
    assert tail_sign < 1e-4
    # The tanh law trades accuracy for smoothness: its residual is larger than sign's.
    assert tail_tanh > 10 * tail_sign


@pytest.mark.parametrize("law", ["sta_tanh", "sta_sign"])
def test_sta_fails_to_converge_with_far_too_small_k_a(law, sta_runs):
    t, x = sta_runs[(law, 0.01)]
    # With k_a ~ 0 the loop is x'' = -(k_r/2) sw(x) + A': an undamped oscillator that keeps
    # an amplitude of order |x0| = 1. Require it to stay far outside the boundary layer.
    assert np.abs(x[t > 15.0]).max() > 0.5


# ------------------------------------------------------------------ variable damping
def test_variable_damping_does_not_depend_on_the_length_unit(arm_jacobian_mm):
    """J* alpha is the same joint velocity in mm and in m with ``variable`` damping.

    Near-singular (stretched arm) and at fig8's start, weighted and not. The paper's
    constant lambda^2 fails the same check (it damps mm^2 and m^2 rows alike).
    """
    kin = ArmKinematics(make_controller_plant())
    reach_m = float(np.linalg.norm(kin.ee_position(np.zeros(7))))
    rng = np.random.default_rng(RNG_SEED + 7)
    J_m = np.diag([1e-3, 1e-3, 1.0]) @ arm_jacobian_mm
    _, J_straight = kin.pose_and_jacobian(np.radians([0, 1, 1, 1, 1, 1, 1]))
    for J_si in (J_m, J_straight):
        alpha_si = rng.normal(size=3) * [1e-2, 1e-2, 1e-1]
        for w in (None, rng.uniform(1.0, 20.0, size=7)):
            out = {}
            for unit in (1e-3, 1.0):
                S = np.array([1 / unit, 1 / unit, 1.0])
                r = np.array([reach_m / unit, reach_m / unit, 1.0])
                lam = compiled.variable_damping(S[:, None] * J_si, w, r, 0.01, 0.1)
                out[unit, "variable"] = compiled.dls_inverse(S[:, None] * J_si, lam, w) @ (
                    S * alpha_si
                )
                out[unit, "constant"] = compiled.dls_inverse(S[:, None] * J_si, 0.01, w) @ (
                    S * alpha_si
                )
            ref = np.linalg.norm(out[1e-3, "variable"])
            # Same maths on rows scaled by 1e3: equal to rounding, cond^2 eps ~ 1e-9 here.
            assert np.linalg.norm(out[1e-3, "variable"] - out[1.0, "variable"]) <= 1e-8 * ref
            # The constant damping changes the answer by far more (percent level at least).
            gap = np.linalg.norm(out[1e-3, "constant"] - out[1.0, "constant"])
            assert gap > 1e-2 * np.linalg.norm(out[1e-3, "constant"])


def test_variable_damping_is_zero_away_from_singularities_and_rises_near_them():
    J = np.diag([2.0, 1.0, 0.5]) @ np.eye(3, 7)  # unit-free singular values 2, 1, 0.5
    r = np.ones(3)
    assert np.all(compiled.variable_damping(J, None, r, 0.01, 0.4) == 0.0)
    # sigma = 0.05 below sigma_0 = 0.1: lambda^2 = 0.01 (1 - 0.25) on every row (r = 1).
    J[2] *= 0.1
    np.testing.assert_allclose(compiled.variable_damping(J, None, r, 0.01, 0.1), 0.0075, rtol=1e-12)
    # Scaled per row by r^2 (task units^2).
    np.testing.assert_allclose(
        compiled.variable_damping(J * [[10.0], [1.0], [1.0]], None, [10.0, 1, 1], 0.01, 0.1),
        [0.75, 0.0075, 0.0075],
        rtol=1e-12,
    )


def test_joint_limit_weight_relaxes_when_moving_away_from_the_limit():
    """Chan & Dubey: weight 1 while |dH/dq| decreases, the full weight while it grows."""
    q = np.array([HI - 0.05, LO + 0.05, HI - 0.05, LO + 0.05, 0.0])
    lo, hi = np.full(5, LO), np.full(5, HI)
    full = compiled.joint_limit_weights(q, lo, hi)
    qdot = np.array([-0.1, 0.1, 0.1, -0.1, 1.0])  # away, away, towards, towards, centre
    w = compiled.joint_limit_weights(q, lo, hi, qdot)
    np.testing.assert_array_equal(w[:2], 1.0)
    np.testing.assert_array_equal(w[2:], full[2:])
    assert np.all(full[:4] > 10.0)  # near a limit the weight is large, so the test bites
    # At rest the weight applies (nothing says the joint leaves its limit).
    np.testing.assert_array_equal(compiled.joint_limit_weights(q, lo, hi, np.zeros(5)), full)


def test_super_twisting_matches_eq_11_term_by_term():
    """u = k_a |beta|^1/2 sw + (k_r / 2) z (eq. 11), each term on its own."""
    beta = np.array([-4.0, -0.25, 0.0, 0.25, 4.0])
    z = np.array([1.0, -2.0, 3.0, 0.5, -1.0])
    sw = np.tanh(15.0 * beta)
    # Integral term alone (k_a = 0): exactly k_r / 2 times z (k_r = 3: 1.5 z).
    np.testing.assert_array_equal(laws.super_twisting(beta, z, 0.0, 3.0, sw), 1.5 * z)
    # Proportional term alone (k_r = 0): 2 * sqrt(|beta|) * sw; sqrt of 4 and 1/4 are exact.
    np.testing.assert_array_equal(
        laws.super_twisting(beta, z, 2.0, 0.0, sw), 2.0 * np.array([2.0, 0.5, 0.0, 0.5, 2.0]) * sw
    )
    # Both (rounding of one addition: 1e-15 relative).
    np.testing.assert_allclose(
        laws.super_twisting(beta, z, 2.0, 3.0, sw),
        2.0 * np.sqrt(np.abs(beta)) * sw + 1.5 * z,
        rtol=1e-15,
    )
    assert list(laws.switching(beta, "sta_sign", 15.0)) == [-1.0, -1.0, 0.0, 1.0, 1.0]
    np.testing.assert_array_equal(laws.switching(beta, "sta_tanh", 15.0), sw)
