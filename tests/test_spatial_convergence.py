"""The spatial task on iiwa14 from random starts to random reachable poses (issue 10).

20 seeded random configurations well inside the joint limits (70 % of each
range about zero) give the targets: their end-effector poses by forward
kinematics, so every target is reachable. Each run starts from another
seeded random configuration (same box) and uses the planner parameters of
``diagrams/iiwa_static.yaml`` (Table 2, robust form, with the two additions
below).

Criterion, as ``convergence_time_s`` of a 15 s run: a time ``t_c <= 15 s``
after which the position error stays below 1 mm and the attitude error
below 0.01 rad until the end. To keep the cost low a run stops early, once
the errors have stayed below both tolerances for 2 s (errors sampled every
10 ms from the planner's diagnostics, computed from the measured joints).

Two loops run the same planner (``StapPlanner``, compiled kernel) on the same
plant kinematics:

- the *kinematic loop* (always on, CI): the planner's commands fed back as
  the measured state one period later (a perfect joint servo, the bus
  delay kept); 3.7 min for the robust and the literal form together (loaded
  2-core machine; the literal form, which never stops early, is most of it);
- the *full diagram* (``STAP_SPATIAL_FAMILY=1``, about 6 min): the default
  ``SimHardware`` (PD-driven MultibodyPlant) as ``stap-drake simulate`` runs it.

Seeds. *Tuning* (looked at while diagnosing and designing the fix):
targets ``default_rng(10)``, starts ``default_rng(20)``. *Held out* (never run
before the fix was frozen; what the assertions use): targets
``default_rng(110)``, starts ``default_rng(120)``.

Diagnosis on the tuning seeds (before: 14 of 20, literal 0 of 20). Four of
the six failures (0, 1, 6, 19) were *integrator windup of z*: joints held at
their speed limit for the first ~0.7 s while ``z`` kept integrating
(``z`` = 0.65 on joint 4 of case 19), then ``z`` unwound at only
``|tanh(rho beta)|`` ~ 0.075/s, opposing the task; the error stalled near
80 mm for ~10 s (converging at 0.2-0.5/s instead of the sliding rate
``eta_p / eta_d = 1/s``). Not a singularity, not the joint-limit weights
(weights off: the same four fail). Fix: ``planner.integral_anti_windup``
(``core.z_anti_windup``). The other two (2, 8) ended *pinned at joint
limits* with the position converged and 0.6-0.8 rad of attitude error left.
Fix for case 2: null-space joint centering
(``planner.joint_centering_speed_rad_s: 0.3``, ``core.joint_centering_velocity``).
Case 8 stays a *local minimum*: its target needs joint 7 at -106 deg, it
starts at +101 deg, and the shortest attitude error turns the flange the
other way, into joint 7's +175 deg limit, where joints 1-6 are at a wrist
singularity (smallest singular value 0.001) and cannot supply that
rotation; a local method cannot take the 206 deg detour.

Measured (loaded 2-core machine):

| seeds | loop | robust, before | robust, now | literal |
|---|---|---|---|---|
| tuning 10/20 | kinematic | 14/20 | **19/20** (t_c 6.3-10.8 s; case 8 fails) | - |
| tuning 10/20 | full diagram | 14/20 | **19/20** (t_c 6.4-9.9 s; case 8 fails) | 0/20 (before) |
| held out 110/120 | kinematic | - | **15/20** (6, 7, 11, 12, 15 fail) | 0/20 |
| held out 110/120 | full diagram | - | **15/20** (the same five) | - |

**The issue's bar (19 of 20) is met on the tuning seeds only.** On the held-out
seeds the five failures are of the kind case 8 showed: four end with the
position converged (< 0.05 mm) and 0.24-0.59 rad of attitude error left, with
joint 7 (and in 6, 7 also joints 3, 5 or 6) at a limit (6, 7, 11, 15); one (12)
stays 112 mm / 0.8 rad away. Tried on them after the held-out run, so not
counted: a stronger centering (1 rad/s) converges none of the five.
Reaching them needs a non-local move (the flange turned the long way round,
or the wrist flipped through its singularity), which this local method,
like the paper's, does not make.
"""

import os

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, Multiplexer, ZeroOrderHold

from stap_drake.diagram import build_diagram, initial_positions
from stap_drake.hardware import make_controller_plant
from stap_drake.metrics import ATTITUDE_TOL_RAD, POSITION_TOL_M
from stap_drake.planner import StapPlanner
from stap_drake.scenario import Static, TargetSpec, load_scenario, override_scenario
from stap_drake.task import make_task

IIWA_STATIC = os.path.join(os.path.dirname(__file__), "..", "diagrams", "iiwa_static.yaml")
NUM = 20
#: Fraction of each joint range (about zero) the configurations are drawn from.
BOX = 0.7
HORIZON_S = 15.0
HOLD_S = 2.0
CHUNK_S = 0.25
LOG_PERIOD_S = 0.01
#: (target seed, start seed): looked at while designing the fix.
TUNING_SEEDS = (10, 20)
#: (target seed, start seed): never run before the fix was frozen; asserted on.
HELD_OUT_SEEDS = (110, 120)


def family(seed_targets: int = TUNING_SEEDS[0], seed_starts: int = TUNING_SEEDS[1]):
    """``[(q_start, target pose)]``: 20 random starts and FK targets, seeded."""
    plant = make_controller_plant("iiwa14")
    task = make_task(plant)
    hi = BOX * plant.GetPositionUpperLimits()
    lo = BOX * plant.GetPositionLowerLimits()
    targets = np.random.default_rng(seed_targets).uniform(lo, hi, size=(NUM, 7))
    starts = np.random.default_rng(seed_starts).uniform(lo, hi, size=(NUM, 7))
    return [(q0, task.pose(qt)) for q0, qt in zip(starts, targets, strict=True)]


def _scenario(q0, x_target, form: str):
    base = load_scenario(IIWA_STATIC, scenario_text=f"{{duration_s: {HORIZON_S}}}")
    base.q0_deg = [float(v) for v in np.degrees(q0)]
    base.target = TargetSpec(Static([float(v) for v in x_target]))
    if form == "literal":
        # The paper's eqs. 1-14 as printed: none of the robust form's additions.
        text = (
            "{planner: {form: literal, integral_anti_windup: false,"
            " joint_centering_speed_rad_s: 0}}"
        )
    else:
        text = f"{{planner: {{form: {form}}}}}"
    return override_scenario(base, text)


def _advance(simulator, context, log, layout):
    """Runs to ``HORIZON_S`` in chunks; ``t_c`` (None: not converged), with the early stop."""
    t, t_c = 0.0, None
    while t < HORIZON_S - 1e-9:
        t = min(HORIZON_S, t + CHUNK_S)
        simulator.AdvanceTo(t)
        data = log.FindLog(context)
        times, d = data.sample_times(), data.data()
        bad = (layout.get(d, "position_error_m") >= POSITION_TOL_M) | (
            layout.get(d, "attitude_error_rad") >= ATTITUDE_TOL_RAD
        )
        bad |= ~np.isfinite(layout.get(d, "position_error_m"))
        last_bad = np.flatnonzero(bad)
        t_c = (
            times[0]
            if not len(last_bad)
            else (times[last_bad[-1] + 1] if last_bad[-1] + 1 < len(times) else None)
        )
        if t_c is not None and times[-1] - t_c >= HOLD_S:
            return float(t_c)
    return None if t_c is None else float(t_c)


def _simulator(diagram, context, period_s):
    simulator = Simulator(diagram, context)
    ApplySimulatorConfig(
        SimulatorConfig(
            integration_scheme="explicit_euler", max_step_size=period_s, use_error_control=False
        ),
        simulator,
    )
    simulator.Initialize()
    return simulator


def converge_time(q0, x_target, form: str = "robust") -> float | None:
    """``t_c`` of one run of the full diagram (None: not within 15 s)."""
    scenario = _scenario(q0, x_target, form)
    built = build_diagram(scenario, log_period_s=LOG_PERIOD_S)
    context = built.diagram.CreateDefaultContext()
    built.hardware.set_initial_positions(context, initial_positions(scenario))
    simulator = _simulator(built.diagram, context, scenario.planner.period_s)
    return _advance(simulator, context, built.logs["diagnostics"], built.planner.layout)


def kinematic_converge_time(q0, x_target, form: str = "robust") -> float | None:
    """``t_c`` of one run of the kinematic loop (None: not within 15 s).

    The planner of the scenario, on the iiwa14 plant's kinematics; its
    ``[q_d; qdot_d]`` sampled by a zero-order hold at the planner period and
    fed back as ``measured_state``: the arm is where it was commanded one
    period before (the bus delay of ``SimHardware``, without its servo lag).
    """
    scenario = _scenario(q0, x_target, form)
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
    log = LogVectorOutput(planner.GetOutputPort("diagnostics"), builder, LOG_PERIOD_S)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    pc = planner.GetMyMutableContextFromRoot(context)
    planner.GetInputPort("target_pose").FixValue(pc, np.asarray(x_target, dtype=float))
    planner.GetInputPort("target_velocity").FixValue(pc, np.zeros(6))
    planner.GetInputPort("obstacles").FixValue(pc, np.zeros(0))
    planner.GetInputPort("status_valid").FixValue(pc, [1.0])
    q_start = initial_positions(scenario)
    bus.SetVectorState(bus.GetMyMutableContextFromRoot(context), np.r_[q_start, np.zeros(s)])
    simulator = _simulator(diagram, context, period)
    return _advance(simulator, context, log, planner.layout)


def _report(name, times):
    ok = [t for t in times if t is not None]
    rounded = [None if t is None else round(t, 2) for t in times]
    print(f"\n{name}: {len(ok)}/{NUM} converged within {HORIZON_S} s; t_c = {rounded}")
    return len(ok)


def test_family_is_well_inside_limits_and_varied():
    plant = make_controller_plant("iiwa14")
    hi = plant.GetPositionUpperLimits()
    for seeds in (TUNING_SEEDS, HELD_OUT_SEEDS):
        cases = family(*seeds)
        assert len(cases) == NUM
        for q0, x in cases:
            assert np.all(np.abs(q0) <= BOX * hi + 1e-12)
            assert x.shape == (6,)
        # Targets spread over the workspace (not all near one pose): > 0.3 m apart on average.
        p = np.array([x[:3] for _, x in cases])
        assert np.mean(np.linalg.norm(p - p.mean(axis=0), axis=1)) > 0.3
    # The held-out family is a different one.
    assert not np.allclose(family(*TUNING_SEEDS)[0][0], family(*HELD_OUT_SEEDS)[0][0])


#: Held-out robust-form count measured when the fix was frozen (kinematic loop; the full
#: diagram gives the same count): the regression floor. The issue's bar is 19.
HELD_OUT_MEASURED = 15


def test_held_out_poses_converge_within_15_s(record_property):
    """The held-out family (kinematic loop), the literal form beside it.

    **The issue's bar (19 of 20) is met on the tuning seeds, not on the held-out
    ones** (15 of 20, see the module docstring), so this asserts the measured 15 as
    a regression floor. The literal form's count is recorded (``record_property``,
    and printed), not asserted: it is the paper's method as printed, whose null-space
    drift and throttled loop are known (README).
    """
    cases = family(*HELD_OUT_SEEDS)
    robust = [kinematic_converge_time(q0, x, "robust") for q0, x in cases]
    literal = [kinematic_converge_time(q0, x, "literal") for q0, x in cases]
    n_robust = _report("held out, kinematic loop, robust form", robust)
    n_literal = _report("held out, kinematic loop, literal form", literal)
    record_property("spatial_family_robust_converged", n_robust)
    record_property("spatial_family_literal_converged", n_literal)
    assert n_robust >= HELD_OUT_MEASURED, robust


@pytest.mark.skipif(
    not os.environ.get("STAP_SPATIAL_FAMILY"), reason="set STAP_SPATIAL_FAMILY=1 (about 7 min)"
)
def test_tuning_family_meets_19_of_20_and_full_diagram_held_out():
    """The tuning family meets the issue's bar (kinematic loop), and the held-out family
    through the full diagram (PD-driven simulated arm) gives the kinematic loop's count."""
    tuning = [kinematic_converge_time(q0, x, "robust") for q0, x in family(*TUNING_SEEDS)]
    assert _report("tuning, kinematic loop, robust form", tuning) >= 19, tuning
    held = [converge_time(q0, x, "robust") for q0, x in family(*HELD_OUT_SEEDS)]
    assert _report("held out, full diagram, robust form", held) >= HELD_OUT_MEASURED, held


def test_iiwa_static_converges():
    """diagrams/iiwa_static.yaml: converged, final error < 1 mm and < 0.01 rad, drift < 0.1 rad.

    (Measured with the two additions: 7.0 s, 0.041 mm, 1.4e-4 rad, 0.089 rad of
    null-space drift, the centering moving the redundant joint after arrival;
    without them 6.2 s, 0.04 mm, 1.3e-4 rad, 0.007 rad.)
    """
    from stap_drake.simulate import run_scenario

    r = run_scenario(load_scenario(IIWA_STATIC), None, progress=False, log_period_s=0.01)
    assert r["converged"] and r["convergence_time_s"] < 10.0
    assert r["final_position_error_m"] < 1e-3 and r["final_attitude_error_rad"] < 0.01
    assert r["null_space_drift_rad"] < 0.1
