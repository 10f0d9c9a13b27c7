"""The planar7 model: found via package://, kinematics against a hand computation, geometry.

Hand computation (paper Table 1, angles cumulative about z, links along x):
``p_WE = sum_i L_i (cos theta_i, sin theta_i)``, ``theta_i = q_1 + ... + q_i``,
``phi = theta_7``.
"""

import numpy as np
import pytest
from pydrake.geometry import Role, SceneGraph
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from stap_drake.hardware import make_controller_plant
from stap_drake.kinematics import ArmKinematics, pose_error, wrap_angle
from stap_drake.models import ConfigureParser, model_url

TABLE1_LENGTHS_M = np.array([118, 88, 88, 88, 88, 88, 57.85]) * 1e-3


def _hand_pose(q):
    theta = np.cumsum(q)
    return np.array(
        [
            TABLE1_LENGTHS_M @ np.cos(theta),
            TABLE1_LENGTHS_M @ np.sin(theta),
            wrap_angle(theta[-1]),
        ]
    )


def _configurations():
    rng = np.random.default_rng(7)
    fixed = [
        np.zeros(7),
        np.radians([-1, 5, 8, 10, 10, 20, 20]),  # fig8 start
        np.radians([-45, 12, 8, 25, 13, 25, 35]),  # fig11 start
        np.full(7, np.pi / 2),
        np.array([2.9, -2.9, 2.9, -2.9, 2.9, -2.9, 2.9]),
    ]
    return fixed + [rng.uniform(-2.96, 2.96, size=7) for _ in range(10)]


@pytest.fixture(scope="module")
def plant_and_scene_graph():
    plant = MultibodyPlant(0.0)
    scene_graph = SceneGraph()
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    parser = ConfigureParser(Parser(plant))
    (instance,) = parser.AddModels(url=model_url("planar7"))
    plant.WeldFrames(plant.world_frame(), plant.GetBodyByName("base", instance).body_frame())
    plant.Finalize()
    return plant, scene_graph, instance


def test_planar7_loads_through_package_url(plant_and_scene_graph):
    plant, _, _ = plant_and_scene_graph
    assert model_url("planar7").startswith("package://")
    assert plant.num_positions() == 7
    assert plant.num_actuators() == 7
    assert plant.HasFrameNamed("ee")


def test_package_url_needs_configure_parser():
    # The URL resolves only through the project's package.xml: a bare parser cannot find it,
    # so the test above is not passing by some other search path.
    parser = Parser(MultibodyPlant(0.0))
    with pytest.raises(Exception, match="stap_drake_models"):
        parser.AddModels(url=model_url("planar7"))


def test_forward_kinematics_matches_hand_computation():
    kin = ArmKinematics(make_controller_plant())
    for q in _configurations():
        x = kin.pose(q)
        expected = _hand_pose(q)
        # Both are a handful of float64 trig evaluations on lengths <= 0.12 m: agreement to
        # 1e-9 m leaves six orders above rounding and catches any length or offset error.
        assert np.linalg.norm(x[:2] - expected[:2]) < 1e-9
        assert abs(pose_error(expected, x)[2]) < 1e-9
        # The Jacobian call returns the same pose.
        x2, _ = kin.pose_and_jacobian(q)
        np.testing.assert_allclose(x2, x, atol=1e-15)


def test_jacobian_matches_finite_differences_of_pose():
    kin = ArmKinematics(make_controller_plant())
    h = 1e-6
    for q in _configurations():
        _, J = kin.pose_and_jacobian(q)
        assert J.shape == (3, 7)
        J_fd = np.empty((3, 7))
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            d = pose_error(kin.pose(q + dq), kin.pose(q - dq))
            J_fd[:, i] = d / (2 * h)
        # Central differences: truncation ~ h^2 |x'''| / 6 ~ 1e-13 (|x'''| <= 0.6 m), rounding
        # ~ eps |x| / h ~ 1e-10; 1e-8 is a safe bound that still catches a wrong column.
        np.testing.assert_allclose(J, J_fd, atol=1e-8)
        # Analytic check of the attitude row: d(phi)/dq_i = 1 for every joint.
        np.testing.assert_allclose(J[2], 1.0, atol=1e-12)


def test_every_link_has_collision_geometry(plant_and_scene_graph):
    plant, scene_graph, instance = plant_and_scene_graph
    inspector = scene_graph.model_inspector()
    links = [plant.GetBodyByName(f"link{i}", instance) for i in range(1, 8)]
    for body in links:
        frame_id = plant.GetBodyFrameIdOrThrow(body.index())
        proximity = inspector.GetGeometries(frame_id, Role.kProximity)
        assert len(proximity) >= 1, f"{body.name()} has no collision geometry"
        assert len(inspector.GetGeometries(frame_id, Role.kIllustration)) >= 1


def test_joint_limits_are_finite():
    plant = make_controller_plant()
    for limits in (
        plant.GetPositionLowerLimits(),
        plant.GetPositionUpperLimits(),
        plant.GetVelocityLowerLimits(),
        plant.GetVelocityUpperLimits(),
        plant.GetAccelerationLowerLimits(),
        plant.GetAccelerationUpperLimits(),
        plant.GetEffortUpperLimits(),
    ):
        assert limits.shape == (7,)
        assert np.all(np.isfinite(limits))
    assert np.all(plant.GetPositionLowerLimits() < plant.GetPositionUpperLimits())
    assert np.all(plant.GetVelocityUpperLimits() > 0)
    assert np.all(plant.GetAccelerationUpperLimits() > 0)
    np.testing.assert_allclose(plant.GetVelocityLowerLimits(), -plant.GetVelocityUpperLimits())
