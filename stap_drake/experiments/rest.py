"""Does the arm come to rest at a static target? A seeded family of iiwa14 targets.

Each case is a static pose reached by forward kinematics from a seeded random
configuration (so it is reachable), from another seeded random start, both drawn
from ``BOX`` of each joint range about zero. One run is the planner of
``diagrams/iiwa_static.yaml`` in the kinematic loop (its ``[q_d; qdot_d]`` fed back
as the measured state one period later, :mod:`~stap_drake.experiments.kinematic_loop`,
as in ``tests/test_spatial_convergence.py``), so ``qdot`` is the planned joint
velocity the arm would follow.

Measured per case (:func:`rest_figures`):

- ``arrival_s``: the first time the position error is below 1 mm and the attitude
  error below 0.01 rad (the tolerances of ``converged``);
- ``rest_after_s``: the time from the arrival to the last moment any joint moved at
  ``REST_SPEED_RAD_S`` or more (None: still moving when the run ended);
- ``drift_rad``: the largest range of a joint's position after the arrival.

Run it as ``python -m stap_drake.experiments.rest FIRST_SEED [N [PLANNER_YAML]]``.
"""

from __future__ import annotations

import os
import sys

import numpy as np

#: Fraction of each joint range (about zero) the configurations are drawn from.
BOX = 0.7
#: The rest criterion: every joint slower than this, rad/s.
REST_SPEED_RAD_S = 0.01
#: The criterion's deadline after the arrival, s.
REST_WITHIN_S = 3.0
#: A run ends this long after the arrival (or at ``MAX_DURATION_S``), s.
AFTER_ARRIVAL_S = 6.0
MAX_DURATION_S = 25.0
LOG_PERIOD_S = 0.01
IIWA_STATIC = os.path.join(os.path.dirname(__file__), "..", "..", "diagrams", "iiwa_static.yaml")


def rest_family(seeds, model: str = "iiwa14"):
    """``[(q_start, target pose)]``, one case per seed: ``default_rng(seed)`` draws the
    target's configuration (its FK pose is the target), then the start."""
    from stap_drake.hardware import make_controller_plant
    from stap_drake.task import make_task

    plant = make_controller_plant(model)
    task = make_task(plant)
    hi = BOX * plant.GetPositionUpperLimits()
    lo = BOX * plant.GetPositionLowerLimits()
    cases = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        q_target = rng.uniform(lo, hi)
        cases.append((rng.uniform(lo, hi), task.pose(q_target)))
    return cases


def rest_figures(t, q, qdot, pos_err, att_err) -> dict:
    """``arrival_s``, ``rest_after_s``, ``drift_rad`` and ``final_speed_rad_s`` of one run.

    ``rest_after_s`` is None while the run ended moving; everything after the
    arrival is None without one.
    """
    from stap_drake.metrics import ATTITUDE_TOL_RAD, POSITION_TOL_M

    arrived = np.flatnonzero((pos_err < POSITION_TOL_M) & (att_err < ATTITUDE_TOL_RAD))
    speed = np.max(np.abs(qdot), axis=1)
    out = {"arrival_s": None, "rest_after_s": None, "drift_rad": None}
    out["final_speed_rad_s"] = float(speed[-1])
    if not len(arrived):
        return out
    i = int(arrived[0])
    out["arrival_s"] = float(t[i])
    qa = q[i:]
    out["drift_rad"] = float(np.max(qa.max(axis=0) - qa.min(axis=0)))
    moving = np.flatnonzero(speed[i:] >= REST_SPEED_RAD_S)
    if not len(moving):
        out["rest_after_s"] = 0.0
    elif i + moving[-1] + 1 < len(t):
        out["rest_after_s"] = float(t[i + moving[-1] + 1] - t[i])
    return out


def run_case(q0, x_target, planner_text: str | None = None, duration_s: float | None = None):
    """One case in the kinematic loop: :func:`rest_figures` of it.

    Args:
        q0: the start (rad).
        x_target: the static pose (position m, rotation vector rad).
        planner_text: YAML overriding ``diagrams/iiwa_static.yaml``'s planner fields,
            e.g. ``"{joint_centering_rate_per_s: 2.0, joint_centering_speed_rad_s: 0.6}"``
            (the Newton centering of docs/SPATIAL.md).
        duration_s: a fixed length; default: ``AFTER_ARRIVAL_S`` after the arrival,
            at most ``MAX_DURATION_S``.
    """
    from stap_drake.experiments.kinematic_loop import kinematic_loop
    from stap_drake.scenario import load_scenario, override_scenario

    scenario = load_scenario(IIWA_STATIC)
    if planner_text:
        scenario = override_scenario(scenario, f"{{planner: {planner_text}}}")
    loop = kinematic_loop(scenario, q0, x_target, LOG_PERIOD_S)
    simulator, context, layout = loop.simulator, loop.context, loop.planner.layout
    log, state_log, s = loop.diagnostics_log, loop.state_log, loop.num_joints
    end = MAX_DURATION_S if duration_s is None else duration_s
    t = 0.0
    while t < end - 1e-9:
        t = min(end, t + 0.5)
        simulator.AdvanceTo(t)
        if duration_s is None:
            d = log.FindLog(context).data()
            ok = (layout.get(d, "position_error_m") < 1e-3) & (
                layout.get(d, "attitude_error_rad") < 1e-2
            )
            hit = np.flatnonzero(ok)
            if len(hit):
                end = min(end, log.FindLog(context).sample_times()[hit[0]] + AFTER_ARRIVAL_S)
    d = log.FindLog(context).data()
    x = state_log.FindLog(context).data().T
    n = min(x.shape[0], d.shape[1])
    return rest_figures(
        log.FindLog(context).sample_times()[:n],
        x[:n, :s],
        x[:n, s:],
        layout.get(d, "position_error_m")[:n],
        layout.get(d, "attitude_error_rad")[:n],
    )


def rest_campaign(seeds, planner_text=None):
    """:func:`run_case` of each case of :func:`rest_family`; a list of dicts."""
    return [run_case(q0, x, planner_text) for q0, x in rest_family(seeds)]


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    first, num = int(argv[0]), int(argv[1]) if len(argv) > 1 else 20
    text = argv[2] if len(argv) > 2 else None
    seeds = range(first, first + num)
    at_rest = 0
    for seed, (q0, x) in zip(seeds, rest_family(seeds), strict=True):
        r = run_case(q0, x, text)
        at_rest += r["rest_after_s"] is not None and r["rest_after_s"] <= REST_WITHIN_S
        print(seed, {key: None if v is None else round(v, 4) for key, v in r.items()}, flush=True)
    print(f"seeds {first}-{first + num - 1}: at rest within {REST_WITHIN_S} s: {at_rest} of {num}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
