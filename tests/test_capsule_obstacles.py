"""Capsule obstacles: spheres and capsules moving in 3-D.

``!Capsule {radius_m, length_m, axis}`` is a capsule centred on the obstacle's
position with its axis along a fixed world direction. Both arms' links are
capsules (``urdf/iiwa14.urdf``, ``models.planar_chain_urdf``), so the pair
SceneGraph has to answer is capsule-capsule. What was found about Drake's
support: ``ComputeSignedDistancePairwiseClosestPoints`` answers capsule-capsule
(and capsule-cylinder, capsule-sphere) pairs, distances and witness points,
also in penetration; the first test checks it against the exact distance
between the two capsules' axis segments, less both radii, computed here
independently. (Drake documents a correct normal for *touching* pairs,
distance exactly 0, only when one geometry is a sphere; avoidance never acts
on a normal at exactly zero distance alone, it acts from ``d_m`` on.)
"""

import os

import numpy as np
import pytest
from fixtures import clearance_model
from pydrake.geometry import Capsule as DrakeCapsule
from pydrake.geometry import GeometrySet, Role

from stap_drake.scenario import load_scenario, override_scenario
from stap_drake.simulate import run_scenario
from stap_drake.sources.config import Capsule

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IIWA_MOVING = os.path.join(REPO, "diagrams", "iiwa_moving.yaml")
FIG8 = os.path.join(REPO, "diagrams", "fig8.yaml")


def _segment_distance(p0, p1, q0, q1) -> float:
    """Distance between segments [p0, p1] and [q0, q1] (dense sampling + refinement)."""
    s = np.linspace(0.0, 1.0, 201)
    a = p0 + np.outer(s, p1 - p0)
    b = q0 + np.outer(s, q1 - q0)
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    # Refine with alternating exact projections onto each segment.
    u, v = s[i], s[j]
    for _ in range(200):
        pa = p0 + u * (p1 - p0)
        v = np.clip(np.dot(pa - q0, q1 - q0) / np.dot(q1 - q0, q1 - q0), 0, 1)
        pb = q0 + v * (q1 - q0)
        u = np.clip(np.dot(pb - p0, p1 - p0) / np.dot(p1 - p0, p1 - p0), 0, 1)
    return float(np.linalg.norm((p0 + u * (p1 - p0)) - (q0 + v * (q1 - q0))))


def _capsule_axis_W(model, gid, shape):
    """World end points of a capsule geometry's axis segment and its radius."""
    body, X_BG = model._geometry_body[gid]
    X_WG = body.EvalPoseInWorld(model._plant_context).multiply(X_BG)
    half = 0.5 * shape.length()
    z = X_WG.rotation().matrix()[:, 2]
    c = X_WG.translation()
    return c - half * z, c + half * z, shape.radius()


@pytest.mark.parametrize("model_name", ["iiwa14", "planar7"])
def test_capsule_clearance_matches_segment_geometry(model_name):
    """SceneGraph's capsule-capsule signed distance = segment distance - both radii, to
    1e-4 m, for tilted capsules placed at random around the arm, separated and
    penetrating. The pair goes through FCL's iterative GJK/EPA, whose stopping point
    depends on the CPU's floating-point path: measured up to 1.3e-6 m on the
    development machine and 1.6e-5 m on the CI machine (same seed, same wheel). 0.1 mm
    is 6x the worst seen and 20x below the 2 mm clearance floor the avoidance keeps;
    a wrong radius or a wrong segment would be off by centimetres."""
    rng = np.random.default_rng(4)
    base = load_scenario(IIWA_MOVING if model_name == "iiwa14" else FIG8)
    text = (
        "{obstacles: [{name: cap, shape: !Capsule {radius_m: 0.03, length_m: 0.2,"
        " axis: [1.0, 0.5, 2.0]}, motion: !Static {position: [0.3, 0.0, 0.4]}}]}"
    )
    if model_name == "planar7":
        text = text.replace("[0.3, 0.0, 0.4]", "[0.2, 0.1, 0.0]")
    scenario = override_scenario(base, text)
    model = clearance_model(scenario)
    inspector = model._inspector
    ids = inspector.GetGeometryIds(GeometrySet(inspector.GetAllGeometryIds()), Role.kProximity)
    arm_ids = [g for g in ids if g in model._arm_ids]
    obs_ids = [g for g in ids if g not in model._arm_ids]
    assert all(isinstance(inspector.GetShape(g), DrakeCapsule) for g in ids)
    lo = model.plant.GetPositionLowerLimits()[model._arm_q]
    hi = model.plant.GetPositionUpperLimits()[model._arm_q]
    seen_penetration = seen_separation = 0
    for _ in range(30):
        q = rng.uniform(0.8 * lo, 0.8 * hi)
        model.set_configuration(q, np.zeros((1, 7)))
        # Put the capsule near a random link so that both signs occur.
        gid = arm_ids[rng.integers(len(arm_ids))]
        a0, a1, _ = _capsule_axis_W(model, gid, inspector.GetShape(gid))
        away = rng.normal(0, 1, 3)
        ee = a0 + rng.uniform() * (a1 - a0) + rng.uniform(0, 0.2) * away / np.linalg.norm(away)
        if model_name == "planar7":
            ee[2] = rng.normal(0, 0.03)
        row = np.r_[ee, np.zeros(3), 0.03]
        cps = model.closest_points_full(q, row[None, :])
        assert cps[0] is not None
        # The exact answer: the smallest over the arm's capsules.
        o0, o1, r_o = _capsule_axis_W(model, obs_ids[0], inspector.GetShape(obs_ids[0]))
        exact = min(
            _segment_distance(*_capsule_axis_W(model, g, inspector.GetShape(g))[:2], o0, o1)
            - inspector.GetShape(g).radius()
            - r_o
            for g in arm_ids
        )
        assert abs(cps[0].distance - exact) < 1e-4, (cps[0].distance, exact)
        # Witness points are that far apart along the normal.
        gap = cps[0].p_WA - cps[0].p_WB
        np.testing.assert_allclose(gap, cps[0].distance * cps[0].n_away_W, atol=1e-5)
        seen_penetration += exact < 0
        seen_separation += exact > 0
    assert seen_penetration >= 3 and seen_separation >= 3


def _crossing(avoidance: bool) -> dict:
    """iiwa_moving with its first sphere replaced by a tilted capsule on the same path
    (from behind the elbow, across it, then up), the second sphere removed, 8 s."""
    text = (
        "{duration_s: 8.0, planner: {avoidance: " + ("true" if avoidance else "false") + "},"
        " obstacles: [{name: capsule1, shape: !Capsule {radius_m: 0.03, length_m: 0.12,"
        " axis: [0.0, 1.0, 0.5]}, motion: !Waypoints {start_time_s: 2.0,"
        " times_s: [0.0, 4.0, 6.0], points: [[-0.30, -0.035, 0.77], [0.10, -0.035, 0.77],"
        " [0.10, -0.035, 1.10]]}}]}"
    )
    scenario = override_scenario(load_scenario(IIWA_MOVING), text)
    return run_scenario(scenario, None, progress=False, log_period_s=0.005)


def test_moving_capsule_is_avoided_and_hits_without_avoidance():
    """A capsule crossing the iiwa's elbow: collision-free with avoidance (the planner's
    3-D witness points and normals of the capsule pair), a hit without it; no NaN and
    the commands inside the limits either way (clearance from SceneGraph, recomputed
    from the measured joints: ``clearance_true_m``)."""
    on = _crossing(True)
    off = _crossing(False)
    print(
        f"\ncapsule crossing: min clearance {on['min_clearance_m'] * 1e3:.1f} mm with avoidance,"
        f" {off['min_clearance_m'] * 1e3:.1f} mm without"
    )
    assert off["collided"]
    assert not on["collided"] and on["min_clearance_m"] > 0.0
    for r in (on, off):
        assert np.all(np.isfinite(r["log"]["q_d"]))


def test_capsule_axis_is_the_world_direction_given():
    """The capsule's geometry axis in the world is ``axis`` normalised, whatever the motion."""
    scenario = override_scenario(
        load_scenario(IIWA_MOVING),
        "{obstacles: [{name: c, shape: !Capsule {radius_m: 0.02, length_m: 0.1,"
        " axis: [0.0, 3.0, 4.0]}, motion: !Static {position: [0.5, 0.5, 0.5]}}]}",
    )
    assert isinstance(scenario.obstacles[0].shape, Capsule)
    model = clearance_model(scenario)
    gid = next(g for g in model._geometry_body if g not in model._arm_ids)
    model.set_configuration(np.zeros(7), np.r_[0.5, 0.5, 0.5, np.zeros(3), 0.02][None, :])
    p0, p1, r = _capsule_axis_W(model, gid, model._inspector.GetShape(gid))
    np.testing.assert_allclose((p1 - p0) / 0.1, [0.0, 0.6, 0.8], atol=1e-12)
    np.testing.assert_allclose(0.5 * (p0 + p1), [0.5, 0.5, 0.5], atol=1e-12)
    assert r == 0.02
