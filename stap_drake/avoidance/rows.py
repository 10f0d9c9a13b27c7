"""The builder: the limits' rows stacked into what the numeric core takes.

As mink's ``solve_ik`` stacks each limit's ``compute_qp_inequalities``, one
function (:func:`stack_rows`) stacks the rows of the limits a form uses
(:mod:`stap_drake.avoidance.limits`): the escape rows ``J_obs``,
``xdot_obs`` (eq. 3's term), or the damper form's rows ``G qdot >= h``
(contact, then sweep dampers).

Two limits of the damper form are not rows of this package: the QP's joint
velocity box (the speed limits) and the acceleration reach (what the
acceleration limits reach from the measured velocity in
``damper_accel_horizon_s``). Both depend on the measured joint velocity and
the arm's limits only, so the compiled kernel computes them inside the period
(``damper_box`` in the numeric core, applied by the kernel's damper QP).
"""

from dataclasses import dataclass, field

import numpy as np


def _none():
    return np.zeros(0)


@dataclass
class AvoidanceRows:
    """The avoidance data the numeric core takes.

    Attributes:
        form: ``avoidance_form`` (robust, literal or damper).
        J_obs: (r k) x s stacked Jacobians of the k close points (task units/rad);
            in the damper form its ``num_damper_rows`` damper rows.
        xdot_obs: the stacked gain-weighted escape velocities ``k_o xdot_o``; in the
            damper form the damper rows' bounds.
        k_o: the largest gain over obstacles.
        clearance: the smallest signed distance (m).
        gamma: the distance priority in [0, 1] (robust form; 0 in the literal and
            damper forms: the QP decides what the task gives up).
        num_damper_rows: damper form: the number of damper rows at the end of ``J_obs``.
        distance, safety_distance, closing_speed: damper form, one per damper row: the
            pair's signed distance ``d`` (m), its safety distance ``d_s`` (m) and its
            closing speed at the measured velocities (m/s, positive approaching); NaN
            for a row that is not a pair's (the sweep dampers). The protective stop
            reads ``d - d_s`` (:attr:`margin`).
    """

    form: str
    J_obs: np.ndarray
    xdot_obs: np.ndarray
    k_o: float
    clearance: float
    gamma: float = 0.0
    num_damper_rows: int = 0
    distance: np.ndarray = field(default_factory=_none)
    safety_distance: np.ndarray = field(default_factory=_none)
    closing_speed: np.ndarray = field(default_factory=_none)

    @property
    def margin(self) -> np.ndarray:
        """``d - d_s`` per damper row (m; NaN: not a pair's row; NaN for every row where
        the builder gave no distances)."""
        if self.distance.shape[0] != self.num_damper_rows:
            return np.full(self.num_damper_rows, np.nan)
        return self.distance - self.safety_distance

    @property
    def priority(self):
        """The kernel's one priority slot: what the compiled core reads per form.

        Robust and literal forms: ``gamma``. Damper form: ``num_damper_rows``.
        """
        if self.form == "damper":
            return self.num_damper_rows
        return self.gamma


def stack_rows(form, s, J_rows, xdot_rows, k_o, clearance, gamma=0.0, dampers=None):
    """Stacks the limits' rows into one :class:`AvoidanceRows`.

    Args:
        form: ``avoidance_form``.
        s: number of arm joints.
        J_rows, xdot_rows: the escape rows, lists of r x s blocks and r demands.
        k_o, clearance: the largest gain and the smallest signed distance (m).
        gamma: the escape's priority.
        dampers: the damper form's rows, a list of ``(G, h)`` or ``(G, h, (d, d_s,
            closing))`` (lists of rows, bounds and, per row, the pair's distance, safety
            distance and closing speed; NaN without), one per damper limit, in order;
            None for the other forms.

    Returns:
        The :class:`AvoidanceRows`.
    """
    if dampers is not None:
        G_rows, h_rows, meta = [], [], [[], [], []]
        for limit in dampers:
            G, h = limit[0], limit[1]
            G_rows, h_rows = G_rows + list(G), h_rows + list(h)
            info = limit[2] if len(limit) > 2 else ([np.nan] * len(G),) * 3
            for column, values in zip(meta, info, strict=True):
                column.extend(values)
        J_obs = np.vstack(J_rows + G_rows) if G_rows or J_rows else np.zeros((0, s))
        xdot_obs = np.concatenate(xdot_rows + [np.array(h_rows)])
        d, d_s, closing = (np.array(column, dtype=float) for column in meta)
        return AvoidanceRows(
            form, J_obs, xdot_obs, float(k_o), float(clearance), num_damper_rows=len(G_rows),
            distance=d, safety_distance=d_s, closing_speed=closing,
        )  # fmt: skip
    J_obs = np.vstack(J_rows) if J_rows else np.zeros((0, s))
    xdot_obs = np.concatenate(xdot_rows) if xdot_rows else np.zeros(0)
    return AvoidanceRows(form, J_obs, xdot_obs, float(k_o), float(clearance), gamma)
