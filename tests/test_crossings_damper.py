"""The damper avoidance form on seeded crossings.

Safety property with its counter-check: a CI-sized campaign through
``stap-drake crossings`` with ``avoidance_form: damper`` (the shipped form, and two
earlier settings of it: without the sweep dampers, and with a fixed 15 mm safety
distance; tests/fixtures.py) has no collision (SceneGraph signed distance >= 0 at
every 5 ms sample), and the same crossings collide with avoidance off.
"""

import dataclasses
import json

import pytest
from fixtures import DAMPERS_WITHOUT_SWEEP, FIXED_MARGIN

from stap_drake.experiments.crossings.families import make_crossings
from stap_drake.experiments.crossings.runs import run_crossings
from stap_drake.hardware import make_controller_plant
from stap_drake.scenario import override_scenario

#: The CI family of tests/test_crossings.py (seed 8, two fast crossings): not a tuning
#: seed of docs/AVOIDANCE.md, not a held-out one.
CI_SEED, CI_N, CI_SPEED = 8, 2, (0.15, 0.20)
#: The shipped damper form (docs/AVOIDANCE.md; tests/test_damper_filter.py,
#: tests/test_sweep_dampers.py, tests/test_contact_safety.py).
DAMPER = "{planner: {avoidance_form: damper}}"


@pytest.fixture(
    scope="module",
    params=[DAMPERS_WITHOUT_SWEEP, FIXED_MARGIN, DAMPER],
    ids=["without_sweep", "fixed_margin", "shipped"],
)
def damper_campaign(request, tmp_path_factory):
    from stap_drake import cli

    out = tmp_path_factory.mktemp("crossings_damper")
    argv = ["crossings", "--n", str(CI_N), "--seed", str(CI_SEED), "--speed", *map(str, CI_SPEED)]
    argv += ["--override", request.param, "--jobs", "2", "--out", str(out), "--oracle", "off"]
    assert cli.main(argv) == 0
    return json.loads((out / "crossings.json").read_text())


def test_damper_campaign_has_no_collision(damper_campaign):
    rows = damper_campaign["rows"]["sta_tanh"]
    assert damper_campaign["failures"] == [] and len(rows) == CI_N
    assert [r["index"] for r in rows if r["collided"]] == [], [r["min_clearance_m"] for r in rows]
    assert all(r["finite"] for r in rows)
    a_max = make_controller_plant().GetAccelerationUpperLimits()[0]
    assert max(r["max_joint_accel_rad_s2"] for r in rows) <= a_max


def test_the_damper_campaign_collides_without_avoidance():
    family = make_crossings(CI_N, CI_SEED, speed_range=CI_SPEED)
    family = [override_scenario(s, DAMPER, where="test") for s in family]
    family = [dataclasses.replace(s, duration_s=s.duration_s - 3.0) for s in family]
    rows = run_crossings(family, avoidance=False, log_period_s=0.005)
    assert sum(r["collided"] for r in rows) == CI_N, [r["min_clearance_m"] for r in rows]
