"""Tests for numerics.stability: gain condition (23)/(A-34) and Lyapunov bounds (18), (25)."""

import math

import numpy as np
import pytest

from stap_drake.numerics import stability as st


def test_f_max_matches_paper():
    x_star, f_max = st.tanh_gain_shape_max()
    # The paper prints 1.6016 (4 decimals), so agreement is only meaningful to ~1e-4.
    assert f_max == pytest.approx(1.6016, abs=1e-4)
    # Eq.: the maximiser satisfies x tanh x = 0.75; Newton converges far below 1e-6.
    assert x_star * math.tanh(x_star) == pytest.approx(0.75, abs=1e-6)
    # F_MAX against an independent evaluation: a dense grid of the formula written out
    # here. Near the maximum f is flat (f' = 0), so a grid step of 1e-5 is within
    # f''/2 h^2 ~ 1e-10 of the true maximum; 1e-9 absolute.
    x = np.linspace(0.5, 1.5, 100_001)
    f = np.tanh(x) + 2.0 * x * (1.0 - np.tanh(x) ** 2)
    assert st.F_MAX == pytest.approx(f.max(), abs=1e-9)
    assert st.F_MAX == pytest.approx(1.601639, abs=1e-6)  # README's printed value


def test_f_below_max_on_dense_grid():
    _, f_max = st.tanh_gain_shape_max()
    x = np.linspace(0.0, 50.0, 500_001)
    f = st.tanh_gain_shape(x)
    assert f.shape == x.shape
    assert np.all(f <= f_max + 1e-12)
    assert np.all(f >= 0.0)
    assert st.tanh_gain_shape(0.0) == 0.0


def test_table2_gains_accepted_for_small_deltas():
    res = st.check_gains(25.0, 1.0, 0.01, 0.1, 20.0)
    assert res.satisfied
    assert res.k_a_min == pytest.approx(0.02)
    # Eq. (23) written out with the constant's value (independent of stability.F_MAX).
    expected = 1.6016389 * (25.0**2 * 0.01 + 25.0 * 0.1 / 20.0) / (25.0 - 0.02)
    assert res.k_r_min == pytest.approx(expected, rel=1e-7)  # 8 digits of the constant
    assert res.margin_k_a > 0 and res.margin_k_r > 0
    assert "satisfied" in str(res)


def test_table2_gains_rejected_when_k_r_bound_violated():
    # delta_1 = 0.1 gives k_r_min ~ 4.04 > k_r = 1.
    res = st.check_gains(25.0, 1.0, 0.1, 0.1, 20.0)
    assert not res.satisfied
    assert res.margin_k_a > 0
    assert res.k_r_min > 1.0 and res.margin_k_r < 0
    assert "VIOLATED" in res.describe()


@pytest.mark.parametrize("k_a", [0.2, 0.1])
def test_rejected_when_k_a_not_above_two_delta_1(k_a):
    res = st.check_gains(k_a, 1e6, 0.1, 0.1, 20.0)
    assert not res.satisfied
    assert res.k_r_min == math.inf
    assert res.margin_k_a <= 0


@pytest.mark.parametrize(
    "name,bad",
    [
        ("k_a", 0.0),
        ("k_r", -1.0),
        ("delta_1", 0.0),
        ("delta_2", float("nan")),
        ("delta_3", float("inf")),
        ("k_a", "abc"),
    ],
)
def test_bad_inputs_raise_naming_parameter(name, bad):
    args = {"k_a": 25.0, "k_r": 1.0, "delta_1": 0.01, "delta_2": 0.1, "delta_3": 20.0}
    args[name] = bad
    with pytest.raises(ValueError, match=name):
        st.check_gains(**args)


def test_array_arguments_validated_and_scalars_required_for_gains():
    with pytest.raises(ValueError, match="rho"):
        st.lyapunov_upper_bound(0.1, 5.0, 0.5, np.array([1.0, -1.0]), 1.0)
    with pytest.raises(ValueError, match="k_a"):
        st.check_gains(np.array([1.0, 2.0]), 1.0, 0.01, 0.1, 20.0)


def test_rho_validated():
    with pytest.raises(ValueError, match="rho"):
        st.lyapunov(0.1, 0.0, 5.0, 0.5, 0.0)
    with pytest.raises(ValueError, match="delta_3"):
        st.lyapunov_upper_bound(0.1, 5.0, 0.5, 20.0, -1.0)


def test_log_cosh_stable_and_accurate():
    x = np.array([-3.0, -0.5, 0.0, 0.5, 3.0])
    np.testing.assert_allclose(st.log_cosh(x), np.log(np.cosh(x)), rtol=1e-12, atol=1e-15)
    assert st.log_cosh(1e4) == pytest.approx(1e4 - math.log(2.0))


def test_lyapunov_nonnegative_and_zero_at_origin():
    assert st.lyapunov(0.0, 0.0, 25.0, 1.0, 15.0) == 0.0
    rng = np.random.default_rng(0)
    beta = rng.uniform(-5.0, 5.0, 10_000)
    z = rng.uniform(-5.0, 5.0, 10_000)
    L = st.lyapunov(beta, z, 25.0, 1.0, 15.0)
    assert np.all(L >= 0.0)
    assert np.all(L[beta != 0.0] > 0.0)


@pytest.mark.parametrize("delta_3", [0.5, 1.0, 10.0, 20.0])
def test_lyapunov_below_upper_bound_under_assumption(delta_3):
    rng = np.random.default_rng(1234)
    n = 20_000
    beta = rng.uniform(-2.0, 2.0, n)
    k_a = rng.uniform(0.1, 30.0, n)
    k_r = rng.uniform(0.05, 3.0, n)
    rho = rng.uniform(0.1, 30.0, n)
    x1 = st.xi_1(beta, rho)
    # Draw xi_2 with |xi_2| <= |xi_1| / sqrt(delta_3), then z_int = 2 xi_2 / k_r.
    x2 = rng.uniform(-1.0, 1.0, n) * np.abs(x1) / math.sqrt(delta_3)
    z = 2.0 * x2 / k_r
    L = st.lyapunov(beta, z, k_a, k_r, rho)
    upper = st.lyapunov_upper_bound(beta, k_a, k_r, rho, delta_3)
    assert np.all(L <= upper * (1 + 1e-12) + 1e-15)


def test_upper_bound_increases_with_k_a():
    k_a = np.linspace(0.5, 50.0, 100)
    for beta in (0.01, 0.1, 1.0):
        for d3 in (1.0, 10.0):
            vals = np.array([st.lyapunov_upper_bound(beta, a, 0.5, 20.0, d3) for a in k_a])
            assert np.all(np.diff(vals) > 0.0)


def test_fig4_curves_shapes():
    data = st.fig4_curves()
    nb = data["beta"].size
    assert data["L_k_a"].shape == (2, 4, nb)
    assert data["L_k_r"].shape == (2, 4, nb)
    assert data["L_rho_small"].shape == (2, 3, nb)
    assert data["L_rho_large"].shape == (2, 3, nb)
    for key in ("L_k_a", "L_k_r", "L_rho_small", "L_rho_large"):
        assert np.all(np.isfinite(data[key])) and np.all(data[key][..., 0] == 0.0)
    # Fig. 4(a) trend: larger k_a -> larger bound at beta > 0.
    assert np.all(np.diff(data["L_k_a"][:, :, -1], axis=1) > 0)


def test_plot_fig4_writes_png(tmp_path):
    out = st.plot_fig4(tmp_path / "fig4.png")
    assert out.exists() and out.stat().st_size > 1000
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
