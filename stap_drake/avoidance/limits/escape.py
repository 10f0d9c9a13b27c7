"""Eq. 3's null-space term, literal or robust: escape rows and the velocity they give.

For every close point (signed distance ``d < d_m``), the rows ``B^T J_o`` and the
gain-weighted escape velocity ``k_o B^T xdot_o``:

``k_o = (d_m / d)^2 - 1`` (literal; inf at contact) or its smooth bound
``max_avoidance_gain tanh(k_lit / max_avoidance_gain)`` (robust), and
``||xdot_o|| = max(escape_speed_factor ||xdot_obs||, min_escape_speed)`` along
:func:`stap_drake.avoidance.directions.escape_direction`.

The robust form also reports a priority ``gamma`` in [0, 1] that rises from 0 at
``d = priority_fraction d_m`` to 1 at contact. The velocity (:func:`null_space_velocity`)
is the summed per-point DLS pushes (literal) or one stacked DLS solve, its norm
bounded smoothly (robust): the numeric core's ``avoidance_velocity``.
"""

import numpy as np

from stap_drake.avoidance.directions import escape_direction
from stap_drake.avoidance.spheres import stacked_rows
from stap_drake.numerics import laws
from stap_drake.numerics.escape import _avoidance_velocity


def reference_rows(model, space, p, robust, q, obstacles_rows, reach):
    """The rows in numpy on the clearance model's closest points.

    Args:
        model: the clearance model.
        space: the arm's directions (:class:`.space.ArmSpace`).
        p: the planner parameters.
        robust: the robust form (else literal).
        q, obstacles_rows: joint positions (rad) and one row per obstacle.
        reach: how far the query looks (m).

    Returns:
        ``(J_rows, xdot_rows, k_o, clearance, gamma)``: lists of r x s blocks and r
        demands, the largest gain, the smallest signed distance (m) and the priority.
    """
    B, unit = space.B, space.unit
    k_max, gamma = 0.0, 0.0
    points = model.closest_points(q, obstacles_rows, reach)
    ds = [cp.distance for cp in points if cp is not None]
    clearance = min(ds) if ds else np.inf
    J_rows, xdot_rows = [], []
    for cp, row in zip(points, obstacles_rows, strict=True):
        if cp is None or cp.distance >= p.d_m_m:
            continue
        if robust:
            k_lit = (p.d_m_m / max(cp.distance, 1e-9)) ** 2 - 1.0 if cp.distance > 0 else np.inf
            k_o = p.max_avoidance_gain * np.tanh(k_lit / p.max_avoidance_gain)
            gamma = max(
                gamma,
                float(np.clip(1.0 - cp.distance / (p.priority_fraction * p.d_m_m), 0.0, 1.0)) ** 2,
            )
        else:
            k_o = laws.avoidance_gain(cp.distance, p.d_m_m)
        speed = max(p.escape_speed_factor * np.linalg.norm(row[3:6]), p.min_escape_speed_m_s)
        xdot_o = B.T @ (speed * escape_direction(cp, row, space.P)) / unit
        J_rows.append(B.T @ model.point_jacobian(cp) / unit)
        xdot_rows.append(k_o * xdot_o)
        k_max = max(k_max, k_o)
    return J_rows, xdot_rows, float(k_max), float(clearance), float(gamma)


def compiled_rows(model, space, p, robust, q, obstacles_rows, reach, B_c, P_c):
    """:func:`reference_rows` on the compiled query
    (:func:`stap_drake.avoidance.spheres.stacked_rows`).

    ``B_c``, ``P_c``: contiguous copies of ``space.B`` and ``space.P``.

    Returns:
        ``(J_obs, xdot_obs, k_o, clearance, gamma)`` with the rows stacked, or None
        where the compiled query does not apply or an escape needs the reference's
        last resort (an SVD).
    """
    if not model.reachable(obstacles_rows, reach).any():
        return np.zeros((0, space.s)), np.zeros(0), 0.0, np.inf, 0.0
    arrays = model.closest_arrays(q, obstacles_rows, reach)
    if arrays is None:
        return None
    d, g, pA, _, n, J, xB, _, rows = arrays
    r = space.B.shape[1]
    J_out = np.empty((r * len(d), space.s))
    x_out = np.empty(r * len(d))
    scalars = np.empty(3)
    count = stacked_rows(
        d, g, pA, n, J, xB, rows, B_c, P_c, space.unit, p.d_m_m, robust,
        p.max_avoidance_gain, p.priority_fraction, p.escape_speed_factor,
        p.min_escape_speed_m_s, J_out, x_out, scalars,
    )  # fmt: skip
    if count < 0:
        return None
    k_max, clearance, gamma = (float(v) for v in scalars)
    return J_out[: r * count], x_out[: r * count], k_max, clearance, gamma


def null_space_velocity(J_obs, xdot_obs, p, mode, block_rows):
    """The joint velocity of the rows (rad/s), before the task's null-space projection:
    the numeric core's ``_avoidance_velocity`` (``mode``: the core's ``AVOID_STACKED``
    (robust) or ``AVOID_SUMMED`` (literal); ``block_rows``: r)."""
    return _avoidance_velocity(
        J_obs, xdot_obs, p.lambda_sq, mode, block_rows, p.max_avoidance_speed_rad_s
    )
