"""Where one 1 ms period of the closed loop goes: the arm alone, the arm with a
planner-shaped system that does no maths, and the closed loop, timed by this
thread's CPU clock (µs of CPU per period)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
from pydrake.systems.analysis import Simulator

from stap_drake.diagram import initial_positions
from stap_drake.hardware import make_controller_plant, make_hardware_interface
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.scenario import load_scenario


def structure_only_planner(s: int, n: int, num_obstacles: int, period_s: float):
    """A LeafSystem shaped like ``StapPlanner`` that does no maths (the framework floor).

    Same ports, the same continuous ``[z, w]`` (2s) integrated from held rates, the
    same discrete groups behind state output ports, the same periodic unrestricted
    update that reads every input; the update writes nothing new. What the
    closed loop costs above the arm with this in the planner's slot is what
    the design costs in Drake's framework, before any of the planner's work.
    """
    from pydrake.systems.framework import LeafSystem

    class StructureOnlyPlanner(LeafSystem):
        def __init__(self):
            super().__init__()
            self._inputs = [
                self.DeclareVectorInputPort("measured_state", 2 * s),
                self.DeclareVectorInputPort("target_pose", n),
                self.DeclareVectorInputPort("target_velocity", n),
                self.DeclareVectorInputPort("obstacles", OBSTACLE_STRIDE * num_obstacles),
                self.DeclareVectorInputPort("status_valid", 1),
            ]
            q_d = self.DeclareDiscreteState(s)
            qdot_d = self.DeclareDiscreteState(s)
            self._held = self.DeclareDiscreteState(2 * s + 2)
            self.DeclareContinuousState(2 * s)
            self.DeclareStateOutputPort("position_command", q_d)
            self.DeclareStateOutputPort("velocity_command", qdot_d)
            self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._update)

        def _update(self, context, state):
            for port in self._inputs:
                port.Eval(context)
            state.get_mutable_discrete_state().get_mutable_value(self._held)

        def DoCalcTimeDerivatives(self, context, derivatives):
            derivatives.SetFromVector(context.get_discrete_state(self._held).get_value()[: 2 * s])

    return StructureOnlyPlanner()


def _thread_seconds_per_second(simulator, seconds: float) -> float:
    """CPU seconds of this thread per simulated second over the next ``seconds``."""
    t_start = simulator.get_context().get_time()
    t0 = time.thread_time()
    simulator.AdvanceTo(t_start + seconds)
    return (time.thread_time() - t0) / seconds


def bench_loop_budget(path: Path, seconds: float) -> dict:
    """Where one 1 ms period of the closed loop goes (µs of CPU per period).

    Four diagrams, each simulated for ``seconds`` after 0.5 s of warm-up, timed
    by this thread's CPU clock (less sensitive to other processes than wall
    time), interleaved three times and the minimum kept:

    - the simulated arm alone with constant commands (the SAP step);
    - the arm replaying the closed loop's commands (the SAP step with motion);
    - the arm with :func:`structure_only_planner` in the planner's slot (the
      framework cost of a Python LeafSystem with continuous ``[z, w]``, a
      periodic unrestricted update and state outputs);
    - the closed loop itself (fig8 as ``stap-drake simulate`` builds it).
    """
    from pydrake.systems.analysis import ApplySimulatorConfig, SimulatorConfig
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from stap_drake.diagram import build_diagram

    scenario = load_scenario(path)
    plant = make_controller_plant(scenario.model)
    s = plant.num_positions()
    q0 = initial_positions(scenario)
    config = SimulatorConfig(
        integration_scheme="explicit_euler",
        max_step_size=scenario.planner.period_s,
        use_error_control=False,
    )

    def simulator_for(diagram, context):
        sim = Simulator(diagram, context)
        ApplySimulatorConfig(config, sim)
        sim.Initialize()
        sim.AdvanceTo(0.5)
        return sim

    def arm_alone():
        hw = make_hardware_interface(scenario.hardware, scenario.model, plant)
        ctx = hw.CreateDefaultContext()
        hw.set_initial_positions(ctx, q0)
        hw.GetInputPort("arm.position").FixValue(ctx, q0)
        hw.GetInputPort("arm.velocity").FixValue(ctx, np.zeros(s))
        return simulator_for(hw, ctx)

    def floor():
        builder = DiagramBuilder()
        hw = builder.AddSystem(make_hardware_interface(scenario.hardware, scenario.model, plant))
        n = len(scenario.target.motion.position)
        fake = builder.AddSystem(
            structure_only_planner(s, n, len(scenario.obstacles), scenario.planner.period_s)
        )
        for name, value in (
            ("target_pose", np.asarray(scenario.target.motion.position, dtype=float)),
            ("target_velocity", np.zeros(n)),
            ("obstacles", np.zeros(OBSTACLE_STRIDE * len(scenario.obstacles))),
        ):
            src = builder.AddSystem(ConstantVectorSource(value))
            builder.Connect(src.get_output_port(), fake.GetInputPort(name))
        builder.Connect(
            hw.GetOutputPort("arm.state_estimated"), fake.GetInputPort("measured_state")
        )
        builder.Connect(hw.GetOutputPort("arm.status_valid"), fake.GetInputPort("status_valid"))
        builder.Connect(fake.GetOutputPort("position_command"), hw.GetInputPort("arm.position"))
        builder.Connect(fake.GetOutputPort("velocity_command"), hw.GetInputPort("arm.velocity"))
        diagram = builder.Build()
        ctx = diagram.CreateDefaultContext()
        hw.set_initial_positions(ctx, q0)
        fake.GetMyMutableContextFromRoot(ctx).SetDiscreteState(0, q0)
        return simulator_for(diagram, ctx)

    def closed_loop():
        built = build_diagram(scenario)
        ctx = built.diagram.CreateDefaultContext()
        built.hardware.set_initial_positions(ctx, q0)
        return simulator_for(built.diagram, ctx)

    builders = {"arm_alone": arm_alone, "structure_only": floor, "closed_loop": closed_loop}
    best = {k: math.inf for k in builders}
    for _ in range(3):
        for name, make in builders.items():
            best[name] = min(best[name], _thread_seconds_per_second(make(), seconds))
    us = {k: 1e3 * v for k, v in best.items()}  # µs of CPU per 1 ms period
    return {
        "seconds_each": seconds,
        "us_per_period": us,
        "budget_us": {
            "SAP step, constant commands (the arm alone)": us["arm_alone"],
            "framework of the planner's structure (continuous [z, w], unrestricted "
            "update, state outputs), no maths": us["structure_only"] - us["arm_alone"],
            "the planner's work (compiled period, its inputs and state through pybind), "
            "loggers, and the SAP step's extra cost with moving commands": us["closed_loop"]
            - us["structure_only"],
        },
    }
