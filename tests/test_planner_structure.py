"""Structure and short smoke simulations of the StapPlanner LeafSystem and the diagram."""

import dataclasses

import numpy as np
import oracle
import pytest
from pydrake.systems.analysis import Simulator

from stap_drake.diagram import build_diagram
from stap_drake.hardware import PORT_NAMES_IN, PORT_NAMES_OUT, make_controller_plant
from stap_drake.kinematics import ArmKinematics, pose_error
from stap_drake.numerics import laws
from stap_drake.planner import PlannerParams, StapPlanner
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.scenario import Scenario

S = 7
Q0 = np.radians([-1.0, 5, 8, 10, 10, 20, 20])
TARGET = np.array([0.249, 0.279, 1.605])


@pytest.fixture(scope="module")
def controller_plant():
    return make_controller_plant()


def _planner(plant, num_obstacles=0, **params):
    return StapPlanner(plant, PlannerParams(**params), num_obstacles=num_obstacles)


def _fixed_context(planner, *, q=Q0, target=TARGET, valid=1.0):
    ctx = planner.CreateDefaultContext()
    planner.GetInputPort("measured_state").FixValue(ctx, np.concatenate([q, np.zeros(S)]))
    planner.GetInputPort("target_pose").FixValue(ctx, target)
    planner.GetInputPort("target_velocity").FixValue(ctx, np.zeros(3))
    planner.GetInputPort("obstacles").FixValue(
        ctx, np.zeros(planner.GetInputPort("obstacles").size())
    )
    planner.GetInputPort("status_valid").FixValue(ctx, [valid])
    return ctx


def _outputs(planner, ctx):
    return (
        planner.GetOutputPort("position_command").Eval(ctx).copy(),
        planner.GetOutputPort("velocity_command").Eval(ctx).copy(),
        planner.GetOutputPort("diagnostics").Eval(ctx).copy(),
    )


# ------------------------------------------------------------------ ports
@pytest.mark.parametrize("num_obstacles", [0, 2])
def test_planner_port_names_and_sizes(controller_plant, num_obstacles):
    planner = _planner(controller_plant, num_obstacles)
    inputs = {
        planner.get_input_port(i).get_name(): planner.get_input_port(i).size()
        for i in range(planner.num_input_ports())
    }
    assert inputs == {
        "measured_state": 2 * S,
        "target_pose": 3,
        "target_velocity": 3,
        "obstacles": OBSTACLE_STRIDE * num_obstacles,
        "status_valid": 1,
    }
    assert OBSTACLE_STRIDE == 7
    outputs = {
        planner.get_output_port(i).get_name(): planner.get_output_port(i).size()
        for i in range(planner.num_output_ports())
    }
    assert outputs == {
        "position_command": S,
        "velocity_command": S,
        "diagnostics": planner.layout.size,
    }
    # The integrals are continuous state (2s: z and w); the commands come from discrete
    # state: no direct feedthrough from the measurement.
    ctx = planner.CreateDefaultContext()
    assert ctx.num_continuous_states() == 2 * S
    assert planner.integrals(ctx).shape == (2 * S,)
    meas = planner.GetInputPort("measured_state").get_index()
    for name in ("position_command", "velocity_command"):
        assert not planner.HasDirectFeedthrough(meas, planner.GetOutputPort(name).get_index())


def test_diagram_subsystems_and_hardware_ports():
    built = build_diagram(Scenario())
    names = {sys.get_name() for sys in built.diagram.GetSystems()}
    assert {"hardware_interface", "scripted_source", "planner"} <= names
    hw = built.hardware
    assert hw.get_name() == "hardware_interface"
    ins = {hw.get_input_port(i).get_name(): hw.get_input_port(i).size() for i in range(2)}
    assert hw.num_input_ports() == 2
    assert ins == {"arm.position": S, "arm.velocity": S}
    assert set(ins) == set(PORT_NAMES_IN)
    outs = {
        hw.get_output_port(i).get_name(): hw.get_output_port(i).size()
        for i in range(hw.num_output_ports())
    }
    assert outs == {
        "arm.position_measured": S,
        "arm.velocity_measured": S,
        "arm.state_estimated": 2 * S,
        "arm.status_valid": 1,
        "arm.status_age_s": 1,
    }
    assert set(outs) == set(PORT_NAMES_OUT)
    # And they are wired as the design says (planner <-> hardware, source -> planner).
    wires = {
        (dst.get_name(), dst.get_input_port(di).get_name()): (
            src.get_name(),
            src.get_output_port(so).get_name(),
        )
        for (dst, di), (src, so) in built.diagram.connection_map().items()
    }
    assert wires[("planner", "measured_state")] == ("hardware_interface", "arm.state_estimated")
    assert wires[("planner", "status_valid")] == ("hardware_interface", "arm.status_valid")
    assert wires[("planner", "target_pose")] == ("scripted_source", "target_pose")
    assert wires[("hardware_interface", "arm.position")] == ("planner", "position_command")
    assert wires[("hardware_interface", "arm.velocity")] == ("planner", "velocity_command")


# ------------------------------------------------------------------ behaviour
def test_planner_seeds_q_d_from_measured_state(controller_plant):
    planner = _planner(controller_plant)
    q_meas = Q0 + 0.1
    ctx = _fixed_context(planner, q=q_meas)
    # Before initialization the default q_d is zero, not the measurement.
    assert np.all(_outputs(planner, ctx)[0] == 0.0)
    Simulator(planner, ctx).Initialize()
    q_d, qdot_d, _ = _outputs(planner, ctx)
    # The seed is a copy of the (in-limits) measurement: exact.
    np.testing.assert_array_equal(q_d, q_meas)
    np.testing.assert_array_equal(qdot_d, np.zeros(S))


def _run(planner, ctx, t_end, dt=0.01):
    """Advances and returns the command outputs sampled every dt (after Initialize)."""
    sim = Simulator(planner, ctx)
    sim.Initialize()
    return sim, _sample(planner, sim, t_end, dt)


def _sample(planner, sim, t_end, dt=0.01):
    ctx = sim.get_context()
    samples = []
    t = ctx.get_time()
    while t < t_end - 1e-12:
        t = min(t + dt, t_end)
        sim.AdvanceTo(t)
        samples.append(_outputs(planner, ctx))
    return samples


def test_planner_moves_when_status_valid(controller_plant):
    # The control case for the hold tests below: with a valid status the same setup moves.
    planner = _planner(controller_plant)
    ctx = _fixed_context(planner)
    _, samples = _run(planner, ctx, 0.1)
    q_d, qdot_d, _ = samples[-1]
    assert np.linalg.norm(qdot_d) > 1e-3
    assert np.linalg.norm(q_d - Q0) > 1e-5
    assert all(np.all(np.isfinite(np.concatenate(s))) for s in samples)


def test_planner_holds_while_status_invalid(controller_plant):
    planner = _planner(controller_plant)
    ctx = _fixed_context(planner)
    sim = Simulator(planner, ctx)
    sim.Initialize()  # seeded from a valid status...
    planner.GetInputPort("status_valid").FixValue(ctx, [0.0])  # ...then the status drops
    layout = planner.layout
    for q_d, qdot_d, diag in _sample(planner, sim, 0.1):
        np.testing.assert_array_equal(qdot_d, np.zeros(S))
        np.testing.assert_array_equal(q_d, Q0)
        assert layout.get(diag, "fault") == 1.0
        assert layout.get(diag, "mode") == 2.0  # holding
    # The integrals are unwound, so motion resumes from rest.
    np.testing.assert_array_equal(ctx.get_continuous_state_vector().CopyToVector(), 0.0)
    np.testing.assert_array_equal(planner.integrals(ctx), 0.0)  # the continuous [z, w]


@pytest.mark.parametrize("bad", ["nan_pose", "inf_pose", "nan_velocity"])
def test_planner_holds_and_never_outputs_nan_for_non_finite_target(controller_plant, bad):
    planner = _planner(controller_plant)
    ctx = _fixed_context(planner)
    sim = Simulator(planner, ctx)
    sim.Initialize()
    # Plan normally for a while so that w and qdot_d are non-zero when the target goes bad.
    sim.AdvanceTo(0.05)
    q_hold, qdot_before, _ = _outputs(planner, ctx)
    assert np.linalg.norm(qdot_before) > 1e-4
    port, value = {
        "nan_pose": ("target_pose", [np.nan, 0.279, 1.605]),
        "inf_pose": ("target_pose", [0.249, np.inf, 1.605]),
        "nan_velocity": ("target_velocity", [0.0, 0.0, np.nan]),
    }[bad]
    planner.GetInputPort(port).FixValue(ctx, value)
    for q_d, qdot_d, diag in _sample(planner, sim, 0.15):
        assert np.all(np.isfinite(q_d)) and np.all(np.isfinite(qdot_d))
        np.testing.assert_array_equal(qdot_d, np.zeros(S))
        np.testing.assert_array_equal(q_d, q_hold)
        assert planner.layout.get(diag, "fault") == 1.0
        for name in ("alpha", "beta", "u", "w", "v", "varrho"):
            assert np.all(np.isfinite(planner.layout.get(diag, name))), name
    assert np.all(np.isfinite(ctx.get_continuous_state_vector().CopyToVector()))
    assert np.all(np.isfinite(planner.integrals(ctx)))


@pytest.mark.parametrize("backend", ["reference", "compiled"])
def test_without_the_guard_the_planner_maths_turns_a_nan_target_into_nan(controller_plant, backend):
    """The same planner, its input guard bypassed (plan() called directly, as _evaluate
    would without the finiteness check): a NaN target gives NaN everywhere, so the
    finite outputs of the test above are the guard's doing."""
    planner = _planner(controller_plant, backend=backend)
    z = np.zeros(S)
    ev = planner.plan(Q0, z, np.array([np.nan, 0.279, 1.605]), np.zeros(3), z, z + 0.01, Q0, None)
    assert np.all(np.isnan(ev.beta)) and np.all(np.isnan(ev.u)) and np.isnan(ev.varrho)
    assert np.all(np.isnan(ev.wdot))  # one Euler step would make w, then qdot_d, NaN


def test_without_the_guard_a_nan_target_poisons_the_literal_computation(controller_plant):
    """The raw eqs. 1, 2, 11, 13 fed a NaN target give NaN everywhere: the guard is needed."""
    p = PlannerParams()
    kin = ArmKinematics(controller_plant)
    x, J = kin.pose_and_jacobian(Q0)
    scale = np.array([1e3, 1e3, 1.0])
    e = pose_error(np.array([np.nan, 0.279, 1.605]), x)
    alpha = p.eta_p * scale * e  # eq. 1 (static target, arm at rest)
    J_star = oracle.dls_inverse(scale[:, None] * J, p.lambda_sq)
    beta = J_star @ alpha  # eq. 2
    sw = laws.switching(beta, "sta_tanh", p.rho)
    u = laws.super_twisting(beta, np.zeros(S), p.k_a, p.k_r, sw)  # eq. 11
    varrho = laws.s_function(float(np.linalg.norm(alpha)), 0.0, p.eta_d, p.epsilon)  # eq. 13
    assert np.all(np.isnan(beta)) and np.all(np.isnan(u)) and np.isnan(varrho)
    # One Euler step of w' = u and qdot_d = varrho w would command NaN velocities.
    assert np.all(np.isnan(varrho * (np.zeros(S) + p.period_s * u)))


@pytest.mark.parametrize(
    "field, value", [("law", "sta_bogus"), ("law", "drake_diffik"), ("form", "sloppy")]
)
def test_invalid_law_or_form_raises_value_error(controller_plant, field, value):
    params = dataclasses.replace(PlannerParams(), **{field: value})
    with pytest.raises(ValueError, match=field):
        StapPlanner(controller_plant, params)
