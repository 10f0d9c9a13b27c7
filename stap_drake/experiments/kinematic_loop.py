"""The planner in the kinematic loop: its commands fed back as the measured state.

The scenario's planner (``StapPlanner``) on the arm's controller plant; its
``[q_d; qdot_d]`` sampled by a zero-order hold at the planner period and fed back
as ``measured_state``: the arm is where it was commanded one period before (the
bus delay of ``SimHardware``, without its servo lag). The target is a fixed pose,
with no obstacles. Used by :mod:`stap_drake.experiments.rest` and
``tests/test_spatial_convergence.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class KinematicLoop:
    """A kinematic loop, initialized and ready to advance.

    Attributes:
        simulator: the loop's simulator (explicit Euler at the planner period).
        context: the diagram's context.
        planner: the ``StapPlanner`` (its ``layout`` reads ``diagnostics``).
        diagnostics_log: the logger of the planner's ``diagnostics``.
        state_log: the logger of the fed-back ``[q; qdot]``.
        num_joints: the arm's joint count.
    """

    simulator: object
    context: object
    planner: object
    diagnostics_log: object
    state_log: object
    num_joints: int


def euler_simulator(diagram, context, period_s: float):
    """An initialized simulator of ``diagram``: explicit Euler, steps of ``period_s``."""
    from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig

    simulator = Simulator(diagram, context)
    ApplySimulatorConfig(
        SimulatorConfig(
            integration_scheme="explicit_euler", max_step_size=period_s, use_error_control=False
        ),
        simulator,
    )
    simulator.Initialize()
    return simulator


def kinematic_loop(scenario, q_start, x_target, log_period_s: float) -> KinematicLoop:
    """The kinematic loop of ``scenario``'s planner, from ``q_start`` at rest.

    Args:
        scenario: the scenario (its ``model``, ``ee_frame`` and ``planner``).
        q_start: the start configuration, rad.
        x_target: the static target pose (position m, rotation vector rad).
        log_period_s: the loggers' period, s.
    """
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput, Multiplexer, ZeroOrderHold

    from stap_drake.hardware import make_controller_plant
    from stap_drake.planner import StapPlanner

    plant = make_controller_plant(scenario.model)
    s, period = plant.num_positions(), scenario.planner.period_s
    builder = DiagramBuilder()
    planner = builder.AddSystem(StapPlanner(plant, scenario.planner, ee_frame=scenario.ee_frame))
    mux = builder.AddSystem(Multiplexer([s, s]))
    bus = builder.AddSystem(ZeroOrderHold(period, 2 * s))
    builder.Connect(planner.GetOutputPort("position_command"), mux.get_input_port(0))
    builder.Connect(planner.GetOutputPort("velocity_command"), mux.get_input_port(1))
    builder.Connect(mux.get_output_port(), bus.get_input_port())
    builder.Connect(bus.get_output_port(), planner.GetInputPort("measured_state"))
    log = LogVectorOutput(planner.GetOutputPort("diagnostics"), builder, log_period_s)
    state_log = LogVectorOutput(bus.get_output_port(), builder, log_period_s)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    pc = planner.GetMyMutableContextFromRoot(context)
    planner.GetInputPort("target_pose").FixValue(pc, np.asarray(x_target, dtype=float))
    planner.GetInputPort("target_velocity").FixValue(pc, np.zeros(6))
    planner.GetInputPort("obstacles").FixValue(pc, np.zeros(0))
    planner.GetInputPort("status_valid").FixValue(pc, [1.0])
    bus.SetVectorState(bus.GetMyMutableContextFromRoot(context), np.r_[q_start, np.zeros(s)])
    simulator = euler_simulator(diagram, context, period)
    return KinematicLoop(simulator, context, planner, log, state_log, s)
