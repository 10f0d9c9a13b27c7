"""Self-collision dampers: the damper form keeps the arm's non-adjacent links apart.

- the watched pairs are the non-adjacent links (SceneGraph's collision filters drop the
  adjacent ones); the compiled pair distances agree with the numpy ones (1e-9 m: both
  are closed forms; measured 3e-14) and with a dense sampling of the two axes (1e-6 m,
  the sampling's refinement error), and their Jacobians with finite differences;
- the arm folded onto itself: a static target 30 mm from the base, which the end
  effector's capsule cannot reach without entering the first links' (the chain folds
  into a loop to get there). Without the rows the arm goes there (measured -6.2 mm
  self clearance); with them it keeps at least 5 mm (measured 15.0 mm, the safety
  distance) and stops short of the target.
"""

import numpy as np
import pytest

from stap_drake.avoidance.clearance import ClearanceModel
from stap_drake.avoidance.forms import Avoidance
from stap_drake.avoidance.limits.selfcollision import self_pairs
from stap_drake.planner.config import PlannerParams
from stap_drake.scenario import load_scenario
from stap_drake.simulate import run_scenario
from stap_drake.sources.config import ObstacleSpec, Sphere, Static

FAR = [ObstacleSpec(name="far", shape=Sphere(0.01), motion=Static([1.5, 1.5, 0.0]))]


def _sampled_distance(p0, p1, q0, q1) -> float:
    """Distance between the segments, by dense sampling and alternating projections."""
    s = np.linspace(0.0, 1.0, 201)
    a, b = p0 + np.outer(s, p1 - p0), q0 + np.outer(s, q1 - q0)
    i, j = np.unravel_index(np.argmin(np.linalg.norm(a[:, None] - b[None], axis=2)), (201, 201))
    u, v = s[i], s[j]
    for _ in range(200):
        v = np.clip(np.dot(p0 + u * (p1 - p0) - q0, q1 - q0) / np.dot(q1 - q0, q1 - q0), 0, 1)
        u = np.clip(np.dot(q0 + v * (q1 - q0) - p0, p1 - p0) / np.dot(p1 - p0, p1 - p0), 0, 1)
    return float(np.linalg.norm(p0 + u * (p1 - p0) - q0 - v * (q1 - q0)))


@pytest.mark.parametrize("model", ["planar7", "iiwa14"])
def test_self_pairs_are_the_non_adjacent_links_and_their_distances_are_exact(model):
    fast = ClearanceModel(model, FAR, "ee", "compiled")
    ref = ClearanceModel(model, FAR, "ee", "reference")
    p = PlannerParams()
    pairs, ref_pairs = self_pairs(fast, p), self_pairs(ref, p)
    shapes = fast._shapes()
    body = {shape[3]: int(shape[0].index()) for shape in shapes}
    assert pairs and all(abs(body[a] - body[b]) >= 2 for a, b in pairs)  # never adjacent
    if model == "planar7":  # every non-adjacent pair of the 7 links
        assert len(pairs) == 15
    rng = np.random.default_rng(2600)
    index = {shape[3]: k for k, shape in enumerate(shapes)}
    for _ in range(10):
        q = rng.uniform(-2.0, 2.0, 7)
        d, n, J = fast.self_clearance(q, pairs)
        d_ref, n_ref, J_ref = ref.self_clearance(q, ref_pairs)
        np.testing.assert_allclose(d, d_ref, atol=1e-9)
        np.testing.assert_allclose(J, J_ref, atol=1e-9)
        segments = fast.arm_segments(q, np.zeros((1, 7)))
        for k, (a, b) in enumerate(pairs):
            (pa, _, ra), (pb, _, rb) = segments[index[a]], segments[index[b]]
            assert d[k] == pytest.approx(_sampled_distance(*pa, *pb) - ra - rb, abs=1e-6)
        # d' = n^T (J_a - J_b) qdot: a central difference of the distance along qdot.
        qdot, h = rng.normal(size=7), 1e-6
        up = fast.self_clearance(q + h * qdot, pairs)[0]
        down = fast.self_clearance(q - h * qdot, pairs)[0]
        rate = np.einsum("ki,kij,j->k", n, J, qdot)
        # Where the two axes cross (planar links overlapping through each other) the
        # distance sits at -(r_a + r_b) and its normal is arbitrary: not compared.
        radii = np.array([segments[index[a]][2] + segments[index[b]][2] for a, b in pairs])
        apart = d > -radii + 1e-6
        np.testing.assert_allclose(((up - down) / (2 * h))[apart], rate[apart], atol=1e-5)


def _fold(on: bool):
    text = (
        "{duration_s: 6.0, track_attitude: false,"
        " target: {motion: !Static {position: [0.03, 0.0, 0.0]}},"
        " obstacles: [{name: far, shape: !Sphere {radius_m: 0.01},"
        " motion: !Static {position: [1.5, 1.5, 0.0]}}],"
        " planner: {damper_self_collision: " + ("true" if on else "false") + "}}"
    )
    s = load_scenario(scenario_text=text)
    r = run_scenario(s, None, progress=False, log_period_s=0.005)
    model = Avoidance(s.planner, s.model, s.obstacles, s.ee_frame)._model
    pairs = self_pairs(model, s.planner)
    return min(model.self_clearance(q, pairs)[0].min() for q in r["log"]["q"]), r


def test_the_arm_folded_onto_itself_keeps_its_links_apart():
    """The same run with the rows off lets two links overlap (the check can fail); with
    them the smallest self clearance (measured joints, every 5 ms) is >= 5 mm."""
    off, _ = _fold(False)
    on, r = _fold(True)
    print(f"\nself clearance: {on * 1e3:.1f} mm with the rows, {off * 1e3:.1f} mm without")
    assert off < 0.0
    assert on >= 5e-3
    assert np.all(np.isfinite(r["log"]["q_d"]))
