"""A motion that keeps clear: trajectory optimization, then a certified dense check.

The motion is a joint-space double integrator on knots ``dt`` apart from the start
state ``(q_s, v_s)`` at ``t_s``: piecewise-constant accelerations, so positions are
exactly quadratic between knots, the speed and acceleration bounds at the knots hold
everywhere, and the arm comes to rest at the last knot and stays there. The
decision variables are the knots' positions, speeds and accelerations (linear
dynamics, box limits); the clearance is a nonlinear constraint (every arm-obstacle
pair at least ``margin`` apart, SceneGraph's signed distance with its gradient) at
sampled times: the knots, the middle of every interval, and times of the rest
phase while an obstacle is within reach. SNOPT solves it (IPOPT where SNOPT is not
built in), from several initial guesses.

A solution counts only after :func:`certify`: the clearance is positive at every
time from ``t_s`` until every obstacle has left the arm's reach for good, proved by
sphere tracing (``|dd/dt| <= |v_obs| + sum_j rho_j |qdot_j|``, so a clearance ``d``
at ``t`` stays positive for ``d / L``), and the limits hold on the exact quadratic
path. Where the check fails, the failing time joins the samples and the problem is
solved again (a few rounds).
"""

from __future__ import annotations

import numpy as np
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import IpoptSolver, MathematicalProgram, SnoptSolver

#: Pair distances beyond this are capped (constant, zero gradient), m.
DISTANCE_CAP_M = 0.15
#: Rounds of solve and check; sampled times added where the check failed.
MAX_ROUNDS = 4
#: Weight of the end effector's squared distance from its target in the polishing
#: solve, per second of motion (the acceleration's weight is 1e-3).
TRACKING_WEIGHT = 100.0
#: Major iterations of the polishing solve (its best point so far is checked).
POLISH_ITERATIONS = 60
#: Sphere tracing stops (the check fails) below this step, s.
MIN_STEP_S = 1e-6


class Motion:
    """The knot trajectory: ``q (N+1 x n), v (N+1 x n), a (N x n)`` from ``t_s``."""

    def __init__(self, t_s, dt, q, v, a):
        self.t_s, self.dt = float(t_s), float(dt)
        self.q, self.v, self.a = (np.asarray(x, dtype=float) for x in (q, v, a))
        self.N = len(self.a)
        self.t_end = self.t_s + self.N * self.dt

    def knot(self, t):
        """``(k, tau)``: the interval holding ``t`` and the time into it (k = N: at rest)."""
        if t >= self.t_end:
            return self.N, 0.0
        k = min(int((t - self.t_s) / self.dt), self.N - 1)
        return k, t - self.t_s - k * self.dt

    def state(self, t):
        """``(q, v)`` at ``t``."""
        k, tau = self.knot(t)
        if k == self.N:
            return self.q[-1], np.zeros_like(self.q[-1])
        a = self.a[k]
        return self.q[k] + tau * self.v[k] + 0.5 * tau**2 * a, self.v[k] + tau * a


def _limits_hold(m: Motion, limits, tol=1e-7) -> bool:
    """The limits on the exact path (positions: the knots and each interval's vertex)."""
    ok = np.all(np.abs(m.v) <= limits.vmax + tol) and np.all(np.abs(m.a) <= limits.amax + tol)
    ok = ok and np.all(m.q >= limits.lo - tol) and np.all(m.q <= limits.hi + tol)
    with np.errstate(divide="ignore", invalid="ignore"):
        tau = np.where(m.a != 0.0, -m.v[:-1] / m.a, -1.0)
    inside = (tau > 0.0) & (tau < m.dt)
    vertex = m.q[:-1] + tau * m.v[:-1] + 0.5 * tau**2 * m.a
    vertex = np.where(inside, vertex, m.q[:-1])
    return bool(ok and np.all(vertex >= limits.lo - tol) and np.all(vertex <= limits.hi + tol))


def certify(scene, m: Motion, limits, t_gone):
    """Is the motion clear of every obstacle from its start until ``t_gone``?

    Returns:
        ``(ok, min sampled clearance (m), failing time or None)``.
    """
    if not _limits_hold(m, limits):
        return False, None, None
    t, worst = m.t_s, np.inf
    while t < t_gone:
        q, _ = m.state(t)
        d = scene.min_clearance(q, t)
        worst = min(worst, d)
        if d <= 0.0:
            return False, worst, t
        k, _ = m.knot(t)
        if k < m.N:
            vmax = np.maximum(np.abs(m.v[k]), np.abs(m.v[k + 1]))
            end = m.t_s + (k + 1) * m.dt
        else:
            vmax, end = np.zeros(scene.n), t_gone
        L = scene.obstacle_speed(t) + float(np.dot(scene.rho, vmax))
        h = min(0.9 * d / L if L > 0.0 else np.inf, end - t)
        if end - t > MIN_STEP_S and h < MIN_STEP_S:
            return False, worst, t
        t = t + max(h, MIN_STEP_S)
    return True, float(worst), None


def _sample_fn(scene, t, tau, cap):
    """The clearance constraint at ``t`` on ``[q_k, v_k, a_k]`` (or ``[q_N]``)."""
    n = scene.n
    w = np.array([1.0, tau, 0.5 * tau**2])

    def f(x):
        ad = x.dtype == object
        xv = ExtractValue(x).ravel() if ad else np.asarray(x, dtype=float)
        parts = xv.reshape(-1, n)
        q = w[: len(parts)] @ parts
        d, G = scene.pair_distances(q, t, cap, gradient=ad)
        if not ad:
            return d
        Gx = np.hstack([wi * G for wi in w[: len(parts)]])
        return InitializeAutoDiff(d, Gx @ ExtractGradient(x))

    return f


def _tracking_fn(scene, target, weight):
    """``weight |p_ee(q) - target|^2``, the tracking cost at a knot."""

    def f(x):
        ad = x.dtype == object
        q = ExtractValue(x).ravel() if ad else np.asarray(x, dtype=float)
        p, J = scene.ee_point(q)
        e = p - target
        if not ad:
            return weight * float(e @ e)
        return InitializeAutoDiff(
            np.array([weight * float(e @ e)]), (2.0 * weight * e @ J)[None, :] @ ExtractGradient(x)
        ).ravel()[0]

    return f


def solve(scene, limits, start, guess: Motion, samples, margin, iterations=300, targets=None):
    """One solve from ``guess``; returns the solution as a :class:`Motion` (or None).

    With ``targets`` ((N+1) x 3, m), the end effector's squared distance from them at
    the knots is added to the cost (the least tracking loss among clear motions)."""
    t_s, q_s, v_s = start
    N, dt, n = guess.N, guess.dt, scene.n
    prog = MathematicalProgram()
    q = prog.NewContinuousVariables(N + 1, n, "q")
    v = prog.NewContinuousVariables(N + 1, n, "v")
    a = prog.NewContinuousVariables(N, n, "a")
    prog.AddBoundingBoxConstraint(q_s, q_s, q[0])
    prog.AddBoundingBoxConstraint(v_s, v_s, v[0])
    prog.AddBoundingBoxConstraint(np.zeros(n), np.zeros(n), v[N])
    # Between knots a position leaves the chord by at most |a| dt^2 / 8: the knots keep
    # that far inside the limits (the first one no further in than the start), so the
    # exact path stays within them.
    pad = limits.amax * dt**2 / 8.0
    for k in range(1, N + 1):
        lo, hi = limits.lo + pad, limits.hi - pad
        if k == 1:
            lo, hi = np.minimum(lo, q_s), np.maximum(hi, q_s)
        prog.AddBoundingBoxConstraint(lo, hi, q[k])
        if k < N:
            prog.AddBoundingBoxConstraint(-limits.vmax, limits.vmax, v[k])
    eye, zeros = np.eye(n), np.zeros(n)
    pos_eq = np.hstack([-eye, eye, -dt * eye, -0.5 * dt**2 * eye])
    vel_eq = np.hstack([-eye, eye, -dt * eye])
    for k in range(N):
        prog.AddBoundingBoxConstraint(-limits.amax, limits.amax, a[k])
        # q_k+1 = q_k + dt v_k + dt^2 / 2 a_k,  v_k+1 = v_k + dt a_k.
        prog.AddLinearEqualityConstraint(
            pos_eq, zeros, np.concatenate([q[k], q[k + 1], v[k], a[k]])
        )
        prog.AddLinearEqualityConstraint(vel_eq, zeros, np.concatenate([v[k], v[k + 1], a[k]]))
        prog.AddQuadraticCost(2e-3 * dt * np.eye(n), np.zeros(n), a[k])  # 1e-3 dt |a|^2
    if targets is not None:
        for k in range(1, N + 1):
            prog.AddCost(_tracking_fn(scene, np.asarray(targets[k]), TRACKING_WEIGHT * dt), q[k])
    P = len(scene.pairs)
    for t in samples:
        k, tau = guess.knot(t)
        xs = q[N] if k == N else np.concatenate([q[k], v[k], a[k]])
        prog.AddConstraint(
            _sample_fn(scene, t, tau, DISTANCE_CAP_M), np.full(P, margin), np.full(P, np.inf), xs
        )
    prog.SetInitialGuess(q, guess.q)
    prog.SetInitialGuess(v, guess.v)
    prog.SetInitialGuess(a, guess.a)
    snopt = SnoptSolver()
    solver = snopt if snopt.available() else IpoptSolver()
    from pydrake.solvers import SolverOptions

    options = SolverOptions()
    if solver is snopt:
        options.SetOption(snopt.solver_id(), "Major iterations limit", iterations)
        options.SetOption(snopt.solver_id(), "Iterations limit", 20 * iterations)
    else:
        options.SetOption(solver.solver_id(), "max_iter", iterations)
    result = solver.Solve(prog, None, options)
    if not np.all(np.isfinite(result.GetSolution(q))):
        return None
    return Motion(t_s, dt, result.GetSolution(q), result.GetSolution(v), result.GetSolution(a))


def initial_samples(scene, m: Motion, t_gone, spacing_m=0.03):
    """The knots, the middle of every interval, and rest-phase times while an obstacle is in
    reach (``spacing_m`` of obstacle travel apart)."""
    ts = [m.t_s + (k + f) * m.dt for k in range(m.N) for f in (0.5, 1.0)]
    reach = scene.arm_radius() + DISTANCE_CAP_M
    t = m.t_end
    while t < t_gone:
        if np.min(np.linalg.norm(scene.obstacle_positions(t), axis=1)) < reach:
            ts.append(t)
        t += spacing_m / max(scene.obstacle_speed(t), 1e-3)
    return ts


def ee_deviation(scene, m: Motion, targets) -> float:
    """The end effector's largest distance from its target at the knots, m."""
    return float(
        max(np.linalg.norm(scene.ee_point(q)[0] - p) for q, p in zip(m.q, targets, strict=True))
    )


def search(scene, limits, start, guesses, t_gone, margin=0.003, targets=None):
    """Tries every guess (a few rounds each) until one certified motion is found.

    With ``targets`` (the end effector's targets at the knots), a found motion is
    polished: solved again with the tracking cost, kept if it passes the check too.

    Returns:
        ``{"found", "guess", "min_clearance_m", "rounds", "motion", "ee_deviation_m"}``
        (``tried`` instead when nothing was found).
    """
    tried = []
    for name, guess in guesses:
        samples = initial_samples(scene, guess, t_gone)
        m = guess
        for r in range(MAX_ROUNDS):
            m = solve(scene, limits, start, m, samples, margin)
            if m is None:
                break
            ok, worst, t_fail = certify(scene, m, limits, t_gone)
            if ok:
                out = {"found": True, "guess": name, "min_clearance_m": worst, "rounds": r + 1}
                if targets is not None:
                    out["ee_deviation_m"] = ee_deviation(scene, m, targets)
                    p = solve(scene, limits, start, m, samples, margin, POLISH_ITERATIONS, targets)
                    if p is not None:
                        ok, worst_p, _ = certify(scene, p, limits, t_gone)
                        if ok and ee_deviation(scene, p, targets) < out["ee_deviation_m"]:
                            out.update(min_clearance_m=worst_p, guess=f"{name}, polished")
                            out["ee_deviation_m"] = ee_deviation(scene, p, targets)
                            m = p
                return {**out, "motion": m}
            if t_fail is None:
                break  # limits broken: the solver did not converge
            samples = sorted({*samples, t_fail, t_fail - 0.25 * m.dt, t_fail + 0.25 * m.dt})
        tried.append(name)
    return {"found": False, "tried": tried}
