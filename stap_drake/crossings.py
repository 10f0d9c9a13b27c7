"""A seeded family of obstacle crossings, to test and report avoidance.

Each crossing: the arm rests at a start configuration holding its
end-effector position (the target is static at the start pose); one sphere
moves on a straight line through a point of one of the arm's links, at a
speed up to the end effector's typical speed, from either side. The line is
chosen so that the base and the end effector lie on the same side of it:
the arm can always clear it by reshaping in the null space (an obstacle whose
line separates the base from the held end-effector would cut every possible
chain and cannot be avoided without giving up the task), and so that the line
keeps clear of the welded base and of the held end effector.

``python -m stap_drake.crossings [--n 20] [--seed 0]`` prints the table.
"""

import argparse
import dataclasses
import json

import numpy as np

from stap_drake.avoidance import ClearanceModel
from stap_drake.kinematics import ArmKinematics
from stap_drake.scenario import ConstantVelocity, ObstacleSpec, Scenario, Sphere, Static, TargetSpec

#: Where fig8 ends (EE at (249, 279) mm): a posture with room in the null space.
START_Q_DEG = [-25.3, 14.8, 36.6, 43.0, 30.9, 14.9, -23.0]
OBSTACLE_RADIUS_M = 0.010
APPROACH_M = 0.16  # obstacle starts this far before the crossed point
START_CLEARANCE_M = 0.06  # ... and at least this far from every link
RECOVERY_S = 2.0
BASE_MARGIN_M = 0.06  # the obstacle's path keeps this far from the base


def _probe_scenario() -> Scenario:
    s = Scenario()
    s.obstacles = [ObstacleSpec(name="crossing", shape=Sphere(OBSTACLE_RADIUS_M))]
    return s


def _cross(a, b):
    return a[0] * b[1] - a[1] * b[0]


def make_crossings(n: int = 20, seed: int = 0, *, speed_range=(0.03, 0.10)) -> list[Scenario]:
    """``n`` crossing scenarios (deterministic for a given ``seed``)."""
    from stap_drake.hardware import make_controller_plant
    from stap_drake.models import PLANAR7_LINK_LENGTHS_M

    plant = make_controller_plant()
    kin = ArmKinematics(plant)
    q0 = np.radians(START_Q_DEG)
    ee = kin.pose(q0)
    frames = [f"link{i}" for i in range(1, 8)]
    clearance = ClearanceModel(_probe_scenario())
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(1000 * n):
        if len(out) == n:
            break
        link = int(rng.integers(2, 7))  # links 2..6: the redundant middle of the chain
        frac = float(rng.uniform(0.2, 0.8))
        p = kin.positions_of_points(
            q0, [frames[link - 1]], [[frac * PLANAR7_LINK_LENGTHS_M[link - 1], 0, 0]]
        )[0][:2]
        theta = float(rng.uniform(-np.pi, np.pi))
        d = np.array([np.cos(theta), np.sin(theta)])
        if np.sign(_cross(d, -p)) != np.sign(_cross(d, ee[:2] - p)):
            continue  # the line would separate base and end effector
        # Keep clear of the end effector (the tracking task's point) and of the
        # welded base (the root of link 1 cannot move): no method avoids those.
        if np.linalg.norm(p - ee[:2]) < 0.06 or abs(_cross(d, -p)) < BASE_MARGIN_M:
            continue
        speed = float(rng.uniform(*speed_range))
        start = p - APPROACH_M * d
        # The obstacle must start well clear of every link (outside d_m).
        row = np.array([[start[0], start[1], 0.0, 0, 0, 0, OBSTACLE_RADIUS_M]])
        if clearance.min_distance(q0, row) < START_CLEARANCE_M:
            continue
        s = Scenario()
        s.q0_deg = list(START_Q_DEG)
        # Cross, then RECOVERY_S for the end effector to return to its target.
        s.duration_s = float(2 * APPROACH_M / speed + RECOVERY_S)
        s.track_attitude = False
        s.target = TargetSpec(Static([float(ee[0]), float(ee[1]), 0.0]))
        s.obstacles = [
            ObstacleSpec(
                name="crossing",
                shape=Sphere(OBSTACLE_RADIUS_M),
                motion=ConstantVelocity(
                    [float(start[0]), float(start[1]), 0.0],
                    [float(speed * d[0]), float(speed * d[1]), 0.0],
                ),
            )
        ]
        s.planner = dataclasses.replace(s.planner, lambda_sq=3.0)
        out.append(s)
    if len(out) < n:
        raise RuntimeError(f"could only generate {len(out)} of {n} crossings")
    return out


def run_crossings(scenarios, *, avoidance: bool = True, log_period_s: float = 0.002) -> list:
    """Runs each crossing; returns one row of metrics per crossing."""
    from stap_drake.simulate import run_scenario

    rows = []
    for i, s in enumerate(scenarios):
        s = dataclasses.replace(s, planner=dataclasses.replace(s.planner, avoidance=avoidance))
        r = run_scenario(s, None, progress=False, log_period_s=log_period_s)
        err = np.linalg.norm(r["log"]["target_pose"][:, :2] - r["log"]["ee_pose"][:, :2], axis=1)
        near = np.flatnonzero(r["log"]["clearance_true_m"] < s.planner.d_m_m)
        before = err[: near[0]] if len(near) else err
        rows.append(
            {
                "index": i,
                "speed_m_s": float(np.linalg.norm(s.obstacles[0].motion.velocity)),
                "collided": r["collided"],
                "min_clearance_m": r["min_clearance_m"],
                "max_tracking_error_m": float(err.max()),
                "final_tracking_error_m": float(err[-1]),
                # Tracking while the obstacle is still farther than d_m.
                "max_error_before_near_m": float(before.max()) if len(before) else 0.0,
                "max_joint_accel_rad_s2": r["max_joint_accel_rad_s2"],
                "finite": bool(np.isfinite(r["log"]["q_d"]).all()),
            }
        )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="write the rows here")
    args = ap.parse_args(argv)
    scenarios = make_crossings(args.n, args.seed)
    result = {}
    for on in (True, False):
        rows = run_crossings(scenarios, avoidance=on)
        key = "avoidance_on" if on else "avoidance_off"
        result[key] = {
            "collision_rate": float(np.mean([r["collided"] for r in rows])),
            "worst_clearance_m": float(min(r["min_clearance_m"] for r in rows)),
            "max_tracking_error_m": float(max(r["max_tracking_error_m"] for r in rows)),
            "rows": rows,
        }
        print(
            f"{key}: collision rate {result[key]['collision_rate']:.2f}, worst clearance "
            f"{1e3 * result[key]['worst_clearance_m']:.1f} mm, max tracking error "
            f"{1e3 * result[key]['max_tracking_error_m']:.1f} mm"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
