"""The spatial task on iiwa14 from random starts to random reachable poses (issue 10).

20 seeded random configurations well inside the joint limits (70 % of each
range about zero) give the targets: their end-effector poses by forward
kinematics, so every target is reachable. Each run starts from another
seeded random configuration (same box) and uses the planner parameters of
``diagrams/iiwa_static.yaml`` (Table 2, robust form, with the two additions
and the attitude branch below).

Criterion, as ``convergence_time_s`` of a 15 s run: a time ``t_c <= 15 s``
after which the position error stays below 1 mm and the attitude error
below 0.01 rad until the end. To keep the cost low a run stops early, once
the errors have stayed below both tolerances for 2 s (errors sampled every
10 ms from the planner's diagnostics, computed from the measured joints).

Two loops run the same planner (``StapPlanner``, compiled kernel) on the same
plant kinematics:

- the *kinematic loop* (always on, CI): the planner's commands fed back as
  the measured state one period later (a perfect joint servo, the bus
  delay kept); about 3.2 min for both held-out families, robust and literal
  form (loaded 2-core machine: ~50 s robust and ~45 s literal per family);
- the *full diagram* (``STAP_SPATIAL_FAMILY=1``, about 5 min with the two
  tuning families' kinematic runs): the default ``SimHardware`` (PD-driven
  MultibodyPlant) as ``stap-drake simulate`` runs it.

Seeds. *Tuning* (looked at while diagnosing and designing the fixes):
``(10, 20)`` (targets ``default_rng(10)``, starts ``default_rng(20)``) for the
two additions below, and ``(110, 120)``, held out in that round and looked at
since, for the attitude branch. *Held out* (chosen before the attitude branch
was designed, never run until it was frozen; what the assertions use):
``(210, 220)`` and ``(310, 320)``.

Round 1, on ``(10, 20)`` (before: 14 of 20, literal 0 of 20). Four of the six
failures (0, 1, 6, 19) were *integrator windup of z*: joints held at their
speed limit for the first ~0.7 s while ``z`` kept integrating (``z`` = 0.65
on joint 4 of case 19), then ``z`` unwound at only ``|tanh(rho beta)|`` ~
0.075/s, opposing the task; the error stalled near 80 mm for ~10 s. Not a
singularity, not the joint-limit weights (weights off: the same four fail).
Fix: ``planner.integral_anti_windup`` (``core.z_anti_windup``). The other two
(2, 8) ended *pinned at joint limits* with the position converged and
0.6-0.8 rad of attitude error left. Fix for case 2: null-space joint
centering (``planner.joint_centering_speed_rad_s: 0.3``,
``core.joint_centering_velocity``).

Round 2, on ``(110, 120)`` (15 of 20 then; 6, 7, 11, 12, 15 failed). Four of
the five ended with the position converged (< 0.05 mm), 0.24-0.59 rad of
attitude error and joint 7 (the flange, +-175 deg) at its limit: the error
is the rotation vector of ``R_r R^T`` the short way (angle <= pi), which
turns the flange into that limit, while the target, reached the other way
round, has joint 7 inside its range. Fix: ``planner.attitude_branch:
limit_aware`` (:mod:`stap_drake.task.spatial` has the derivation): the long
rotation vector ``-(2 pi - theta) k`` where the DLS prediction of the short
one's end point leaves the limits by > 0.1 rad and the long one's stays
inside, latched (a stateless choice slid on its switching surface: 8-142
switches a run) until the long branch has become the short one (past pi) or
its end point leaves the limits. Measured on ``(110, 120)``: 6, 7 and 15
converge (2-6 latch switches a run, at most 3 on/off cycles); 11 and 12 still
fail. Elsewhere on the tuning seeds: 2 switches (one on/off) in three of the
other 34 converging runs, none in the rest.

What fails now, on all four families (robust form, limit-aware branch):

- *flange, not predicted* (tuning 10/20 case 8, 110/120 case 11; held out
  310/320 cases 6, 15, 18): the position converged, 0.22-0.63 rad of
  attitude error left, joint 7 at its limit, but the residual rotation is
  mostly *not* about the flange axis (``k . a_7`` = -0.26 to -0.5 held out,
  0.22 on case 8) and the wrist is near a singularity, so the linear
  prediction of the 6 rad long rotation sends other joints far past their
  limits (violation 4.7-11.6 rad) and the branch stays short. Reaching them
  needs the wrist flipped, a non-local move this local method (like the
  paper's) does not make;
- *pinned at the base* (tuning 110/120 case 12: 112-127 mm and
  0.8-1 rad; held out 210/220 case 6: 256 mm, 0.93 rad; 310/320 case 3:
  0.35 mm, 0.34 rad): joint 1 (and 3) held at its +-170 deg limit (at the
  end in the two held-out runs). Case 12: joint 1 at -170 deg from 5 s to 13 s with the error near
  400-550 mm (the straight-line approach asks the base to turn through its
  limit; the target's joint 1 is at -63 deg, the other way round); it leaves
  the limit at 13 s and is still closing (127 mm) at 15 s. Not an attitude
  branch matter.

Measured (loaded 2-core machine; failing cases in brackets; "shortest" is the
robust form with ``attitude_branch: shortest``, as before round 2; on the
held-out seeds it was measured after the freeze, as a baseline):

| seeds | role | loop | shortest | limit_aware (now) | t_c now (s) | literal |
|---|---|---|---|---|---|---|
| 10/20 | tuning | kinematic | 19/20 [8] | **19/20** [8] | 6.3-10.8 | 1/20 |
| 10/20 | tuning | full diagram | 19/20 [8] | **19/20** [8] | 6.3-9.9 | 0/20 |
| 110/120 | tuning | kinematic | 15/20 [6, 7, 11, 12, 15] | **18/20** [11, 12] | 6.3-11.8 | 0/20 |
| 110/120 | tuning | full diagram | 15/20 (same five) | **18/20** [11, 12] | 6.3-11.8 | - |
| 210/220 | held out | kinematic | 18/20 [6, 14] | **19/20** [6] | 7.1-10.5 | 0/20 |
| 210/220 | held out | full diagram | - | **19/20** [6] | 7.1-10.6 | - |
| 310/320 | held out | kinematic | 15/20 [3,6,15,16,18] | **16/20** [3,6,15,18] | 6.9-10.0 | 0/20 |
| 310/320 | held out | full diagram | - | **16/20** (same four) | 6.9-10.0 | - |
| 410/420 | held out, late | kinematic | 19/20 [8] | **19/20** [8] | 6.6-14.3 | - |
| 510/520 | held out, late | kinematic | 18/20 [4, 11] | **18/20** [4, 8] | 6.7-10.4 | - |

**The issue's bar (19 of 20) is met on one held-out family (210/220) and not
on the other (310/320: 16 of 20); 35 of 40 held out together.** The branch
converts one failure in each (210/220 case 14, 310/320 case 16) and breaks
none there. "Held out, late": two more pairs chosen and first run after the
test was landed (kinematic loop only, not asserted): 19 and 18 of 20, as
without the branch; on 510/520 it converts case 11 but **breaks case 8**
(shortest: 8.4 s; limit-aware: 16 latch switches, 8 on/off cycles as the long
branch's predicted end point crosses the 0.1 rad release band, and it ends
with joint 7 at its limit and 0.29 rad left). All six never-tuned families
together: 72 of 80 with the branch, 70 of 80 without. The literal form (the paper's eqs. 1-14, with
none of the robust form's additions) converges 0 of 40 held out.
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
#: (target seed, start seed) pairs looked at while designing the fixes: (10, 20) for
#: the two additions, (110, 120) (held out then) for the attitude branch.
TUNING_SEEDS = ((10, 20), (110, 120))
#: (target seed, start seed) pairs chosen before the attitude branch was designed and
#: never run until it was frozen; what the assertions use.
HELD_OUT_SEEDS = ((210, 220), (310, 320))


def family(seed_targets: int = 10, seed_starts: int = 20):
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
            " joint_centering_speed_rad_s: 0, attitude_branch: shortest}}"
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
    for seeds in TUNING_SEEDS + HELD_OUT_SEEDS:
        cases = family(*seeds)
        assert len(cases) == NUM
        for q0, x in cases:
            assert np.all(np.abs(q0) <= BOX * hi + 1e-12)
            assert x.shape == (6,)
        # Targets spread over the workspace (not all near one pose): > 0.3 m apart on average.
        p = np.array([x[:3] for _, x in cases])
        assert np.mean(np.linalg.norm(p - p.mean(axis=0), axis=1)) > 0.3
    # The four families are different ones.
    firsts = [family(*seeds)[0][0] for seeds in TUNING_SEEDS + HELD_OUT_SEEDS]
    for i in range(len(firsts)):
        for j in range(i):
            assert not np.allclose(firsts[i], firsts[j])


#: Robust-form counts of the held-out families measured when the attitude branch was
#: frozen (kinematic loop): the regression floors. The issue's bar is 19 of 20.
HELD_OUT_MEASURED = {(210, 220): 19, (310, 320): 16}
#: The tuning families' counts (kinematic loop), asserted in the slow test.
TUNING_MEASURED = {(10, 20): 19, (110, 120): 18}


def test_held_out_poses_converge_within_15_s(record_property):
    """The two held-out families (kinematic loop), the literal form beside them.

    **The issue's bar (19 of 20) is met on one held-out family (210/220: 19 of 20)
    and not on the other (310/320: 16 of 20)**, 35 of 40 together (see the module
    docstring); this asserts the measured counts as regression floors. The literal
    form's counts are recorded (``record_property``, and printed), not asserted: it
    is the paper's method as printed, whose null-space drift and throttled loop are
    known (README).
    """
    total = 0
    for seeds in HELD_OUT_SEEDS:
        cases = family(*seeds)
        robust = [kinematic_converge_time(q0, x, "robust") for q0, x in cases]
        literal = [kinematic_converge_time(q0, x, "literal") for q0, x in cases]
        name = f"held out {seeds[0]}/{seeds[1]}, kinematic loop"
        n_robust = _report(f"{name}, robust form", robust)
        n_literal = _report(f"{name}, literal form", literal)
        record_property(f"spatial_family_{seeds[0]}_robust_converged", n_robust)
        record_property(f"spatial_family_{seeds[0]}_literal_converged", n_literal)
        assert n_robust >= HELD_OUT_MEASURED[seeds], (seeds, robust)
        total += n_robust
    record_property("spatial_family_held_out_robust_converged", total)


@pytest.mark.skipif(
    not os.environ.get("STAP_SPATIAL_FAMILY"), reason="set STAP_SPATIAL_FAMILY=1 (about 5 min)"
)
def test_tuning_families_and_full_diagram_held_out():
    """The tuning families' counts (kinematic loop), and a held-out family through the
    full diagram (PD-driven simulated arm) at least at the kinematic loop's count."""
    for seeds in TUNING_SEEDS:
        times = [kinematic_converge_time(q0, x, "robust") for q0, x in family(*seeds)]
        n = _report(f"tuning {seeds[0]}/{seeds[1]}, kinematic loop, robust form", times)
        assert n >= TUNING_MEASURED[seeds], (seeds, times)
    seeds = HELD_OUT_SEEDS[0]
    held = [converge_time(q0, x, "robust") for q0, x in family(*seeds)]
    name = f"held out {seeds[0]}/{seeds[1]}, full diagram, robust form"
    assert _report(name, held) >= HELD_OUT_MEASURED[seeds], held


def test_iiwa_static_converges():
    """diagrams/iiwa_static.yaml: converged, final error < 1 mm and < 0.01 rad, drift < 0.1 rad.

    (Measured with the two additions: 7.0 s, 0.041 mm, 1.4e-4 rad, 0.089 rad of
    null-space drift, the centering moving the redundant joint after arrival;
    without them 6.2 s, 0.04 mm, 1.3e-4 rad, 0.007 rad. The limit-aware attitude
    branch never switches here: the same 7.04 s and 0.0888 rad with it on.)
    """
    from stap_drake.simulate import run_scenario

    r = run_scenario(load_scenario(IIWA_STATIC), None, progress=False, log_period_s=0.01)
    assert r["converged"] and r["convergence_time_s"] < 10.0
    assert r["final_position_error_m"] < 1e-3 and r["final_attitude_error_rad"] < 0.01
    assert r["null_space_drift_rad"] < 0.1
