"""Proofs that a contact cannot be avoided: reachable joint boxes that collide everywhere.

From the state ``(q_s, v_s)`` at ``t_s``, joint ``j`` can be, ``tau`` later, only in
the interval a double integrator reaches with ``|a_j| <= A_j``, ``|v_j| <= V_j``
inside its position limits (:func:`reach_box`, a superset of what the arm can reach:
the joints are bounded one by one). A geometry moved by joints ``J`` only (the base
by none, the iiwa14's link 1 by joint 1, link 2 by joints 1 and 2) is then, at time
``t``, somewhere in the box of those joints. If the obstacle meets the geometry at
every configuration of the box, no motion within the limits avoids the contact.

"Every configuration" is certified by cells: with half-widths ``h_j`` and the chain
bound ``rho_j`` (:class:`~.scene.OracleScene`), the distance anywhere in a cell is at
most the distance at its centre plus ``sum_j rho_j h_j``; cells are halved until every
one is proved this way (or a centre is clear, or the budget is spent: no proof).
"""

from __future__ import annotations

import numpy as np

#: Most moving joints below a geometry the proof handles (the box's dimension).
MAX_JOINTS = 2
#: Distance queries per box at most.
EVALUATIONS = 20000
#: Times checked per geometry at most (the deepest at the box centre first).
MAX_TIMES = 8


def _reach(v0, V, A, tau):
    """The largest displacement in +q over ``tau`` from speed ``v0`` (|v| <= V, |a| <= A)."""
    V = np.maximum(V, v0)
    t1 = (V - v0) / A
    accel = v0 * tau + 0.5 * A * tau**2
    cruise = v0 * t1 + 0.5 * A * t1**2 + V * (tau - t1)
    return np.where(tau <= t1, accel, cruise)


def reach_box(q0, v0, limits, tau: float):
    """``(lower, upper)``: every joint position reachable ``tau`` after ``(q0, v0)``."""
    q0, v0 = np.asarray(q0, dtype=float), np.asarray(v0, dtype=float)
    up = q0 + _reach(v0, limits.vmax, limits.amax, tau)
    down = q0 - _reach(-v0, limits.vmax, limits.amax, tau)
    return np.clip(down, limits.lo, limits.hi), np.clip(up, limits.lo, limits.hi)


def _box_collides(scene, g, joints, lo, hi, q_s, t, budget=EVALUATIONS) -> float | None:
    """The certified upper bound of the distance over the box, if it is negative.

    Branch and bound: a cell whose centre is deeper than its bound ``sum_j rho_j h_j``
    is proved; one whose centre is clear ends the proof (a configuration of the box
    misses the obstacle); any other is halved along its widest ``rho_j h_j``.
    """
    rho = scene.rho_geometry[g][joints]
    q = np.array(q_s, dtype=float)
    cells = [(lo[joints].copy(), hi[joints].copy())]
    worst = -np.inf
    for _ in range(budget):
        if not cells:
            return worst
        a, b = cells.pop()
        q[joints] = 0.5 * (a + b)
        d = scene.geometry_distance(g, q, t)
        slack = 0.5 * rho * (b - a)
        if d >= 0.0:
            return None
        if d + slack.sum() < 0.0:
            worst = max(worst, d + slack.sum())
            continue
        k = int(np.argmax(slack))
        mid = 0.5 * (a[k] + b[k])
        b1, a2 = b.copy(), a.copy()
        b1[k], a2[k] = mid, mid
        cells += [(a, b1), (a2, b)]
    return None


def prove_unavoidable(scene, limits, t_s, q_s, v_s, t_end, step_s=0.01) -> str | None:
    """A reason why no motion from ``(q_s, v_s)`` at ``t_s`` avoids a contact before
    ``t_end``, or None (no proof found; that proves nothing).

    Args:
        scene: the :class:`~.scene.OracleScene`.
        limits: the joint limits (``lo, hi, vmax, amax``).
        t_s, q_s, v_s: the start state.
        t_end: the end of the checked window, s.
        step_s: the times checked, s apart.
    """
    times = np.arange(t_s, t_end + 1e-9, step_s)
    for g in scene.arm_ids:
        joints = scene.inboard[g]
        if len(joints) > MAX_JOINTS:
            continue
        name = scene.body_name(g)
        if not joints:
            for t in times:
                d = scene.geometry_distance(g, q_s, t)
                if d < 0.0:
                    return (
                        f"the obstacle meets {name}, which no joint moves, at t = {t:.2f} s "
                        f"({1e3 * d:.1f} mm)"
                    )
            continue
        centre = []
        for t in times:
            lo, hi = reach_box(q_s, v_s, limits, t - t_s)
            q = np.array(q_s, dtype=float)
            q[joints] = 0.5 * (lo[joints] + hi[joints])
            centre.append((scene.geometry_distance(g, q, t), t, lo, hi))
        for d, t, lo, hi in sorted(centre, key=lambda c: c[0])[:MAX_TIMES]:
            if d >= 0.0:
                break
            bound = _box_collides(scene, g, joints, lo, hi, q_s, t)
            if bound is not None:
                names = ", ".join(str(j + 1) for j in joints)
                return (
                    f"at t = {t:.2f} s every position of joint(s) {names} reachable within "
                    f"the limits from the state at {t_s:.2f} s puts {name} into the obstacle "
                    f"(certified distance <= {1e3 * bound:.3f} mm)"
                )
    return None
