"""The damper form's contact rows: one per link-obstacle pair.

- the compiled pair query (closed forms on the serial chain) gives the pairs
  SceneGraph gives, witnesses, normals and Jacobians, to 1e-9 (both are exact; measured
  1e-15, the bound leaves room for round-off through the frames of a 7-link chain);
- the crook case: an obstacle in the crook between two links, coming into it. With
  the closest point's row alone, a 0.1 mm shift across the crook's bisector moves the
  row from one link to the other and flips the corrected joint velocity; with a row
  per pair the correction moves by what 0.1 mm moves the rows.
"""

import numpy as np
import pytest

from stap_drake.avoidance.clearance import ClearanceModel
from stap_drake.avoidance.forms import Avoidance
from stap_drake.avoidance.limits import contact
from stap_drake.avoidance.limits.space import close_points
from stap_drake.hardware import make_controller_plant
from stap_drake.kinematics import ArmKinematics
from stap_drake.models import LINK_RADIUS_M, PLANAR7_LINK_LENGTHS_M
from stap_drake.numerics.escape import _damper_qp
from stap_drake.planner.config import PlannerParams
from stap_drake.sources.config import ObstacleSpec, Sphere, Static

R_OBS = 0.01


def _obstacles(radii):
    return [
        ObstacleSpec(name=f"o{i}", shape=Sphere(r), motion=Static([0.3, 0.1, 0.0]))
        for i, r in enumerate(radii)
    ]


@pytest.mark.parametrize("model", ["planar7", "iiwa14"])
def test_compiled_pairs_are_scenegraphs(model):
    fast = ClearanceModel(model, _obstacles([0.01, 0.02]), "ee", "compiled")
    ref = ClearanceModel(model, _obstacles([0.01, 0.02]), "ee", "reference")
    assert fast._compiled is not None and ref._compiled is None
    rng = np.random.default_rng(26)
    seen = 0
    for _ in range(30):
        q = rng.uniform(-1.5, 1.5, 7)
        rows = np.zeros((2, 7))
        rows[:, :3] = rng.uniform(-0.4, 0.6, (2, 3))
        rows[:, 2] = 0.0 if model == "planar7" else rows[:, 2]
        rows[:, 6] = [0.01, 0.02]
        got, want = fast.pair_points(q, rows, 0.3), ref.pair_points(q, rows, 0.3)
        assert [i for i, _ in got] == [i for i, _ in want]
        for (_, a), (_, b) in zip(got, want, strict=True):
            assert a.body_index == b.body_index
            assert a.distance == pytest.approx(b.distance, abs=1e-9)
            np.testing.assert_allclose(a.p_WA, b.p_WA, atol=1e-9)
            np.testing.assert_allclose(a.n_away_W, b.n_away_W, atol=1e-9)
            np.testing.assert_allclose(a.J_W, ref.point_jacobian(b), atol=1e-9)
        seen += len(got)
    assert seen > 30  # several pairs per obstacle, not one


def _crook():
    """A bent planar arm, the crook at joint 4 (between links 3 and 4), and a sphere
    on the crook's bisector 12 mm from both links, coming into it at 0.1 m/s."""
    q = np.radians([-10.0, 20, 30, 110, 20, 20, 20])
    c = np.cumsum(q)
    steps = np.c_[np.cos(c), np.sin(c)] * np.asarray(PLANAR7_LINK_LENGTHS_M)[:, None]
    pts = np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])
    apex = pts[3]
    u3 = (pts[2] - apex) / np.linalg.norm(pts[2] - apex)
    u4 = (pts[4] - apex) / np.linalg.norm(pts[4] - apex)
    bisector = (u3 + u4) / np.linalg.norm(u3 + u4)
    across = np.array([-bisector[1], bisector[0]])
    half = 0.5 * np.arccos(u3 @ u4)
    centre = apex + (LINK_RADIUS_M + R_OBS + 0.012) / np.sin(half) * bisector
    return q, centre, across, -0.1 * bisector


def _corrected(av, params, q, centre, velocity, pairs: bool):
    """The damper QP's corrected joint velocity (from rest, nominal 0) at the crook."""
    rows = np.array([[centre[0], centre[1], 0.0, velocity[0], velocity[1], 0.0, R_OBS]])
    if pairs:
        r = av.rows(q, rows)
        D, b = r.J_obs, r.xdot_obs
    else:
        points, _ = close_points(av._model, av._space, params, q, rows, 0.3)
        G, h, _ = contact.closest_dampers(points, av._space, params)
        D, b = np.array(G), np.array(h)
    plant = make_controller_plant()
    _, J = ArmKinematics(plant).pose_and_jacobian(q)
    Js = np.diag([1e3, 1e3, 1.0]) @ J
    v_max = params.limit_fraction * plant.GetVelocityUpperLimits()
    d, _, _ = _damper_qp(Js, np.ones(7), np.zeros(7), D, b, -v_max, v_max)
    return d, len(b)


def test_a_shift_across_the_crook_does_not_flip_the_correction():
    """Shifting the sphere 0.1 mm across the bisector (from -0.05 to +0.05 mm): with the
    closest point's row alone the correction of joint 1 flips sign and changes by more
    than 0.3 rad/s (measured +0.21 -> -0.21 rad/s); with one row per pair every joint's
    correction changes by less than 0.05 rad/s (measured 0.009: the rows are Lipschitz
    in the obstacle's position, and 0.1 mm moves them by about 1e-3 of themselves)."""
    params = PlannerParams()
    av = Avoidance(params, "planar7", _obstacles([R_OBS]))
    q, centre, across, velocity = _crook()
    left, n_left = _corrected(av, params, q, centre - 5e-5 * across, velocity, pairs=False)
    right, n_right = _corrected(av, params, q, centre + 5e-5 * across, velocity, pairs=False)
    assert n_left == n_right == 1
    assert left[0] * right[0] < 0 and abs(left[0] - right[0]) > 0.3
    left, n_left = _corrected(av, params, q, centre - 5e-5 * across, velocity, pairs=True)
    right, n_right = _corrected(av, params, q, centre + 5e-5 * across, velocity, pairs=True)
    assert n_left == n_right >= 2  # both links of the crook, and their neighbours
    assert np.max(np.abs(left - right)) < 0.05
    assert np.max(np.abs(left)) > 0.3  # a real correction, not zero on both sides
