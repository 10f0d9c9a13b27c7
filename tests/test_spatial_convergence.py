"""The spatial task on iiwa14 from random starts to random reachable poses (issue 10).

20 seeded random configurations well inside the joint limits (70 % of each
range about zero) give the targets: their end-effector poses by forward
kinematics, so every target is reachable. Each run starts from another
seeded random configuration (same box) and uses the planner parameters of
``diagrams/iiwa_static.yaml`` (Table 2, robust form, with the two additions
and the joint wrap below).

Criterion, as ``convergence_time_s`` of a 15 s run: a time ``t_c <= 15 s``
after which the position error stays below 1 mm and the attitude error
below 0.01 rad until the end. To keep the cost low a run stops early, once
the errors have stayed below both tolerances for 2 s (errors sampled every
10 ms from the planner's diagnostics, computed from the measured joints).

Two loops run the same planner (``StapPlanner``, compiled kernel) on the same
plant kinematics:

- the *kinematic loop* (always on, CI): the planner's commands fed back as
  the measured state one period later (a perfect joint servo, the bus
  delay kept); about 3.5 min for the two CI held-out families, robust and
  literal form (loaded 2-core machine: ~55 s robust and ~45 s literal per
  family);
- the *full diagram* (``STAP_SPATIAL_FAMILY=1``, about 10 min with the other
  held-out and the six looked-at families' kinematic runs): the default
  ``SimHardware`` (PD-driven MultibodyPlant) as ``stap-drake simulate`` runs it.

Seeds. *Looked at* (diagnosed, tuned on, or run after a change, rounds 1-3):
``(10, 20)`` (targets ``default_rng(10)``, starts ``default_rng(20)``) for the
two additions below, ``(110, 120)`` for the attitude branch, and ``(210,
220)``, ``(310, 320)``, ``(410, 420)``, ``(510, 520)`` (held out in round 2)
for the joint wrap. *Held out* (chosen before the joint wrap was frozen and
never run until then; what the assertions use): ``(610, 620)``, ``(710,
720)`` (CI), ``(810, 820)``, ``(910, 920)`` (the opt-in test).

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

Round 2, on ``(110, 120)``: ``attitude_branch: limit_aware``, the long rotation
vector ``-(2 pi - theta) k`` where the DLS prediction of the short one's end
point leaves the limits and the long one's does not, latched
(:mod:`stap_drake.task.spatial`). It converts the failures whose residual
rotation is about the flange axis, but (measured on all six looked-at pairs)
not the others, and on 510/520 case 8 its latch cycles 8 times and breaks a
run the short way converges.

Round 3, on the six looked-at pairs: ``attitude_branch: joint_wrap``. In most
failures left (310/320 cases 6, 15; 510/520 case 8; 110/120 case 11) the
position converges and joint 7 (the flange, +-175 deg) ends at its limit with
0.2-0.6 rad of attitude error about an axis that is *not* the flange's
(``k . a_7`` = -0.63 on 510/520 case 8). That end state is a constrained
minimum of the error with the flange held: the gradient over the other six
joints, ``J_1..6^T e``, vanishes with ``e != 0``, so their Jacobian has lost
rank (smallest singular value 0 there) and the residual lies in the lost
direction; no rotation vector about ``k``, short or long, leads out. Unbounded
damped Newton from those end states converges (residual 1e-16) with joint 7
past its limit (-200.8 deg on 510/520 case 8) and every other joint inside,
so the same pose with joint 7 one turn round (+159.2 deg) is reachable. The
joint wrap detects this from the one-step DLS prediction (short end point out
of the limits by > 0.1 rad, the flange or base joint within 0.2 rad of the
limit it crosses, the end point with that joint wrapped by 2 pi inside) and
moves the target along that joint's orbit (a spin about its axis at 75 % of
its speed limit) until it has gone round; the derivation is in
:mod:`stap_drake.task.spatial`. Measured there: 310/320 case 6 converges at
10.5 s (was 0.22 rad left), 110/120 case 12 (joint 1 blocked at -170 deg) at
12.4 s. A first version that started the wrap wherever the prediction
allowed it (not only for a blocked joint) fixed these too but failed six runs
that limit_aware converges, with wraps started far from the target (108 of
120); the 0.2 rad gate, added on the looked-at pairs and then frozen, brings
four of those six back (112 of 120).

What fails now (robust form, ``joint_wrap``; none of these starts a wrap):

- *more than one joint blocked*, so that no single wrap clears the
  prediction: 310/320 cases 3 and 18, 210/220 case 6, 410/420 case 8, 510/520
  cases 4 and 7, 110/120 case 7; held out 710/720 case 16, 810/820 case 18,
  910/920 cases 6, 7 and 18 (joints 5 and 7, 3 and 5, 1 and 3 at their limits,
  0.1-1.8 rad left). Wrapping a middle joint, or a wrist flip, is a non-local
  move this local method (like the paper's) does not make;
- *slow*: held out 610/620 cases 7 and 9, 710/720 case 6: nothing at a limit
  at 15 s, the position converged and 0.02-0.04 rad of attitude error still
  closing (two of them with joints 1 and 7 within 4 deg of their limits,
  where the joint-limit weights slow them);
- *pinned far from the target*: 710/720 case 11 (joints 4 and 6 at their
  limits, 937 mm), 10/20 case 8 (joints 1 and 7 near theirs).

Measured (loaded 2-core machine; kinematic loop unless said; failing cases in
brackets; ``shortest`` and ``limit_aware`` are the robust form with those
branches, as before rounds 2 and 3):

| seeds | role | shortest | limit_aware | joint_wrap | t_c now (s) | literal |
|---|---|---|---|---|---|---|
| 10/20 | looked at | 19/20 [8] | 19/20 [8] | 19/20 [8] | 6.2-10.8 | 1/20 |
| 110/120 | looked at | 15/20 | 18/20 [11, 12] | 19/20 [7] | 6.3-12.4 | 0/20 |
| 210/220 | looked at | 18/20 [6, 14] | 19/20 [6] | 19/20 [6] | 7.1-10.2 | 0/20 |
| 310/320 | looked at | 15/20 | 16/20 [3, 6, 15, 18] | 18/20 [3, 18] | 6.8-10.5 | 0/20 |
| 410/420 | looked at | 19/20 [8] | 19/20 [8] | 19/20 [8] | 6.6-14.3 | - |
| 510/520 | looked at | 18/20 [4, 11] | 18/20 [4, 8] | 18/20 [4, 7] | 6.7-11.4 | - |
| 610/620 | held out | 18/20 [7, 9] | 16/20 [1, 7, 9, 17] | 18/20 [7, 9] | 6.9-12.3 | 0/20 |
| 710/720 | held out | 16/20 [6, 11, 16, 17] | 16/20 (same) | 17/20 [6, 11, 16] | 6.8-11.3 | 0/20 |
| 810/820 | held out | 16/20 [7, 8, 17, 18] | 19/20 [17] | 19/20 [18] | 6.9-11.0 | 0/20 |
| 910/920 | held out | 16/20 [2, 6, 7, 18] | 17/20 [2, 7, 18] | 17/20 [6, 7, 18] | 5.5-11.1 | 0/20 |

Full diagram (PD-driven arm), spot checks of wrap runs: 310/320 cases 6 and
15, 110/120 case 12 converge at 10.5, 8.39 and 12.55 s (kinematic loop 10.5,
8.39, 12.36 s).

**The issue's bar (19 of 20) is met on one of the four held-out families
(810/820) and not on the other three (18, 17, 17 of 20): 71 of 80 held out
together** (limit_aware 68, shortest 66, literal 0). On the held-out pairs
the joint wrap's failures are a subset of the short branch's on every pair
(it converts 710/720 case 17, 810/820 cases 7, 8, 17 and 910/920 case 2 and
breaks none of them); against limit_aware it converts five runs and breaks
two (810/820 case 18, 910/920 case 6). The literal form (the paper's eqs.
1-14, with none of the robust form's additions) converges 0 of 80 held out.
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
#: (target seed, start seed) pairs looked at while designing the fixes (rounds 1-3):
#: diagnosed, tuned on, or run after a change was landed.
TUNING_SEEDS = ((10, 20), (110, 120), (210, 220), (310, 320), (410, 420), (510, 520))
#: (target seed, start seed) pairs chosen before the joint wrap (round 3) was frozen and
#: never run until then; what the assertions use: these two in CI, ...
HELD_OUT_SEEDS = ((610, 620), (710, 720))
#: ... and these two as well in the opt-in test.
HELD_OUT_EXTRA = ((810, 820), (910, 920))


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
    every = TUNING_SEEDS + HELD_OUT_SEEDS + HELD_OUT_EXTRA
    for seeds in every:
        cases = family(*seeds)
        assert len(cases) == NUM
        for q0, x in cases:
            assert np.all(np.abs(q0) <= BOX * hi + 1e-12)
            assert x.shape == (6,)
        # Targets spread over the workspace (not all near one pose): > 0.3 m apart on average.
        p = np.array([x[:3] for _, x in cases])
        assert np.mean(np.linalg.norm(p - p.mean(axis=0), axis=1)) > 0.3
    # The ten families are different ones.
    firsts = [family(*seeds)[0][0] for seeds in every]
    for i in range(len(firsts)):
        for j in range(i):
            assert not np.allclose(firsts[i], firsts[j])


#: Robust-form counts of the held-out families measured once the joint wrap was frozen
#: (kinematic loop, their first run): the regression floors. The issue's bar is 19 of 20.
HELD_OUT_MEASURED = {(610, 620): 18, (710, 720): 17, (810, 820): 19, (910, 920): 17}
#: The looked-at families' counts (kinematic loop), asserted in the opt-in test.
TUNING_MEASURED = {
    (10, 20): 19,
    (110, 120): 19,
    (210, 220): 19,
    (310, 320): 18,
    (410, 420): 19,
    (510, 520): 18,
}


def test_held_out_poses_converge_within_15_s(record_property):
    """Two of the four held-out families (kinematic loop), the literal form beside them.

    **The issue's bar (19 of 20) is not met here: 18 of 20 (610/620) and 17 of 20
    (710/720)**; of the four held-out families only 810/820 reaches it (71 of 80
    together, see the module docstring). This asserts the measured counts as
    regression floors. The literal form's counts are recorded (``record_property``,
    and printed), not asserted: it is the paper's method as printed, whose
    null-space drift and throttled loop are known (README).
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
    not os.environ.get("STAP_SPATIAL_FAMILY"), reason="set STAP_SPATIAL_FAMILY=1 (about 10 min)"
)
def test_tuning_families_and_full_diagram_held_out():
    """The other two held-out families and the looked-at ones (kinematic loop), and a
    held-out family through the full diagram (PD-driven simulated arm) at least at the
    kinematic loop's count."""
    for seeds in HELD_OUT_EXTRA:
        times = [kinematic_converge_time(q0, x, "robust") for q0, x in family(*seeds)]
        n = _report(f"held out {seeds[0]}/{seeds[1]}, kinematic loop, robust form", times)
        assert n >= HELD_OUT_MEASURED[seeds], (seeds, times)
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
    without them 6.2 s, 0.04 mm, 1.3e-4 rad, 0.007 rad. Neither the limit-aware
    attitude branch nor the joint wrap starts here: the same 7.04 s and 0.0888 rad.)
    """
    from stap_drake.simulate import run_scenario

    r = run_scenario(load_scenario(IIWA_STATIC), None, progress=False, log_period_s=0.01)
    assert r["converged"] and r["convergence_time_s"] < 10.0
    assert r["final_position_error_m"] < 1e-3 and r["final_attitude_error_rad"] < 0.01
    assert r["null_space_drift_rad"] < 0.1
