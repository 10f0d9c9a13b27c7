"""Three cases of the head-on campaign (``python -m stap_drake.experiments.headon``,
docs/AVOIDANCE.md): a sphere driven at the middle of a planar link and left where it
was. Middle links at the fastest speed and the slowest: the arm keeps beyond the
safety distance (the obstacle's share of it; 1 mm of tolerance as in
tests/test_damper_property.py: the rows act a period late) without a protective stop.
"""

import pytest

from stap_drake.experiments.headon import counts, run_case


@pytest.mark.parametrize("link, side, speed", [(3, 1, 0.5), (5, -1, 0.1), (4, -1, 0.5)])
def test_a_link_gets_out_of_a_head_on_obstacles_way(link, side, speed):
    r = run_case(link, side, speed)
    print(f"\n{r}")
    assert r["min_clearance_m"] > 0.0
    assert r["min_clearance_less_d_s_m"] > -1e-3
    assert r["protective_stop_time_s"] is None
    assert counts([r])["below_0"] == 0


def test_the_arms_response_time_keeps_the_servo_lag_outside_the_safety_distance():
    """The end effector's link against an obstacle at 0.233 m/s: the plan brakes at
    ``d_s``, and the simulated servos (PD, ``kd / kp`` = 20 ms) reach that plan late. With
    ``damper_response_time_s: 0`` the link closes 0.9 mm inside ``d_s`` while the obstacle
    still approaches (measured -0.91 mm); with the default (40 ms times the obstacle's
    approach speed on top of ``d_s``) it stays outside (measured +5.7 mm). Tolerance
    0.1 mm, the campaign's count (:func:`counts`: the query's round-off and the 1 ms
    sampling); the failing side asks for 0.5 mm so that the test fails only if the lag
    is really gone."""
    off = run_case(7, -1, 0.233, "{damper_response_time_s: 0.0}")
    on = run_case(7, -1, 0.233)
    print(f"\noff: {off}\non: {on}")
    assert off["min_clearance_less_d_s_approaching_m"] < -5e-4
    assert on["min_clearance_less_d_s_approaching_m"] > -1e-4
    assert on["min_clearance_m"] > 0.0 and on["protective_stop_time_s"] is None
