"""The two additions for the spatial family: z anti-windup and joint centering.

Both are compiled functions of the numeric core (:mod:`stap_drake.numerics`;
the whole period is compared with the oracle in tests/test_kernel.py). Each test states what
the derivation in the docstring promises and checks it on random inputs;
the last two show that both are off by default (the planar figures' numbers
stay as they were).
"""

import numpy as np
import oracle
import pytest

from stap_drake.hardware import make_controller_plant
from stap_drake.numerics import linalg, params, shaping
from stap_drake.numerics.backend import plan_core
from stap_drake.planner import PlannerParams
from stap_drake.task import make_task


def _iiwa_rows(q):
    plant = make_controller_plant("iiwa14")
    task = make_task(plant)
    tb = task.evaluate(q, np.zeros(6), np.zeros(6))
    return plant, tb.S[:, None] * tb.J


def test_centering_is_invisible_to_the_task_and_points_inwards():
    """``Js P v_c`` vanishes to the regularisation (1e-6 mm/s, rad/s here: ``eps / sigma^2``
    of the smallest weighted singular value, ~1e-6 relative), and ``P v_c`` never moves
    a joint outwards on balance: ``<P v_c, v_c>_W >= 0`` (``P`` is a ``W``-orthogonal
    projector, so this is ``|P v_c|_W^2``)."""
    rng = np.random.default_rng(3)
    plant = make_controller_plant("iiwa14")
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    task = make_task(plant)
    for _ in range(50):
        q = rng.uniform(0.95 * lo, 0.95 * hi)
        tb = task.evaluate(q, np.zeros(6), np.zeros(6))
        Js = tb.S[:, None] * tb.J
        w = linalg._joint_limit_weights(q, lo, hi, np.zeros(7), False)
        v = linalg._joint_centering_velocity(Js, 1.0 / w, q, lo, hi, 0.3)
        v_c = -0.3 * (2 * q - (hi + lo)) / (hi - lo)
        assert np.all(np.abs(v_c) <= 0.3 + 1e-12)
        # Task rows in mm/s and rad/s: 1e-4 of what the unprojected term would give.
        assert np.linalg.norm(Js @ v) <= 1e-4 * max(np.linalg.norm(Js @ v_c), 1e-9)
        assert float(v @ (w * v_c)) >= -1e-12


def test_unprojected_centering_would_be_seen_by_the_task():
    """The same check fails without the projection (the term is not task-neutral by itself)."""
    q = np.radians([100, 60, -120, -90, 140, 90, 160])
    plant, Js = _iiwa_rows(q)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    v_c = -0.3 * (2 * q - (hi + lo)) / (hi - lo)
    assert np.linalg.norm(Js @ v_c) > 10.0  # mm/s and rad/s: clearly visible


@pytest.mark.parametrize("seed", range(5))
def test_anti_windup_only_slows_integration_outwards(seed):
    """``|zdot| <= |tanh(rho beta)|``, same sign; unchanged when moving back to the band's
    middle; and ~0 when the demand is far past a bound in the direction it pushes."""
    rng = np.random.default_rng(seed)
    s = 50
    lo = -rng.uniform(0.1, 10, s)
    hi = rng.uniform(0.1, 10, s)
    x = rng.normal(0, 20, s)
    sw = np.tanh(rng.normal(0, 2, s))
    zdot = np.array(
        [shaping.integration_rate(sw[j], x[j], lo[j], hi[j], shaping.soft_saturate_one(x[j],
         lo[j], hi[j])[1]) for j in range(s)]
    )  # fmt: skip
    assert np.all(np.abs(zdot) <= np.abs(sw) + 1e-15)
    assert np.all(zdot * sw >= 0)
    mid = 0.5 * (lo + hi)
    inward = sw * (x - mid) <= 0
    assert np.array_equal(zdot[inward], sw[inward])
    far = (~inward) & (np.abs(x - mid) > 10 * 0.5 * (hi - lo))
    assert np.all(np.abs(zdot[far]) < 1e-6)


def test_both_are_off_by_default():
    """Defaults pack to "off", so the planar scenarios (fig8, fig11) run the same maths."""
    p = PlannerParams()
    gains, flags = params.pack_params(p, p.resolved(), params.AVOID_NONE, 2)
    assert gains[params.G_CENTERING_SPEED] == 0.0
    assert flags[params.F_INTEGRAL_ANTI_WINDUP] == 0


def test_off_reproduces_the_core_to_the_bit():
    """With both off, one period of the core is bit-identical to the one with the fields at
    their defaults set explicitly (no hidden change on the default path)."""
    rng = np.random.default_rng(0)
    q = rng.uniform(-1, 1, 7)
    plant, Js = _iiwa_rows(q)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    S = np.r_[np.full(3, 1e3), np.ones(3)]
    J = Js / S[:, None]
    args = (rng.normal(0, 0.1, 6), J, np.zeros(6), S, q, rng.normal(0, 0.1, 7))
    args += (rng.normal(0, 0.5, 7), 0.05 * rng.normal(0, 0.5, 7), q, lo, hi)
    args += (np.full(7, 1.3), np.full(7, 8.0), np.zeros((0, 7)), np.zeros(0), 0.0)
    p = PlannerParams()
    base = params.pack_params(p, p.resolved(), params.AVOID_NONE, 3)
    p.integral_anti_windup, p.joint_centering_speed_rad_s = True, 0.3
    on = params.pack_params(p, p.resolved(), params.AVOID_NONE, 3)
    ref = plan_core(*args, *base)
    got = plan_core(*args, *on)
    # On, beta (centering) and zdot (anti-windup, joints at the band edges) change.
    assert not np.allclose(ref[1], got[1])
    p.integral_anti_windup, p.joint_centering_speed_rad_s = False, 0.0
    again = plan_core(*args, *params.pack_params(p, p.resolved(), params.AVOID_NONE, 3))
    for a, b in zip(ref, again, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))


def test_error_scaled_damping_is_the_constant_one_for_large_errors_and_vanishes_with_it():
    """``lambda^2 min(1, max(|alpha| / epsilon, f))``: Table 2's damping at and above the
    S-function's scale, proportional below it, floored at ``f lambda^2`` (never 0)."""
    lam, eps = 0.01, 3.0
    assert linalg.error_scaled_damping(lam, 3.0, eps) == lam
    assert linalg.error_scaled_damping(lam, 300.0, eps) == lam
    assert linalg.error_scaled_damping(lam, 0.3, eps) == pytest.approx(lam / 10, rel=1e-15)
    assert linalg.error_scaled_damping(lam, 0.0, eps) == lam * params.ERROR_DAMPING_FLOOR
    assert PlannerParams().damping == "constant"


def test_error_scaled_damping_closes_the_weak_direction_at_the_undamped_rate():
    """On iiwa14 with joints 1 and 7 near their limits (the slow runs' state), the last
    hundredths of a radian along the weakest weighted direction: constant damping moves
    them at sigma^2 / (sigma^2 + lambda^2) < 0.2 of the undamped rate, error-scaled
    damping at > 0.95 of it; for a large error the two are the same inverse."""
    q = np.radians([165.8, 18.7, -63.7, 64.4, -61.5, 19.7, 170.6])
    plant, Js = _iiwa_rows(q)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    w = oracle.joint_limit_weights(q, lo, hi)
    U, sv, _ = np.linalg.svd(Js / np.sqrt(w)[None, :])
    weak = U[:, -1]
    p = PlannerParams()
    for size, low_rate in ((0.03, True), (100.0, False)):
        alpha = p.eta_p * size * weak
        norm = float(np.linalg.norm(alpha))
        rates = []
        for lam in (p.lambda_sq, linalg.error_scaled_damping(p.lambda_sq, norm, p.epsilon)):
            step = Js @ oracle.dls_inverse(Js, lam, w) @ alpha
            rates.append(float(step @ alpha) / float(alpha @ alpha))
        if low_rate:
            assert rates[0] < 0.2 and rates[1] > 0.95, rates
        else:
            assert rates[0] == rates[1]
