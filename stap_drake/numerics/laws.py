"""The control laws' names and the scalar maths of the method that the tests and the
avoidance rows use from Python.

Equation numbers refer to the paper (``shared/paper/stap_paper.txt``). The
planner's period runs the compiled functions (:mod:`stap_drake.numerics.core`);
:func:`s_function` is compiled and the core calls it; :func:`switching` and
:func:`super_twisting` document eqs. 10-11 on arrays as the period's core writes
them per joint; :func:`avoidance_gain` is eq. 3's gain as the avoidance rows
compute it.
"""

from __future__ import annotations

import numpy as np

from stap_drake.numerics.jit import njit

LAWS = ("sta_tanh", "sta_sign", "fixed_proportion")
#: Every law a scenario may name: ``LAWS`` (inside StapPlanner) and the baselines that
#: replace the planner (``stap_drake.baselines.BASELINE_LAWS``).
ALL_LAWS = LAWS + ("drake_diffik", "drake_diks", "neo", "mink", "mink_scaled")


@njit(cache=True)
def s_function(norm_alpha, norm_v, eta_d, epsilon):
    """Error-based S-function ``varrho`` (eq. 13).

    ``varrho = (|alpha| + |v|) / (eta_d (|alpha| + |v| + epsilon))``; it rises
    from 0 at zero error to ``1 / eta_d`` for errors much larger than
    ``epsilon``.
    """
    s = norm_alpha + norm_v
    return s / (eta_d * (s + epsilon))


def switching(beta: np.ndarray, law: str, rho: float) -> np.ndarray:
    """The switching term: ``tanh(rho beta)`` (eq. 11) or ``sgn(beta)`` (eq. 10)."""
    if law == "sta_tanh":
        return np.tanh(rho * beta)
    if law == "sta_sign":
        return np.sign(beta)
    raise ValueError(f"law {law!r} has no switching term")


def super_twisting(beta: np.ndarray, z: np.ndarray, k_a: float, k_r: float, sw: np.ndarray):
    """Super-twisting control input ``u = k_a |beta|^1/2 sw + (k_r / 2) z`` (eqs. 10-11).

    Args:
        beta: system error.
        z: integral of the switching term.
        k_a, k_r: gains.
        sw: the switching term for ``beta`` (see :func:`switching`).
    """
    return k_a * np.sqrt(np.abs(beta)) * sw + 0.5 * k_r * z


def avoidance_gain(d: float, d_m: float) -> float:
    """Paper's avoidance gain ``k_o = (d_m / d)^2 - 1`` inside ``d_m`` (eq. 3).

    In this package ``d`` is the surface-to-surface distance between the obstacle
    and the arm's collision geometry, not the paper's distance to the obstacle's
    centre, so ``d_m`` here is the paper's ``d_m`` less the obstacle's radius.
    """
    if d >= d_m:
        return 0.0
    return (d_m / max(d, 1e-9)) ** 2 - 1.0
