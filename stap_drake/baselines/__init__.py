"""Baselines that take the planner's slot: Drake's own differential IK.

The laws ``sta_tanh``, ``sta_sign`` and ``fixed_proportion`` are choices inside
:class:`~stap_drake.planner.StapPlanner`. The baselines are different
systems, built here with the **same port names** as the planner so that
:func:`stap_drake.diagram.build_diagram` can put them in its place and drive
the same hardware interface. Both integrate their velocities open loop (as
Drake recommends), seeded from ``measured_state``, and obey the planner's
joint position, velocity **and** acceleration limits (``limit_fraction`` of
the model's):

``drake_diffik``
    Drake's ``DoDifferentialInverseKinematics`` QP, called every period with
    the previous command velocity, so its own acceleration constraint
    ``a_min <= (v_next - v_prev) / dt <= a_max`` applies (Drake's
    ``DifferentialInverseKinematicsIntegrator`` passes a zero velocity, which
    would cap every step at ``a_max dt``). It asks for the end-effector
    velocity that closes the pose error in one period, scaled down to fit
    the limits, on the task's components (``(x, y[, phi])`` of a planar arm,
    ``(p[, R])`` of a spatial one). No avoidance:
    obstacles are accepted on the ``obstacles`` port and ignored.

``drake_diks``
    Drake's ``DifferentialInverseKinematicsSystem`` (least-squares tracking
    cost, joint-centering cost on the current command, joint velocity limit
    constraint) with its ``CollisionConstraint``: the signed distances from a
    ``SceneGraphCollisionChecker`` whose model holds the arm and every
    obstacle as a body on three prismatic joints (x, y, z), positioned every
    period from the ``obstacles`` port. The ingredients of 1.51.1 hold no
    acceleration constraint, so the QP's velocity passes through the same
    acceleration limit afterwards (a clip that can, when it binds, cost the
    collision constraint some of its margin).

``neo``
    NEO (Haviland & Corke, RA-L 2021) written on Drake kinematics and
    SceneGraph distances, solved with daqp: a slack on the end-effector
    velocity, a manipulability gradient, joint-limit dampers and collision
    dampers that take the obstacle's velocity; the acceleration box is one of
    its bounds (:mod:`~stap_drake.baselines.neo`).

``mink``, ``mink_scaled``
    mink's differential IK on a MuJoCo model built from the same URDF, with
    its ``CollisionAvoidanceLimit`` as shipped (``mink``) or with the limit's
    gain scaled by the period (``mink_scaled``), plus an acceleration limit;
    needs the optional extra ``pip install -e '.[peers]'``
    (:mod:`~stap_drake.baselines.mink_ik`).

::

    measured_state, status_valid ─> <velocity source> ─v_request─> command_integrator
    target_pose, obstacles ────────┘        ^                         │
                                            └────── q_cmd, v_cmd ─────┘
    command_integrator ─> position_command, velocity_command, diagnostics

:mod:`~stap_drake.baselines.common` holds the integrator and the diagram they
all share (:class:`~stap_drake.baselines.common.BaselinePlanner`; its
``ModelBaselinePlanner`` keeps the arm model and obstacles of those that build a
collision model) and the ports of a velocity source (``VelocitySource``); each
baseline's module adds its velocity source.
"""

from pydrake.multibody.plant import MultibodyPlant

from stap_drake.baselines.common import BaselinePlanner
from stap_drake.baselines.drake_diffik import DrakeDiffIkPlanner
from stap_drake.baselines.drake_diks import DrakeDiksPlanner
from stap_drake.baselines.neo import NeoPlanner
from stap_drake.errors import ScenarioError
from stap_drake.numerics.laws import ALL_LAWS, LAWS
from stap_drake.planner import PlannerParams

#: Laws that are separate systems (not a choice inside StapPlanner).
BASELINE_LAWS = tuple(law for law in ALL_LAWS if law not in LAWS)
#: Laws that need the optional extra ``peers`` (mink and MuJoCo).
PEER_EXTRA_LAWS = ("mink", "mink_scaled")
PEERS_INSTALL = "pip install -e '.[peers]'"


def require_extra(law: str, where: str = "planner.law") -> None:
    """Raises ScenarioError (one line, how to install it) if ``law`` lacks its extra."""
    if law not in PEER_EXTRA_LAWS:
        return
    try:
        import mink  # noqa: F401
        import mujoco  # noqa: F401
    except ImportError as e:
        raise ScenarioError(
            f"{where}: {law!r} needs the optional extra 'peers' (module {e.name!r} is "
            f"missing): {PEERS_INSTALL}"
        ) from None


__all__ = [
    "BASELINE_LAWS",
    "BaselinePlanner",
    "DrakeDiffIkPlanner",
    "DrakeDiksPlanner",
    "NeoPlanner",
    "PEER_EXTRA_LAWS",
    "make_baseline_planner",
    "require_extra",
]


def make_baseline_planner(
    law: str,
    plant: MultibodyPlant,
    params: PlannerParams,
    *,
    model: str | None = None,
    obstacles=(),
    num_obstacles: int = 0,
    track_attitude: bool = True,
    ee_frame: str = "ee",
):
    """The system for a baseline ``law`` (one of :data:`BASELINE_LAWS`).

    Args:
        law: the law name.
        plant: a finalized plant of the arm alone.
        params: planner parameters.
        model: the arm model (``drake_diks``, ``neo`` and ``mink`` build their
            collision models from it).
        obstacles: the obstacle specs (their shapes).
        num_obstacles: number of obstacles on the ``obstacles`` input.
        track_attitude: whether the attitude is tracked.
        ee_frame: name of the end-effector frame.

    Returns:
        A system with StapPlanner's port names and a ``layout`` attribute.

    Raises:
        ValueError: ``law`` is not a baseline, or a collision-aware one has no ``model``.
        ScenarioError: ``law`` needs the extra ``peers``, which is not installed.
    """
    if law not in BASELINE_LAWS:
        raise ValueError(f"planner.law: {law!r} is not one of {BASELINE_LAWS}")
    common = dict(num_obstacles=num_obstacles, track_attitude=track_attitude, ee_frame=ee_frame)
    if law == "drake_diffik":
        return DrakeDiffIkPlanner(plant, params, **common)
    if model is None:
        raise ValueError(f"{law} needs the arm's model (its collision model) and obstacles")
    if law == "neo":
        return NeoPlanner(plant, params, model=model, obstacles=obstacles, **common)
    if law in PEER_EXTRA_LAWS:
        require_extra(law)
        from stap_drake.baselines.mink_ik import MinkPlanner

        return MinkPlanner(
            plant,
            params,
            model=model,
            obstacles=obstacles,
            gain_scaled_by_dt=law == "mink_scaled",
            **common,
        )
    return DrakeDiksPlanner(plant, params, model=model, obstacles=obstacles, **common)
