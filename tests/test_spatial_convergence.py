"""The spatial task on iiwa14 from random starts to random reachable poses (issue 10).

20 seeded random configurations well inside the joint limits (70 % of each
range about zero) give the targets: their end-effector poses by forward
kinematics, so every target is reachable. Each run starts from another
seeded random configuration (same box) and uses the planner parameters of
``diagrams/iiwa_static.yaml`` (Table 2, robust form, with the two additions,
the joint flip and the error-scaled damping below).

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

Seeds. *Looked at* (diagnosed, tuned on, or run after a change, rounds 1-4):
``(10, 20)`` (targets ``default_rng(10)``, starts ``default_rng(20)``) for the
two additions below, ``(110, 120)`` for the attitude branch, ``(210,
220)``, ``(310, 320)``, ``(410, 420)``, ``(510, 520)`` (held out in round 2)
for the joint wrap, and ``(610, 620)`` .. ``(910, 920)`` (held out in round 3)
for the joint flip and the error-scaled damping (round 4). *Held out* (chosen
before round 4 was frozen and never run until then; what the assertions use):
``(1010, 1020)``, ``(1210, 1220)`` (CI), ``(1310, 1320)``, ``(1410, 1420)``
(the opt-in test).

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

Round 3 left (robust form, ``joint_wrap``; none of these starts a wrap): *more
than one joint blocked* (310/320 cases 3 and 18, 210/220 case 6, 410/420 case 8,
510/520 cases 4 and 7, 110/120 case 7, 710/720 case 16, 810/820 case 18, 910/920
cases 6, 7 and 18: joints 5 and 7, 3 and 5, 1 and 3 at their limits, 0.1-1.8 rad
left, the arm at rest); *slow* (610/620 cases 7 and 9, 710/720 case 6: the position
converged, 0.02-0.04 rad still closing at 15 s); *pinned far from the target*
(710/720 case 11, 937 mm; 10/20 case 8).

Round 4, on the ten looked-at pairs (610/620 .. 910/920 were the held-out pairs of
round 3 and are looked at now). *Blocked pairs*: 5-7, 3-5 and 1-3 are the outer
joints of the iiwa's spherical triples (wrist, elbow, shoulder), and a triple has a
second configuration of the same pose, ``(q_a -+ pi, -q_b, q_c -+ pi)``. From the
pinned end states of 11 failures, restarting at the flip with the most margin
converged in 10 (2.4-7.9 s). ``attitude_branch: joint_flip`` makes that move as a
tracking problem (:mod:`stap_drake.task.spatial`). Two things were needed on the
looked-at pairs. (a) A first version started wherever the wrap's test failed; it
started flips during the approach (joints at 0.4-2.2 rad/s, the prediction failing
in passing) and lost five runs that converge without it (186 of 200). The flip now
starts only on an arm at rest (every joint < 0.05 rad/s; the pinned states sit at
< 0.01 rad/s). (b) The arm did not follow the flip: the task alone leaves the
null-space motion to the joint-limit weights, which hold the joints near a limit,
exactly the ones the flip turns (810/820 case 18: joint 5 went 163 -> 154 deg where the
path asks for -17 deg). The path's joint velocity and a pull towards it now go to the
null space (``v_ref``), so ``J* J qdot + (I - J* J) qdot`` follows it (189 of 200).
*Slow runs*: the attitude error left lies along the weakest direction of ``Js
W^-1/2`` (singular value 0.02-0.05 with joints 1 and 7 weighted up near their
limits; 710/720 case 6: 0.029), where ``lambda^2 = 0.01`` leaves 5-19 % of the
undamped rate. ``damping: error_scaled`` (``lambda^2 min(1, |alpha| / epsilon)``;
:func:`stap_drake.numerics.linalg.error_scaled_damping`) keeps Table 2's damping for large errors
and lets it vanish with the error (191 of 200 with both).

What fails now (robust form, ``joint_flip`` and ``error_scaled``): pinned with no
flip that clears the prediction (510/520 case 4: joint 6 at its limit, which the wrist
flip negates; 710/720 case 16: joint 2 at its limit; 10/20 case 8; 210/220 case 6 and
710/720 case 11, far from the target); 610/620 case 9 (joints 3 and 7 within 2 deg of
their limits, 0.013 rad left, below the wrap's 0.1 rad margin); a flip started late or
not followed (510/520 case 7, started at 9.6 s; 310/320 case 7, an elbow flip through
the stretched elbow, where the carried error may be out of reach: the one looked-at
run the joint wrap converges and the flip loses). On the held-out pairs:
1210/1220 case 0 and 1310/1320 case 13 (both also fail with ``joint_wrap``).

Measured (loaded 2-core machine; kinematic loop unless said; failing cases in
brackets; ``shortest`` and ``limit_aware`` are the robust form with those
branches, as before rounds 2 and 3; ``joint_wrap`` as before round 4, with constant
damping; ``joint_flip`` with ``damping: error_scaled``, the default of
``diagrams/iiwa_static.yaml`` now; ``tuning*``: held out in round 3):

| seeds | role | shortest | limit_aware | joint_wrap | joint_flip | t_c now (s) | literal |
|---|---|---|---|---|---|---|---|
| 10/20 | tuning | 19/20 | 19/20 | 19/20 [8] | 19/20 [8] | 6.2-12.0 | 1/20 |
| 110/120 | tuning | 15/20 | 18/20 | 19/20 [7] | 20/20 | 6.2-13.5 | 0/20 |
| 210/220 | tuning | 18/20 | 19/20 | 19/20 [6] | 19/20 [6] | 7.0-10.2 | 0/20 |
| 310/320 | tuning | 15/20 | 16/20 | 18/20 [3,18] | 18/20 [3,7] | 6.6-10.0 | 0/20 |
| 410/420 | tuning | 19/20 | 19/20 | 19/20 [8] | 20/20 | 6.6-14.4 | - |
| 510/520 | tuning | 18/20 | 18/20 | 18/20 [4,7] | 18/20 [4,7] | 6.7-10.9 | - |
| 610/620 | tuning* | 18/20 | 16/20 | 18/20 [7,9] | 19/20 [9] | 6.6-11.8 | 0/20 |
| 710/720 | tuning* | 16/20 | 16/20 | 17/20 [6,11,16] | 18/20 [11,16] | 6.8-11.2 | 0/20 |
| 810/820 | tuning* | 16/20 | 19/20 | 19/20 [18] | 20/20 | 6.9-10.8 | 0/20 |
| 910/920 | tuning* | 16/20 | 17/20 | 17/20 [6,7,18] | 20/20 | 5.6-12.5 | 0/20 |
| 1010/1020 | held out | - | - | 19/20 [17] | 20/20 | 5.8-10.0 | 0/20 |
| 1210/1220 | held out | - | - | 18/20 [0,5] | 19/20 [0] | 6.8-11.4 | 0/20 |
| 1310/1320 | held out | - | - | 16/20 [0,3,9,13] | 19/20 [13] | 6.5-10.1 | 0/20 |
| 1410/1420 | held out | - | - | 18/20 [0,5] | 20/20 | 6.6-13.3 | 0/20 |

Full diagram (PD-driven arm, round 4): held out 1010/1020 20 of 20 (each t_c within
0.15 s of the kinematic loop's); flip runs 910/920 cases 6, 7, 18 and 810/820 case 18
converge at 9.74, 11.97, 12.46 and 8.54 s (kinematic loop 9.77, 11.91, 12.51, 8.54 s).
Round 3's spot checks of wrap runs: 310/320 cases 6 and 15, 110/120 case 12 at 10.5,
8.39 and 12.55 s.

**Held out (round 4): 20, 19, 19 and 20 of 20 (78 of 80) with ``joint_flip``; the
issue's bar (19 of 20) is met on all four fresh pairs.** ``joint_wrap`` on the same
pairs: 19, 18, 16, 18 (71 of 80); the literal form (the paper's eqs. 1-14, with none
of the robust form's additions) 0 of 80. The joint flip's failures are a subset of
the joint wrap's on every held-out pair.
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
from stap_drake.scenario import load_scenario, override_scenario
from stap_drake.sources.config import Static, TargetSpec
from stap_drake.task import make_task

IIWA_STATIC = os.path.join(os.path.dirname(__file__), "..", "diagrams", "iiwa_static.yaml")
NUM = 20
#: Fraction of each joint range (about zero) the configurations are drawn from.
BOX = 0.7
HORIZON_S = 15.0
HOLD_S = 2.0
CHUNK_S = 0.25
LOG_PERIOD_S = 0.01
#: (target seed, start seed) pairs looked at while designing the fixes (rounds 1-4):
#: diagnosed, tuned on, or run after a change was landed (610/620 .. 910/920 were held
#: out in round 3).
TUNING_SEEDS = (
    (10, 20),
    (110, 120),
    (210, 220),
    (310, 320),
    (410, 420),
    (510, 520),
    (610, 620),
    (710, 720),
    (810, 820),
    (910, 920),
)
#: (target seed, start seed) pairs chosen before round 4 (joint flip, error-scaled
#: damping) was frozen and never run until then; what the assertions use: these two in
#: CI, ...
HELD_OUT_SEEDS = ((1010, 1020), (1210, 1220))
#: ... and these two as well in the opt-in test.
HELD_OUT_EXTRA = ((1310, 1320), (1410, 1420))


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
            " joint_centering_speed_rad_s: 0, attitude_branch: shortest, damping: constant}}"
        )
    elif form == "joint_wrap":
        # The robust form as before round 4: the joint wrap, constant damping.
        text = "{planner: {attitude_branch: joint_wrap, damping: constant}}"
    elif form == "constant_damping":
        # Round 4's joint flip without its error-scaled damping.
        text = "{planner: {damping: constant}}"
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


#: Robust-form counts (``diagrams/iiwa_static.yaml``: joint flip, error-scaled damping)
#: of the held-out families measured once round 4 was frozen (kinematic loop, their
#: first run): the regression floors. The issue's bar is 19 of 20.
HELD_OUT_MEASURED = {(1010, 1020): 20, (1210, 1220): 19, (1310, 1320): 19, (1410, 1420): 20}
#: The same families with ``joint_wrap`` and constant damping (round 3), first run.
HELD_OUT_JOINT_WRAP = {(1010, 1020): 19, (1210, 1220): 18, (1310, 1320): 16, (1410, 1420): 18}
#: The looked-at families' counts (kinematic loop), asserted in the opt-in test.
TUNING_MEASURED = {
    (10, 20): 19,
    (110, 120): 20,
    (210, 220): 19,
    (310, 320): 18,
    (410, 420): 20,
    (510, 520): 18,
    (610, 620): 19,
    (710, 720): 18,
    (810, 820): 20,
    (910, 920): 20,
}


def test_held_out_poses_converge_within_15_s(record_property):
    """Two of the four held-out families (kinematic loop), the literal form beside them.

    The issue's bar (19 of 20) is met on both: 20 of 20 (1010/1020) and 19 of 20
    (1210/1220) on their first run, and on the other two held-out families (78 of 80
    together; ``joint_wrap`` 71, see the module docstring); asserted as
    ``max(19, measured)``. The literal form's counts are recorded
    (``record_property``, and printed), not asserted: it is the paper's method as
    printed, whose null-space drift and throttled loop are known (README).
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
        assert n_robust >= max(19, HELD_OUT_MEASURED[seeds]), (seeds, robust)
        total += n_robust
    record_property("spatial_family_held_out_robust_converged", total)


@pytest.mark.skipif(
    not os.environ.get("STAP_SPATIAL_FAMILY"), reason="set STAP_SPATIAL_FAMILY=1 (about 10 min)"
)
def test_tuning_families_and_full_diagram_held_out():
    """The other two held-out families (also with ``joint_wrap``, round 3's form) and the
    looked-at ones (kinematic loop), and a held-out family through the full diagram
    (PD-driven simulated arm) at least at the kinematic loop's count."""
    for seeds in HELD_OUT_EXTRA:
        times = [kinematic_converge_time(q0, x, "robust") for q0, x in family(*seeds)]
        n = _report(f"held out {seeds[0]}/{seeds[1]}, kinematic loop, robust form", times)
        assert n >= max(19, HELD_OUT_MEASURED[seeds]), (seeds, times)
    for seeds in HELD_OUT_SEEDS + HELD_OUT_EXTRA:
        times = [kinematic_converge_time(q0, x, "joint_wrap") for q0, x in family(*seeds)]
        n = _report(f"held out {seeds[0]}/{seeds[1]}, kinematic loop, joint_wrap", times)
        assert n >= HELD_OUT_JOINT_WRAP[seeds], (seeds, times)
    for seeds in TUNING_SEEDS:
        times = [kinematic_converge_time(q0, x, "robust") for q0, x in family(*seeds)]
        n = _report(f"tuning {seeds[0]}/{seeds[1]}, kinematic loop, robust form", times)
        assert n >= TUNING_MEASURED[seeds], (seeds, times)
    seeds = HELD_OUT_SEEDS[0]
    held = [converge_time(q0, x, "robust") for q0, x in family(*seeds)]
    name = f"held out {seeds[0]}/{seeds[1]}, full diagram, robust form"
    assert _report(name, held) >= HELD_OUT_MEASURED[seeds], held


def test_joint_flip_converts_a_run_pinned_with_two_wrist_joints_at_their_limits():
    """Looked-at 910/920 case 6: with ``joint_wrap`` the position converges and the arm
    stops with joints 5 and 7 at their lower limits and 0.55 rad of attitude error (no
    single wrap clears the prediction); the joint flip turns the wrist over (5-6-7)
    and the run converges within 15 s."""
    q0, x = family(910, 920)[6]
    assert kinematic_converge_time(q0, x, "joint_wrap") is None
    t_c = kinematic_converge_time(q0, x, "robust")
    assert t_c is not None and t_c <= HORIZON_S


def test_error_scaled_damping_converts_a_slow_run():
    """Looked-at 710/720 case 6: with the joint flip and constant damping the attitude
    error is still closing at 15 s (0.02 rad, along the weakest weighted direction);
    with ``damping: error_scaled`` it converges within 15 s."""
    q0, x = family(710, 720)[6]
    assert kinematic_converge_time(q0, x, "constant_damping") is None
    t_c = kinematic_converge_time(q0, x, "robust")
    assert t_c is not None and t_c <= HORIZON_S


def test_iiwa_static_converges():
    """diagrams/iiwa_static.yaml: converged, final error < 1 mm and < 0.01 rad, drift < 0.1 rad.

    (Measured with the two additions: 7.0 s, 0.041 mm, 1.4e-4 rad, 0.089 rad of
    null-space drift, the centering moving the redundant joint after arrival;
    without them 6.2 s, 0.04 mm, 1.3e-4 rad, 0.007 rad. Neither the limit-aware
    attitude branch nor the joint wrap starts here: the same 7.04 s and 0.0888 rad.
    Round 4, joint flip (no flip starts) and error-scaled damping: 7.05 s, 0.036 mm,
    1.3e-4 rad, 0.097 rad of drift.)
    """
    from stap_drake.simulate import run_scenario

    r = run_scenario(load_scenario(IIWA_STATIC), None, progress=False, log_period_s=0.01)
    assert r["converged"] and r["convergence_time_s"] < 10.0
    assert r["final_position_error_m"] < 1e-3 and r["final_attitude_error_rad"] < 0.01
    assert r["null_space_drift_rad"] < 0.1
