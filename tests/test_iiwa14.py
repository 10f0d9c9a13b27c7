"""The iiwa14 model: found via package://, kinematics against a hand DH chain, geometry.

Hand computation (standard Denavit-Hartenberg, ``a_i = 0``, ``theta_i = q_i``):
``d = (0.36, 0, 0.42, 0, 0.40, 0, 0.126)`` m,
``alpha = (-pi/2, pi/2, pi/2, -pi/2, -pi/2, pi/2, 0)``. With these signs the DH
axes are z, y, z, -y, z, y, z at q = 0 and the last DH frame is parallel to
the world frame, as the URDF's ``ee`` frame is.
"""

import numpy as np
import pytest
from pydrake.geometry import Role, SceneGraph
from pydrake.math import RotationMatrix
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import JacobianWrtVariable

from stap_drake.models import add_arm, check_arm, model_url

DH_D_M = np.array([0.36, 0.0, 0.42, 0.0, 0.40, 0.0, 0.126])
DH_ALPHA = np.array([-1, 1, 1, -1, -1, 1, 0]) * np.pi / 2
LIMITS_DEG = np.array([170, 120, 170, 120, 170, 120, 175])
SPEEDS_DEG_S = np.array([85, 85, 100, 75, 130, 135, 135])


def _dh_pose(q):
    """``(R_WE, p_WE)`` of the flange by the DH chain above."""
    T = np.eye(4)
    for th, d, al in zip(q, DH_D_M, DH_ALPHA, strict=True):
        ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
        A = np.array(
            [
                [ct, -st * ca, st * sa, 0.0],
                [st, ct * ca, -ct * sa, 0.0],
                [0.0, sa, ca, d],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        T = T @ A
    return T[:3, :3], T[:3, 3]


def _configurations():
    rng = np.random.default_rng(11)
    lim = np.radians(LIMITS_DEG)
    fixed = [
        np.zeros(7),
        np.radians([0, 90, 0, 0, 0, 0, 0]),
        np.radians([0, 0, 0, -90, 0, 0, 0]),
        np.radians([30, -45, 20, 90, -60, 45, 120]),
    ]
    return fixed + [rng.uniform(-lim, lim) for _ in range(10)]


@pytest.fixture(scope="module")
def plant_and_scene_graph():
    plant = MultibodyPlant(0.0)
    scene_graph = SceneGraph()
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    add_arm(plant, "iiwa14")
    plant.Finalize()
    return plant, scene_graph


def test_iiwa14_loads_through_package_url_with_limits_and_actuators(plant_and_scene_graph):
    plant, _ = plant_and_scene_graph
    assert model_url("iiwa14").startswith("package://")
    assert plant.num_positions() == 7
    assert plant.num_actuators() == 7
    # Public figures (KUKA data sheet, Drake's iiwa14 model), to 1e-9 rad.
    np.testing.assert_allclose(plant.GetPositionUpperLimits(), np.radians(LIMITS_DEG), atol=1e-9)
    np.testing.assert_allclose(plant.GetPositionLowerLimits(), -np.radians(LIMITS_DEG), atol=1e-9)
    np.testing.assert_allclose(plant.GetVelocityUpperLimits(), np.radians(SPEEDS_DEG_S), atol=1e-9)
    assert np.all(np.isfinite(plant.GetAccelerationUpperLimits()))
    assert np.all(plant.GetAccelerationUpperLimits() > 5.0)
    check_arm(plant, "ee", "iiwa14")


@pytest.mark.parametrize("k", range(14))
def test_iiwa14_fk_matches_hand_dh_chain(plant_and_scene_graph, k):
    plant, _ = plant_and_scene_graph
    q = _configurations()[k]
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, q)
    X_WE = plant.GetFrameByName("ee").CalcPoseInWorld(ctx)
    R, p = _dh_pose(q)
    # Both are exact chains of the same figures: agreement to rounding (1e-12 m / rad).
    np.testing.assert_allclose(X_WE.translation(), p, atol=1e-12)
    np.testing.assert_allclose(X_WE.rotation().matrix(), R, atol=1e-12)


def test_iiwa14_zero_pose_points_straight_up(plant_and_scene_graph):
    plant, _ = plant_and_scene_graph
    ctx = plant.CreateDefaultContext()
    X_WE = plant.GetFrameByName("ee").CalcPoseInWorld(ctx)
    np.testing.assert_allclose(X_WE.translation(), [0, 0, 0.36 + 0.42 + 0.40 + 0.126], atol=1e-12)


@pytest.mark.parametrize("k", range(0, 14, 3))
def test_iiwa14_spatial_jacobian_matches_finite_differences(plant_and_scene_graph, k):
    """Rows ``[w; v]`` of Drake's Jacobian against central differences of the DH chain.

    Tolerance 1e-6: the central difference with h = 1e-6 rad has a truncation
    error of order h^2 times the third derivative (~1e-12) and a rounding
    error of order 1e-16 / h (~1e-10).
    """
    plant, _ = plant_and_scene_graph
    q = _configurations()[k]
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, q)
    frame = plant.GetFrameByName("ee")
    J = plant.CalcJacobianSpatialVelocity(
        ctx,
        JacobianWrtVariable.kQDot,
        frame,
        np.zeros(3),
        plant.world_frame(),
        plant.world_frame(),
    )
    h = 1e-6
    J_fd = np.zeros((6, 7))
    R0, _ = _dh_pose(q)
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        Rp, pp = _dh_pose(q + dq)
        Rm, pm = _dh_pose(q - dq)
        J_fd[3:, i] = (pp - pm) / (2 * h)
        # Angular: R(q +- h) R0^T = exp(+-h [w]x): the rotation vector over 2h.
        w_p = RotationMatrix(Rp @ R0.T).ToAngleAxis()
        w_m = RotationMatrix(Rm @ R0.T).ToAngleAxis()
        J_fd[:3, i] = (w_p.axis() * w_p.angle() - w_m.axis() * w_m.angle()) / (2 * h)
    np.testing.assert_allclose(J, J_fd, atol=1e-6)


def test_iiwa14_every_link_has_collision_geometry(plant_and_scene_graph):
    plant, scene_graph = plant_and_scene_graph
    inspector = scene_graph.model_inspector()
    for i in range(8):
        body = plant.GetBodyByName(f"iiwa_link_{i}")
        ids = inspector.GetGeometries(plant.GetBodyFrameIdOrThrow(body.index()), Role.kProximity)
        assert len(ids) >= 1, f"iiwa_link_{i} has no collision geometry"
