"""The spatial task on iiwa14 from random starts to random reachable poses.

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
  held-out and the ten tuning families' kinematic runs): the default
  ``SimHardware`` (PD-driven MultibodyPlant) as ``stap-drake simulate`` runs it.

Seed families ``(a, b)``: targets from ``default_rng(a)``, starts from
``default_rng(b)``.

- *Tuning set* (diagnosed, tuned on, or run after a change while the robust
  form's additions were designed; their counts show the fit, not generalisation):
  ``(10, 20)`` for the two additions, ``(110, 120)`` for the limit-aware branch,
  ``(210, 220)`` .. ``(510, 520)`` for the joint wrap (held out while the
  limit-aware branch was designed), ``(610, 620)`` .. ``(910, 920)`` for the joint
  flip and the error-scaled damping (held out while the joint wrap was designed:
  ``tuning*`` below).
- *Held out* (what the assertions use): ``(1010, 1020)``, ``(1210, 1220)``
  (CI), ``(1310, 1320)``, ``(1410, 1420)`` (the opt-in test); chosen before the
  joint flip and the error-scaled damping were frozen, and first run after.

Variants (the table's columns). The robust form's two additions, in all but
``literal``: ``planner.integral_anti_windup`` (integrator windup of ``z`` while
joints sat at their speed limit stalled four runs of 10/20) and null-space joint
centering (``planner.joint_centering_speed_rad_s: 0.3``); without them 10/20
converges 14 of 20. The attitude branches (:mod:`stap_drake.task.spatial`,
derivations in ``docs/SPATIAL.md``):

- ``shortest``: the short rotation vector, constant damping;
- ``limit_aware``: the long rotation vector ``-(2 pi - theta) k`` where the DLS
  prediction of the short one's end point leaves the limits and the long one's
  does not, latched; constant damping;
- ``joint_wrap``: when the flange or base joint is blocked (within 0.2 rad of the
  limit it crosses, the one-step DLS end point out of the limits by > 0.1 rad and
  inside with that joint wrapped by 2 pi), the target moves along that joint's
  orbit until the joint has gone round; constant damping;
- ``joint_flip`` with ``damping: error_scaled`` (the default of
  ``diagrams/iiwa_static.yaml``): the joint wrap, and on an arm at rest (every
  joint < 0.05 rad/s) pinned with the outer joints of a spherical triple (5-7,
  3-5, 1-3) at their limits, a tracked move to the triple's second configuration
  ``(q_a -+ pi, -q_b, q_c -+ pi)``, the path's joint velocity fed to the null
  space; the damping ``lambda^2 min(1, |alpha| / epsilon)``
  (:func:`stap_drake.numerics.linalg.error_scaled_damping`) keeps Table 2's for
  large errors and lets it vanish with the error;
- ``literal``: the paper's eqs. 1-14 as printed, none of the robust form's additions.

Measured (loaded 2-core machine; kinematic loop; failing cases in brackets;
``t_c`` of ``joint_flip``):

| seeds | role | shortest | limit_aware | joint_wrap | joint_flip | t_c (s) | literal |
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

What ``joint_flip`` still fails: pinned with no flip that clears the prediction
(510/520 case 4, 710/720 case 16, 10/20 case 8; 210/220 case 6 and 710/720 case
11 far from the target); 610/620 case 9 (0.013 rad left, below the wrap's 0.1 rad
margin); a flip started late or not followed (510/520 case 7; 310/320 case 7, the
one tuning run the joint wrap converges and the flip loses); held out 1210/1220
case 0 and 1310/1320 case 13 (both also fail with ``joint_wrap``).

Full diagram (PD-driven arm, ``joint_flip``): held out 1010/1020 20 of 20 (each t_c
within 0.15 s of the kinematic loop's); flip runs 910/920 cases 6, 7, 18 and
810/820 case 18 converge at 9.74, 11.97, 12.46 and 8.54 s (kinematic loop 9.77,
11.91, 12.51, 8.54 s); with ``joint_wrap``, 310/320 cases 6 and 15 and 110/120
case 12 at 10.5, 8.39 and 12.55 s.

Remeasured 2026-12-24 (kinematic loop, all fourteen families, one machine). First on
8a5d752, before the centering settled: held out 20, 19, 19, 20; ``joint_wrap`` 17, 18,
15, 17; tuning 189 of 200 (110/120 19, 510/520 17, 610/620 18, 810/820 19). So the
``joint_wrap`` and tuning floors below had gone stale on the opt-in test, which CI does
not run; the commit that moved them was not found. Then with the settling centering
(``joint_centering_settles``, the default since; ``docs/SPATIAL.md``): held out 20, 19,
**20**, 20 (1310/1320 case 3 converges); ``joint_wrap`` 18, 17, 15, 18; tuning 189 of 200
(110/120 18, cases 8 and 13; 610/620 19, case 19). The floors are that run's counts.

**Held out: 20, 19, 19 and 20 of 20 (78 of 80) with ``joint_flip`` on the first run, 20,
19, 20 and 20 (79) with the settling centering; the bar of 19 of 20 is met on all four
pairs.** ``joint_wrap`` on the same pairs: 19, 18,
16, 18 (71 of 80); ``literal`` 0 of 80. The joint flip's failures are a subset of
the joint wrap's on every held-out pair. The assertions: each held-out family at
least ``max(19, measured)`` (the bar, and no regression below the first run);
``joint_wrap``, the tuning families and the full diagram's 1010/1020 (opt-in test)
at least their counts here.
"""

import os

import numpy as np
import pytest

from stap_drake.diagram import build_diagram, initial_positions
from stap_drake.experiments.kinematic_loop import euler_simulator, kinematic_loop
from stap_drake.hardware import make_controller_plant
from stap_drake.metrics import ATTITUDE_TOL_RAD, POSITION_TOL_M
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
#: The tuning set, (target seed, start seed) pairs: diagnosed, tuned on, or run after a
#: change while the robust form's additions were designed (610/620 .. 910/920 were held
#: out for the joint wrap and tuned on for the joint flip and the error-scaled damping).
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
#: The held-out (target seed, start seed) pairs, chosen before the joint flip and the
#: error-scaled damping were frozen and first run after; what the assertions use: these
#: two in CI, ...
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
        # The robust form with the joint wrap (no joint flip) and constant damping.
        text = "{planner: {attitude_branch: joint_wrap, damping: constant}}"
    elif form == "constant_damping":
        # The joint flip with Table 2's constant damping alone (no error-scaled damping,
        # no singularity floor).
        text = "{planner: {damping: constant, singularity_damping_sigma: 0}}"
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


def converge_time(q0, x_target, form: str = "robust") -> float | None:
    """``t_c`` of one run of the full diagram (None: not within 15 s)."""
    scenario = _scenario(q0, x_target, form)
    built = build_diagram(scenario, log_period_s=LOG_PERIOD_S)
    context = built.diagram.CreateDefaultContext()
    built.hardware.set_initial_positions(context, initial_positions(scenario))
    simulator = euler_simulator(built.diagram, context, scenario.planner.period_s)
    return _advance(simulator, context, built.logs["diagnostics"], built.planner.layout)


def kinematic_converge_time(q0, x_target, form: str = "robust") -> float | None:
    """``t_c`` of one run of the kinematic loop (None: not within 15 s).

    The planner of the scenario on the iiwa14 plant's kinematics, its commands fed
    back as ``measured_state`` one period later
    (:mod:`stap_drake.experiments.kinematic_loop`).
    """
    scenario = _scenario(q0, x_target, form)
    loop = kinematic_loop(scenario, initial_positions(scenario), x_target, LOG_PERIOD_S)
    return _advance(loop.simulator, loop.context, loop.diagnostics_log, loop.planner.layout)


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
    # The fourteen families are different ones.
    firsts = [family(*seeds)[0][0] for seeds in every]
    for i in range(len(firsts)):
        for j in range(i):
            assert not np.allclose(firsts[i], firsts[j])


#: Robust-form counts (``diagrams/iiwa_static.yaml``: joint flip, error-scaled damping)
#: of the held-out families, measured on their first run once those were frozen
#: (kinematic loop), 1310/1320 raised to its count with the settling centering: the
#: regression floors. The bar is 19 of 20.
HELD_OUT_MEASURED = {(1010, 1020): 20, (1210, 1220): 19, (1310, 1320): 20, (1410, 1420): 20}
#: The same families with ``joint_wrap`` and constant damping (remeasured 2026-12-24,
#: settling centering; the module docstring).
HELD_OUT_JOINT_WRAP = {(1010, 1020): 18, (1210, 1220): 17, (1310, 1320): 15, (1410, 1420): 18}
#: The tuning families' counts (kinematic loop, remeasured 2026-12-24), asserted in the
#: opt-in test.
TUNING_MEASURED = {
    (10, 20): 20,
    (110, 120): 18,
    (210, 220): 19,
    (310, 320): 19,
    (410, 420): 20,
    (510, 520): 17,
    (610, 620): 19,
    (710, 720): 18,
    (810, 820): 19,
    (910, 920): 20,
}


def test_held_out_poses_converge_within_15_s(record_property):
    """Two of the four held-out families (kinematic loop), the literal form beside them.

    The bar (19 of 20) is met on both: 20 of 20 (1010/1020) and 19 of 20
    (1210/1220) on their first run, and on the other two held-out families (78 of 80
    together then, 79 with the settling centering; see the module docstring); asserted as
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
    """The other two held-out families (also with ``joint_wrap`` and constant damping)
    and the tuning ones (kinematic loop), and a held-out family through the full diagram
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
    """Tuning-set 910/920 case 6: with ``joint_wrap`` the position converges and the arm
    stops with joints 5 and 7 at their lower limits and 0.55 rad of attitude error (no
    single wrap clears the prediction); the joint flip turns the wrist over (5-6-7)
    and the run converges within 15 s."""
    q0, x = family(910, 920)[6]
    assert kinematic_converge_time(q0, x, "joint_wrap") is None
    t_c = kinematic_converge_time(q0, x, "robust")
    assert t_c is not None and t_c <= HORIZON_S


def test_error_scaled_damping_converts_a_slow_run():
    """Tuning-set 610/620 case 9: with the joint flip and constant damping the attitude
    error is still closing at 15 s (0.057 rad at 8 s, 0.042 rad at 14 s, the position
    within 0.04 mm); with ``damping: error_scaled`` it converges within 15 s (7.26 s).
    (The case was 710/720 case 6 until the centering settled: without the null-space
    motion after the arrival its constant-damping run converges, at 14.0 s.)"""
    q0, x = family(610, 620)[9]
    assert kinematic_converge_time(q0, x, "constant_damping") is None
    t_c = kinematic_converge_time(q0, x, "robust")
    assert t_c is not None and t_c <= HORIZON_S


def test_iiwa_static_converges():
    """diagrams/iiwa_static.yaml: converged, final error < 1 mm and < 0.01 rad, drift < 0.1 rad.

    (Measured with the two additions: 7.0 s, 0.041 mm, 1.4e-4 rad, 0.089 rad of
    null-space drift, the centering moving the redundant joint after arrival;
    without them 6.2 s, 0.04 mm, 1.3e-4 rad, 0.007 rad. Neither the limit-aware
    attitude branch nor the joint wrap starts here: the same 7.04 s and 0.0888 rad.
    With the joint flip (no flip starts) and error-scaled damping, the default now:
    7.05 s, 0.036 mm, 1.3e-4 rad, 0.097 rad of drift.)
    """
    from stap_drake.simulate import run_scenario

    r = run_scenario(load_scenario(IIWA_STATIC), None, progress=False, log_period_s=0.01)
    assert r["converged"] and r["convergence_time_s"] < 10.0
    assert r["final_position_error_m"] < 1e-3 and r["final_attitude_error_rad"] < 0.01
    assert r["null_space_drift_rad"] < 0.1
