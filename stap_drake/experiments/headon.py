"""The head-on test: a sphere driven straight at the middle of each planar link.

Per case (7 links x 2 sides x ``SPEEDS_M_S``, 56 in all) the planar arm rests at
``Q0_DEG`` on a static target (its own end-effector position there). A sphere of
radius ``RADIUS_M`` starts ``START_M`` from the middle of one link along the link's
normal in the plane, on one side, moves at the case's speed straight to where that
middle was, and stays there for ``AFTER_S``: the link has to get out of the way and
keep away. The run is the shipped planner in the simulated diagram
(:func:`stap_drake.simulate.run_scenario`, the scenario's defaults: the damper form).

Measured per case: the smallest SceneGraph clearance (from ``q``), the smallest
clearance less the obstacle's share of the safety distance at that period,
``min(d_s,max, d_0 + t_s |v_o|)`` (``d_s`` also grows with the link's approach speed:
this share is ``d_s`` wherever the link does not approach, a lower bound elsewhere),
the same while the obstacle still moves along its drive (towards the link's start: the
waypoints' spline overshoots the middle and comes back, and a receding obstacle's
speed widens ``d_s`` under a link the planner has no reason to push), and whether and
when the planner commanded a protective stop.

Run it as ``python -m stap_drake.experiments.headon OUT_DIR``: writes
``OUT_DIR/headon.json`` and ``OUT_DIR/headon.md``. No seeds: the cases are fixed.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

#: The arm's posture (planar7), deg.
Q0_DEG = (10.0, 20.0, -20.0, 20.0, -20.0, 20.0, -20.0)
#: The obstacle's start distance from the link's middle (m), radius (m), and how long
#: it stays at the middle after arriving (s).
START_M = 0.2
RADIUS_M = 0.01
AFTER_S = 1.0
#: The approach speeds, m/s.
SPEEDS_M_S = tuple(float(v) for v in np.linspace(0.1, 0.5, 4))
SIDES = (1, -1)
NUM_LINKS = 7


def link_middle(q, link: int):
    """The middle of planar link ``link`` (1-based) and its unit normal in the plane (x, y)
    at ``q`` (rad), by the chain's forward kinematics."""
    from stap_drake.models import PLANAR7_LINK_LENGTHS_M

    angles = np.cumsum(q)
    lengths = np.asarray(PLANAR7_LINK_LENGTHS_M)
    steps = np.c_[np.cos(angles), np.sin(angles)] * lengths[:, None]
    joints = np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)])
    k = link - 1
    middle = 0.5 * (joints[k] + joints[k + 1])
    normal = np.array([-np.sin(angles[k]), np.cos(angles[k])])
    return middle, normal


def case_text(link: int, side: int, speed: float) -> str:
    """The scenario (YAML flow text) of one case."""
    from stap_drake.hardware import make_controller_plant
    from stap_drake.kinematics import ArmKinematics

    q0 = np.radians(Q0_DEG)
    middle, normal = link_middle(q0, link)
    start = middle + side * START_M * normal
    t_arrive = START_M / speed
    duration = t_arrive + AFTER_S
    ee, _ = ArmKinematics(make_controller_plant()).pose_and_jacobian(q0)
    a, b = start, middle
    return (
        f"{{model: planar7, q0_deg: {list(Q0_DEG)}, track_attitude: false,"
        f" duration_s: {duration:.6f},"
        f" target: {{motion: !Static {{position: [{ee[0]:.9f}, {ee[1]:.9f}, 0.0]}}}},"
        f" obstacles: [{{name: headon, shape: !Sphere {{radius_m: {RADIUS_M}}},"
        f" motion: !Waypoints {{times_s: [0.0, {t_arrive:.6f}, {duration + 1.0:.6f}],"
        f" points: [[{a[0]:.9f}, {a[1]:.9f}, 0.0], [{b[0]:.9f}, {b[1]:.9f}, 0.0],"
        f" [{b[0]:.9f}, {b[1]:.9f}, 0.0]]}}}}]}}"
    )


def run_case(link: int, side: int, speed: float, planner_text: str | None = None) -> dict:
    """One case in the simulated diagram; its figures (module docstring).

    ``planner_text``: planner overrides (YAML flow text of the ``planner`` mapping's
    fields, e.g. ``"{damper_brake: constant}"``); None: the defaults.
    """
    from stap_drake.avoidance.limits.contact import contact_safety
    from stap_drake.scenario import load_scenario
    from stap_drake.simulate import run_scenario

    text = case_text(link, side, speed)
    if planner_text:
        text = text[:-1] + f", planner: {planner_text}}}"
    scenario = load_scenario(scenario_text=text)
    r = run_scenario(scenario, None, progress=False, log_period_s=0.001)
    log, p = r["log"], scenario.planner
    v_o = np.linalg.norm(log["obstacles"][:, 3:6], axis=1)
    d_s = np.array([contact_safety(float(v), p) for v in v_o])
    clearance = log["clearance_true_m"]
    below = clearance - d_s
    _, normal = link_middle(np.radians(Q0_DEG), link)
    approaching = log["obstacles"][:, 3:5] @ (-side * normal) > 0.0
    return {
        "link": link,
        "side": side,
        "speed_m_s": speed,
        "min_clearance_m": float(np.min(clearance)),
        "min_clearance_less_d_s_m": float(np.min(below)),
        "d_s_at_min_m": float(d_s[int(np.argmin(below))]),
        "min_clearance_less_d_s_approaching_m": float(np.min(below[approaching])),
        "protective_stop_time_s": r["protective_stop_time_s"],
        "protective_stop_share": r["protective_stop_share"],
        "final_position_error_m": r["final_position_error_m"],
    }


def all_cases():
    """``(link, side, speed)`` of the 56 cases."""
    return [
        (link, side, speed)
        for link in range(1, NUM_LINKS + 1)
        for side in SIDES
        for speed in SPEEDS_M_S
    ]


def counts(rows) -> dict:
    """How many runs fell below ``d_s`` (the obstacle's share, 1e-4 m of slack for the
    distance query's round-off and the 1 ms sampling), below it while the obstacle
    approached, below 0, and stopped."""
    return {
        "runs": len(rows),
        "below_d_s": sum(r["min_clearance_less_d_s_m"] < -1e-4 for r in rows),
        "below_d_s_approaching": sum(
            r["min_clearance_less_d_s_approaching_m"] < -1e-4 for r in rows
        ),
        "below_0": sum(r["min_clearance_m"] < 0.0 for r in rows),
        "protective_stops": sum(r["protective_stop_time_s"] is not None for r in rows),
        "worst_clearance_m": min(r["min_clearance_m"] for r in rows),
        "worst_clearance_less_d_s_m": min(r["min_clearance_less_d_s_m"] for r in rows),
    }


def table_md(rows, totals) -> str:
    """The campaign as a markdown table."""
    lines = [
        "# Head-on test (planar7, fixed cases, no seeds)",
        "",
        f"{totals['runs']} runs: {totals['below_d_s']} below d_s"
        f" ({totals['below_d_s_approaching']} while the obstacle approaches),"
        f" {totals['below_0']} below 0,"
        f" {totals['protective_stops']} with a protective stop; worst clearance"
        f" {totals['worst_clearance_m'] * 1e3:.2f} mm, worst clearance - d_s"
        f" {totals['worst_clearance_less_d_s_m'] * 1e3:.2f} mm.",
        "",
        "| link | side | speed (m/s) | min clearance (mm) | min (clearance - d_s) (mm)"
        " | the same, approaching (mm) | stop at (s) | final error (mm) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        stop = r["protective_stop_time_s"]
        lines.append(
            f"| {r['link']} | {r['side']:+d} | {r['speed_m_s']:.3f}"
            f" | {r['min_clearance_m'] * 1e3:.2f} | {r['min_clearance_less_d_s_m'] * 1e3:.2f}"
            f" | {r['min_clearance_less_d_s_approaching_m'] * 1e3:.2f}"
            f" | {'-' if stop is None else f'{stop:.3f}'}"
            f" | {r['final_position_error_m'] * 1e3:.2f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) not in (1, 2):
        print("usage: python -m stap_drake.experiments.headon OUT_DIR [PLANNER_YAML]")
        return 2
    out = Path(argv[0])
    out.mkdir(parents=True, exist_ok=True)
    planner_text = argv[1] if len(argv) > 1 else None
    rows = []
    for link, side, speed in all_cases():
        rows.append(run_case(link, side, speed, planner_text))
        r = rows[-1]
        print(
            f"link {link} side {side:+d} {speed:.3f} m/s: clearance"
            f" {r['min_clearance_m'] * 1e3:.2f} mm, stop {r['protective_stop_time_s']}",
            flush=True,
        )
    totals = counts(rows)
    (out / "headon.json").write_text(json.dumps({"totals": totals, "runs": rows}, indent=1))
    (out / "headon.md").write_text(table_md(rows, totals))
    print(json.dumps(totals))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
