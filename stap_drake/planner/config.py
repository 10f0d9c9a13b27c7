"""The planner seam's configuration: :class:`PlannerParams`, its choice lists and
:func:`check_planner`, the one validation of its fields.

Below the planner system (a seam config): :mod:`stap_drake.scenario` composes it and
:class:`~stap_drake.planner.StapPlanner` checks its parameters with the same function,
so each choice list is defined once and each check is written once.
"""

from dataclasses import dataclass

from stap_drake.errors import ScenarioError
from stap_drake.numerics.laws import ALL_LAWS
from stap_drake.task import ATTITUDE_BRANCHES

#: Values of ``PlannerParams.form``.
FORMS = ("robust", "literal")
#: The damping of the DLS inverse (``PlannerParams.damping``).
DAMPINGS = ("constant", "variable", "error_scaled")
#: Values of ``PlannerParams.backend``.
BACKENDS = ("compiled", "reference")

#: Fields that must be > 0.
_POSITIVE = (
    "k_a",
    "rho",
    "eta_d",
    "period_s",
    "task_length_unit_m",
    "limit_shaping_tau_s",
    "fixed_proportion_gain",
    "damping_sigma_threshold",
)
#: Fields that must be >= 0.
_NONNEGATIVE = (
    "k_r",
    "eta_p",
    "lambda_sq",
    "epsilon",
    "damping_lambda_max_sq",
    "joint_centering_speed_rad_s",
    "joint_centering_rate_per_s",
    "singularity_damping_sigma",
)


@dataclass
class PlannerParams:
    """Planner parameters.

    Gains act on task coordinates whose lengths are expressed in
    ``task_length_unit_m`` (default millimetres: the paper's Table 2 behaves
    as published only in mm; see README). Angles are in rad, time in s.
    """

    law: str = "sta_tanh"
    form: str = "robust"
    k_a: float = 25.0
    k_r: float = 1.0
    rho: float = 15.0
    eta_p: float = 0.05
    eta_d: float = 0.05
    #: The paper's constant damping ``lambda^2`` (``damping: constant``), in task units
    #: squared: mm^2 on the position rows and rad^2 on the attitude row alike, so its
    #: effect depends on the length unit (Table 2's 0.01 barely damps the mm rows).
    lambda_sq: float = 0.01
    #: ``constant`` (default, the paper's ``J W^-1 J^T + lambda^2 I``), ``variable``:
    #: unit-free per-row damping that is zero away from singularities and rises to
    #: ``damping_lambda_max_sq`` at one (``linalg._variable_damping``; Nakamura/Chiaverini),
    #: or ``error_scaled``: ``lambda^2 min(1, |alpha| / epsilon)``, the constant damping
    #: while the error is large and vanishing with it (``linalg.error_scaled_damping``;
    #: on in ``diagrams/iiwa_static.yaml``).
    damping: str = "constant"
    #: The ``variable`` damping with this threshold (instead of
    #: ``damping_sigma_threshold``), scaled with the error, as a floor under ``constant``;
    #: 0 is none. Zero away from singularities (where the planner is unchanged), it is
    #: what keeps an arm stretched towards an out-of-reach target from swinging through
    #: the singularity at its speed limit (``numerics.core``; docs/SPATIAL.md).
    singularity_damping_sigma: float = 0.05
    #: ``variable`` damping: the largest unit-free ``lambda^2`` (at a singularity).
    damping_lambda_max_sq: float = 0.01
    #: ``variable`` damping: the unit-free smallest singular value below which it starts.
    damping_sigma_threshold: float = 0.1
    #: ``variable`` damping: the length that makes position rows unit-free, m; 0 takes the
    #: arm's reach (distance of the end effector from the world origin at q = 0).
    characteristic_length_m: float = 0.0
    epsilon: float = 3.0
    #: Gain K of the fixed-proportion baseline ``qdot_d = K beta`` (1/s). 17.5 makes it
    #: converge in about 12 s on fig8, as the paper set its baselines (measured with
    #: ``stap-drake sweep diagrams/fig10.yaml --param fixed_proportion_gain=...``:
    #: K = 16, 17, 18 give 12.6, 12.2, 11.9 s; see docs/REPRODUCTION.md).
    fixed_proportion_gain: float = 17.5
    task_length_unit_m: float = 0.001
    period_s: float = 0.001
    joint_limit_weighting: bool = True
    #: The weighting relaxes: a joint that the task's step (the unweighted DLS step of
    #: its error) moves away from its nearer limit gets weight 1. Without it a joint at
    #: rest against its limit keeps its weight (up to 1e6) and the arm can stop short of
    #: a target that only moving it off reaches; with it one iiwa14 rest case no longer
    #: arrives (docs/METHOD.md). Off by default: the weights of the position alone.
    joint_limit_relaxation: bool = False
    #: Time constant with which limit shaping steers a joint off a limit, s.
    limit_shaping_tau_s: float = 0.05
    #: Conditional integration of ``z`` against limit shaping (``numerics.core``):
    #: ``z`` stops winding up while a joint is held at a speed or position limit.
    #: Off by default (the planar figures' numbers); on in the iiwa scenarios.
    integral_anti_windup: bool = False
    #: Null-space joint centering (gradient projection, ``linalg._joint_centering_velocity``):
    #: the centering speed at a joint limit, rad/s; 0 (default) is off.
    joint_centering_speed_rad_s: float = 0.0
    #: Joint centering's convergence rate, 1/s: 0 (default) is the gradient projection
    #: above (speed ``joint_centering_speed_rad_s`` at a limit, a rate of 0.05-0.15 /s
    #: along iiwa14's self-motion); > 0 the constrained Newton step to the centre of the
    #: ranges on the self-motion at this rate, no joint faster than
    #: ``joint_centering_speed_rad_s`` (``linalg._joint_centering_step``; docs/SPATIAL.md).
    joint_centering_rate_per_s: float = 0.0
    #: The gradient projection (``joint_centering_rate_per_s: 0``) settles: it is scaled
    #: by ``min(1, |alpha| / epsilon)``, full while the task error is large and fading
    #: with it, so that at a static target it stops with the task and the arm comes to
    #: rest instead of creeping along its self-motion at 0.05-0.15 /s (docs/SPATIAL.md).
    #: ``false``: it stays on at any error (a tracked moving target keeps it).
    joint_centering_settles: bool = True
    #: The spatial task's attitude branch: ``shortest`` (default, the rotation vector of
    #: ``R_r R^T``, angle <= pi), ``limit_aware`` (the long way round where the short
    #: one would drive a joint into its limit), ``joint_wrap`` (the short one, and
    #: where the flange or base joint is blocked at a limit that the same pose one turn
    #: round is clear of, the target moved along that joint's orbit until it has gone
    #: round), or ``joint_flip`` (the joint wrap, and where two joints are blocked and no
    #: single wrap helps, a flip of a spherical triple, ``(q_a -+ pi, -q_b, q_c -+ pi)``,
    #: the same pose, tracked as a moving target); :mod:`stap_drake.task.spatial`.
    #: ``joint_flip`` is on in ``diagrams/iiwa_static.yaml``; no effect on the planar task.
    attitude_branch: str = "shortest"
    #: Fraction of the model's velocity/acceleration limits the planner may use.
    limit_fraction: float = 0.95
    #: Overrides of the three robust changes (None: follow ``form``).
    null_space_damping: bool | None = None
    s_function_on_output: bool | None = None
    limit_shaping: bool | None = None
    # Obstacle avoidance (eq. 3); see stap_drake.avoidance.
    avoidance: bool = True
    #: ``damper`` (default: velocity dampers in a QP, docs/AVOIDANCE.md), ``robust``
    #: (eq. 3 bounded) or ``literal`` (eq. 3 as printed; ``preset: paper``).
    avoidance_form: str = "damper"
    #: Critical distance of eq. 3, m. Here ``d`` is the surface-to-surface distance
    #: between the obstacle and the arm's collision geometry (a SceneGraph query), not
    #: the paper's distance to the obstacle's centre: the paper's ``d_m`` is this plus
    #: the obstacle's radius.
    d_m_m: float = 0.08
    #: ||xdot_o|| = max(speed_factor * ||xdot_obs||, min_escape_speed), m/s.
    escape_speed_factor: float = 1.5
    min_escape_speed_m_s: float = 0.05
    #: Robust form: bound on ||v|| (rad/s) and on k_o.
    max_avoidance_speed_rad_s: float = 1.5
    max_avoidance_gain: float = 20.0
    #: Robust form: avoidance priority gamma rises from 0 at
    #: ``priority_fraction * d_m`` to 1 at contact.
    priority_fraction: float = 0.5
    #: Damper form (docs/AVOIDANCE.md); the presets in :mod:`stap_drake.avoidance` are
    #: overrides of these defaults. A close point closer than this gets a velocity damper
    #: in the QP, m.
    damper_influence_m: float = 0.15
    #: Damper form: the distance the damper holds the point at (its separation rate may
    #: not be negative there; inside it the point must move away), m: the largest such
    #: distance (see ``damper_safety_min_m``) and the sweep dampers' margin.
    damper_safety_m: float = 0.015
    #: Damper form: the QP's box is also what the acceleration limits reach from the
    #: measured joint velocity in this time (0: the speed limits only), s.
    damper_accel_horizon_s: float = 0.05
    #: Damper form: the approach speed a damper allows is what this deceleration stops in
    #: the distance left to ``damper_safety_m`` (the braking allowance,
    #: ``avoidance.limits.contact.damper_allowance``), m/s^2. The dampers hold for the
    #: reference and for the planned velocity of the next period (docs/AVOIDANCE.md).
    damper_brake_m_s2: float = 1.0
    #: Damper form: the braking allowance's deceleration: ``capacity`` (default: per
    #: pair what the arm can supply along the normal now, less the bias acceleration and
    #: the obstacle's, and a safety distance growing with both sides' closing speed;
    #: ``avoidance.limits.braking``) or ``constant`` (``damper_brake_m_s2``, and the
    #: safety distance of the obstacle's speed alone).
    damper_brake: str = "capacity"
    #: Damper form, ``damper_brake: capacity``: the share of the arm's acceleration
    #: capacity along a pair's normal one row may plan its braking with.
    damper_capacity_share: float = 0.5
    #: Damper form, ``damper_brake: capacity``: the bound on an obstacle's acceleration
    #: the braking keeps in reserve, m/s^2.
    damper_obstacle_accel_m_s2: float = 0.5
    #: Damper form (docs/AVOIDANCE.md): a contact damper's safety distance is
    #: ``min(damper_safety_m, d_0 + tau |v_o|)`` with the obstacle's speed ``|v_o|``
    #: (``avoidance.limits.contact.contact_safety``): the margin is what the obstacle
    #: covers in ``tau``; this is ``d_0``, m. Equal to ``damper_safety_m``: a fixed margin.
    damper_safety_min_m: float = 0.001
    #: Damper form: ``tau`` of ``damper_safety_min_m``, s.
    damper_safety_time_s: float = 0.15
    #: Damper form, ``damper_brake: capacity``: the arm's response time to a planned
    #: velocity (its joint servos' lag), s. A contact pair's safety distance grows by it
    #: times the obstacle's approach speed along the normal, outside the
    #: ``damper_safety_m`` cap: the servos reach an evasion that much late, and the
    #: pair closes the difference
    #: (``avoidance.limits.braking.safety_distance``; 0: the arm follows the plan at once).
    damper_response_time_s: float = 0.04
    #: Damper form: sweep dampers clear each obstacle's path this far ahead of it
    #: (``avoidance.limits.sweep.sweep_dampers``), s; 0: none (contact dampers only).
    damper_sweep_horizon_s: float = 1.0
    #: Damper form: the obstacles' velocity uncertainty (one standard deviation per axis,
    #: m/s) the sweep dampers allow for: 0 for the truth; from a camera, the filter's
    #: velocity noise. A path whose direction it leaves unknown gets no sweep row, and
    #: every row fades in and out over the margins it makes uncertain
    #: (``avoidance.limits.sweep``).
    damper_obstacle_velocity_std_m_s: float = 0.0
    #: Damper form: a velocity damper per close pair of the arm's own non-adjacent links
    #: (``avoidance.limits.selfcollision``; adjacent links are SceneGraph's filtered
    #: pairs). They act while the avoidance runs (a scenario with obstacles).
    damper_self_collision: bool = True
    #: Damper form: the protective stop (``numerics.stop``: brake at the acceleration
    #: limits when a pair outside its safety distance is left short; the core's
    #: ``F_PROTECTIVE_STOP``, the rows' margins are there either way). Off by default:
    #: on fresh crossings it fired at the start or mid-pass and held the arm in the
    #: obstacle's way (docs/AVOIDANCE.md, "Priority by danger and the protective stop").
    damper_protective_stop: bool = False
    #: Numeric core: "compiled" (numba, :mod:`stap_drake.numerics.core`) or "reference"
    #: (the same functions uncompiled, for a debugger); same results (tests/test_kernel.py).
    backend: str = "compiled"

    def resolved(self) -> dict:
        """The three robust switches after applying ``form``."""
        robust = self.form == "robust"

        def pick(v, default):
            return default if v is None else bool(v)

        return dict(
            null_space_damping=pick(self.null_space_damping, robust),
            s_function_on_output=pick(self.s_function_on_output, not robust),
            limit_shaping=pick(self.limit_shaping, robust),
        )


def check_planner(params: PlannerParams, where: str = "planner", laws=ALL_LAWS) -> None:
    """Raises :class:`~stap_drake.errors.ScenarioError` unless the planner's own fields
    (gains, period, damping, law, form, attitude branch, backend) are valid.

    The avoidance fields of :class:`PlannerParams` are the avoidance seam's to check.

    Args:
        params: the parameters.
        where: the dotted path of ``params`` in the scenario, for the messages.
        laws: the laws accepted: every law a scenario may name (the baselines'
            included), or :data:`stap_drake.numerics.laws.LAWS` for the planner system itself.
    """
    p = params
    for name in _POSITIVE:
        value = getattr(p, name)
        if not value > 0:
            raise ScenarioError(f"{where}.{name}: must be > 0, got {value}")
    for name in _NONNEGATIVE:
        if getattr(p, name) < 0:
            raise ScenarioError(f"{where}.{name}: must be >= 0")
    if not 0 < p.limit_fraction <= 1:
        raise ScenarioError(f"{where}.limit_fraction: must be in (0, 1]")
    if p.law not in laws:
        raise ScenarioError(f"{where}.law: {p.law!r} is not one of {', '.join(laws)}")
    if p.form not in FORMS:
        raise ScenarioError(f"{where}.form: {p.form!r} is not 'robust' or 'literal'")
    if p.damping not in DAMPINGS:
        raise ScenarioError(f"{where}.damping: {p.damping!r} is not one of {', '.join(DAMPINGS)}")
    if p.characteristic_length_m < 0:
        raise ScenarioError(f"{where}.characteristic_length_m: must be >= 0 (0: the arm's reach)")
    if p.attitude_branch not in ATTITUDE_BRANCHES:
        raise ScenarioError(
            f"{where}.attitude_branch: {p.attitude_branch!r} is not one of"
            f" {', '.join(ATTITUDE_BRANCHES)}"
        )
    if p.backend not in BACKENDS:
        raise ScenarioError(f"{where}.backend: {p.backend!r} is not one of {', '.join(BACKENDS)}")
