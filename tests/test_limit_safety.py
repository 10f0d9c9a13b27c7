"""Limit shaping is provably safe for the discrete integrator the planner runs.

``shaping.acceleration_band`` derives its interval for this update (period ``dT``):
``v_{k+1} = v_k + a_k dT`` (explicit Euler of ``w = eta_d qdot_d``), then
``q_d[k+1] = q_d[k] + v_{k+1} dT`` (eq. 14), with ``a_k`` shaped at ``(q_d[k], v_k)``.
Two layers check it:

- a numpy replica of that update (property tests, hypothesis): from random safe
  positions and velocities with the largest push towards a limit, the planned position
  never passes the limit and the speed never passes ``v_max``, so the clip would never
  act; the same check fails for the old continuous-time bound;
- the real ``StapPlanner`` in a Drake ``Simulator`` (explicit Euler at the planner
  period, as ``simulate`` runs it), pushed into its URDF limits: ``q_d`` stays inside,
  ``qdot_d`` is ``w / eta_d`` and equals the change of ``q_d`` over ``dT`` at every step
  (so neither clip of ``_update`` acted), and the same check fails with shaping off.
"""

import compiled
import numpy as np
import pytest
from hypothesis import Phase, given, settings
from hypothesis import strategies as st
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig

from stap_drake.hardware import make_controller_plant
from stap_drake.numerics import shaping
from stap_drake.planner import PlannerParams, StapPlanner


def _legacy_bounds(q, qdot, q_lower, q_upper, v_max, a_max, tau, period_s=None):
    """The superseded continuous-time bound: a lag onto ``sqrt(2 a_max d)``."""
    d_hi = np.maximum(q_upper - q, 0.0)
    d_lo = np.maximum(q - q_lower, 0.0)
    v_hi = np.minimum(v_max, np.sqrt(2.0 * a_max * d_hi))
    v_lo = -np.minimum(v_max, np.sqrt(2.0 * a_max * d_lo))
    a_hi = np.clip((v_hi - qdot) / tau, -a_max, a_max)
    a_lo = np.clip((v_lo - qdot) / tau, -a_max, a_max)
    width = np.maximum(a_hi - a_lo, 1e-3 * a_max)
    centre = np.clip(0.5 * (a_hi + a_lo), -a_max + 0.5 * width, a_max - 0.5 * width)
    return centre - 0.5 * width, centre + 0.5 * width


def _replica(p, v, push, lo, hi, v_max, a_max, tau, dT, steps, bounds=compiled.acceleration_bounds):
    """Runs the planner's update ``steps`` times; returns the extreme positions and speed.

    ``push`` is the unshaped planned acceleration ``u / eta_d`` (constant here: the
    largest push is one that never lets up).
    """
    eta_d = 0.05
    w = eta_d * v
    p_max, p_min, v_abs = p.copy(), p.copy(), np.abs(v)
    for _ in range(steps):
        a_lo, a_hi = bounds(p, w / eta_d, lo, hi, v_max, a_max, tau, dT)
        w = w + dT * eta_d * compiled.soft_saturate(push, a_lo, a_hi)  # explicit Euler
        v = w / eta_d  # the update event: qdot_d = w / eta_d
        p = p + v * dT  # q_d[k+1] = q_d[k] + qdot_d dT, before any clip
        p_max, p_min = np.maximum(p_max, p), np.minimum(p_min, p)
        v_abs = np.maximum(v_abs, np.abs(v))
    return p_max, p_min, v_abs, p


N_JOINTS = 12


@st.composite
def _cases(draw):
    """Random limits, rates, lag, period and safe start states, pushed towards a limit."""
    floats = st.floats
    dT = draw(st.sampled_from([1e-4, 1e-3, 2e-3, 5e-3]))
    lo = draw(floats(-3.0, 0.0))
    hi = lo + draw(floats(0.2, 6.0))
    v_max = draw(floats(0.3, 5.0))
    a_max = draw(floats(1.0, 60.0))
    tau = draw(floats(0.0, 0.5))
    B = shaping.BRAKE_FRACTION * a_max
    u = np.array(draw(st.lists(floats(0.0, 1.0), min_size=N_JOINTS, max_size=N_JOINTS)))
    f = np.array(draw(st.lists(floats(-1.0, 1.0), min_size=N_JOINTS, max_size=N_JOINTS)))
    p = lo + u * (hi - lo)
    # A safe start: the speed towards either limit brakes before it (p + v^2/2B <= hi).
    v_safe = np.where(f > 0, np.sqrt(2 * B * (hi - p)), np.sqrt(2 * B * (p - lo)))
    v = f * np.minimum(v_max, v_safe)
    # The largest push: saturating (1e9) or constant, 2 rad/s^2 (the case the
    # continuous-time bound overshoots in the planner) or 10 or 100, towards the upper
    # limit for the first half of the joints, the lower for the rest.
    mag = draw(st.sampled_from([2.0, 10.0, 100.0, 1e9]))
    push = mag * np.where(np.arange(N_JOINTS) < N_JOINTS // 2, 1.0, -1.0)
    # Long enough to reach the limit from anywhere at this speed and sit there a while.
    steps = int(min(4000, np.ceil((hi - lo) / (min(v_max, 1.0) * dT)) + 200))
    return p, v, push, lo, hi, v_max, a_max, tau, dT, steps


# 60 examples in the suite profile, 8 in the mutation run (tests/conftest.py).
@settings(deadline=None)
@given(_cases())
def test_planned_position_never_passes_a_limit_and_the_clip_never_acts(case):
    p, v, push, lo, hi, v_max, a_max, tau, dT, steps = case
    p_max, p_min, v_abs, _ = _replica(p, v, push, lo, hi, v_max, a_max, tau, dT, steps)
    # Exact comparisons: the bound keeps LIMIT_MARGIN (1e-9) from each limit, far more
    # than the rounding of one update, so the unclipped command itself is inside.
    assert np.all(p_max <= hi), p_max - hi
    assert np.all(p_min >= lo), lo - p_min
    assert np.all(v_abs <= v_max), v_abs - v_max


def test_the_replica_reaches_the_limits_so_the_property_is_not_vacuous():
    """The joints pushed in the property test do arrive at their limits and stay there."""
    lo, hi, v_max, a_max, tau, dT = -2.967, 2.967, 0.95 * 3.0, 0.95 * 20.0, 0.05, 1e-3
    p = np.zeros(4)
    v = np.zeros(4)
    push = np.array([2.0, 1e9, -2.0, -1e9])
    p_max, p_min, _, p_end = _replica(p, v, push, lo, hi, v_max, a_max, tau, dT, 6000)
    # After 6 s the constant 2 rad/s^2 push has covered 2.967 rad (needs 1.7 s plus the
    # braking); the arrival is from below, so within 1 mm of the limit is a real approach.
    np.testing.assert_allclose(p_end, [hi, hi, lo, lo], atol=1e-3)
    assert np.all(p_max <= hi) and np.all(p_min >= lo)


@pytest.mark.parametrize("push", [2.0, 1e9])
def test_the_same_check_fails_for_the_old_continuous_time_bound(push):
    """With the continuous-time bound instead of the discrete derivation q_d overshoots."""
    lo, hi, v_max, a_max, tau, dT = -2.967, 2.967, 0.95 * 3.0, 0.95 * 20.0, 0.05, 1e-3
    p_max, _, _, _ = _replica(
        np.zeros(1), np.zeros(1), np.array([push]), lo, hi, v_max, a_max, tau, dT, 4000,
        bounds=_legacy_bounds,
    )  # fmt: skip
    # Measured 0.097 rad (2 rad/s^2) and 0.108 rad (saturating), as was found in
    # the planner; 0.05 rad is half of that, far above any rounding. (The new bound:
    # 1.9e-7 and 1e-9 rad inside the limit.)
    assert p_max[0] - hi > 0.05


# ------------------------------------------------------------------ the real planner
@pytest.fixture(scope="module")
def plant():
    return make_controller_plant()


def _push_planner_into_limits(plant, q0, params, seconds):
    """The StapPlanner alone, its inputs fixed so that the target is out of reach.

    Returns per-step arrays ``q_d[k]``, ``qdot_d[k]`` and ``w[k] / eta_d`` read right
    after each update event.
    """
    planner = StapPlanner(plant, params)
    s = plant.num_positions()
    sim = Simulator(planner)
    ctx = sim.get_mutable_context()
    planner.GetInputPort("measured_state").FixValue(ctx, np.concatenate([q0, np.zeros(s)]))
    # 3 m away: |alpha| ~ 150 in mm units, u / eta_d far beyond a_max on every joint.
    planner.GetInputPort("target_pose").FixValue(ctx, [-3.0, 0.5, -2.0])
    planner.GetInputPort("target_velocity").FixValue(ctx, np.zeros(3))
    planner.GetInputPort("obstacles").FixValue(ctx, np.zeros(0))
    planner.GetInputPort("status_valid").FixValue(ctx, [1.0])
    # As stap_drake.simulate runs it: explicit Euler, one step per planner period.
    ApplySimulatorConfig(
        SimulatorConfig(
            integration_scheme="explicit_euler",
            max_step_size=params.period_s,
            use_error_control=False,
        ),
        sim,
    )
    sim.Initialize()
    dT = params.period_s
    n = int(round(seconds / dT))
    q_d, qdot_d, w_over = (np.empty((n, s)) for _ in range(3))
    pos = planner.GetOutputPort("position_command")
    vel = planner.GetOutputPort("velocity_command")
    for k in range(n):
        # AdvanceTo((k + 1) dT) leaves the events at that time for the next call: the
        # state holds what the update at k dT wrote, the commands and the w (the Euler
        # step of [z, w] happens in that same update) they were computed from.
        sim.AdvanceTo((k + 1) * dT)
        q_d[k] = pos.Eval(ctx)
        qdot_d[k] = vel.Eval(ctx)
        w_over[k] = planner.integrals(ctx)[s:] / params.eta_d
    return q_d, qdot_d, w_over


def _limit_check(plant, q_d, qdot_d, w_over_eta_d, dT):
    """(inside limits, qdot_d consistent with the change of q_d, qdot_d == w / eta_d)."""
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    inside = bool(np.all(q_d <= hi) and np.all(q_d >= lo))
    # One update: q_d[k+1] - q_d[k] = qdot_d[k+1] dT; 1e-12 rad covers the rounding of
    # one addition at |q| <= 3 rad (4e-16) with margin, and is 1e6 times below a clip
    # of even one micro-radian.
    consistent = bool(np.all(np.abs(np.diff(q_d, axis=0) - qdot_d[1:] * dT) <= 1e-12))
    # The velocity clip did not act: the command is the w / eta_d of the same update
    # (rounding of one division, 1e-12 rad/s).
    unclipped = bool(np.all(np.abs(qdot_d - w_over_eta_d) <= 1e-12))
    return inside, consistent, unclipped


# No shrinking: each example simulates 3000 planner steps (about 2 s of CPU).
@settings(max_examples=4, deadline=None, phases=(Phase.explicit, Phase.reuse, Phase.generate))
@given(
    st.lists(st.floats(-0.9, 0.9), min_size=7, max_size=7),
)
def test_real_planner_pushed_into_its_limits_never_clips(plant, fractions):
    """From random starts (fractions of each joint's range), pushed 3 s at saturation."""
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    q0 = 0.5 * (lo + hi) + 0.5 * np.asarray(fractions) * (hi - lo)
    params = PlannerParams(joint_limit_weighting=False)
    q_d, qdot_d, w_over = _push_planner_into_limits(plant, q0, params, 3.0)
    inside, consistent, unclipped = _limit_check(plant, q_d, qdot_d, w_over, params.period_s)
    assert inside and consistent and unclipped
    # Not vacuous: some joint ends within 10 mrad of a limit (the push is towards limits).
    assert np.min(np.minimum(hi - q_d[-1], q_d[-1] - lo)) < 1e-2


def test_real_planner_check_fails_with_limit_shaping_off(plant):
    """The same check catches the clip acting when shaping is off."""
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    params = PlannerParams(joint_limit_weighting=False, limit_shaping=False)
    q_d, qdot_d, w_over = _push_planner_into_limits(plant, 0.5 * (lo + hi), params, 2.0)
    inside, consistent, unclipped = _limit_check(plant, q_d, qdot_d, w_over, params.period_s)
    # The clip keeps q_d inside, but at the cost of qdot_d disagreeing with q_d.
    assert inside
    assert not (consistent and unclipped)
