"""The avoidance forms, each a composition of the limits' rows.

- ``robust`` and ``literal``: eq. 3's term (:mod:`.limits.escape`);
- ``damper``: the contact dampers (:mod:`.limits.contact`) and the sweep dampers
  (:mod:`.limits.sweep`), for the kernel's damper QP.

:func:`stap_drake.avoidance.rows.stack_rows` stacks them for the numeric core.
"""

from dataclasses import dataclass

import numpy as np

from stap_drake.avoidance.clearance import ClearanceModel
from stap_drake.avoidance.config import AVOIDANCE_FORMS
from stap_drake.avoidance.directions import arm_motion_basis
from stap_drake.avoidance.limits import braking, contact, escape, selfcollision, sweep
from stap_drake.avoidance.limits.compiled import DamperKernel
from stap_drake.avoidance.limits.space import ArmSpace, pair_points
from stap_drake.avoidance.rows import AvoidanceRows, stack_rows
from stap_drake.numerics.params import AVOID_DAMPER, AVOID_STACKED, AVOID_SUMMED
from stap_drake.ports import OBSTACLE_STRIDE


@dataclass
class AvoidanceTerm:
    """The avoidance's joint-space push and what it was computed from."""

    v: np.ndarray  # joint-space push, rad/s
    k_o: float  # largest gain over obstacles
    clearance: float  # smallest signed distance, m
    priority: float  # gamma in [0, 1] (robust form); 0 in the literal form


class Avoidance:
    """The avoidance rows of all obstacles (see :mod:`stap_drake.avoidance`).

    Args:
        params: the planner parameters (``PlannerParams``): the avoidance fields,
            ``task_length_unit_m``, ``lambda_sq``, ``limit_fraction``, ``backend``.
        model: the arm's model name.
        obstacles: the obstacle specs (names and shapes).
        ee_frame: the arm's end-effector frame (the end of its serial chain).
    """

    def __init__(self, params, model: str, obstacles, ee_frame: str = "ee"):
        p = params
        self._p = p
        self._model = ClearanceModel(model, obstacles, ee_frame, p.backend)
        if p.avoidance_form not in AVOIDANCE_FORMS:
            raise ValueError(
                f"planner.avoidance_form: {p.avoidance_form!r} is not one of {AVOIDANCE_FORMS}"
            )
        self._form = p.avoidance_form
        self._robust = p.avoidance_form in ("robust", "damper")
        self._s = self._model.plant.num_positions(self._model.arm)
        self._unit = p.task_length_unit_m
        # Queries reach out far enough for the clearance diagnostic.
        self._reach = max(4.0 * p.d_m_m, 0.3)
        # Orthonormal basis B (3 x r) of the directions the arm moves its points in;
        # the core gets B^T J_o and B^T xdot_o (r rows per close point).
        self._B = arm_motion_basis(self._model)
        self._P = self._B @ self._B.T
        self._space = ArmSpace(self._B, self._P, self._unit, self._s)
        # The chain's anchors (sweep dampers): its welded root and the end effector.
        plant = self._model.plant
        self._ee_frame = plant.GetFrameByName(ee_frame, self._model.arm)
        root = plant.get_body(plant.GetBodyIndices(self._model.arm)[0])
        self._model.set_configuration(
            np.zeros(self._s), np.zeros((self._model.num_obstacles, OBSTACLE_STRIDE))
        )
        self._p_base = self._model.frame_origin_in_world(root.body_frame())
        # The joint limits the planner respects (its limit fraction in): the braking
        # barrier's acceleration band (limits.braking).
        q_full_lo, q_full_hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
        v_full, a_full = plant.GetVelocityUpperLimits(), plant.GetAccelerationUpperLimits()
        arm_q, arm_v = self._model._arm_q, self._model._arm_v
        self._limits = (
            q_full_lo[arm_q],
            q_full_hi[arm_q],
            p.limit_fraction * v_full[arm_v],
            p.limit_fraction * a_full[arm_v],
        )
        #: Damper form: the pairs of the arm's own shapes its self-collision dampers
        #: watch (:mod:`.limits.selfcollision`; none with ``damper_self_collision`` off).
        self._self_pairs = []
        if self._form == "damper" and p.damper_self_collision:
            self._self_pairs = selfcollision.self_pairs(self._model, p)
        self._self_checked = False
        #: Damper form: the contact and self-collision rows in one compiled call where the
        #: compiled query applies (:mod:`.limits.compiled`; the Python path otherwise).
        self._kernel = None
        if self._form == "damper" and self._model._compiled is not None:
            self._kernel = DamperKernel(
                self._model._compiled, p, self._space, self._limits, self._reach
            )
            self._kernel.watch(self._self_pairs)
            if p.damper_sweep_horizon_s > 0.0 and self._model._compiled.geo_ids:
                self._kernel.sweep(p, self._p_base, *self._model.segment_order())
            # Compile (or load) the kernel's calls now, not in the first period: the
            # contact rows at rest, then the sweep rows (only a moving obstacle gets them).
            zeros = np.zeros(self._s)
            moving = np.zeros((self._model.num_obstacles, OBSTACLE_STRIDE))
            self._kernel.rows(zeros, zeros, moving)
            moving[:, 3] = 1.0
            self._kernel.rows(zeros, zeros, moving)
        #: Robust and literal forms: the rows from the compiled query where it applies
        #: (:mod:`stap_drake.avoidance.spheres`; same rows as :meth:`_reference_rows`).
        self.compiled_rows = self._model._compiled is not None
        if self.compiled_rows:  # compile (or load) now, not in the first period
            self._B_c, self._P_c = np.ascontiguousarray(self._B), np.ascontiguousarray(self._P)
            self._compiled_rows(
                np.zeros(self._s), np.zeros((self._model.num_obstacles, OBSTACLE_STRIDE))
            )

    @property
    def block_rows(self) -> int:
        """Rows of ``J_obs`` per close point: 2 for the planar arm (z = 0), 3 spatial."""
        return self._B.shape[1]

    @property
    def core_mode(self) -> int:
        """How the numeric core combines the rows (the kernel's ``AVOID_*``)."""
        if self._form == "damper":
            return AVOID_DAMPER
        return AVOID_STACKED if self._robust else AVOID_SUMMED

    def _anchors(self):
        """The chain's anchors: its welded root and the end effector (world)."""
        return self._p_base, self._model.frame_origin_in_world(self._ee_frame)

    def rows(self, q, obstacles_rows, qdot=None) -> AvoidanceRows:
        """The clearance queries of eq. 3: the close points' rows for the numeric core.

        Args:
            q: joint positions, rad.
            obstacles_rows: one row per obstacle, ``[p_WO (3), v_WO (3), radius]``.
            qdot: measured joint velocities (the damper form's braking barrier; None:
                at rest). The robust and literal forms depend on the positions only.

        Returns:
            The :class:`AvoidanceRows`.
        """
        if self._form == "damper":
            return self._damper_rows(q, obstacles_rows, qdot)
        if self.compiled_rows:
            rows_ = self._compiled_rows(q, obstacles_rows)
            if rows_ is not None:
                return rows_
        return self._reference_rows(q, obstacles_rows)

    def _compiled_rows(self, q, obstacles_rows):
        """:meth:`_reference_rows` on the compiled query; None where it does not apply or
        an escape needs the reference."""
        out = escape.compiled_rows(
            self._model, self._space, self._p, self._robust, q, obstacles_rows, self._reach,
            self._B_c, self._P_c,
        )  # fmt: skip
        if out is None:
            return None
        J_obs, xdot_obs, k_o, clearance, gamma = out
        return AvoidanceRows(self._form, J_obs, xdot_obs, k_o, clearance, gamma)

    def _reference_rows(self, q, obstacles_rows) -> AvoidanceRows:
        """:meth:`rows` of the robust and literal forms, in numpy on ClosestPoint objects."""
        J_rows, xdot_rows, k_o, clearance, gamma = escape.reference_rows(
            self._model, self._space, self._p, self._robust, q, obstacles_rows, self._reach
        )
        return stack_rows(self._form, self._s, J_rows, xdot_rows, k_o, clearance, gamma)

    def _damper_rows(self, q, obstacles_rows, qdot=None) -> AvoidanceRows:
        """Rows of the ``damper`` form: the contact dampers (one per close link-obstacle
        pair), the self-collision dampers (one per close pair of non-adjacent links)
        and, with ``damper_sweep_horizon_s > 0``, the sweep dampers."""
        p, space = self._p, self._space
        band = None
        if qdot is None:
            qdot = np.zeros(self._s)
        qdot = np.asarray(qdot, dtype=float)
        self._check_self_pairs(q)
        if self._kernel is not None:
            return self._kernel_rows(q, obstacles_rows, qdot)
        if p.damper_brake == "capacity":
            band = braking.joint_band(q, qdot, self._limits, p)
        points, clearance = pair_points(
            self._model,
            space,
            p,
            q,
            obstacles_rows,
            self._reach,
            qdot if band is not None else None,
        )
        limits = [contact.closest_dampers(points, space, p, band, qdot)]
        if self._self_pairs:
            G, h, _, info = selfcollision.self_dampers(
                self._model, self._self_pairs, q, space, p, band, qdot
            )
            limits.append((G, h, info))
            # The self queries may move the model's configuration: back to q (the anchors).
            self._model.set_configuration(q, obstacles_rows)
        if p.damper_sweep_horizon_s > 0.0:
            limits.append(
                sweep.sweep_dampers(self._model, space, p, q, obstacles_rows, self._anchors)
            )
        return stack_rows(self._form, self._s, [], [], 0.0, clearance, dampers=limits)

    def _check_self_pairs(self, q):
        """Drops the self pairs within the safety distance at the first configuration
        seen (the start, collision-free by the scenario): the model's own overlaps there."""
        if self._self_pairs and not self._self_checked:
            self._self_pairs = selfcollision.apart_at(self._model, self._self_pairs, q, self._p)
            self._self_checked = True
            if self._kernel is not None:
                self._kernel.watch(self._self_pairs)

    def damper_kernel(self, q):
        """The damper form's compiled kernel (:class:`.limits.compiled.DamperKernel`),
        which the planner's compiled period calls directly for the rows :meth:`rows`
        gives; None where there is none (another form, or the Python path). ``q``: the
        measured joint positions (the first call checks the self pairs there, as
        :meth:`rows` does)."""
        if self._kernel is not None:
            self._check_self_pairs(q)
        return self._kernel

    def _kernel_rows(self, q, obstacles_rows, qdot) -> AvoidanceRows:
        """:meth:`_damper_rows` from the compiled kernel (:class:`.limits.compiled.
        DamperKernel`: the contact, self-collision and sweep rows)."""
        rows = np.asarray(obstacles_rows, dtype=float).reshape(-1, OBSTACLE_STRIDE)
        G, h, info, clearance = self._kernel.rows(q, qdot, rows)
        info = info.copy()
        return AvoidanceRows(
            self._form, G.copy(), h.copy(), 0.0, clearance, num_damper_rows=len(h),
            distance=info[:, 0], safety_distance=info[:, 1], closing_speed=info[:, 2],
        )  # fmt: skip

    def compute(self, q, obstacles_rows, qdot=None) -> AvoidanceTerm:
        """The joint-space push ``v`` (the core's avoidance solve, outside the period).

        Robust form: all close points at once (stacked DLS), so one obstacle's
        push cannot drive another link into its own obstacle, as summed pushes
        can; ``||v||`` bounded smoothly. Literal form: eq. 3 per obstacle, summed.
        Damper form: no push (zero; its QP needs the task: :mod:`stap_drake.numerics.core`).

        Args:
            q, obstacles_rows, qdot: as for :meth:`rows`.

        Returns:
            The :class:`AvoidanceTerm` (its priority as the planner applies it).
        """
        r = self.rows(q, obstacles_rows, qdot)
        if self._form == "damper":
            return AvoidanceTerm(np.zeros(self._s), r.k_o, r.clearance, 0.0)
        v = escape.null_space_velocity(
            r.J_obs, r.xdot_obs, self._p, self.core_mode, self.block_rows
        )
        return AvoidanceTerm(v, r.k_o, r.clearance, r.priority)


def make_avoidance(params, model: str, obstacles, ee_frame: str = "ee"):
    """The avoidance term for the obstacles, or None (none, or ``params.avoidance`` off).

    Args:
        params: the planner parameters (``Scenario.planner``).
        model: the arm's model name (``Scenario.model``).
        obstacles: the obstacle specs (``Scenario.obstacles``).
        ee_frame: the end-effector frame (``Scenario.ee_frame``).
    """
    if not obstacles or not params.avoidance:
        return None
    return Avoidance(params, model, obstacles, ee_frame)


def obstacle_rows(flat) -> np.ndarray:
    """The ``obstacles`` port vector as one row per obstacle."""
    return np.asarray(flat, dtype=float).reshape(-1, OBSTACLE_STRIDE)
