"""``mink``, ``mink_scaled``: mink's differential IK (MuJoCo kinematics) in the planner's slot.

Needs the optional extra ``peers`` (``pip install -e '.[peers]'``: mink, mujoco, daqp);
:func:`stap_drake.baselines.require_extra` says so in one line when it is missing.

The MuJoCo model is built from the arm's own URDF (``mujoco.MjSpec``), with a
site ``ee`` where Drake's end-effector frame is, one mocap sphere (or cylinder)
per obstacle and ``contype``/``conaffinity`` set so that only arm-obstacle
pairs collide (arm 1/2, obstacles 2/1). Every period::

    min_Δq  ½ |e_ee − J Δq|² + ½ μ |Δq|²      (a FrameTask on the site, gain 1)
    s.t.    ConfigurationLimit, VelocityLimit (v_max), AccelerationLimit (below),
            CollisionAvoidanceLimit (arm geoms x obstacle geoms, defaults otherwise)

solved with daqp through mink's ``solve_ik``; the request is ``Δq / dt``.
mink's collision bound is ``G Δq <= gain (d − d_min) / dt`` on a *displacement*
``Δq = q̇ dt``: an approach speed of ``gain (d − d_min) / dt²``. As shipped
(``mink``, gain 0.85) that is 850 m/s per millimetre of gap at 1 kHz: the limit
never binds; ``mink_scaled`` passes ``gain·dt``, so the next step may close at
most 85 % of the gap (a wall at ``d_min``). Neither sees the obstacle's velocity.
"""

from __future__ import annotations

import numpy as np
from pydrake.multibody.parsing import PackageMap
from pydrake.multibody.plant import MultibodyPlant
from pydrake.systems.framework import BasicVector

from stap_drake.baselines.common import ModelBaselinePlanner, VelocitySource, planner_limits
from stap_drake.models import PACKAGE_NAME, models_dir, resolve_model
from stap_drake.planner import PlannerParams
from stap_drake.ports import OBSTACLE_STRIDE
from stap_drake.sources.config import Cylinder, Sphere
from stap_drake.task import TaskSpace, rotation_matrix

#: mink's CollisionAvoidanceLimit default gain (mink 1.3.0).
MINK_COLLISION_GAIN = 0.85
#: Levenberg-Marquardt damping of mink's examples.
MINK_DAMPING = 1e-3
ARM_CONTYPE, ARM_CONAFFINITY = 1, 2
OBSTACLE_CONTYPE, OBSTACLE_CONAFFINITY = 2, 1


def _urdf_path(model: str) -> str:
    kind, where = resolve_model(model)
    if kind == "file":
        return where
    packages = PackageMap()
    packages.AddPackageXml(str(models_dir() / "package.xml"))
    if not where.startswith(f"package://{PACKAGE_NAME}/"):
        packages.PopulateFromRosPackagePath()
    return packages.ResolveUrl(where)


def _site_pose(plant: MultibodyPlant, ee_frame: str, kept_bodies):
    """``(body name, X_BE)``: the nearest body MuJoCo kept on the way to the world and the
    end-effector frame's pose in it (MuJoCo fuses bodies welded by fixed joints)."""
    context = plant.CreateDefaultContext()
    frame = plant.GetFrameByName(ee_frame)
    body = frame.body()
    while body.name() not in kept_bodies and body.index() != plant.world_body().index():
        (joint,) = [
            plant.get_joint(j)
            for j in plant.GetJointIndices()
            if plant.get_joint(j).child_body().index() == body.index()
        ]
        body = joint.parent_body()
    X = plant.CalcRelativeTransform(context, body.body_frame(), frame)
    name = body.name() if body.index() != plant.world_body().index() else "world"
    return name, X


def make_mujoco_model(model: str, plant: MultibodyPlant, obstacles, ee_frame: str = "ee"):
    """The arm's URDF in MuJoCo with an ``ee`` site and one mocap body per obstacle.

    Args:
        model: the arm model (its URDF).
        plant: the Drake plant of the arm (where the end-effector frame is).
        obstacles: the obstacle specs (``Sphere`` or ``Cylinder`` along z).

    Returns:
        ``(mj_model, arm_geom_ids, obstacle_geom_ids)``.
    """
    import mujoco

    spec = mujoco.MjSpec.from_file(_urdf_path(model))
    for g in spec.geoms:
        g.contype, g.conaffinity = ARM_CONTYPE, ARM_CONAFFINITY
    arm_geoms = [g.name or f"arm_geom_{i}" for i, g in enumerate(spec.geoms)]
    for g, name in zip(spec.geoms, arm_geoms, strict=True):
        g.name = name
    kept = {b.name for b in spec.bodies}
    body_name, X = _site_pose(plant, ee_frame, kept)
    parent = spec.worldbody if body_name == "world" else spec.body(body_name)
    w, x, y, z = X.rotation().ToQuaternion().wxyz()
    parent.add_site(name="ee", pos=X.translation(), quat=[w, x, y, z])
    obstacle_geoms = []
    for o in obstacles:
        body = spec.worldbody.add_body(name=f"obstacle_{o.name}", mocap=True)
        if isinstance(o.shape, Sphere):
            kind, size = mujoco.mjtGeom.mjGEOM_SPHERE, [o.shape.radius_m, 0.0, 0.0]
        elif isinstance(o.shape, Cylinder):
            kind, size = mujoco.mjtGeom.mjGEOM_CYLINDER, [o.shape.radius_m, o.shape.length_m / 2, 0]
        else:
            raise ValueError(f"mink: obstacle {o.name!r}: only spheres and cylinders are modelled")
        body.add_geom(
            name=f"obstacle_{o.name}",
            type=kind,
            size=size,
            contype=OBSTACLE_CONTYPE,
            conaffinity=OBSTACLE_CONAFFINITY,
        )
        obstacle_geoms.append(f"obstacle_{o.name}")
    m = spec.compile()
    return (
        m,
        [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in arm_geoms],
        [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in obstacle_geoms],
    )


def acceleration_limit_class():
    """mink ``Limit`` subclass: ``|Δq/dt − v_prev| <= a_max dt`` as ``G Δq <= h``."""
    import mink

    class AccelerationLimit(mink.Limit):
        """The planner's acceleration box on the next velocity (set ``v_prev`` each period)."""

        def __init__(self, a_max):
            self.a_max = np.asarray(a_max, dtype=float)
            self.v_prev = np.zeros_like(self.a_max)

        def compute_qp_inequalities(self, configuration, dt):
            n = len(self.a_max)
            G = np.vstack([np.eye(n), -np.eye(n)])
            hi = (self.v_prev + self.a_max * dt) * dt
            lo = (self.v_prev - self.a_max * dt) * dt
            return mink.Constraint(G=G, h=np.concatenate([hi, -lo]))

    return AccelerationLimit


class _MinkVelocity(VelocitySource):
    """mink's ``solve_ik`` on the command (open loop), with the planner's limits."""

    def __init__(
        self,
        task: TaskSpace,
        plant,
        params: PlannerParams,
        mj,
        num_obstacles: int,
        *,
        gain_scaled_by_dt: bool,
    ):
        import mink
        import mujoco

        super().__init__()
        s = plant.num_positions()
        self._task, self._dt = task, params.period_s
        _, _, v_max, a_max = planner_limits(plant, params)
        self._a_max = a_max
        model, arm_geoms, obs_geoms = mj
        self._model = model
        self.configuration = mink.Configuration(model)
        names = [
            plant.get_joint(j).name()
            for j in plant.GetJointIndices()
            if plant.get_joint(j).num_positions() == 1
        ]
        qadr = {n: int(model.jnt_qposadr[model.joint(n).id]) for n in names}
        # Drake's position i is joint names[i] (every arm joint has one position).
        self._qadr = np.array([qadr[n] for n in names], dtype=int)
        self._mocap = [int(model.body_mocapid[model.geom_bodyid[g]]) for g in obs_geoms]
        attitude = 1.0 if task.track_attitude else 0.0
        self._frame_task = mink.FrameTask(
            "ee", "site", position_cost=1.0, orientation_cost=self._orientation_cost(attitude)
        )
        self.accel = acceleration_limit_class()(a_max)
        gain = MINK_COLLISION_GAIN * (params.period_s if gain_scaled_by_dt else 1.0)
        self._limits = [
            mink.ConfigurationLimit(model),
            mink.VelocityLimit(model, dict(zip(names, v_max, strict=True))),
            self.accel,
        ]
        if obs_geoms:
            self._limits.append(
                mink.CollisionAvoidanceLimit(model, [(arm_geoms, obs_geoms)], gain=gain)
            )
        self._mujoco = mujoco
        self._mink = mink
        self.failed_solves = 0
        self._declare_source_ports(task, s, num_obstacles)

    def _orientation_cost(self, attitude: float):
        if self._task.target_size == 3:  # planar: only the rotation about z
            return np.array([0.0, 0.0, attitude])
        return attitude

    def _target_se3(self, x_r):
        mink = self._mink
        if len(x_r) == 3:
            c, s = np.cos(x_r[2]), np.sin(x_r[2])
            R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            p = np.array([x_r[0], x_r[1], self._site_z()])
        else:
            R, p = rotation_matrix(x_r[3:]), np.asarray(x_r[:3], dtype=float)
        return mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(R), p)

    def _site_z(self) -> float:
        return float(self.configuration.data.site("ee").xpos[2])

    def _calc(self, context, output: BasicVector):
        q, v_prev, x_r = self._inputs(context)
        rows = np.asarray(self._obs.Eval(context), dtype=float).reshape(-1, OBSTACLE_STRIDE)
        brake = v_prev - np.clip(v_prev, -self._a_max * self._dt, self._a_max * self._dt)
        if not (np.all(np.isfinite(x_r)) and np.all(np.isfinite(rows))):
            output.SetFromVector(np.zeros_like(q))
            return
        data = self.configuration.data
        for k, row in zip(self._mocap, rows, strict=True):
            data.mocap_pos[k] = row[:3]
        qpos = self.configuration.q.copy()
        qpos[self._qadr] = q
        self.configuration.update(qpos)
        self._frame_task.set_target(self._target_se3(x_r))
        self.accel.v_prev = np.zeros(self._model.nv)
        self.accel.v_prev[self._qadr] = v_prev
        try:
            v = self._mink.solve_ik(
                self.configuration,
                [self._frame_task],
                self._dt,
                solver="daqp",
                damping=MINK_DAMPING,
                limits=self._limits,
            )
            v = np.asarray(v, dtype=float)[self._qadr]
        except self._mink.NoSolutionFound:
            self.failed_solves += 1
            v = brake
        output.SetFromVector(v if np.all(np.isfinite(v)) else brake)


class MinkPlanner(ModelBaselinePlanner):
    """``mink`` / ``mink_scaled``: :class:`ModelBaselinePlanner` with mink's ``solve_ik``.

    Args:
        plant, params: as for :class:`BaselinePlanner`.
        model: the arm model (its URDF for MuJoCo).
        obstacles: the obstacle specs (the first ``num_obstacles`` are on the input).
        gain_scaled_by_dt: pass ``gain·dt`` to ``CollisionAvoidanceLimit`` (``mink_scaled``).
        **kwargs: the keyword arguments of :class:`BaselinePlanner`.
    """

    def __init__(
        self,
        plant: MultibodyPlant,
        params: PlannerParams,
        *,
        model: str,
        obstacles=(),
        gain_scaled_by_dt: bool = False,
        **kwargs,
    ):
        self._scaled = bool(gain_scaled_by_dt)
        super().__init__(plant, params, model=model, obstacles=obstacles, **kwargs)

    def _make_velocity_source(self, plant, params, task: TaskSpace):
        mj = make_mujoco_model(self._model, plant, self._obstacles_on_input(), self._ee_frame)
        source = _MinkVelocity(
            task, plant, params, mj, self._num_obstacles, gain_scaled_by_dt=self._scaled
        )
        return "mink_velocity", source
