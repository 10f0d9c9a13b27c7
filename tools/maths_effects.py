"""Measures the effect of planner variants on fig8, fig11, a near-singular start
and the seeded crossing family (the README's table of deviations).

    python tools/maths_effects.py [--crossings N] [--variants a,b] [--scenarios x,y] [--out f]

Each variant is a ``planner:`` override (YAML text, as ``--scenario-text``); each
(variant, scenario) pair is one job, ``--jobs`` (default 2) at a time, and prints
one JSON line when done. ``--crossings N`` runs the first N crossings of the seed-0
family of 20 (``stap-drake crossings --n 20 --seed 0``).
"""

import argparse
import json
from concurrent.futures import ProcessPoolExecutor

import numpy as np

VARIANTS = {
    "default": "{}",
    "variable_damping": "{damping: variable}",
    "relaxation": "{joint_limit_relaxation: true}",
}

#: Arm almost stretched out along x (1 deg bends): the position Jacobian is near
#: rank 1; the target is fig8's.
NEAR_SINGULAR = "{q0_deg: [0, 1, 1, 1, 1, 1, 1], duration_s: 20}"


def _scenario(path, planner, extra=None):
    from stap_drake.scenario import load_scenario, override_scenario

    s = load_scenario(path, scenario_text=extra)
    return override_scenario(s, f"{{planner: {planner}}}")


def _summary(r):
    keys = (
        "converged",
        "convergence_time_s",
        "final_position_error_m",
        "final_attitude_error_rad",
        "null_space_drift_rad",
        "max_joint_accel_rad_s2",
        "max_joint_speed_rad_s",
        "accel_total_variation_rad_s2",
        "path_length_m",
        "collided",
        "min_clearance_m",
        "tracking_rms_error_m",
        "tracking_max_error_m",
    )
    return {k: r[k] for k in keys if k in r}


SCENARIOS = ("fig8", "fig11", "near_singular", "crossings")


def _run_job(args):
    """One (variant, scenario) pair; returns its metrics."""
    name, planner, scenario, n_cross = args
    from stap_drake.experiments.crossings.families import make_crossings
    from stap_drake.experiments.crossings.runs import run_crossings
    from stap_drake.scenario import override_scenario
    from stap_drake.simulate import run_scenario

    if scenario == "fig8":
        out = _summary(run_scenario(_scenario("diagrams/fig8.yaml", planner), None, progress=False))
    elif scenario == "fig11":
        out = _summary(
            run_scenario(_scenario("diagrams/fig11.yaml", planner), None, progress=False)
        )
    elif scenario == "near_singular":
        s = _scenario("diagrams/fig8.yaml", planner, NEAR_SINGULAR)
        out = _summary(run_scenario(s, None, progress=False))
    else:
        fam = [
            override_scenario(s, f"{{planner: {planner}}}")
            for s in make_crossings(20, seed=0)[:n_cross]
        ]
        rows = run_crossings(fam, avoidance=True)
        final = np.array([r["final_tracking_error_m"] for r in rows])
        out = {
            "n": n_cross,
            "collisions": int(sum(r["collided"] for r in rows)),
            "worst_clearance_m": float(min(r["min_clearance_m"] for r in rows)),
            "back_within_5mm": int(np.sum(final < 5e-3)),
            "median_final_error_m": float(np.median(final)),
            "max_tracking_error_m": float(max(r["max_tracking_error_m"] for r in rows)),
        }
    return name, scenario, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--crossings", type=int, default=20, help="first N of the 20 seed-0 crossings")
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default=None, help="append one JSON line per result here")
    a = ap.parse_args(argv)
    jobs = [
        (n, VARIANTS[n], sc, a.crossings)
        for sc in a.scenarios.split(",")
        for n in a.variants.split(",")
    ]
    with ProcessPoolExecutor(max_workers=a.jobs) as ex:
        for name, scenario, out in ex.map(_run_job, jobs):
            line = json.dumps({"variant": name, "scenario": scenario, **out})
            print(line, flush=True)
            if a.out:
                with open(a.out, "a") as f:
                    f.write(line + "\n")


if __name__ == "__main__":
    main()
