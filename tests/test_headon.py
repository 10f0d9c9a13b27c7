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
