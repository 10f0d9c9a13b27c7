"""An arm's boxes in the compiled clearance query: each bounded by the cylinder round its
longest edge (:func:`stap_drake.avoidance.world.capsule_of`).

The arm is tests/test_own_arm.py's generated 7-joint URDF, whose links alternate boxes
and cylinders, as a user brings it. Before the bound a single box kept the whole model
off the compiled query: its damper period ran in Python, 3.7 ms median (8.7 ms p99)
against the 1 ms period, measured in ``stap-drake crossings`` (docs/AVOIDANCE.md).
"""

import numpy as np
import pytest
from pydrake.geometry import Box
from test_own_arm import own_arm_urdf

from stap_drake.avoidance.clearance import ClearanceModel
from stap_drake.avoidance.forms import make_avoidance
from stap_drake.experiments.crossings.families import make_crossings

SEED = 3100


@pytest.fixture(scope="module")
def scenario(tmp_path_factory):
    path = tmp_path_factory.mktemp("own_arm") / "my_arm.urdf"
    path.write_text(own_arm_urdf())
    return make_crossings(1, SEED, model=str(path), ee_frame="tool")[0]


def _box_slack(model) -> float:
    """The largest ``half diagonal - half edge`` of the arm's boxes' cross-sections (m):
    how far short of a box its bounding cylinder may put a side face."""
    worst = 0.0
    for gid in model._arm_ids:
        shape = model._inspector.GetShape(gid)
        if isinstance(shape, Box):
            size = np.sort([shape.width(), shape.depth(), shape.height()])[:2]
            worst = max(worst, 0.5 * float(np.hypot(*size)) - 0.5 * float(size[0]))
    return worst


def test_the_bound_is_below_the_exact_distance_and_close_to_it(scenario):
    """On 300 seeded configurations and obstacle positions the compiled query's distance
    (boxes bounded) is never above SceneGraph's exact one (1e-9 m: round-off of two
    closed forms of the same distance where the closest shape is not a box), and short
    of it by at most the boxes' section slack (the bound's construction; measured: 26.5
    mm at most against a slack of 26.7 mm)."""
    bound = ClearanceModel(scenario.model, scenario.obstacles, scenario.ee_frame)
    exact = ClearanceModel(scenario.model, scenario.obstacles, scenario.ee_frame, bound_boxes=False)
    assert bound._compiled is not None and exact._compiled is None
    slack = _box_slack(exact)
    assert slack > 0.01  # the model has boxes, so the check could fail
    lo = exact.plant.GetPositionLowerLimits()[exact._arm_q]
    hi = exact.plant.GetPositionUpperLimits()[exact._arm_q]
    rng = np.random.default_rng(SEED)
    rows = np.zeros((len(scenario.obstacles), 7))
    rows[:, 6] = [o.shape.radius_m for o in scenario.obstacles]
    gaps = []
    for _ in range(300):
        q = rng.uniform(lo, hi)
        rows[:, :3] = rng.uniform(-0.8, 0.8, (len(rows), 3)) + [0.0, 0.0, 0.5]
        gaps.append(exact.min_distance(q, rows) - bound.min_distance(q, rows))
    assert min(gaps) >= -1e-9, min(gaps)
    assert max(gaps) <= slack + 1e-9, (max(gaps), slack)
    assert max(gaps) > 0.1 * slack  # the bound is met on a box somewhere, not vacuous


def test_a_users_arm_of_boxes_gets_the_compiled_damper_kernel(scenario):
    """The planner's avoidance on that arm runs the compiled kernel (contact,
    self-collision and sweep rows in one call), and its self-collision pairs include
    the boxes' (the Python path skipped boxes there)."""
    avoidance = make_avoidance(
        scenario.planner, scenario.model, scenario.obstacles, scenario.ee_frame
    )
    assert avoidance._kernel is not None
    model = avoidance._model
    boxes = {gid for gid in model._arm_ids if isinstance(model._inspector.GetShape(gid), Box)}
    assert boxes
    watched = {g for pair in avoidance._self_pairs for g in pair}
    assert watched & boxes, "no self-collision pair on a box"
