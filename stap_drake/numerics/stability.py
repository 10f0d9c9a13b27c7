"""Gain condition and Lyapunov bounds of the tanh super-twisting law (paper II.D, II.E, Appendix).

``beta`` is the joint-space system error (rad/s), ``rho`` the tanh slope (s/rad), ``z_int`` the
integral of ``tanh(rho beta)`` (s). The gain check uses ``f_max = max_x f(x)`` of eq. (A-29),
computed here rather than taken from the paper's printed 1.6016.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_LOG2 = math.log(2.0)


def tanh_gain_shape(x):
    """f(x) = tanh(x) + 2 x (1 - tanh(x)^2), eq. (A-29), with x = rho |beta| (dimensionless).

    Args:
        x: scalar or array.
    Returns:
        f(x), same shape as ``x``.
    """
    t = np.tanh(np.asarray(x, dtype=float))
    return t + 2.0 * np.asarray(x, dtype=float) * (1.0 - t * t)


def tanh_gain_shape_max() -> tuple[float, float]:
    """Maximiser and maximum of f over x > 0 (eqs. A-30, A-31), found numerically.

    A dense grid on (0, 10] brackets the peak, then Newton iterations solve f'(x) = 0.
    (f' = sech^2(x) (3 - 4 x tanh x), so the root is where x tanh x = 0.75.)

    Returns:
        (x_star, f_max): x_star satisfies x tanh x = 0.75; f_max is about 1.6016.
    """
    grid = np.linspace(1e-6, 10.0, 100_001)
    x = float(grid[np.argmax(tanh_gain_shape(grid))])
    for _ in range(50):
        # f' = s (3 - 4 x t), f'' = -2 t s (3 - 4 x t) - 4 s (t + x s); t = tanh x, s = 1 - t^2.
        t = math.tanh(x)
        s, g = 1.0 - t * t, 3.0 - 4.0 * x * t
        step = (s * g) / (-2.0 * t * s * g - 4.0 * s * (t + x * s))
        x -= step
        if abs(step) < 1e-15:
            break
    return x, float(tanh_gain_shape(x))


_X_STAR, F_MAX = tanh_gain_shape_max()


def _check(name: str, value, *, scalar: bool = False):
    """Return ``value`` as float (or float array); raise ValueError naming ``name`` unless > 0."""
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number, got {value!r}") from exc
    if scalar and v.ndim != 0:
        raise ValueError(f"{name} must be a scalar, got shape {v.shape}")
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if not np.all(v > 0.0):
        raise ValueError(f"{name} must be > 0, got {value!r}")
    return float(v) if v.ndim == 0 else v


@dataclass(frozen=True)
class GainCheck:
    """Result of the gain condition (23)/(A-34); margins are gain minus bound (> 0 means met)."""

    satisfied: bool
    k_a_min: float
    k_r_min: float
    margin_k_a: float
    margin_k_r: float

    def describe(self) -> str:
        """One-line human summary."""
        verdict = "satisfied" if self.satisfied else "VIOLATED"
        return (
            f"gain condition (23) {verdict}: k_a > {self.k_a_min:.6g} (margin "
            f"{self.margin_k_a:.6g}), k_r > {self.k_r_min:.6g} (margin {self.margin_k_r:.6g})"
        )

    def __str__(self) -> str:
        return self.describe()


def check_gains(k_a, k_r, delta_1, delta_2, delta_3) -> GainCheck:
    """Check eq. (23)/(A-34): k_a > 2 d1 and k_r > f_max (k_a^2 d1 + k_a d2 / d3) / (k_a - 2 d1).

    Args:
        k_a: proportional STA gain (> 0).
        k_r: integral STA gain (> 0).
        delta_1: perturbation bound |A_i| <= delta_1 |xi_1| (> 0).
        delta_2: perturbation bound |A_i| <= delta_2 |xi_2| (> 0).
        delta_3: |xi_2|^2 <= |xi_1|^2 / delta_3 (> 0).
    Returns:
        GainCheck; ``k_r_min`` is inf when k_a <= 2 delta_1 (no k_r satisfies the condition).
    Raises:
        ValueError: an argument is not finite or not positive (message names it).
    """
    k_a, k_r = _check("k_a", k_a, scalar=True), _check("k_r", k_r, scalar=True)
    d1, d2 = _check("delta_1", delta_1, scalar=True), _check("delta_2", delta_2, scalar=True)
    d3 = _check("delta_3", delta_3, scalar=True)
    k_a_min = 2.0 * d1
    if k_a > k_a_min:
        k_r_min = F_MAX * (k_a * k_a * d1 + k_a * d2 / d3) / (k_a - k_a_min)
    else:
        k_r_min = math.inf
    margin_k_a, margin_k_r = k_a - k_a_min, k_r - k_r_min
    ok = bool(margin_k_a > 0.0 and margin_k_r > 0.0)
    return GainCheck(ok, k_a_min, k_r_min, margin_k_a, margin_k_r)


def log_cosh(x):
    """Overflow-free ln cosh(x) = |x| + log1p(exp(-2|x|)) - ln 2 (elementwise)."""
    a = np.abs(np.asarray(x, dtype=float))
    return a + np.log1p(np.exp(-2.0 * a)) - _LOG2


def xi_1(beta, rho):
    """xi_1 = |beta|^(1/2) tanh(rho beta), eq. (15). Units: (rad/s)^(1/2)."""
    beta = np.asarray(beta, dtype=float)
    return np.sqrt(np.abs(beta)) * np.tanh(rho * beta)


def lyapunov(beta, z_int, k_a, k_r, rho):
    """Lyapunov function L_i of eq. (18), elementwise with broadcasting.

    Args:
        beta: system error beta_i (rad/s).
        z_int: integral of tanh(rho beta_i) over time (s); xi_2 = (k_r / 2) z_int.
        k_a, k_r: STA gains; rho: tanh slope (s/rad), > 0. All broadcast together.
    Returns:
        L_i = (k_r/rho) ln cosh(rho beta) + xi_2^2 / 2 + (k_a xi_1 + xi_2)^2 / 2 (>= 0).
    """
    rho = _check("rho", rho)
    x1 = xi_1(beta, rho)
    x2 = 0.5 * k_r * np.asarray(z_int, dtype=float)
    return (
        (k_r / rho) * log_cosh(rho * np.asarray(beta, dtype=float))
        + 0.5 * x2**2
        + 0.5 * (k_a * x1 + x2) ** 2
    )


def lyapunov_upper_bound(beta, k_a, k_r, rho, delta_3):
    """Upper bound L~ of eq. (25), valid when |xi_2| <= |xi_1| / sqrt(delta_3).

    Args:
        beta: system error (rad/s); k_a, k_r: STA gains; rho: tanh slope (s/rad), > 0;
        delta_3: assumption constant (> 0). All arguments broadcast together.
    Returns:
        (k_r/rho) ln cosh(rho beta) + [1/delta_3 + (k_a + 1/sqrt(delta_3))^2] xi_1^2 / 2.
    """
    rho, delta_3 = _check("rho", rho), _check("delta_3", delta_3)
    beta = np.asarray(beta, dtype=float)
    coeff = 1.0 / delta_3 + (k_a + 1.0 / np.sqrt(delta_3)) ** 2
    return (k_r / rho) * log_cosh(rho * beta) + 0.5 * coeff * xi_1(beta, rho) ** 2


def fig4_curves(
    beta=None,
    k_a_values=(1.0, 5.0, 10.0, 20.0),
    k_r_values=(0.1, 0.5, 1.0, 2.0),
    rho_small=(0.5, 1.0, 2.0),
    rho_large=(3.0, 10.0, 20.0),
    delta_3_values=(1.0, 10.0),
    k_a=5.0,
    k_r=0.5,
    rho=20.0,
) -> dict[str, np.ndarray]:
    """Data for Fig. 4: L~ (eq. 25) against beta, sweeping one parameter at a time.

    Defaults: beta in [0, 1] rad/s (201 points); the fixed values k_a = 5, k_r = 0.5,
    rho = 20 s/rad are those of the Fig. 5 captions.

    Returns:
        dict with "beta" (n_b,), the swept values "k_a", "k_r", "rho_small", "rho_large",
        "delta_3", and curves "L_k_a", "L_k_r", "L_rho_small", "L_rho_large", each of shape
        (n_delta_3, n_swept, n_b).
    """
    beta = np.linspace(0.0, 1.0, 201) if beta is None else np.asarray(beta, dtype=float)
    d3s = np.asarray(delta_3_values, dtype=float)
    sweeps = {
        "k_a": (k_a_values, lambda v, d: lyapunov_upper_bound(beta, v, k_r, rho, d)),
        "k_r": (k_r_values, lambda v, d: lyapunov_upper_bound(beta, k_a, v, rho, d)),
        "rho_small": (rho_small, lambda v, d: lyapunov_upper_bound(beta, k_a, k_r, v, d)),
        "rho_large": (rho_large, lambda v, d: lyapunov_upper_bound(beta, k_a, k_r, v, d)),
    }
    out: dict[str, np.ndarray] = {"beta": beta, "delta_3": d3s}
    for name, (values, fn) in sweeps.items():
        out[name] = np.asarray(values, dtype=float)
        out[f"L_{name}"] = np.array([[fn(v, d) for v in values] for d in d3s])
    return out


def plot_fig4(path, **kwargs) -> Path:
    """Save a 2x2 PNG of :func:`fig4_curves` (solid: first delta_3, dashed: the others).

    Args:
        path: output PNG file. kwargs: forwarded to :func:`fig4_curves`.
    Returns:
        The path written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    data = fig4_curves(**kwargs)
    fig = Figure(figsize=(10, 8))
    FigureCanvasAgg(fig)
    panels = [
        ("k_a", "k_a", "(a) influence of k_a"),
        ("k_r", "k_r", "(b) influence of k_r"),
        ("rho_small", "rho", "(c) 0 < rho < 3 s/rad"),
        ("rho_large", "rho", "(d) rho >= 3 s/rad"),
    ]
    styles = ["-", "--", ":", "-."]
    for ax, (key, label, title) in zip(fig.subplots(2, 2).ravel(), panels, strict=True):
        for j, d3 in enumerate(data["delta_3"]):
            for i, v in enumerate(data[key]):
                lab = f"{label}={v:g}, delta_3={d3:g}"
                ax.plot(
                    data["beta"], data[f"L_{key}"][j, i], styles[j % 4], color=f"C{i}", label=lab
                )
        ax.set(xlabel="beta (rad/s)", ylabel="upper bound L~ (eq. 25)", title=title)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=6)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, format="png", dpi=100)
    return path
