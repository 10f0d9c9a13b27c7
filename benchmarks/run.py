"""Benchmarks: the planner's cost per step, against Drake's differential IK, and how it scales.

One command, one process::

    python benchmarks/run.py [--smoke] [--out DIR] [--lcm-seconds S]

writes ``results.json``, ``results.md``, ``scaling.png`` and, per closed-loop
scenario, ``<name>.prof`` (cProfile) and ``<name>_profile.txt`` into ``DIR``
(default: ``benchmarks/``). ``--smoke`` runs a few iterations of everything
(CI), so that the script cannot rot; its timings mean nothing.

What is timed (per call, ``time.perf_counter_ns``, after a warm-up):

- ``planner_step``: the planner as Drake runs it: on a Context with fixed
  inputs, the measured state is nudged (outside the timed region) so that the
  cache is invalid, then ``EvalTimeDerivatives`` + the periodic unrestricted
  update are timed;
- ``planner_maths``: the same maths without the framework
  (``StapPlanner.plan`` on numpy arrays);
- ``drake_diffik``: ``DoDifferentialInverseKinematics`` on the same arm, state
  and target (SetPositions/SetVelocities + the call);
- ``closed_loop``: fig8 (and fig11) simulated, real-time factor without
  recording, and a cProfile split into planner / source / plant / framework;
- ``scaling``: generated planar chains of 7-56 joints with 0-16 obstacles.
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import importlib.metadata
import io
import json
import math
import os
import platform
import pstats
import subprocess
import sys
import time
from pathlib import Path
from unittest import mock

# As stap_drake/__init__.py does for the CLI: one BLAS thread, set before numpy loads.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from pydrake.math import RigidTransform, RotationMatrix  # noqa: E402
from pydrake.multibody.inverse_kinematics import (  # noqa: E402
    DifferentialInverseKinematicsParameters,
    DoDifferentialInverseKinematics,
)
from pydrake.multibody.plant import MultibodyPlant  # noqa: E402
from pydrake.systems.analysis import Simulator  # noqa: E402

from stap_drake import models  # noqa: E402
from stap_drake.avoidance import forms as avoidance_module  # noqa: E402
from stap_drake.avoidance import world as scene_module  # noqa: E402
from stap_drake.diagram import initial_positions  # noqa: E402
from stap_drake.hardware import make_controller_plant, make_hardware_interface  # noqa: E402
from stap_drake.hardware.realtime import fifo_allowed, freeze_heap  # noqa: E402
from stap_drake.planner import MODE_PLANNING, StapPlanner  # noqa: E402
from stap_drake.ports import OBSTACLE_STRIDE  # noqa: E402
from stap_drake.scenario import load_scenario  # noqa: E402
from stap_drake.sources.config import ObstacleSpec, Sphere, Static  # noqa: E402

FIG8 = REPO / "diagrams" / "fig8.yaml"
FIG11 = REPO / "diagrams" / "fig11.yaml"
#: Total reach of the generated chains (that of planar7), metres.
CHAIN_REACH_M = sum(models.PLANAR7_LINK_LENGTHS_M)


# ------------------------------------------------------------------ timing
def _timed_samples(fn, n: int, before=None) -> np.ndarray:
    """``n`` wall times of ``fn()`` (us; ``before(i)`` untimed)."""
    samples = np.empty(n)
    clock = time.perf_counter_ns
    for i in range(n):
        if before is not None:
            before(i)
        t0 = clock()
        fn()
        samples[i] = clock() - t0
    return samples / 1e3


def _stats(us: np.ndarray) -> dict:
    return {
        "median_us": float(np.median(us)),
        "p99_us": float(np.percentile(us, 99)),
        "max_us": float(np.max(us)),
        "n": int(us.size),
    }


def time_calls(fn, n: int, warmup: int, before=None) -> dict:
    """Median, p99 and max of ``fn()`` in microseconds (``before()`` is not timed)."""
    _timed_samples(fn, warmup, before)
    return _stats(_timed_samples(fn, n, before))


# ------------------------------------------------------------------ arms and cases
def chain_urdf(num_joints: int) -> str:
    return models.planar_chain_urdf([CHAIN_REACH_M / num_joints] * num_joints)


@contextlib.contextmanager
def arm_model(urdf_text: str | None):
    """Makes the scene (clearance queries) use a generated chain instead of ``scenario.model``.

    The scenario schema names only shipped models; the scaling benchmark
    swaps the arm in for the duration of one construction.
    """
    if urdf_text is None:
        yield
        return

    def add_generated(plant, model="planar7", **_):
        return models.add_arm(plant, urdf_text=urdf_text)

    with mock.patch.object(scene_module, "add_arm", add_generated):
        yield


def controller_plant_for(urdf_text: str | None) -> MultibodyPlant:
    if urdf_text is None:
        return make_controller_plant("planar7")
    plant = MultibodyPlant(0.0)
    models.add_arm(plant, urdf_text=urdf_text)
    plant.Finalize()
    return plant


def start_configuration(num_joints: int) -> np.ndarray:
    """fig8's start for 7 joints; a similar gentle curl for longer chains."""
    if num_joints == 7:
        return np.radians([-1.0, 5, 8, 10, 10, 20, 20])
    return np.full(num_joints, np.radians(92.0 / num_joints))


def obstacles_near_arm(plant, q, count: int) -> list[ObstacleSpec]:
    """``count`` static spheres 50 mm beside points of the arm (inside d_m = 80 mm)."""
    ctx = plant.CreateDefaultContext()
    plant.SetPositions(ctx, q)
    n = plant.num_positions()
    specs = []
    for i in range(count):
        k = n - (i * n) // max(count, 1)  # from the tip towards the base
        frame = plant.GetFrameByName(f"link{k}") if k < n else plant.GetFrameByName("ee")
        X_WF = frame.CalcPoseInWorld(ctx)
        side = 1.0 if i % 2 == 0 else -1.0
        p = X_WF.multiply([0.0, side * (0.05 + 0.002 * i), 0.0])
        specs.append(ObstacleSpec(f"obs{i}", Sphere(0.02), Static([p[0], p[1], 0.0])))
    return specs


class PlannerCase:
    """A planner on a Context with fixed inputs (fig8's parameters and target)."""

    def __init__(
        self, num_joints=7, num_obstacles=0, *, generated=False, law="sta_tanh", form="robust"
    ):
        urdf = chain_urdf(num_joints) if generated else None
        self.plant = controller_plant_for(urdf)
        s = self.s = self.plant.num_positions()
        self.q = start_configuration(s)
        scenario = load_scenario(FIG8)
        scenario.model = "planar7"
        scenario.planner.law = law
        # The avoidance form: robust unless asked (the rows measured before the damper
        # form became the default keep measuring what they did).
        scenario.planner.avoidance_form = form
        scenario.q0_deg = list(np.degrees(self.q))
        scenario.obstacles = obstacles_near_arm(self.plant, self.q, num_obstacles)
        with arm_model(urdf):
            self.avoidance = avoidance_module.make_avoidance(
                scenario.planner, scenario.model, scenario.obstacles, scenario.ee_frame
            )
        self.planner = StapPlanner(
            self.plant, scenario.planner, num_obstacles=num_obstacles, avoidance=self.avoidance
        )
        self.context = self.planner.CreateDefaultContext()
        self.qdot = np.full(s, 0.01)
        self.x_r = np.asarray(scenario.target.motion.position, dtype=float)
        self.obstacles = np.concatenate(
            [np.r_[o.motion.position, np.zeros(3), o.shape.radius_m] for o in scenario.obstacles]
            or [np.zeros(0)]
        )
        assert self.obstacles.size == OBSTACLE_STRIDE * num_obstacles
        p = self.planner
        self._measured = p.GetInputPort("measured_state")
        self._measured.FixValue(self.context, np.r_[self.q, self.qdot])
        p.GetInputPort("target_pose").FixValue(self.context, self.x_r)
        p.GetInputPort("target_velocity").FixValue(self.context, np.zeros(3))
        p.GetInputPort("obstacles").FixValue(self.context, self.obstacles)
        p.GetInputPort("status_valid").FixValue(self.context, [1.0])
        p.ExecuteInitializationEvents(self.context)
        # Mid-motion integrals, so that the law does real work.
        self.zw = np.r_[np.full(s, 0.01), np.full(s, 0.002)]
        self.context.SetContinuousState(self.zw)
        self.context.SetDiscreteState(2, np.r_[np.zeros(2 * s), MODE_PLANNING, 0.0])
        self._state = self.context.Clone().get_mutable_state()

    def nudge(self, i: int):
        """Changes the measured state slightly: the planner's cache is invalid."""
        q = self.q + (1e-9 if i % 2 else 0.0)
        self._measured.FixValue(self.context, np.r_[q, self.qdot])

    def step(self):
        """What the simulator asks of the planner in one period: its periodic update and
        the derivatives of [z, w] (the rates the update holds)."""
        self.planner._update(self.context, self._state)
        self.planner.EvalTimeDerivatives(self.context)

    def maths(self):
        """The same maths on numpy arrays, no framework."""
        s, zw = self.s, self.zw
        return self.planner.plan(
            self.q,
            self.qdot,
            self.x_r,
            np.zeros(3),
            zw[:s],
            zw[s:],
            self.q,
            self.obstacles,
        )


class DiffIkCase:
    """Drake's differential IK on the same arm, state and target (planar velocity rows)."""

    def __init__(self, case: PlannerCase, period_s: float = 0.001):
        self.case = case
        plant = self.plant = case.plant
        self.context = plant.CreateDefaultContext()
        self.frame_E = plant.GetFrameByName("ee")
        s = plant.num_positions()
        params = self.params = DifferentialInverseKinematicsParameters(s, s)
        params.set_time_step(period_s)
        # Planar task: angular z, translational x and y.
        params.set_end_effector_velocity_flag([False, False, True, True, True, False])
        params.set_joint_position_limits(
            (plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits())
        )
        v = plant.GetVelocityUpperLimits()
        params.set_joint_velocity_limits((-v, v))
        x, y, phi = case.x_r
        self.X_WE_desired = RigidTransform(RotationMatrix.MakeZRotation(phi), [x, y, 0.0])
        self.gain = 1.0 / 0.05  # the planner's eta_d as a bandwidth, 1/s

    def step(self, i: int = 0):
        plant, ctx = self.plant, self.context
        plant.SetPositions(ctx, self.case.q + (1e-9 if i % 2 else 0.0))
        plant.SetVelocities(ctx, self.case.qdot)
        X_WE = self.frame_E.CalcPoseInWorld(ctx)
        V = np.zeros(6)
        V[3:] = self.gain * (self.X_WE_desired.translation() - X_WE.translation())
        R = self.X_WE_desired.rotation().multiply(X_WE.rotation().inverse())
        V[:3] = self.gain * R.ToAngleAxis().angle() * R.ToAngleAxis().axis()
        return DoDifferentialInverseKinematics(plant, ctx, V, self.frame_E, self.params)


# ------------------------------------------------------------------ benchmarks
#: The obstacle counts of the damper form's step rows.
DAMPER_OBSTACLES = (1, 4, 16)


def bench_step(num_obstacles: int, n: int, warmup: int, form="robust", step=None) -> dict:
    """The pieces of one planner step with ``num_obstacles`` spheres; ``planner_step``
    is ``step`` (the interleaved rounds' samples, :func:`bench_vs_dik`), not timed again."""
    case = PlannerCase(7, num_obstacles, form=form)
    out = {
        "planner_step": step,
        "planner_maths": time_calls(case.maths, n, warmup),
        "avoidance": case.avoidance is not None,
    }
    if case.avoidance is not None and num_obstacles:
        obstacles = case.obstacles.reshape(-1, OBSTACLE_STRIDE)
        out["avoidance_compute"] = time_calls(
            lambda: case.avoidance.compute(case.q, obstacles), n, warmup
        )
        model = case.avoidance._model
        reach = case.avoidance._reach
        out["clearance_query"] = time_calls(
            lambda: model.closest_points(case.q, obstacles, reach), n, warmup
        )
        out["clearance_query_full"] = time_calls(
            lambda: model.closest_points_full(case.q, obstacles, reach), n, warmup
        )
    return out


def bench_steps(n: int, form: str, interleaved: dict, counts) -> dict:
    """:func:`bench_step` of ``form`` per obstacle count, the step itself from
    ``interleaved`` (:func:`bench_vs_dik`)."""
    out = {}
    for k in counts:
        m = n if k < 16 else max(n // 5, 10)
        step = interleaved[str(k)]["planner_step"]
        out[str(k)] = bench_step(k, m, max(m // 10, 2), form=form, step=step)
    return out


#: Rounds of :func:`bench_vs_dik`.
INTERLEAVED_ROUNDS = 10


def bench_vs_dik(
    n: int, form: str, counts=DAMPER_OBSTACLES, rounds: int = INTERLEAVED_ROUNDS
) -> dict:
    """The planner step of ``form`` with ``counts`` obstacles against Drake's DIK step,
    interleaved.

    Timed one after the other, the two medians met different spells of the machine
    (on a shared virtual machine a slow spell lasts 0.1-1 s): the same code gave a
    4-obstacle ratio of 0.98-1.74 in four runs. Here each of ``rounds`` rounds times
    ``n / rounds`` calls of every case in turn (the order rotated from round to round),
    and the ratio is the median over the rounds of the round's damper median over the
    round's DIK median, with its range over the rounds.
    """
    cases = {str(k): PlannerCase(7, k, form=form) for k in counts}
    dik = DiffIkCase(PlannerCase(7, 0))
    counter = iter(range(10**9))
    fns = {k: (c.step, c.nudge) for k, c in cases.items()}
    fns["dik"] = (lambda: dik.step(next(counter)), None)
    per = max(n // rounds, 5)
    for fn, before in fns.values():  # warm-up
        _timed_samples(fn, max(per // 10, 2), before)
    names = list(fns)
    samples = {k: [] for k in names}
    for r in range(rounds):
        for k in names[r % len(names) :] + names[: r % len(names)]:
            fn, before = fns[k]
            samples[k].append(_timed_samples(fn, per, before))
    dik_medians = np.array([np.median(x) for x in samples["dik"]])
    out = {"rounds": rounds, "drake_diffik": _stats(np.concatenate(samples["dik"]))}
    for k in cases:
        ratios = np.array([np.median(x) for x in samples[k]]) / dik_medians
        out[k] = {
            "planner_step": _stats(np.concatenate(samples[k])),
            "ratio_median": float(np.median(ratios)),
            "ratio_min": float(np.min(ratios)),
            "ratio_max": float(np.max(ratios)),
        }
    return out


def damper_ratios(interleaved: dict) -> dict:
    """The damper step / Drake DIK step, per obstacle count (headline keys), from
    :func:`bench_vs_dik`."""
    out = {}
    for k in DAMPER_OBSTACLES:
        r = interleaved[str(k)]
        out[f"damper_ratio_{k}_obstacles_median"] = r["ratio_median"]
        out[f"damper_ratio_{k}_obstacles_range"] = [r["ratio_min"], r["ratio_max"]]
        out[f"damper_{k}_obstacles_p99_us"] = r["planner_step"]["p99_us"]
    return out


def robust_ratios(interleaved: dict) -> dict:
    """The robust form's step / Drake DIK step (headline keys: 0 obstacles as
    ``ratio_median``, and per obstacle count), from :func:`bench_vs_dik`."""
    r0, dik = interleaved["0"], interleaved["drake_diffik"]
    out = {
        "ratio_median": r0["ratio_median"],
        "ratio_range": [r0["ratio_min"], r0["ratio_max"]],
        "ratio_p99": r0["planner_step"]["p99_us"] / dik["p99_us"],
        "planner_median_us": r0["planner_step"]["median_us"],
        "planner_p99_us": r0["planner_step"]["p99_us"],
        "planner_max_us": r0["planner_step"]["max_us"],
        "diffik_median_us": dik["median_us"],
    }
    for k in DAMPER_OBSTACLES:
        key = "ratio_1_obstacle_median" if k == 1 else f"ratio_{k}_obstacles_median"
        out[key] = interleaved[str(k)]["ratio_median"]
    return out


def run_steps(out: Path, n: int) -> dict:
    """Only the per-step rows (robust and damper, 1 / 4 / 16 obstacles) and Drake's DIK,
    into ``out / results_steps.json``: a quick check, not the full benchmark."""
    out.mkdir(parents=True, exist_ok=True)
    freeze_heap()
    res = {"machine": machine(), "repeats": n}
    res["damper_vs_dik"] = bench_vs_dik(n, "damper")
    res["robust_vs_dik"] = bench_vs_dik(n, "robust", (0, *DAMPER_OBSTACLES))
    res["step"] = bench_steps(n, "robust", res["robust_vs_dik"], DAMPER_OBSTACLES)
    res["damper_step"] = bench_steps(n, "damper", res["damper_vs_dik"], DAMPER_OBSTACLES)
    res["drake_diffik"] = bench_diffik(n, max(n // 10, 2))
    res["headline"] = {
        **robust_ratios(res["robust_vs_dik"]),
        **damper_ratios(res["damper_vs_dik"]),
    }
    _check_finite(res)
    (out / "results_steps.json").write_text(json.dumps(res, indent=2) + "\n")
    return res


def bench_breakdown(n: int, warmup: int) -> dict:
    """Cost of the pieces of one step (7 joints, no obstacles)."""
    from stap_drake.numerics.backend import plan_core, plan_core_function

    case = PlannerCase(7, 0)
    p = case.planner
    task = p.task
    x, J = task.pose_and_jacobian(case.q)
    tb = task.evaluate(case.q, case.x_r, np.zeros_like(case.x_r))
    s = case.s
    args = (tb.e, tb.J, tb.xdot_r, tb.S, case.q, case.qdot, *np.split(case.zw, 2))
    args += (case.q, p._q_lo, p._q_hi, p._v_max, p._a_max, np.zeros((0, s)), np.zeros(0), 0.0)
    args += (p._gains, p._flags)
    reference = plan_core_function("reference")
    from stap_drake.task.chain import chain_kinematics, serial_chain

    chain = serial_chain(p.task.plant, p.task.frame_name)
    X_WE, J6 = np.empty((4, 4)), np.empty((6, s))
    fixed = p._fast
    dv = case._state.get_mutable_discrete_state()
    held = dv.get_mutable_value(2)
    xs, zw = np.r_[case.q, case.qdot], case.zw.copy()
    q_d = case.q.copy()
    state_out = (np.empty(s), np.empty(s), held.copy(), np.empty(p.layout.size))
    # np.zeros(0): the task state of a task without one (planar7 here).
    period_args = (xs, case.x_r, np.zeros(3), np.ones(1), zw, q_d, np.zeros(0), *fixed)
    period_args += (np.zeros((0, s)), np.zeros(0), np.zeros(0), 0.0, 0.0, np.inf)
    period_args += (p._gains, p._flags)

    def compiled_period():
        q_d[:] = case.q  # the same period every call
        return p._period_step(*period_args, state_out[0], *state_out[1:])

    parts = {
        "compiled period (period_step: kinematics, task block, core, commands)": compiled_period,
        "kinematics, compiled serial chain": lambda: chain_kinematics(
            case.q, chain.A, chain.axis, chain.kind, chain.qidx, chain.T_E, X_WE, J6
        ),
        "kinematics (Drake pose + Jacobian)": lambda: task.pose_and_jacobian(case.q),
        "pose error": lambda: task.full_error(case.x_r, x),
        "numeric core, compiled kernel": lambda: plan_core(*args),
        "numeric core, uncompiled (backend: reference)": lambda: reference(*args),
        "framework: read inputs and state": lambda: (
            p._measured.Eval(case.context),
            p.integrals(case.context),
        ),
    }
    return {name: time_calls(fn, n, warmup) for name, fn in parts.items()}


def bench_diffik(n: int, warmup: int) -> dict:
    case = PlannerCase(7, 0)
    dik = DiffIkCase(case)
    result = dik.step()
    counter = iter(range(10**9))
    stats = time_calls(lambda: dik.step(next(counter)), n, warmup)
    stats["status"] = str(result.status)
    return stats


def hardware_step_cost(scenario, seconds: float) -> float:
    """Wall seconds per simulated second of the simulated arm alone (fixed commands)."""
    plant = make_controller_plant(scenario.model)
    hw = make_hardware_interface(scenario.hardware, scenario.model, plant)
    ctx = hw.CreateDefaultContext()
    q0 = initial_positions(scenario)
    hw.set_initial_positions(ctx, q0)
    hw.GetInputPort("arm.position").FixValue(ctx, q0)
    hw.GetInputPort("arm.velocity").FixValue(ctx, np.zeros_like(q0))
    sim = Simulator(hw, ctx)
    sim.Initialize()
    t0 = time.perf_counter()
    sim.AdvanceTo(seconds)
    return (time.perf_counter() - t0) / seconds


def hardware_replay_cost(scenario, log: dict) -> float:
    """Wall seconds per simulated second of the simulated arm alone, replaying the
    commands a closed-loop run sent it (``log["q_d"]``, ``log["qdot_d"]``).

    The arm's SAP step costs more when its commands move than when they are
    constant (more solver iterations), so this is the arm's share of the closed
    loop: the ceiling a planner that cost nothing would reach.
    """
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import Demultiplexer, TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    plant = make_controller_plant(scenario.model)
    t = np.asarray(log["t"], dtype=float)
    s = plant.num_positions()
    commands = np.hstack([log["q_d"], log["qdot_d"]]).T
    traj = PiecewisePolynomial.ZeroOrderHold(
        np.r_[t, t[-1] + 1.0], np.c_[commands, commands[:, -1]]
    )
    builder = DiagramBuilder()
    hw = builder.AddSystem(make_hardware_interface(scenario.hardware, scenario.model, plant))
    source = builder.AddSystem(TrajectorySource(traj))
    demux = builder.AddSystem(Demultiplexer([s, s]))
    builder.Connect(source.get_output_port(), demux.get_input_port())
    builder.Connect(demux.get_output_port(0), hw.GetInputPort("arm.position"))
    builder.Connect(demux.get_output_port(1), hw.GetInputPort("arm.velocity"))
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    hw.set_initial_positions(ctx, initial_positions(scenario))
    sim = Simulator(diagram, ctx)
    sim.Initialize()
    t0 = time.perf_counter()
    sim.AdvanceTo(float(t[-1]))
    return (time.perf_counter() - t0) / float(t[-1])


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


def _profile_shares(stats: pstats.Stats, total_s: float, hardware_s: float) -> dict:
    """Splits profiled wall time by who was called from the framework."""
    planner_fns = ("_update", "DoCalcTimeDerivatives", "_calc_diagnostics", "_initialize")
    # (the last two exist only before the one-evaluation planner; the same list serves both)
    source_fns = ("_calc_pose", "_calc_velocity", "_calc_obstacles")
    planner = source = 0.0
    for (filename, _, name), (_, _, _, cum, _) in stats.stats.items():
        if filename.endswith("planner/system.py") and name in planner_fns:
            planner += cum
        elif filename.endswith("sources/scripted.py") and name in source_fns:
            source += cum
    plant = min(hardware_s, max(total_s - planner - source, 0.0))
    framework = max(total_s - planner - source - plant, 0.0)
    return {
        "planner": planner / total_s,
        "source": source / total_s,
        "plant_and_bus (C++, measured alone)": plant / total_s,
        "framework_and_loggers": framework / total_s,
    }


def bench_closed_loop(path: Path, out: Path, duration_s: float | None, log_period_s) -> dict:
    from stap_drake.simulate import run_scenario

    text = None if duration_s is None else f"{{duration_s: {duration_s}}}"
    scenario = load_scenario(path, scenario_text=text)
    name = path.stem
    result = {"scenario": str(path.relative_to(REPO)), "duration_s": scenario.duration_s}
    runs = {}
    for label, lp in (("log_every_period", None), ("log_every_10ms", log_period_s)):
        kwargs = {} if lp is None else {"log_period_s": lp}
        try:
            summary = run_scenario(scenario, None, progress=False, **kwargs)
        except TypeError:  # run_scenario without log_period_s
            continue
        if label == "log_every_period":
            replay = hardware_replay_cost(scenario, summary["log"])
        runs[label] = {
            "real_time_factor": summary["real_time_factor"],
            "wall_time_s": summary["wall_time_s"],
            "converged": summary.get("converged"),
            "convergence_time_s": summary.get("convergence_time_s"),
            "final_position_error_m": summary.get("final_position_error_m"),
            "null_space_drift_rad": summary.get("null_space_drift_rad"),
        }
    result["runs"] = runs
    # The simulated arm alone (fixed commands), measured right after, in the same process.
    arm_alone = scenario.duration_s / (
        hardware_step_cost(scenario, min(scenario.duration_s, 5.0)) * scenario.duration_s
    )
    result["arm_alone_real_time_factor"] = arm_alone
    result["arm_alone_replayed_commands_real_time_factor"] = 1.0 / replay
    for run_ in runs.values():
        run_["ratio_to_arm_alone"] = run_["real_time_factor"] / arm_alone
        run_["ratio_to_arm_alone_replayed"] = run_["real_time_factor"] * replay

    # Profile (slower than the timed run; only the shares are used).
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    run_scenario(scenario, None, progress=False)
    prof.disable()
    total = time.perf_counter() - t0
    prof.dump_stats(str(out / f"{name}.prof"))
    stats = pstats.Stats(prof)
    hardware_s = hardware_step_cost(scenario, min(scenario.duration_s, 2.0)) * scenario.duration_s
    result["profile"] = {
        "wall_s": total,
        "hardware_alone_wall_s": hardware_s,
        "hardware_alone_real_time_factor": scenario.duration_s / hardware_s,
        "shares": _profile_shares(stats, total, hardware_s),
        "file": f"{name}.prof",
    }
    text_out = io.StringIO()
    pstats.Stats(prof, stream=text_out).sort_stats("tottime").print_stats(25)
    (out / f"{name}_profile.txt").write_text(
        f"cProfile of {result['scenario']} ({scenario.duration_s} s simulated)\n"
        f"shares of wall time: {json.dumps(result['profile']['shares'], indent=2)}\n\n"
        + text_out.getvalue()
    )
    return result


#: Status faults of the "with faults" LCM run (arm-driver options): lost, doubled and
#: reordered messages, a 5 ms delay on every message, a 0.3 s pause and NaN positions.
LCM_FAULTS = ("--drop", "0.1", "--duplicate", "0.05", "--reorder", "0.05", "--delay-s", "0.005")


#: SCHED_FIFO priority of both loops in the real-time LCM runs (0: normal scheduling).
LCM_PRIORITY = 50


def bench_lcm(
    duration_s: float, faults: bool, priority: int = LCM_PRIORITY, scenario_path=FIG8
) -> dict:
    """A scenario (fig8 unless told) over LCM at 1 kHz, real time, against
    ``arm-driver`` in a second process.

    ``priority``: both loops under SCHED_FIFO at this priority (memory locked), as
    on a robot PC (:mod:`stap_drake.hardware.realtime`); 0: normal scheduling.
    """
    import uuid

    from stap_drake.hardware.lcm.factory import make_lcm_run_hooks
    from stap_drake.simulate import run_scenario

    port = 21000 + os.getpid() % 2000 * 2 + int(faults)
    url = f"udpm://239.255.76.67:{port}?ttl=0"
    from stap_drake.hardware.lcm.factory import loopback_works

    if not loopback_works(url):
        return {"skipped": "LCM multicast does not loop back here (ip route 239.0.0.0/8 dev lo)"}
    suffix = uuid.uuid4().hex[:8]
    cmd_ch, st_ch = f"IIWA_COMMAND_{suffix}", f"IIWA_STATUS_{suffix}"
    text = (
        f"{{duration_s: {duration_s}, hardware: !LcmHardware {{lcm_url: '{url}', "
        f"command_channel: {cmd_ch}, status_channel: {st_ch}, "
        f"realtime_priority: {priority}}}}}"
    )
    scenario = load_scenario(Path(scenario_path), scenario_text=text)
    lcm, wait_and_seed = make_lcm_run_hooks(scenario.hardware)
    extra = list(LCM_FAULTS) if faults else []
    if faults:
        extra += ["--pause", f"{0.3 * duration_s}", "0.3", "--nan", f"{0.6 * duration_s}", "0.1"]
    drivers = []

    def before_start(built, context):
        env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        q0 = [str(v) for v in scenario.q0_deg]
        drivers.append(
            subprocess.Popen(
                [sys.executable, "-m", "stap_drake.hardware.arm_driver", "--lcm-url", url]
                + ["--command-channel", cmd_ch, "--status-channel", st_ch]
                + ["--duration", str(duration_s + 30.0), "--q0-deg", *q0, *extra]
                + ["--rt-priority", str(priority)],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env=env,
                cwd=REPO,
            )
        )
        wait_and_seed(built, context)

    try:
        summary = run_scenario(
            scenario, None, realtime=1.0, lcm=lcm, before_start=before_start, progress=False
        )
        # CPU the planner process used per period in the loop: the margin a 1 ms
        # period leaves, independent of what else the machine runs.
        cpu_per_period_us = summary["cpu_time_s"] / (duration_s * 1e3) * 1e6
    finally:
        for d in drivers:
            d.terminate()
            try:
                d.communicate(timeout=10)
            except subprocess.TimeoutExpired:
                d.kill()
                d.communicate()
    keys = (
        "planner_periods",
        "missed_deadlines",
        "missed_deadline_share",
        "max_lateness_s",
        "lateness_p50_s",
        "lateness_p99_s",
        "lateness_p999_s",
        "stale_time_s",
        "rejected_messages",
        "status_age_p99_s",
        "late_episodes",
        "min_clearance_m",
        "collided",
        "tracking_rms_error_m",
    )
    out = {k: summary.get(k) for k in keys}
    out.update(duration_s=duration_s, faults=" ".join(extra) if faults else "none")
    out["scenario"] = Path(scenario_path).stem
    out["avoidance_form"] = scenario.planner.avoidance_form if scenario.obstacles else None
    out["realtime_priority"] = priority
    out["granted"] = fifo_allowed() if priority else False
    out["planner_process_cpu_per_period_us"] = cpu_per_period_us
    return out


def bench_lcm_in_process_of_its_own(
    duration_s: float, faults: bool, priority: int = LCM_PRIORITY, scenario_path=FIG8
) -> dict:
    """:func:`bench_lcm` in a fresh planner process, as a user runs the planner.

    Run inside this process after the other benchmarks, the same measurement
    missed up to 6.8 % of its deadlines where a fresh process missed 0.015 %
    (same faults, same machine, minutes apart): the harness's own history
    (its heap, the profiled runs) is not what a planner process carries.
    """
    bench = str(Path(__file__).resolve().parent)
    code = (
        f"import json, sys; sys.path.insert(0, {bench!r}); import run; "
        f"print(json.dumps(run.bench_lcm({float(duration_s)}, {bool(faults)}, {int(priority)},"
        f" {str(scenario_path)!r})))"
    )
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    with HostSteal() as steal:
        proc = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=REPO
        )
    if proc.returncode != 0:
        raise RuntimeError(f"LCM benchmark process failed: {proc.stderr.strip()[-2000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out.update(steal.result())
    episodes = out.pop("late_episodes", [])
    out.update(steal.around_late_episodes(episodes))
    return out


class HostSteal:
    """CPU time the hypervisor took from this virtual machine while the block ran.

    Linux counts it in the ``steal`` column of ``/proc/stat`` (all CPUs, in
    1/100 s): time a virtual CPU was ready to run and the host ran something
    else. A vCPU stolen for 20 ms stalls whatever runs on it, whatever its
    priority inside the guest. Sampled every 50 ms by a thread of this (idle)
    harness process, beside the LCM run in its own process.
    """

    def __init__(self, period_s: float = 0.05):
        self._period = period_s
        self._samples: list[tuple[float, int]] = []
        self._stop = False

    @staticmethod
    def _read() -> int | None:
        try:
            with open("/proc/stat") as f:
                fields = f.readline().split()
            return int(fields[8]) if len(fields) > 8 else None
        except OSError:
            return None

    def _run(self):
        while not self._stop:
            value = self._read()
            if value is not None:
                self._samples.append((time.monotonic(), value))
            time.sleep(self._period)

    def __enter__(self):
        import threading

        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop = True
        self._thread.join()

    def result(self) -> dict:
        if len(self._samples) < 2:
            return {"host_steal": "not available (/proc/stat has no steal column)"}
        (t0, s0), (t1, s1) = self._samples[0], self._samples[-1]
        windows = [b[1] - a[1] for a, b in zip(self._samples, self._samples[1:], strict=False)]
        return {
            "host_steal_share": (s1 - s0) * 0.01 / max(t1 - t0, 1e-9),
            "host_steal_max_in_50ms_ms": 10.0 * max(windows),
        }

    def around_late_episodes(self, episodes) -> dict:
        """Steal in the sampling windows where the run fell late, against all windows.

        ``episodes``: summary.json's ``late_episodes`` records (``wall_start_s`` on
        the monotonic clock, as the samples; ``late_ticks``). An
        episode is charged the larger steal of the window it started in and the
        one before (a stall at the end of a window shows as lateness in the next).
        """
        if len(self._samples) < 3 or not len(episodes):
            return {}
        times = np.array([t for t, _ in self._samples])
        steal_ms = 10.0 * np.diff([v for _, v in self._samples])
        charged, ticks = [], []
        for episode in episodes:
            wall, n = episode["wall_start_s"], episode["late_ticks"]
            k = int(np.searchsorted(times, wall)) - 1
            if 0 <= k < steal_ms.size:
                charged.append(max(steal_ms[k], steal_ms[k - 1] if k else 0.0))
                ticks.append(n)
        if not charged:
            return {}
        charged, ticks = np.array(charged), np.array(ticks)
        heavy = float(np.percentile(steal_ms, 90))
        # The same charge for any instant: the share of time charged as heavy.
        pair = np.maximum(steal_ms, np.r_[0.0, steal_ms[:-1]])
        return {
            "late_episodes": int(len(episodes)),
            "late_episode_window_steal_median_ms": float(np.median(charged)),
            "all_windows_steal_median_ms": float(np.median(steal_ms)),
            "steal_heavy_window_ms": heavy,
            "missed_ticks_in_steal_heavy_windows_share": float(
                ticks[charged >= heavy].sum() / max(ticks.sum(), 1)
            ),
            "time_in_steal_heavy_windows_share": float(np.mean(pair >= heavy)),
        }


_COMPILE_PROBE = """
import time
from pathlib import Path
from stap_drake.hardware import make_controller_plant
from stap_drake.scenario import load_scenario
scenario = load_scenario(Path("{fig11}"))
scenario.planner.backend = "{backend}"
plant = make_controller_plant(scenario.model)
t0 = time.perf_counter()
# Everything compiled a run loads: the period (kinematics, task block, core) and the
# avoidance (closed-form clearance, stacked rows).
from stap_drake.avoidance.forms import make_avoidance
from stap_drake.planner import StapPlanner
avoidance = make_avoidance(scenario.planner, scenario.model, scenario.obstacles, scenario.ee_frame)
StapPlanner(plant, scenario.planner, num_obstacles=len(scenario.obstacles), avoidance=avoidance)
print(time.perf_counter() - t0)
"""


def bench_compile() -> dict:
    """Planner and avoidance construction (fig11) in fresh processes: compiled backend
    with an empty numba cache (first run: compiles), again (cached), and the uncompiled
    reference (the planner's numerics uncompiled; the avoidance's closed forms still load)."""
    import tempfile

    def probe(backend, cache_dir):
        env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
        env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
        code = _COMPILE_PROBE.format(backend=backend, fig11=FIG11)
        proc = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
        )
        return float(proc.stdout.strip().splitlines()[-1])

    with tempfile.TemporaryDirectory() as cache:
        first = probe("compiled", cache)
        second = probe("compiled", cache)
        reference = probe("reference", cache)
    return {
        "first_run_compile_s": first,
        "cached_start_s": second,
        "reference_start_s": reference,
        "cached_start_added_s": second - reference,
    }


def bench_scaling(joints, obstacles, n: int, warmup: int) -> list[dict]:
    rows = []
    for s in joints:
        for k in obstacles:
            case = PlannerCase(s, k, generated=True)
            stats = time_calls(case.step, n, warmup, before=case.nudge)
            rows.append({"joints": s, "obstacles": k, **stats})
    return rows


def plot_scaling(rows, path: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    joints = sorted({r["joints"] for r in rows})
    obstacles = sorted({r["obstacles"] for r in rows})
    for k in obstacles:
        sel = [r for r in rows if r["obstacles"] == k]
        ax1.plot([r["joints"] for r in sel], [r["median_us"] for r in sel], "o-", label=f"{k} obs")
    for s in joints:
        sel = [r for r in rows if r["joints"] == s]
        ax2.plot([r["obstacles"] for r in sel], [r["median_us"] for r in sel], "o-", label=f"{s} j")
    ax1.set(xlabel="joints", ylabel="planner step, median (µs)", xscale="log", yscale="log")
    ax2.set(xlabel="obstacles", ylabel="planner step, median (µs)")
    for ax in (ax1, ax2):
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("STAP planner step cost (sta_tanh, generated planar chains)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ report
def machine() -> dict:
    info = {"python": platform.python_version(), "platform": platform.platform()}
    try:
        lscpu = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
        for line in lscpu.splitlines():
            key, _, value = line.partition(":")
            if key.strip() in ("Model name", "CPU(s)", "Thread(s) per core"):
                info[key.strip()] = value.strip()
    except (OSError, subprocess.CalledProcessError):
        pass
    try:
        info["drake"] = importlib.metadata.version("drake")
    except importlib.metadata.PackageNotFoundError:
        info["drake"] = "unknown"
    info["load_average_1min"] = os.getloadavg()[0]
    return info


def _fmt(stats) -> str:
    return f"{stats['median_us']:.1f} | {stats['p99_us']:.1f} | {stats['max_us']:.1f}"


def write_markdown(res: dict, path: Path):
    m = res["machine"]
    h = res["headline"]
    c = res["compile"]
    lines = [
        "# Benchmark results",
        "",
        f"Machine: {m.get('Model name', '?')}, {m.get('CPU(s)', '?')} CPUs; "
        f"Python {m['python']}, Drake {m['drake']}; 1-min load average at the start "
        f"{m['load_average_1min']:.1f}."
        + (" **Smoke run: timings are meaningless.**" if res["smoke"] else ""),
        "",
        "## Headline",
        "",
        "- **Ratio planner step / Drake diff IK (median, 0 obstacles, interleaved with DIK in"
        f" {res['robust_vs_dik']['rounds']} rounds as below): {h['ratio_median']:.2f}**"
        f" [{h['ratio_range'][0]:.2f}-{h['ratio_range'][1]:.2f}] (goal <= 0.3); floor"
        f" (Drake pose + Jacobian alone, timed apart): {h['floor_ratio_median']:.2f}.",
        f"- Planner step p50 / p99 / max: {h['planner_median_us']:.1f} / "
        f"{h['planner_p99_us']:.1f} / {h['planner_max_us']:.1f} µs (goal p99 <= 100 µs).",
        f"- Ratio with 1 / 4 / 16 obstacles (interleaved): {h['ratio_1_obstacle_median']:.2f} / "
        f"**{h['ratio_4_obstacles_median']:.2f}** / {h['ratio_16_obstacles_median']:.2f}"
        " (goal with 4: <= 1).",
        "- Damper form, ratio with 1 / 4 / 16 obstacles (interleaved with Drake's DIK in"
        f" {res['damper_vs_dik']['rounds']} rounds; median of the rounds, their range in"
        " brackets): "
        + " / ".join(
            f"{h[f'damper_ratio_{k}_obstacles_median']:.2f}"
            f" [{h[f'damper_ratio_{k}_obstacles_range'][0]:.2f}-"
            f"{h[f'damper_ratio_{k}_obstacles_range'][1]:.2f}]"
            for k in DAMPER_OBSTACLES
        )
        + " (goal <= 0.5 / 1.0 / 2.0); p99 "
        + " / ".join(f"{h[f'damper_{k}_obstacles_p99_us']:.0f}" for k in DAMPER_OBSTACLES)
        + " µs.",
        f"- Kernel compile, first run in a fresh cache: {c['first_run_compile_s']:.2f} s; "
        f"cached start {c['cached_start_s']:.2f} s vs {c['reference_start_s']:.2f} s for the "
        f"uncompiled reference backend (**adds {c['cached_start_added_s']:.2f} s**, goal <= 1 s).",
    ]
    for name, r in res["closed_loop"].items():
        for label, run_ in r.get("runs", {}).items():
            lines.append(
                f"- {name} closed loop ({r['duration_s']} s, {label}): real-time factor "
                f"**{run_['real_time_factor']:.2f}**, **{run_['ratio_to_arm_alone']:.2f}** of the "
                f"simulated arm alone with constant commands "
                f"({r['arm_alone_real_time_factor']:.2f}x), "
                f"{run_['ratio_to_arm_alone_replayed']:.2f} of the arm replaying this run's "
                f"commands ({r['arm_alone_replayed_commands_real_time_factor']:.2f}x)."
            )
    for label, r in res["lcm"].items():
        if "skipped" in r:
            lines.append(f"- LCM {label}: skipped ({r['skipped']}).")
            continue
        lines.append(
            f"- LCM at 1 kHz vs arm-driver, {r.get('scenario', 'fig8')}, "
            f"{r['duration_s']:.0f} s real time, {label}: "
            f"missed **{100 * r['missed_deadline_share']:.3f}%** "
            f"({r['missed_deadlines']} of {r['planner_periods']}); lateness p50 / p99 / max "
            f"{1e3 * r['lateness_p50_s']:.2f} / **{1e3 * r['lateness_p99_s']:.2f}** / "
            f"{1e3 * r['max_lateness_s']:.2f} ms (faults: {r['faults']}; "
            + (
                f"both loops SCHED_FIFO {r['realtime_priority']}"
                if r.get("granted")
                else "normal scheduling"
            )
            + (
                f"; host steal {100 * r['host_steal_share']:.0f} % of a CPU, up to "
                f"{r['host_steal_max_in_50ms_ms']:.0f} ms in 50 ms"
                if "host_steal_share" in r
                else ""
            )
            + "); planner process CPU "
            f"{r.get('planner_process_cpu_per_period_us', float('nan')):.0f} µs per 1 ms period."
            + (
                f" {r['late_episodes']} late episodes; "
                f"{100 * r['missed_ticks_in_steal_heavy_windows_share']:.0f} % of the missed "
                f"periods fell in the {100 * r['time_in_steal_heavy_windows_share']:.0f} % of "
                f"the time charged with the heaviest host steal (>= "
                f"{r['steal_heavy_window_ms']:.0f} ms in 50 ms, the top 10 % of windows); "
                f"median steal where an episode started "
                f"{r['late_episode_window_steal_median_ms']:.0f} ms per 50 ms, over all windows "
                f"{r['all_windows_steal_median_ms']:.0f} ms."
                if "late_episode_window_steal_median_ms" in r and r["steal_heavy_window_ms"] > 0
                else (
                    f" {r['late_episodes']} late episodes; too little steal for a top 10 % of "
                    f"windows; median steal where an episode started "
                    f"{r['late_episode_window_steal_median_ms']:.0f} ms per 50 ms, over all "
                    f"windows {r['all_windows_steal_median_ms']:.0f} ms."
                    if "late_episode_window_steal_median_ms" in r
                    else ""
                )
            )
            + (
                f" Avoidance {r['avoidance_form']}: min clearance "
                f"{1e3 * r['min_clearance_m']:.1f} mm"
                + (
                    f", tracking RMS {1e3 * r['tracking_rms_error_m']:.2f} mm."
                    if r.get("tracking_rms_error_m") is not None
                    else " (too short for a tracking window)."
                )
                if r.get("avoidance_form") and r.get("min_clearance_m") is not None
                else ""
            )
        )
    lines += ["", "## Per call (µs)", "", "| what | median | p99 | max |", "|---|---|---|---|"]
    for k, r in res["step"].items():
        lines.append(
            f"| planner step, sta_tanh, {k} obstacles (interleaved rounds) |"
            f" {_fmt(r['planner_step'])} |"
        )
        lines.append(
            f"| planner maths (no framework), {k} obstacles | {_fmt(r['planner_maths'])} |"
        )
        for key, what in (
            ("avoidance_compute", "avoidance.compute"),
            ("clearance_query", "ClearanceModel.closest_points (compiled closed form)"),
            ("clearance_query_full", "ClearanceModel.closest_points_full (SceneGraph)"),
        ):
            if key in r:
                lines.append(f"| {what}, {k} obstacles | {_fmt(r[key])} |")
    for k, r in res.get("damper_step", {}).items():
        lines.append(
            f"| planner step, damper form, {k} obstacles (interleaved rounds) |"
            f" {_fmt(r['planner_step'])} |"
        )
        lines.append(
            f"| planner maths (no framework), damper form, {k} obstacles |"
            f" {_fmt(r['planner_maths'])} |"
        )
    lines.append(f"| Drake DoDifferentialInverseKinematics | {_fmt(res['drake_diffik'])} |")
    lines.append(
        "| Drake DoDifferentialInverseKinematics, interleaved with the robust steps |"
        f" {_fmt(res['robust_vs_dik']['drake_diffik'])} |"
    )
    lines += [
        "",
        "## Where one step goes (7 joints, 0 obstacles)",
        "",
        "| piece | median | p99 | max |",
        "|---|---|---|---|",
    ]
    for name, r in res["breakdown"].items():
        lines.append(f"| {name} | {_fmt(r)} |")
    if "loop_budget" in res:
        b = res["loop_budget"]
        lines += [
            "",
            "## Where one 1 ms period of the fig8 closed loop goes (µs of CPU)",
            "",
            f"Minimum of three interleaved {b['seconds_each']:g} s runs of each diagram, "
            "this thread's CPU clock (`bench_loop_budget`).",
            "",
            "| part | µs per period |",
            "|---|---|",
        ]
        for what, v in b["budget_us"].items():
            lines.append(f"| {what} | {v:.0f} |")
        lines.append(f"| **the closed loop** | **{b['us_per_period']['closed_loop']:.0f}** |")
    lines += ["", "## Closed-loop profiles", ""]
    for name, r in res["closed_loop"].items():
        if "skipped" in r:
            lines.append(f"- {name}: skipped ({r['skipped']})")
            continue
        prof = r["profile"]
        shares = ", ".join(f"{k} {100 * v:.0f}%" for k, v in prof["shares"].items())
        lines.append(f"- {name} (`{prof['file']}`): {shares}")
        if "profile_before" in r:
            b = r["profile_before"]
            shares = ", ".join(f"{k} {100 * v:.0f}%" for k, v in b["profile"]["shares"].items())
            rtf = ", ".join(f"{k} {v['real_time_factor']:.2f}x" for k, v in b["runs"].items())
            lines.append(
                f"- {name} before (`{b['profile']['file']}`, the pre-kernel planner, recorded "
                f"{b.get('recorded', '?')}, load {b['machine']['load_average_1min']:.1f}): "
                f"{shares}; real-time factor then {rtf}"
            )
    lines += ["", "## Scaling (planner step, median µs)", "", "![scaling](scaling.png)", ""]
    obstacles = sorted({r["obstacles"] for r in res["scaling"]})
    lines.append("| joints | " + " | ".join(f"{k} obs" for k in obstacles) + " |")
    lines.append("|---" * (len(obstacles) + 1) + "|")
    for s in sorted({r["joints"] for r in res["scaling"]}):
        cells = [
            f"{r['median_us']:.0f}"
            for k in obstacles
            for r in res["scaling"]
            if r["joints"] == s and r["obstacles"] == k
        ]
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    path.write_text("\n".join(lines) + "\n")


def _check_finite(obj, where="results"):
    if isinstance(obj, dict):
        for k, v in obj.items():
            _check_finite(v, f"{where}.{k}")
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            _check_finite(v, f"{where}[{i}]")
    elif isinstance(obj, float) and not math.isfinite(obj):
        raise ValueError(f"{where} is not finite: {obj}")


def run(out: Path, smoke: bool, lcm_seconds: float = 60.0) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    n, warmup = (20, 5) if smoke else (3000, 300)
    res = {"smoke": smoke, "machine": machine()}
    res["compile"] = bench_compile()
    # As the real-time runs do (stap_drake.simulate, arm-driver): what is built
    # so far leaves the collector's generations, so that a periodic full
    # collection does not land in a timed step.
    freeze_heap()
    res["damper_vs_dik"] = bench_vs_dik(n, "damper")
    res["robust_vs_dik"] = bench_vs_dik(n, "robust", (0, *DAMPER_OBSTACLES))
    res["step"] = bench_steps(n, "robust", res["robust_vs_dik"], (0, *DAMPER_OBSTACLES))
    res["damper_step"] = bench_steps(n, "damper", res["damper_vs_dik"], DAMPER_OBSTACLES)
    res["breakdown"] = bench_breakdown(n, warmup)
    res["drake_diffik"] = bench_diffik(n, warmup)
    kin = res["breakdown"]["kinematics (Drake pose + Jacobian)"]
    res["headline"] = {
        **robust_ratios(res["robust_vs_dik"]),
        "floor_ratio_median": kin["median_us"] / res["drake_diffik"]["median_us"],
        **damper_ratios(res["damper_vs_dik"]),
    }
    res["closed_loop"] = {}
    for path in (FIG8, FIG11):
        if not path.is_file():
            res["closed_loop"][path.stem] = {"skipped": f"{path.name} not found"}
            continue
        res["closed_loop"][path.stem] = bench_closed_loop(
            path, out, 0.2 if smoke else None, log_period_s=0.01
        )
    if FIG8.is_file():
        res["loop_budget"] = bench_loop_budget(FIG8, 0.2 if smoke else 3.0)
    before = Path(__file__).resolve().parent / "fig8_before.json"
    if before.is_file() and "fig8" in res["closed_loop"]:
        res["closed_loop"]["fig8"]["profile_before"] = json.loads(before.read_text())
    res["lcm"] = {
        "no_faults": bench_lcm_in_process_of_its_own(lcm_seconds, faults=False),
        "status_faults": bench_lcm_in_process_of_its_own(lcm_seconds, faults=True),
        # The same as no_faults at normal priority: what the real-time policy buys.
        "no_faults_normal_priority": bench_lcm_in_process_of_its_own(
            lcm_seconds, faults=False, priority=0
        ),
    }
    if FIG11.is_file():
        # Two moving obstacles, the default (damper) avoidance: the planner's CPU
        # per period when avoidance works, over the whole scripted scenario.
        res["lcm"]["fig11_no_faults"] = bench_lcm_in_process_of_its_own(
            min(lcm_seconds, load_scenario(FIG11).duration_s), faults=False, scenario_path=FIG11
        )
    joints = (7, 14) if smoke else (7, 14, 28, 56)
    obstacles = (0, 1) if smoke else (0, 1, 2, 4, 8, 16)
    res["scaling"] = bench_scaling(joints, obstacles, max(n // 10, 10), max(warmup // 10, 2))
    plot_scaling(res["scaling"], out / "scaling.png")
    _check_finite(res)
    (out / "results.json").write_text(json.dumps(res, indent=2) + "\n")
    write_markdown(res, out / "results.md")
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="a few iterations (CI)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent), help="output folder")
    ap.add_argument(
        "--lcm-seconds",
        type=float,
        default=None,
        help="length of each real-time LCM run (default 60 s; 2 s with --smoke)",
    )
    ap.add_argument(
        "--steps-only",
        type=int,
        default=None,
        metavar="N",
        help="only the per-step rows (robust, damper, Drake DIK; 1/4/16 obstacles), N calls"
        " each, into OUT/results_steps.json",
    )
    args = ap.parse_args(argv)
    if args.steps_only:
        h = run_steps(Path(args.out), args.steps_only)["headline"]
        print(
            f"Drake diff IK {h['diffik_median_us']:.1f} µs; ratio robust / damper, 1 / 4 / 16"
            " obstacles: "
            + " / ".join(
                f"{h['ratio_1_obstacle_median' if k == 1 else f'ratio_{k}_obstacles_median']:.2f}"
                f" / {h[f'damper_ratio_{k}_obstacles_median']:.2f}"
                for k in DAMPER_OBSTACLES
            )
        )
        return 0
    lcm_seconds = args.lcm_seconds if args.lcm_seconds else (2.0 if args.smoke else 60.0)
    res = run(Path(args.out), args.smoke, lcm_seconds)
    h = res["headline"]
    print(
        f"planner step {h['planner_median_us']:.1f} µs median, p99 {h['planner_p99_us']:.1f} µs;"
        f" Drake diff IK {h['diffik_median_us']:.1f} µs; ratio {h['ratio_median']:.2f}"
        f" (floor {h['floor_ratio_median']:.2f}; 4 obstacles {h['ratio_4_obstacles_median']:.2f})"
    )
    for label, r in res["lcm"].items():
        if "skipped" in r:
            print(f"LCM {label}: skipped ({r['skipped']})")
        else:
            print(
                f"LCM {label}: missed {100 * r['missed_deadline_share']:.2f}% of"
                f" {r['planner_periods']} periods, lateness p99 {1e3 * r['lateness_p99_s']:.2f} ms,"
                f" planner CPU {r['planner_process_cpu_per_period_us']:.0f} µs per period"
            )
    for name, r in res["closed_loop"].items():
        for label, run_ in r.get("runs", {}).items():
            print(
                f"{name} {label}: real-time factor {run_['real_time_factor']:.2f}"
                f" ({run_['ratio_to_arm_alone']:.2f} of the arm alone)"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
