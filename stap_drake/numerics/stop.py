"""The damper form's protective stop, compiled: when it is commanded, and what it does.

A damper row ``D_i qdot >= b_i`` of a pair outside its safety distance
(``d - d_s > 0``) that a solve leaves short (slack ``sigma_i > 0``) says the pair
closes faster than the arm can brake from before ``d_s``: the braking barrier
(:mod:`stap_drake.avoidance.limits.braking`) has no safe motion ahead in the box.
The period then commands a protective stop (:func:`protective_stop`) where stopping
does not raise that pair's closing speed (the solution does not separate it). Rows
already within their safety distance demand the escape instead (they are violated
by construction until the pair is out, and their shortfall is the escape speed the
arm cannot reach at once): while one exists there is no stop
(docs/AVOIDANCE.md, "Priority by danger and the protective stop").
"""

from __future__ import annotations

from stap_drake.numerics.jit import njit

#: The protective stop's tolerance (m/s): a pair row outside its safety distance counts
#: as left short when its slack after a damper solve is above this (in the row's scale:
#: pair rows are weighted by their time to the safety distance, up to 100x, so a sooner
#: one counts at a smaller shortfall; docs/AVOIDANCE.md, "Priority by danger and the
#: protective stop").
PROTECTIVE_STOP_SLACK_M_S = 0.01


@njit(cache=True)
def inside_safety(margin):
    """Whether a pair row is already within its safety distance (``d - d_s <= 0``)."""
    for i in range(margin.shape[0]):
        if margin[i] <= 0.0:
            return True
    return False


@njit(cache=True)
def no_safe_motion(D, sigma, x, margin, tol):
    """Whether a damper solve left no safe motion ahead: a pair row outside its safety
    distance (``margin = d - d_s > 0``) is short by more than ``tol`` (``sigma``: the
    approach is faster than the arm can brake from before ``d_s``) and the solution
    ``x`` does not separate the pair (``D_i x <= 0``: stopping the arm leaves the pair's
    closing speed no higher than the solution's). Rows without a margin (NaN: not a
    pair's row) and rows past the margins given do not count.
    """
    for i in range(min(D.shape[0], margin.shape[0])):
        if not (margin[i] > 0.0 and sigma[i] > tol):
            continue
        rate = 0.0
        for j in range(x.shape[0]):
            rate += D[i, j] * x[j]
        if rate <= 0.0:
            return True
    return False


@njit(cache=True)
def protective_stop(qdot_cmd, wdot, zdot, a_max, eta_d, c, period):
    """Overwrites the period's ``wdot`` and ``zdot`` with a protective stop: the planned
    joint velocity ``qdot_cmd + period c wdot / eta_d`` brakes toward zero at the
    acceleration limits ``a_max`` (reaching zero without overshoot), and the integral
    ``z`` is held (``zdot = 0``). ``c`` as in :func:`damper_filter`; nothing brakes for
    ``c <= 0`` (``wdot = 0``).

    Braking only lowers each joint's speed, so the position limits hold as they do for
    the acceleration band (which keeps a stop at ``a_max`` within them).
    """
    for j in range(qdot_cmd.shape[0]):
        zdot[j] = 0.0
        v = qdot_cmd[j]
        if c <= 0.0 or v == 0.0:
            wdot[j] = 0.0
            continue
        a = min(a_max[j], abs(v) / (period * c))
        wdot[j] = -eta_d * a if v > 0.0 else eta_d * a
