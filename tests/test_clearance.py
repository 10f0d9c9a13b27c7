"""ClearanceModel's culled query gives exactly the full SceneGraph query's result.

``closest_points`` skips obstacles that the arm's bounding sphere rules out
(and SceneGraph entirely when none is in reach); ``closest_points_full``
always runs SceneGraph's pairwise query over every arm-obstacle pair. On
random configurations of the planar arm with spheres and cylinders
anywhere (in contact, penetrating, near, out of reach) and several query
distances, the two agree: a skipped obstacle must have had no pair in
reach. Tolerance: exact, except for a penetrating cylinder-capsule pair,
which goes through SceneGraph's iterative solver (GJK/EPA): it is warm
started from the previous query, so even two identical full queries in a
row differ there (measured: 7e-18 m in distance, 1.5e-7 m in the witness
points); 1e-15 m and 1e-6 m for those. The witness points are also checked
against Drake's own transforms (RigidTransform) to 1e-12 m.
"""

import dataclasses

import numpy as np
import pytest
from fixtures import avoidance, clearance_model

from stap_drake.avoidance.forms import obstacle_rows
from stap_drake.scenario import Scenario
from stap_drake.sources.config import Cylinder, ObstacleSpec, Sphere, Static

SHAPES = [Sphere(0.01), Sphere(0.05), Cylinder(0.02, 0.1), Cylinder(0.005, 0.3)]


def _model(num_obstacles, rng):
    s = Scenario()
    s.obstacles = [
        ObstacleSpec(f"o{i}", SHAPES[rng.integers(len(SHAPES))], Static([0.0, 0.0, 0.0]))
        for i in range(num_obstacles)
    ]
    return clearance_model(s), s


def _rows(model, scenario, q, rng):
    """Obstacle rows: some on the arm (contact or penetration), some near, some far away."""
    plant, ctx = model.plant, model.plant.CreateDefaultContext()
    plant.SetPositions(ctx, model.arm, q)
    bodies = [b for b in (plant.get_body(i) for i in plant.GetBodyIndices(model.arm))]
    rows = []
    for o in scenario.obstacles:
        kind = rng.integers(3)
        if kind == 0:  # at a point of a link: touching or inside it
            X_WB = rng.choice(bodies).EvalPoseInWorld(ctx)
            p = X_WB.multiply([rng.uniform(0, 0.07), rng.normal(0, 0.02), 0.0])
        elif kind == 1:  # in the workspace
            p = rng.uniform([-0.5, -0.5, -0.05], [0.5, 0.5, 0.05])
        else:  # far away
            p = rng.uniform(-3, 3, 3) + np.array([3.0, 0, 0])
        rows.append(np.r_[p, rng.normal(0, 0.1, 3), o.shape.radius_m])
    return obstacle_rows(np.concatenate(rows))


def _same(a, b, where, iterative):
    assert (a is None) == (b is None), where
    if a is None:
        return
    assert a.body_index == b.body_index, where
    fuzzy = iterative and b.distance < 0
    assert abs(a.distance - b.distance) <= (1e-15 if fuzzy else 0.0), where
    for field in ("p_WA", "p_WB", "p_BA", "n_away_W", "axis_W"):
        np.testing.assert_allclose(
            getattr(a, field), getattr(b, field), rtol=0, atol=1e-6 if fuzzy else 0.0, err_msg=where
        )


def _check_witness(model, cp, row):
    """The numpy witness geometry against Drake's transforms."""
    body = model.plant.get_body(cp.body_index)
    X_WB = body.EvalPoseInWorld(model._plant_context)
    np.testing.assert_allclose(X_WB.multiply(cp.p_BA), cp.p_WA, atol=1e-12)
    np.testing.assert_allclose(X_WB.rotation().matrix()[:, 0], cp.axis_W, atol=1e-12)
    # The obstacle's witness lies on its surface (sphere) or inside its bounding sphere.
    assert np.linalg.norm(cp.p_WB - row[:3]) <= model._cull_obs_r.max() + 1e-12


@pytest.mark.parametrize("num_obstacles", [1, 4, 16])
def test_culled_query_equals_full_query(num_obstacles):
    rng = np.random.default_rng(num_obstacles)
    model, scenario = _model(num_obstacles, rng)
    model._compiled = None  # the SceneGraph path's culling (the compiled one: below)
    lo = model.plant.GetPositionLowerLimits()[model._arm_q]
    hi = model.plant.GetPositionUpperLimits()[model._arm_q]
    found = culled_away = skipped = 0
    for trial in range(60):
        q = rng.uniform(lo, hi)
        rows = _rows(model, scenario, q, rng)
        for max_distance in (np.inf, 0.32, 0.08, 0.0):
            full = model.closest_points_full(q, rows, max_distance)
            fast = model.closest_points(q, rows, max_distance)
            for i, (a, b) in enumerate(zip(fast, full, strict=True)):
                iterative = isinstance(scenario.obstacles[i].shape, Cylinder)
                _same(a, b, f"trial {trial}, obstacle {i}, max_distance {max_distance}", iterative)
                if b is not None:
                    _check_witness(model, b, rows[i])
            skipped += int((~model.reachable(rows, max_distance)).sum())
            found += sum(p is not None for p in full)
            culled_away += sum(p is None for p in full)
    # The cases cover both outcomes (points found, obstacles out of reach), and the
    # reach test ruled obstacles out in some of them.
    assert found > 50 and culled_away > 50 and skipped > 0


def test_reach_test_skips_far_obstacles_only():
    """Far obstacles are ruled out (no query at all); one beside the arm is not."""
    rng = np.random.default_rng(3)
    model, _ = _model(4, rng)
    far = obstacle_rows(np.concatenate([[2.0 + i, 2.0, 0, 0, 0, 0, 0.01] for i in range(4)]))
    assert not model.reachable(far, 0.32).any()
    assert model.closest_points(np.zeros(7), far, 0.32) == [None] * 4
    near = far.copy()
    near[2, :3] = [0.1, 0.03, 0.0]
    np.testing.assert_array_equal(model.reachable(near, 0.32), [False, False, True, False])
    # The bound is sound but not loose: the planar arm reaches ~0.45 m.
    assert 0.4 < model._arm_radius < 0.7


@pytest.mark.parametrize("arm", ["planar7", "iiwa14"])
def test_compiled_query_equals_scenegraph(arm):
    """Spheres against the arm's capsules and cylinders in closed form (avoidance.spheres).

    Same closest points as SceneGraph's query, in contact, penetrating, near and
    out of reach. Tolerance 1e-12 m on distances and witnesses, 1e-9 on normals and
    Jacobians: both evaluate the same closed forms in double precision (observed
    4e-15 m, 1e-14). Where two links' capsules end in the same sphere at a joint,
    the closest point is shared: either body is right (same point, same Jacobian).
    """
    rng = np.random.default_rng(11)
    sc = Scenario()
    sc.model = arm
    sc.obstacles = [
        ObstacleSpec(f"o{i}", Sphere(r), Static([0.0, 0.0, 0.0]))
        for i, r in enumerate((0.01, 0.05, 0.03, 0.1))
    ]
    model = clearance_model(sc)
    assert model._compiled is not None
    plant, ctx = model.plant, model.plant.CreateDefaultContext()
    lo = plant.GetPositionLowerLimits()[model._arm_q]
    hi = plant.GetPositionUpperLimits()[model._arm_q]
    bodies = [plant.get_body(i) for i in plant.GetBodyIndices(model.arm)]
    found = penetrating = 0
    for trial in range(150):
        q = rng.uniform(lo, hi)
        plant.SetPositions(ctx, model.arm, q)
        rows = []
        for o in sc.obstacles:
            kind = rng.integers(3)
            if kind == 0:  # at a link: touching or inside it
                p = (
                    bodies[rng.integers(len(bodies))]
                    .EvalPoseInWorld(ctx)
                    .multiply(rng.normal(0, 0.05, 3))
                )
            elif kind == 1:
                p = rng.uniform([-0.8, -0.8, -0.2], [0.8, 0.8, 1.2])
            else:
                p = rng.uniform(-3, 3, 3) + np.array([4.0, 0, 0])
            rows.append(np.r_[p, np.zeros(3), o.shape.radius_m])
        rows = obstacle_rows(np.concatenate(rows))
        for max_distance in (np.inf, 0.32, 0.0):
            fast = model.closest_points(q, rows, max_distance)
            full = model.closest_points_full(q, rows, max_distance)
            for i, (a, b) in enumerate(zip(fast, full, strict=True)):
                where = f"trial {trial}, obstacle {i}, max_distance {max_distance}"
                assert (a is None) == (b is None), where
                if b is None:
                    continue
                found += 1
                penetrating += b.distance < 0
                assert abs(a.distance - b.distance) <= 1e-12, where
                np.testing.assert_allclose(a.p_WA, b.p_WA, atol=1e-12, err_msg=where)
                np.testing.assert_allclose(a.p_WB, b.p_WB, atol=1e-12, err_msg=where)
                # Drake's Jacobian of the compiled witness, on the compiled witness's body.
                J_drake = model.point_jacobian(dataclasses.replace(a, J_W=None))
                np.testing.assert_allclose(a.J_W, J_drake, atol=1e-9, err_msg=where)
                if a.body_index == b.body_index:
                    np.testing.assert_allclose(a.n_away_W, b.n_away_W, atol=1e-9, err_msg=where)
                    np.testing.assert_allclose(a.p_BA, b.p_BA, atol=1e-12, err_msg=where)
                    np.testing.assert_allclose(a.axis_W, b.axis_W, atol=1e-12, err_msg=where)
    assert found > 500 and penetrating > 100


@pytest.mark.parametrize("arm", ["planar7", "iiwa14"])
@pytest.mark.parametrize("form", ["robust", "literal"])
def test_compiled_avoidance_rows_equal_the_reference(arm, form):
    """Avoidance.rows from the compiled query (stap_drake.avoidance.spheres.stacked_rows) against
    the numpy reference on ClosestPoint objects, with obstacles touching, inside, near
    and far from the links, moving in random directions. Tolerance 1e-9 relative to
    each array's size: the same formulas in another order (observed ~1e-15)."""
    rng = np.random.default_rng(5)
    sc = Scenario()
    sc.model = arm
    sc.planner.avoidance_form = form
    sc.obstacles = [
        ObstacleSpec(f"o{i}", Sphere(r), Static([0.0, 0.0, 0.0]))
        for i, r in enumerate((0.01, 0.05, 0.03))
    ]
    av = avoidance(sc)
    assert av.compiled_rows
    model = av._model
    plant, ctx = model.plant, model.plant.CreateDefaultContext()
    lo = plant.GetPositionLowerLimits()[model._arm_q]
    hi = plant.GetPositionUpperLimits()[model._arm_q]
    bodies = [plant.get_body(i) for i in plant.GetBodyIndices(model.arm)]
    close = 0
    for _ in range(200):
        q = rng.uniform(lo, hi)
        plant.SetPositions(ctx, model.arm, q)
        rows = []
        for o in sc.obstacles:
            X = bodies[rng.integers(len(bodies))].EvalPoseInWorld(ctx)
            p = X.multiply(rng.normal(0, 0.06, 3))
            if arm == "planar7":
                p[2] = rng.normal(0, 0.01)
            rows.append(np.r_[p, rng.normal(0, 0.1, 3), o.shape.radius_m])
        rows = obstacle_rows(np.concatenate(rows))
        fast = av.rows(q, rows)
        ref = av._reference_rows(q, rows)
        close += len(ref.xdot_obs)
        assert fast.J_obs.shape == ref.J_obs.shape
        for a, b in ((fast.J_obs, ref.J_obs), (fast.xdot_obs, ref.xdot_obs)):
            scale = max(1.0, float(np.max(np.abs(b)))) if b.size else 1.0
            assert np.max(np.abs(a - b), initial=0.0) <= 1e-9 * scale
        for a, b in ((fast.k_o, ref.k_o), (fast.clearance, ref.clearance)):
            assert a == pytest.approx(b, rel=1e-9, abs=1e-12)
        assert fast.priority == pytest.approx(ref.priority, rel=1e-9, abs=1e-12)
    assert close > 100


@pytest.mark.parametrize("arm", ["planar7", "iiwa14"])
def test_a_row_radius_above_the_geometry_grows_it_in_every_query(arm):
    """A perception source reports an uncertain obstacle with a larger radius (its
    margins); every query measures against the geometry grown by the difference
    ``delta`` (a Minkowski sum with a ball): the distance falls by exactly ``delta``,
    the obstacle's witness moves ``delta`` along the normal, the pairs' distances fall
    alike, and the damper kernel's clearance too. A row radius below the geometry's
    changes nothing. Compiled spheres and SceneGraph (spheres and a cylinder) alike;
    tolerance 1e-12 m (the same closed forms or the same SceneGraph pair, shifted).
    Before 2026-12-24 every query but the sweep ignored the row's radius."""
    rng = np.random.default_rng(24)
    sc = Scenario()
    sc.model = arm
    sc.obstacles = [
        ObstacleSpec("s", Sphere(0.04), Static([0.0, 0.0, 0.0])),
        ObstacleSpec("c", Cylinder(0.02, 0.1), Static([0.0, 0.0, 0.0])),
    ]
    spheres_only = dataclasses.replace(sc, obstacles=sc.obstacles[:1])
    compiled, reference = clearance_model(spheres_only), clearance_model(sc)
    assert compiled._compiled is not None
    dampers = avoidance(spheres_only)
    assert dampers.compiled_rows and spheres_only.planner.avoidance_form == "damper"
    lo = reference.plant.GetPositionLowerLimits()[reference._arm_q]
    hi = reference.plant.GetPositionUpperLimits()[reference._arm_q]
    checked = damped = 0
    for trial in range(40):
        q = rng.uniform(lo, hi)
        p = rng.uniform([-0.4, -0.4, 0.0], [0.4, 0.4, 0.9]) * (
            1.0 if arm == "iiwa14" else [1, 1, 0]
        )
        base = obstacle_rows(np.r_[p, 0, 0, 0, 0.04, p + [0.05, 0, 0], 0, 0, 0, 0.02])
        delta = rng.uniform(0.005, 0.08, 2)
        grown, shrunk = base.copy(), base.copy()
        grown[:, 6] += delta
        shrunk[:, 6] -= 0.5 * base[:, 6]
        for model, rows_of in ((compiled, lambda r: r[:1]), (reference, lambda r: r)):
            a = model.closest_points(q, rows_of(base))
            b = model.closest_points(q, rows_of(grown))
            c = model.closest_points(q, rows_of(shrunk))
            for i, (x, y, z) in enumerate(zip(a, b, c, strict=True)):
                where = f"{arm} trial {trial} obstacle {i} compiled {model is compiled}"
                assert abs(y.distance - (x.distance - delta[i])) <= 1e-12, where
                np.testing.assert_allclose(y.p_WB, x.p_WB + delta[i] * x.n_away_W, atol=1e-12)
                np.testing.assert_allclose(y.p_WA, x.p_WA, atol=1e-12, err_msg=where)
                assert z.distance == x.distance, where
                checked += 1
            near = max(p.distance for p in a) + 0.01
            pa = model.pair_points(q, rows_of(base), near)
            pb = dict(((i, int(cp.body_index)), cp.distance) for i, cp in
                      model.pair_points(q, rows_of(grown), near + 0.1))  # fmt: skip
            for i, cp in pa:
                assert abs(pb[(i, int(cp.body_index))] - (cp.distance - delta[i])) <= 1e-12
        # The damper kernel's clearance, where the sphere is its closest (not the arm itself).
        s = len(q)
        c0 = dampers.rows(q, base[:1], np.zeros(s)).clearance
        if np.isfinite(c0) and abs(c0 - compiled.closest_points(q, base[:1])[0].distance) < 1e-12:
            c1 = dampers.rows(q, grown[:1], np.zeros(s)).clearance
            assert abs(c1 - (c0 - delta[0])) <= 1e-12, f"{arm} trial {trial}: damper clearance"
            damped += 1
    assert checked == 40 * 3 and damped >= 5
