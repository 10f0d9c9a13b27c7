"""A crossing family: its options, its constants and its seeded scenarios."""

from __future__ import annotations

import copy
import dataclasses
import functools

import numpy as np

from stap_drake.errors import ScenarioError
from stap_drake.experiments.crossings.geometry import (
    OBSTACLE_RADIUS_M,
    _chain_points,
    _draw_line,
    _exit_time,
    _fixed_points,
    _link_segments,
    _ray_crossings,
    chain_points,
    start_posture,
)
from stap_drake.scenario import Scenario
from stap_drake.sources.config import (
    Circle,
    ConstantVelocity,
    ObstacleSpec,
    Sphere,
    Static,
    TargetSpec,
)

#: Where fig8 ends (EE at (249, 279) mm): a posture with room in the null space.
START_Q_DEG = [-25.3, 14.8, 36.6, 43.0, 30.9, 14.9, -23.0]
#: iiwa14: elbow bent, wrist down, EE in front of the base.
START_Q_DEG_IIWA14 = [0.0, 40.0, 0.0, -70.0, 0.0, 60.0, 0.0]
APPROACH_M = 0.16  # obstacle starts this far before the crossed point
START_CLEARANCE_M = 0.06  # ... and at least this far from every link
RECOVERY_S = 2.0
#: A run lasts this long beyond the recovery window the start posture predicts: the
#: arm reshapes while it lets an obstacle pass, and a slow obstacle can then stay
#: within d_m of it for longer (1 s leaves some slow crossings without a window).
END_MARGIN_S = 3.0
RECOVERY_TOL_M = 0.005
#: Log (and clearance-check) period of campaign runs: 1 mm of obstacle travel at 0.2 m/s.
LOG_PERIOD_S = 0.005
#: The shipped arms' start postures (deg); any other arm gets one from its own chain
#: (:func:`~stap_drake.experiments.crossings.geometry.start_posture`).
START_POSTURES_DEG = {"planar7": START_Q_DEG, "iiwa14": START_Q_DEG_IIWA14}
#: Moving target: circle radius and period (the EE speed is 2 pi r / T = 21 mm/s).
TARGET_CIRCLE_M = 0.02
TARGET_PERIOD_S = 6.0

#: A spatial arm's crossings track with the shipped spatial scenarios' task rate
#: (``diagrams/iiwa_moving.yaml``): ``eta_p`` 0.15, the error's time constant
#: ``eta_d / eta_p`` 1/3 s. With Table 2's 1 s (planar7 keeps it) an iiwa14 that swung
#: 0.1-0.7 m out of an obstacle's way cannot be back within 5 mm 2 s after the pass:
#: its error decays as exp(-t / 1 s) (docs/AVOIDANCE.md, "Recovery after the pass").
SPATIAL_ETA_P = 0.15

#: The avoidance every campaign crossing runs before ``CrossingFamily.override``: the
#: damper form (docs/AVOIDANCE.md), the one that keeps the planar crossings collision-free
#: and recovers the tracking on seeds it was not tuned on. The global default form
#: (``robust``) is one override away.
CAMPAIGN_AVOIDANCE = "{planner: {avoidance_form: damper}}"


@dataclasses.dataclass(frozen=True)
class CrossingFamily:
    """What defines a family; :func:`make_crossings` turns it into scenarios."""

    n: int = 20
    seed: int = 0
    speed_range: tuple = (0.03, 0.10)
    obstacles: int = 1
    moving_target: bool = False
    model: str = "planar7"
    #: The arm's end-effector frame (None: the scenario's default, ``ee``).
    ee_frame: str | None = None
    #: YAML overrides applied to every crossing after :data:`CAMPAIGN_AVOIDANCE` (e.g.
    #: '{planner: {avoidance_form: robust}}').
    override: str | None = None


def _probe_scenario(model: str, k: int = 1) -> Scenario:
    s = Scenario()
    s.model = model
    s.obstacles = [
        ObstacleSpec(name=f"crossing{i}", shape=Sphere(OBSTACLE_RADIUS_M)) for i in range(k)
    ]
    return s


def _checked_plant(model: str, ee_frame: str):
    """The arm alone, finalized and checked for the planner; ScenarioError naming the option."""
    from pydrake.multibody.plant import MultibodyPlant

    from stap_drake.models import add_arm, check_arm
    from stap_drake.scenario.yaml_check import first_line

    try:
        plant = MultibodyPlant(0.0)
        add_arm(plant, model)
        plant.Finalize()
    except Exception as e:
        raise ScenarioError(f"--model: {first_line(e)}") from None
    try:
        check_arm(plant, ee_frame, model)
    except ValueError as e:
        option = "--model" if plant.HasFrameNamed(ee_frame) else "--ee-frame"
        raise ScenarioError(f"{option}: {first_line(e)}") from None
    return plant


def make_crossings(
    n: int = 20,
    seed: int = 0,
    *,
    speed_range=(0.03, 0.10),
    obstacles: int = 1,
    moving_target: bool = False,
    model: str = "planar7",
    ee_frame: str | None = None,
) -> list[Scenario]:
    """``n`` crossing scenarios (deterministic for a given ``seed`` and options).

    Args:
        n: number of crossings.
        seed: seed of the family.
        speed_range: obstacle speeds ``(min, max)``, m/s.
        obstacles: spheres per crossing (1 or 2); the second crosses another
            link point, arriving within 0.5 s of the first.
        moving_target: the target moves on a circle of ``TARGET_CIRCLE_M``
            (period ``TARGET_PERIOD_S``) instead of staying still.
        model: any arm a scenario's ``model:`` names (a shipped name, a URDF/SDF
            path or a ``package://`` URL): a planar arm (every axis along z) gets
            lines in its plane, any other arm lines in 3-D. The shipped arms start
            at :data:`START_POSTURES_DEG`, any other at the posture its chain gives
            (:func:`~stap_drake.experiments.crossings.geometry.start_posture`);
            the lines go through its own links there.
        ee_frame: the arm's end-effector frame (default: the scenario's, ``ee``);
            the crossings' scenarios get it too.

    Returns:
        The scenarios.

    Raises:
        ScenarioError: bad options, or a model the planner cannot drive (one line
            naming ``--model`` or ``--ee-frame``).
        RuntimeError: the family could not be generated.
    """
    from stap_drake.avoidance.clearance import ClearanceModel
    from stap_drake.kinematics import ArmKinematics
    from stap_drake.task import is_planar_arm, make_task

    if n < 1:
        raise ScenarioError(f"--n: must be >= 1, got {n}")
    if obstacles not in (1, 2):
        raise ScenarioError(f"--obstacles: must be 1 or 2, got {obstacles}")
    lo, hi = (float(v) for v in speed_range)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0.0 < lo <= hi):
        raise ScenarioError(f"--speed: expected 0 < MIN <= MAX, got {lo} {hi}")
    ee_frame = Scenario().ee_frame if ee_frame is None else ee_frame
    plant = _checked_plant(model, ee_frame)
    planar = is_planar_arm(plant)
    kin = ArmKinematics(plant, ee_frame)
    if model in START_POSTURES_DEG:
        q_deg = list(START_POSTURES_DEG[model])
    else:  # rounded as a scenario file would hold it
        q_deg = [round(float(v), 3) for v in np.degrees(start_posture(plant, kin, ee_frame))]
    q0 = np.radians(q_deg)
    ee = kin.pose(q0)
    ee3 = kin.positions_of_points(q0, [ee_frame], [[0.0, 0.0, 0.0]])[0]
    if planar:
        target_pose = [ee[0], ee[1], 0.0]
    else:
        target_pose = list(make_task(plant, ee_frame, track_attitude=False).pose(q0))
        if moving_target:
            raise ScenarioError("--moving-target: only for a planar arm so far")
    links = _link_segments(plant, kin, q0, ee_frame)
    fixed = [] if planar else _fixed_points(plant, kin, q0, ee_frame=ee_frame)
    base = chain_points(plant, kin, q0, ee_frame)[0]
    clearance = ClearanceModel(model, _probe_scenario(model).obstacles, ee_frame, bound_boxes=False)
    chain = _chain_points(plant, kin, q0, ee_frame) if planar else None
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(1000 * n):
        if len(out) == n:
            break
        lines = []
        for _ in range(obstacles):
            line = _draw_line(rng, links, ee, ee3, planar, base, fixed)
            if line is None:
                break
            lines.append(line)
        if len(lines) < obstacles:
            continue
        speeds = [float(rng.uniform(lo, hi)) for _ in lines]
        # Second obstacle: timed to reach its point within 0.5 s of the first.
        starts, vels, t_exit = [], [], 0.0
        t_first = APPROACH_M / speeds[0]
        ok = True
        for k, ((p, d), speed) in enumerate(zip(lines, speeds, strict=True)):
            lead = APPROACH_M if k == 0 else speed * max(t_first + rng.uniform(-0.5, 0.5), 0.5)
            start = p - lead * d
            row = np.array([[*start, 0.0, 0.0, 0.0, OBSTACLE_RADIUS_M]])
            if clearance.min_distance(q0, row) < START_CLEARANCE_M:
                ok = False
                break
            starts.append(start)
            vels.append(speed * d)
            t_exit = max(t_exit, _exit_time(clearance, q0, start, speed * d, lead / speed))
        if not ok:
            continue
        if planar and any(
            _ray_crossings(chain, st[:2], ve[:2]) % 2 for st, ve in zip(starts, vels, strict=True)
        ):
            continue  # the obstacle starts in a pocket of the chain (see _ray_crossings)
        s = Scenario()
        s.model = model
        s.ee_frame = ee_frame
        s.q0_deg = list(q_deg)
        s.duration_s = float(t_exit + RECOVERY_S + END_MARGIN_S)
        s.track_attitude = False
        if moving_target:
            phase = float(rng.uniform(-np.pi, np.pi))
            c = ee3[:2] - TARGET_CIRCLE_M * np.array([np.cos(phase), np.sin(phase)])
            s.target = TargetSpec(
                Circle(
                    [float(c[0]), float(c[1]), float(ee3[2]) if not planar else 0.0],
                    TARGET_CIRCLE_M,
                    TARGET_PERIOD_S,
                    phase,
                    0.0,
                    1.0,
                )
            )
        else:
            s.target = TargetSpec(Static([float(v) for v in target_pose]))
        s.obstacles = [
            ObstacleSpec(
                name=f"crossing{k}" if k else "crossing",
                shape=Sphere(OBSTACLE_RADIUS_M),
                motion=ConstantVelocity([float(v) for v in st], [float(v) for v in ve]),
            )
            for k, (st, ve) in enumerate(zip(starts, vels, strict=True))
        ]
        s.planner = dataclasses.replace(
            s.planner, lambda_sq=3.0, eta_p=s.planner.eta_p if planar else SPATIAL_ETA_P
        )
        out.append(s)
    if len(out) < n:
        raise RuntimeError(f"could only generate {len(out)} of {n} crossings")
    return out


#: What the arm's collision geometry adds to its chain's reach (its links' radii and the
#: tool beyond the end-effector frame), m: a bound for the shipped arms (iiwa14's
#: thickest link is 0.08 m in radius) with room for a user's.
GEOMETRY_REACH_M = 0.25


def departure_time(s: Scenario) -> float:
    """When every obstacle of crossing ``s`` is out of the arm's reach for good, s: its
    distance from the arm's base above the chain's length (at any posture) plus
    :data:`GEOMETRY_REACH_M`, its radius and ``d_m``, so that no clearance can be below
    ``d_m`` after it and the pass (:func:`~.runs.crossing_metrics`) is no later. A run
    that lasts until this plus :data:`RECOVERY_S` has a full recovery window (inf for
    an arm with a prismatic joint without position limits)."""
    from stap_drake.kinematics import ArmKinematics

    ee_frame = s.ee_frame or Scenario().ee_frame
    plant = _checked_plant(s.model, ee_frame)
    kin = ArmKinematics(plant, ee_frame)
    chain = chain_points(plant, kin, np.radians(s.q0_deg), ee_frame)
    reach = float(np.linalg.norm(np.diff(chain, axis=0), axis=1).sum()) + GEOMETRY_REACH_M
    for j in plant.GetJointIndices():  # a prismatic joint lengthens the chain by its stroke
        joint = plant.get_joint(j)
        if joint.type_name() == "prismatic":
            reach += float(joint.position_upper_limits()[0] - joint.position_lower_limits()[0])
    if not np.isfinite(reach):
        return float("inf")  # an unbounded stroke: no posture-free bound
    t_out = 0.0
    for o in s.obstacles:
        start = np.asarray(o.motion.start, dtype=float) - chain[0]
        v = np.asarray(o.motion.velocity, dtype=float)
        radius = reach + o.shape.radius_m + s.planner.d_m_m
        # |start + v t| = radius: the later root is where the straight path leaves.
        a, b, c = v @ v, 2.0 * start @ v, start @ start - radius**2
        disc = b * b - 4.0 * a * c
        if a > 0.0 and disc > 0.0:
            t_out = max(t_out, (-b + np.sqrt(disc)) / (2.0 * a))
    return float(t_out)


def family_scenarios(family: CrossingFamily) -> list[Scenario]:
    """The family's scenarios with :data:`CAMPAIGN_AVOIDANCE`, then ``family.override``,
    applied to each (:func:`make_crossings` alone keeps the global defaults).

    Built once per process and family (:func:`_built`); every call returns copies, so
    a caller may change them."""
    return [copy.deepcopy(s) for s in _built(family)]


def family_scenario(family: CrossingFamily, index: int) -> Scenario:
    """Crossing ``index`` of :func:`family_scenarios` (a copy), without copying the others:
    what one run of a campaign needs."""
    return copy.deepcopy(_built(family)[index])


@functools.lru_cache(maxsize=4)
def _built(family: CrossingFamily) -> tuple[Scenario, ...]:
    """:func:`family_scenarios`, kept. Each run of a campaign (in its worker process)
    asks for its own crossing; building the whole family for each one (the start
    postures' exit-time queries) cost about 5 s a run on a 200-crossing planar family,
    twice the run itself, and grew with the family. A failed build raises every time
    (``lru_cache`` keeps no exception)."""
    from stap_drake.scenario import override_scenario

    scenarios = make_crossings(
        family.n,
        family.seed,
        speed_range=family.speed_range,
        obstacles=family.obstacles,
        moving_target=family.moving_target,
        model=family.model,
        ee_frame=family.ee_frame,
    )
    scenarios = [override_scenario(s, CAMPAIGN_AVOIDANCE, where="crossings") for s in scenarios]
    if family.override:
        scenarios = [override_scenario(s, family.override, where="--override") for s in scenarios]
    return tuple(scenarios)
