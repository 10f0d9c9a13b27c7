"""The damper rows' braking barrier tied to the arm's capacity (avoidance.limits.braking).

- the allowance is the exact discrete braking speed: ``c dT + c^2 / (2 a) = x`` to
  1e-12 m (a root of a quadratic in double precision), never above ``x / tau``;
- the capacity is the largest separating acceleration of the joint box mapped through
  the row (checked against every corner of the box), less the bias and the obstacle's;
- the bias is the distance's second derivative along ``qdot`` (``n^T Jdot qdot`` and the
  normal's turn): against SceneGraph's distance, differenced independently;
- on the planar arm the rows get less allowance where the arm can brake less along the
  normal (a link near the base), and the safety distance grows with the arm's approach.
"""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stap_drake.avoidance.clearance import ClearanceModel
from stap_drake.avoidance.forms import Avoidance
from stap_drake.avoidance.limits import braking
from stap_drake.avoidance.limits.contact import damper_allowance
from stap_drake.avoidance.limits.space import pair_points
from stap_drake.planner.config import PlannerParams
from stap_drake.sources.config import ObstacleSpec, Sphere, Static

R_OBS = 0.01
OBS = [ObstacleSpec(name="o", shape=Sphere(R_OBS), motion=Static([0.3, 0.1, 0.0]))]


def test_the_allowance_is_the_exact_one_step_braking_speed():
    p = PlannerParams(damper_brake="capacity")
    tau = 0.05
    for a in (0.05, 0.8, 5.0):
        for x in (1e-4, 1e-3, 0.01, 0.1):
            c = braking.braking_allowance(x, a, p, tau)
            exact = np.sqrt((a * p.period_s) ** 2 + 2 * a * x) - a * p.period_s
            assert c == pytest.approx(min(exact, x / tau), abs=1e-15)
            if exact < x / tau:  # the braking curve binds: the stop lands on d_s
                assert c * p.period_s + c * c / (2 * a) == pytest.approx(x, abs=1e-12)
    assert braking.braking_allowance(-0.002, 3.0, p, tau) == pytest.approx(-0.04)
    # A pair that cannot brake plans with the smallest capacity, not a negative one.
    assert braking.braking_allowance(0.01, -2.0, p, tau) == braking.braking_allowance(
        0.01, braking.DAMPER_MIN_BRAKE_M_S2, p, tau
    )


def test_the_capacity_is_the_box_mapped_through_the_row():
    p = PlannerParams(damper_brake="capacity")
    rng = np.random.default_rng(31)
    for _ in range(20):
        g = rng.normal(size=7) * 0.1
        lo = -rng.uniform(1.0, 20.0, 7)
        hi = rng.uniform(1.0, 20.0, 7)
        best = max(g @ np.where(corner, hi, lo) for corner in itertools.product([0, 1], repeat=7))
        bias = rng.normal()
        want = p.damper_capacity_share * best - abs(bias) - 0.3
        assert braking.capacity(g, (lo, hi), bias, p, 0.3) == pytest.approx(want, rel=1e-12)


def test_the_bias_is_the_distances_second_derivative():
    """Static sphere beside link 4 of the moving planar arm: the rows' bias (compiled
    pairs, central difference at h = 1 ms) equals the second derivative of SceneGraph's
    signed distance along ``qdot`` (at h = 0.1 ms): 1e-4 m/s^2, the O(h^2) truncation of
    the two steps at joint speeds of 1 rad/s (the round-off, 1e-15 m / h^2, is 1e-7)."""
    p = PlannerParams(damper_brake="capacity")
    av = Avoidance(p, "planar7", OBS)
    model = av._model
    ref = ClearanceModel("planar7", OBS, "ee", "reference")
    q = np.radians([-20.0, 15, 10, 30, 15, 20, 25])
    qdot = np.array([0.8, -0.5, 0.6, 1.0, -0.7, 0.4, 0.9])
    ends = model.arm_segments(q, np.zeros((1, 7)))[3][0]  # link 4's axis
    axis = ends[1] - ends[0]
    normal = np.array([-axis[1], axis[0], 0.0]) / np.linalg.norm(axis)
    centre = 0.5 * (ends[0] + ends[1]) + (0.012 + R_OBS + 0.02) * normal
    rows = np.array([[*centre, 0.0, 0.0, 0.0, R_OBS]])
    points, _ = pair_points(model, av._space, p, q, rows, 0.3, qdot)
    pt = min(points, key=lambda e: e.cp.distance)
    h = 1e-4
    d = [ref.closest_points_full(q + k * h * qdot, rows)[0].distance for k in (-1, 0, 1)]
    want = (d[0] - 2 * d[1] + d[2]) / h**2
    assert pt.bias == pytest.approx(want, abs=1e-4)
    assert abs(pt.bias) > 1e-3  # a real bias, not zero on both sides


def test_rows_near_the_base_get_less_allowance_and_the_margin_grows_with_the_approach():
    p = PlannerParams(damper_brake="capacity")
    av = Avoidance(p, "planar7", OBS)
    # Constant and capacity rows at rest and with the arm closing in.
    q = np.radians([0.0, 0, 0, 0, 0, 0, 0])
    near_base = np.array([[0.06, 0.012 + R_OBS + 0.03, 0.0, 0.0, 0.0, 0.0, R_OBS]])
    near_tip = np.array([[0.55, 0.012 + R_OBS + 0.03, 0.0, 0.0, 0.0, 0.0, R_OBS]])
    h_base = av.rows(q, near_base, np.zeros(7)).xdot_obs[0]
    h_tip = av.rows(q, near_tip, np.zeros(7)).xdot_obs
    # The allowance is -h: the link at the tip may approach faster than the first link.
    assert -h_tip.min() > -h_base
    # The arm swinging up at 0.5 rad/s (towards the obstacles above it): d_s grows.
    d_rest = braking.safety_distance(0.0, 0.0, p)
    d_moving = braking.safety_distance(0.0, 0.5 * 0.55, p)
    assert d_rest == pytest.approx(p.damper_safety_min_m) and d_moving > d_rest
    assert braking.safety_distance(0.0, -1.0, p) == d_rest  # moving away: no growth


@given(
    a_bar=st.floats(0.05, 20.0),
    x=st.floats(1e-5, 0.2),
    share=st.floats(0.0, 1.0),
)
@settings(max_examples=300, deadline=None)
def test_a_pair_that_meets_its_allowance_stops_before_the_safety_distance(a_bar, x, share):
    """The barrier's one-step guarantee along the normal, in discrete time: a pair
    closing at ``c <= allowance(x)`` (any share of it) that keeps ``c`` for the period's
    delay and then brakes at ``a_bar`` every period covers at most ``x``: the distance
    never falls below ``d_s`` (1e-12 m for the rounding of the sums)."""
    p = PlannerParams(damper_brake="capacity")
    dT = p.period_s
    c = share * braking.braking_allowance(x, a_bar, p, 1e-9)  # tau small: the curve alone
    travelled = c * dT  # the delay: one period at c
    while c > 0.0:
        c = max(c - a_bar * dT, 0.0)
        travelled += c * dT
    assert travelled <= x + 1e-12


def test_the_constant_profile_overshoots_where_the_arm_brakes_less_than_it_assumes():
    """The counter-check: the constant profile (1 m/s^2 whatever the arm) lets a pair
    that can brake at only 0.3 m/s^2 close 50 mm from d_s at 0.32 m/s, which then takes
    0.17 m to stop; the capacity barrier allows 0.17 m/s, which stops in the 50 mm."""
    constant = PlannerParams(damper_brake="constant")
    p = PlannerParams(damper_brake="capacity")
    x, a_bar, dT = 0.05, 0.3, p.period_s
    c_const = damper_allowance(x + constant.damper_safety_m, constant)
    c_cap = braking.braking_allowance(x, a_bar, p, 0.05)
    assert c_const * dT + c_const**2 / (2 * a_bar) > 3 * x
    assert c_cap * dT + c_cap**2 / (2 * a_bar) == pytest.approx(x, abs=1e-12)


def test_the_stop_allowance_is_the_capacity_allowance_while_no_joint_reaches_its_limit():
    """Far from the speed limits the stop's capacity is the capacity now: the two
    allowances agree to 1e-9 of the allowance (both closed forms; rounding only)."""
    p = PlannerParams(damper_brake="capacity")
    rng = np.random.default_rng(32)
    for _ in range(50):
        g = rng.normal(size=7) * 0.1
        lo, hi = -rng.uniform(1.0, 20.0, 7), rng.uniform(1.0, 20.0, 7)
        qdot, bias, x = rng.normal(size=7) * 0.3, rng.normal() * 0.2, rng.uniform(1e-4, 0.15)
        band = (lo, hi, np.full(7, 1e6))
        a_now = braking.capacity(g, (lo, hi), bias, p, 0.3)
        want = braking.braking_allowance(x, a_now, p, 0.05)
        got = braking.stop_allowance(x, g, band, qdot, bias, p, 0.3, 0.05)
        assert got == pytest.approx(want, rel=1e-9, abs=1e-12)


def _reference_stop_allowance(x, g, lo, hi, qdot, v_max, bias, share, a_o, dT, tau):
    """The module docstring's allowance by brute force: ``T(c)`` the first root of
    ``f(t) = c`` by bisection over ``t`` (f evaluated from its definition), and the
    largest ``c`` with ``c dT + c min(T(c), c / a_min) / 2 <= x`` by bisection over ``c``
    (60 steps each: 1e-15 of the bracket)."""
    e = np.maximum(g * hi, g * lo)
    room = np.where(g > 0.0, v_max - qdot, v_max + qdot)
    cap = np.abs(g) * np.maximum(room, 0.0)
    a_now = share * e.sum() - abs(bias) - a_o
    c_now = braking.allowance_core(x, a_now, dT, tau)
    a_min = braking.DAMPER_MIN_BRAKE_M_S2
    if a_now <= a_min:
        return c_now
    sep = e > 0.0
    loss = abs(bias) + a_o - share * e[~sep].sum()

    def f(t):
        return share * np.minimum(e[sep] * t, cap[sep]).sum() - loss * t

    t_breaks = np.concatenate([[0.0], cap[sep] / e[sep]])
    t_peak = t_breaks[np.argmax([f(t) for t in t_breaks])]
    rising = loss == 0.0 and np.all(np.isinf(t_breaks[1:]))
    c_top = np.inf if rising else f(t_peak) - (a_now + 2.0 * loss) * dT

    def approach(c):
        if c > c_top:
            t = c / a_min
        else:
            t_lo, t_hi = 0.0, t_peak if np.isfinite(t_peak) and not rising else c / a_min
            while f(t_hi) < c:  # only where f rises for ever
                t_hi *= 2.0
            for _ in range(60):
                mid = 0.5 * (t_lo + t_hi)
                t_lo, t_hi = (mid, t_hi) if f(mid) < c else (t_lo, mid)
            t = min(t_hi, c / a_min)
        return c * dT + 0.5 * c * t

    c_lo, c_hi = 0.0, c_now
    if approach(c_hi) <= x:
        return c_hi
    for _ in range(60):
        mid = 0.5 * (c_lo + c_hi)
        c_lo, c_hi = (mid, c_hi) if approach(mid) <= x else (c_lo, mid)
    return c_lo


def test_the_stop_allowance_is_the_brute_force_one():
    """The closed form (one walk over f's pieces, a quadratic root) against the
    docstring's definition solved by brute force on 400 random rows near the speed
    limits (joints that can only close, zero levers, every scale of x): 1e-9 of the
    allowance, the reference's bisections and the pieces' rounding well inside it."""
    p = PlannerParams(damper_brake="capacity")
    rng = np.random.default_rng(33)
    slow = 0
    for _ in range(400):
        g = rng.normal(size=7) * rng.choice([0.05, 0.15, 0.4])
        g[rng.integers(7)] = 0.0
        lo, hi = -rng.uniform(0.5, 20.0, 7), rng.uniform(0.5, 20.0, 7)
        if rng.random() < 0.3:
            hi[rng.integers(7)] = -1.0  # this joint's band can only go one way
        v_max = rng.uniform(0.5, 3.0, 7)
        qdot = rng.uniform(-1.0, 1.0, 7) * v_max * rng.choice([0.5, 1.0])
        bias, a_o = rng.normal() * rng.choice([0.1, 1.0]), rng.choice([0.0, 0.3])
        x, tau = 10 ** rng.uniform(-5, -0.5), rng.choice([1e-9, 0.05])
        args = (x, g, lo, hi, qdot, v_max, bias, p.damper_capacity_share, a_o, p.period_s, tau)
        want = _reference_stop_allowance(*args)
        got = braking.stop_allowance(x, g, (lo, hi, v_max), qdot, bias, p, a_o, tau)
        assert got == pytest.approx(want, rel=1e-9, abs=1e-13)
        a_now = braking.capacity(g, (lo, hi), bias, p, a_o)
        slow += want < braking.braking_allowance(x, a_now, p, tau) * (1.0 - 1e-6)
    assert slow >= 40  # the speed limits bind on enough of the draws to test the walk


def _delayed_stop_travel(c, g, a_sep, qdot, v_max, loss, share, dT, t_max=20.0):
    """The approach of a pair closing at ``c`` that keeps ``c`` for one period and
    then has every joint accelerate at ``share`` of its separating acceleration
    ``a_sep`` (rad/s^2, signed) up to ``share`` of its speed headroom, in joint space,
    period by period; None if it does not stop within ``t_max``."""
    v0 = qdot.copy()
    v = qdot.copy()
    room = np.where(np.sign(a_sep) > 0, v_max - qdot, v_max + qdot)
    travelled, t, closing = c * dT, 0.0, c
    while closing > 0.0:
        t += dT
        if t > t_max:
            return None
        v = v + share * a_sep * dT
        v = np.clip(v, v0 - share * room, v0 + share * room)
        closing = c - g @ (v - v0) + loss * t
        travelled += max(closing, 0.0) * dT
    return travelled


@given(
    seed=st.integers(0, 2**31 - 1),
    x=st.floats(1e-4, 0.15),
    fraction=st.floats(0.0, 1.0),
    headroom=st.floats(0.0, 1.0),
)
@settings(max_examples=200, deadline=None)
def test_the_stop_allowance_stops_the_pair_within_the_speed_limits(seed, x, fraction, headroom):
    """The barrier's guarantee with the joints' speed limits, simulated in joint space:
    a pair closing at any fraction of the stop allowance, the joints accelerating at
    the band's edge until their speed limits (``headroom``: how far below them they
    start), covers at most ``x`` (1e-12 m for the sums' rounding). Where the arm cannot
    stop even at the floor capacity (``DAMPER_MIN_BRAKE_M_S2``), the allowance is the
    floor's and no stop is promised: that case is not checked."""
    p = PlannerParams(damper_brake="capacity")
    rng = np.random.default_rng(seed)
    g = rng.normal(size=7) * 0.15
    lo, hi = -rng.uniform(1.0, 20.0, 7), rng.uniform(1.0, 20.0, 7)
    v_max = rng.uniform(1.0, 3.0, 7)
    a_sep = np.where(g > 0, hi, lo)
    # Each joint moving in its separating direction, ``headroom`` of its limit left.
    qdot = np.sign(g) * v_max * (1.0 - headroom * rng.uniform(0.0, 1.0, 7))
    bias, a_o = rng.normal() * 0.1, 0.3
    band = (lo, hi, v_max)
    c_allow = braking.stop_allowance(x, g, band, qdot, bias, p, a_o, 1e-9)
    floor = braking.braking_allowance(x, braking.DAMPER_MIN_BRAKE_M_S2, p, 1e-9)
    if c_allow <= floor * (1.0 + 1e-9):
        return  # the floor's allowance: no stop is promised
    c = fraction * c_allow
    travelled = _delayed_stop_travel(c, g, a_sep, qdot, v_max, abs(bias) + a_o,
                                     p.damper_capacity_share, p.period_s)  # fmt: skip
    assert travelled is not None and travelled <= x + 1e-12


def test_the_capacity_now_overshoots_where_a_joint_reaches_its_speed_limit():
    """The counter-check: the capacity now (one joint at 10 rad/s^2 along a 0.3 m lever,
    at rest, its speed limit 2 rad/s) promises a stop that the speed limit cuts short:
    with the share 0.5 the joint adds at most 0.3 m/s of separating speed, so a pair
    closing at the capacity allowance 50 mm from d_s (0.386 m/s) never stops; the stop
    allowance's pair does, within the 50 mm."""
    p = PlannerParams(damper_brake="capacity")
    x, dT, share = 0.05, p.period_s, p.damper_capacity_share
    g = np.array([0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    lo, hi, v_max = np.full(7, -10.0), np.full(7, 10.0), np.full(7, 2.0)
    qdot = np.zeros(7)
    a_sep = np.where(g > 0, hi, lo)
    c_now = braking.braking_allowance(x, braking.capacity(g, (lo, hi), 0.0, p, 0.0), p, 1e-9)
    assert c_now > share * 0.3 * 2.0
    assert _delayed_stop_travel(c_now, g, a_sep, qdot, v_max, 0.0, share, dT) is None
    c_stop = braking.stop_allowance(x, g, (lo, hi, v_max), qdot, 0.0, p, 0.0, 1e-9)
    assert c_stop < share * 0.3 * 2.0
    travelled = _delayed_stop_travel(c_stop, g, a_sep, qdot, v_max, 0.0, share, dT)
    assert travelled is not None and travelled <= x + 1e-12
