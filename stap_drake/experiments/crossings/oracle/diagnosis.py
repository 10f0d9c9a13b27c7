"""Where a contact happened and what the arm could do there.

At the sample before the first contact: the arm body closest to the obstacle, the
obstacle's closing speed along the contact normal, the arm point's own speed along
it, and the point's capacity along the normal: the largest speed
``sum_j |n^T J_j| V_j`` and acceleration ``sum_j |n^T J_j| A_j`` the joint limits give
it there (the Coriolis term left out), with the time ``u / alpha`` it needs to match
the obstacle's normal speed ``u`` from rest.
"""

from __future__ import annotations

import numpy as np


def contact_diagnosis(scene, limits, log, i_hit: int) -> dict:
    """The contact's body, closing speed and the arm's capacity there (see the module)."""
    i = max(int(i_hit) - 1, 0)
    t = float(log["t"][i])
    q = np.asarray(log["q"][i], dtype=float)
    qdot = np.asarray(log["qdot"][i], dtype=float)
    _, body, n_away, J, k = scene.closest(q, t)
    row = n_away @ J
    v_obs = scene.obstacle_velocities(t)[k]
    u = float(v_obs @ n_away)
    alpha = float(np.abs(row) @ limits.amax)
    return {
        "body": body,
        "obstacle_speed_m_s": float(np.linalg.norm(v_obs)),
        "obstacle_normal_speed_m_s": u,
        "arm_normal_speed_m_s": float(row @ qdot),
        "closing_speed_m_s": float(u - row @ qdot),
        "normal_speed_capacity_m_s": float(np.abs(row) @ limits.vmax),
        "normal_accel_capacity_m_s2": alpha,
        "match_time_s": float(max(u, 0.0) / alpha) if alpha > 0 else None,
    }
