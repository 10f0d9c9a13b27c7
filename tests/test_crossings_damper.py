"""The damper avoidance form on seeded crossings.

Safety property with its counter-checks: a CI-sized campaign through
``stap-drake crossings`` with ``avoidance_form: damper`` (its defaults, whose safety
distance grows with the obstacle's speed, and three variants kept as overrides: a
fixed 15 mm safety distance, the same without the sweep dampers, and linear dampers
on the reference) has no collision (SceneGraph signed distance >= 0 at every 5 ms
sample), and the same crossings collide with avoidance off; one tuning crossing that
the passing form collides on is cleared by the damper form, the same check failing
with the feature (the QP's dampers) off.
"""

import dataclasses
import json

import pytest
from fixtures import DAMPERS_WITHOUT_SWEEP, FIXED_MARGIN, LINEAR_DAMPERS

from stap_drake.experiments.crossings.families import make_crossings
from stap_drake.experiments.crossings.runs import run_crossings
from stap_drake.hardware import make_controller_plant
from stap_drake.scenario import override_scenario

#: The CI family of tests/test_crossings.py (seed 8, two fast crossings): not a tuning
#: seed of docs/AVOIDANCE.md, not a held-out one.
CI_SEED, CI_N, CI_SPEED = 8, 2, (0.15, 0.20)
#: Variants of the damper form kept as overrides of its defaults (docs/AVOIDANCE.md;
#: tests/test_damper_filter.py, tests/test_sweep_dampers.py, tests/test_contact_safety.py):
#: linear dampers on the reference with a 10 mm safety distance; a fixed 15 mm safety
#: distance without and with the sweep dampers; then the defaults themselves.
DAMPER, NO_SWEEP, FIXED_SAFETY = LINEAR_DAMPERS, DAMPERS_WITHOUT_SWEEP, FIXED_MARGIN
DEFAULTS = "{planner: {avoidance_form: damper}}"


@pytest.fixture(
    scope="module",
    params=[DAMPER, NO_SWEEP, FIXED_SAFETY, DEFAULTS],
    ids=["linear", "no-sweep", "fixed-safety", "defaults"],
)
def damper_campaign(request, tmp_path_factory):
    from stap_drake import cli

    out = tmp_path_factory.mktemp("crossings_damper")
    argv = ["crossings", "--n", str(CI_N), "--seed", str(CI_SEED), "--speed", *map(str, CI_SPEED)]
    argv += ["--override", request.param, "--jobs", "2", "--out", str(out)]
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


#: Tuning crossing 702 #16 (one obstacle, 0.163 m/s): the passing form collides
#: (-21.6 mm in its campaign).
HARD_SEED, HARD_INDEX = 702, 16


def _hard(override):
    s = make_crossings(HARD_INDEX + 1, HARD_SEED, speed_range=(0.03, 0.2))[HARD_INDEX]
    s = override_scenario(s, override, where="test")
    s = dataclasses.replace(s, duration_s=s.duration_s - 3.0)  # no recovery phase needed
    return run_crossings([s], log_period_s=0.005)[0]


def test_damper_clears_a_crossing_the_passing_form_collides_on():
    # Measured when these variants were kept: damper 34.0 mm; passing -21.6 mm.
    damper = _hard(DAMPER)
    assert not damper["collided"] and damper["min_clearance_m"] >= 2e-3, damper["min_clearance_m"]
    passing = _hard("{planner: {avoidance_form: passing}}")
    assert passing["collided"], passing["min_clearance_m"]
