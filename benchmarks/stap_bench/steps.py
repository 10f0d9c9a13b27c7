"""The per-step rows: the planner step and its pieces (maths, avoidance, clearance
queries) per obstacle count, timed in rounds interleaved with Drake's DIK step and
given as ratios to it; the breakdown of one step; the scaling over generated chains."""

from __future__ import annotations

import numpy as np

from stap_bench.cases import DiffIkCase, PlannerCase
from stap_bench.timing import _stats, _timed_samples, time_calls
from stap_drake.ports import OBSTACLE_STRIDE

#: The obstacle counts of the damper form's step rows.
DAMPER_OBSTACLES = (1, 4, 16)


def bench_step(num_obstacles: int, n: int, warmup: int, form="robust", step=None) -> dict:
    """The pieces of one planner step with ``num_obstacles`` spheres; ``planner_step``
    is ``step`` (the interleaved rounds' samples, :func:`bench_vs_dik`), not timed again."""
    case = PlannerCase(7, num_obstacles, form=form)
    out = {
        "planner_step": step,
        "planner_maths": time_calls(case.maths, n, warmup),
        "avoidance": case.avoidance is not None,
    }
    if case.avoidance is not None and num_obstacles:
        obstacles = case.obstacles.reshape(-1, OBSTACLE_STRIDE)
        out["avoidance_compute"] = time_calls(
            lambda: case.avoidance.compute(case.q, obstacles), n, warmup
        )
        model = case.avoidance._model
        reach = case.avoidance._reach
        out["clearance_query"] = time_calls(
            lambda: model.closest_points(case.q, obstacles, reach), n, warmup
        )
        out["clearance_query_full"] = time_calls(
            lambda: model.closest_points_full(case.q, obstacles, reach), n, warmup
        )
    return out


def bench_steps(n: int, form: str, interleaved: dict, counts) -> dict:
    """:func:`bench_step` of ``form`` per obstacle count, the step itself from
    ``interleaved`` (:func:`bench_vs_dik`)."""
    out = {}
    for k in counts:
        m = n if k < 16 else max(n // 5, 10)
        step = interleaved[str(k)]["planner_step"]
        out[str(k)] = bench_step(k, m, max(m // 10, 2), form=form, step=step)
    return out


#: Rounds of :func:`bench_vs_dik`.
INTERLEAVED_ROUNDS = 10


def bench_vs_dik(
    n: int, form: str, counts=DAMPER_OBSTACLES, rounds: int = INTERLEAVED_ROUNDS
) -> dict:
    """The planner step of ``form`` with ``counts`` obstacles against Drake's DIK step,
    interleaved.

    Timed one after the other, the two medians met different spells of the machine
    (on a shared virtual machine a slow spell lasts 0.1-1 s): the same code gave a
    4-obstacle ratio of 0.98-1.74 in four runs. Here each of ``rounds`` rounds times
    ``n / rounds`` calls of every case in turn (the order rotated from round to round),
    and the ratio is the median over the rounds of the round's damper median over the
    round's DIK median, with its range over the rounds.
    """
    cases = {str(k): PlannerCase(7, k, form=form) for k in counts}
    dik = DiffIkCase(PlannerCase(7, 0))
    counter = iter(range(10**9))
    fns = {k: (c.step, c.nudge) for k, c in cases.items()}
    fns["dik"] = (lambda: dik.step(next(counter)), None)
    per = max(n // rounds, 5)
    for fn, before in fns.values():  # warm-up
        _timed_samples(fn, max(per // 10, 2), before)
    names = list(fns)
    samples = {k: [] for k in names}
    for r in range(rounds):
        for k in names[r % len(names) :] + names[: r % len(names)]:
            fn, before = fns[k]
            samples[k].append(_timed_samples(fn, per, before))
    dik_medians = np.array([np.median(x) for x in samples["dik"]])
    out = {"rounds": rounds, "drake_diffik": _stats(np.concatenate(samples["dik"]))}
    for k in cases:
        ratios = np.array([np.median(x) for x in samples[k]]) / dik_medians
        out[k] = {
            "planner_step": _stats(np.concatenate(samples[k])),
            "ratio_median": float(np.median(ratios)),
            "ratio_min": float(np.min(ratios)),
            "ratio_max": float(np.max(ratios)),
        }
    return out


def damper_ratios(interleaved: dict) -> dict:
    """The damper step / Drake DIK step, per obstacle count (headline keys), from
    :func:`bench_vs_dik`."""
    out = {}
    for k in DAMPER_OBSTACLES:
        r = interleaved[str(k)]
        out[f"damper_ratio_{k}_obstacles_median"] = r["ratio_median"]
        out[f"damper_ratio_{k}_obstacles_range"] = [r["ratio_min"], r["ratio_max"]]
        out[f"damper_{k}_obstacles_p99_us"] = r["planner_step"]["p99_us"]
    return out


def robust_ratios(interleaved: dict) -> dict:
    """The robust form's step / Drake DIK step (headline keys: 0 obstacles as
    ``ratio_median``, and per obstacle count), from :func:`bench_vs_dik`."""
    r0, dik = interleaved["0"], interleaved["drake_diffik"]
    out = {
        "ratio_median": r0["ratio_median"],
        "ratio_range": [r0["ratio_min"], r0["ratio_max"]],
        "ratio_p99": r0["planner_step"]["p99_us"] / dik["p99_us"],
        "planner_median_us": r0["planner_step"]["median_us"],
        "planner_p99_us": r0["planner_step"]["p99_us"],
        "planner_max_us": r0["planner_step"]["max_us"],
        "diffik_median_us": dik["median_us"],
    }
    for k in DAMPER_OBSTACLES:
        key = "ratio_1_obstacle_median" if k == 1 else f"ratio_{k}_obstacles_median"
        out[key] = interleaved[str(k)]["ratio_median"]
    return out


def bench_breakdown(n: int, warmup: int) -> dict:
    """Cost of the pieces of one step (7 joints, no obstacles)."""
    from stap_drake.numerics.backend import plan_core, plan_core_function

    case = PlannerCase(7, 0)
    p = case.planner
    task = p.task
    x, J = task.pose_and_jacobian(case.q)
    tb = task.evaluate(case.q, case.x_r, np.zeros_like(case.x_r))
    s = case.s
    args = (tb.e, tb.J, tb.xdot_r, tb.S, case.q, case.qdot, *np.split(case.zw, 2))
    args += (case.q, p._q_lo, p._q_hi, p._v_max, p._a_max, np.zeros((0, s)), np.zeros(0), 0.0)
    args += (p._gains, p._flags)
    reference = plan_core_function("reference")
    from stap_drake.task.chain import chain_kinematics, serial_chain

    chain = serial_chain(p.task.plant, p.task.frame_name)
    X_WE, J6 = np.empty((4, 4)), np.empty((6, s))
    fixed = p._fast
    dv = case._state.get_mutable_discrete_state()
    held = dv.get_mutable_value(2)
    xs, zw = np.r_[case.q, case.qdot], case.zw.copy()
    q_d = case.q.copy()
    state_out = (np.empty(s), np.empty(s), held.copy(), np.empty(p.layout.size))
    # np.zeros(0): the task state of a task without one (planar7 here).
    period_args = (xs, case.x_r, np.zeros(3), np.ones(1), zw, q_d, np.zeros(0), *fixed)
    period_args += (np.zeros((0, s)), np.zeros(0), np.zeros(0), 0.0, 0.0, np.inf)
    period_args += (p._gains, p._flags)

    def compiled_period():
        q_d[:] = case.q  # the same period every call
        return p._period_step(*period_args, state_out[0], *state_out[1:])

    parts = {
        "compiled period (period_step: kinematics, task block, core, commands)": compiled_period,
        "kinematics, compiled serial chain": lambda: chain_kinematics(
            case.q, chain.A, chain.axis, chain.kind, chain.qidx, chain.T_E, X_WE, J6
        ),
        "kinematics (Drake pose + Jacobian)": lambda: task.pose_and_jacobian(case.q),
        "pose error": lambda: task.full_error(case.x_r, x),
        "numeric core, compiled kernel": lambda: plan_core(*args),
        "numeric core, uncompiled (backend: reference)": lambda: reference(*args),
        "framework: read inputs and state": lambda: (
            p._measured.Eval(case.context),
            p.integrals(case.context),
        ),
    }
    return {name: time_calls(fn, n, warmup) for name, fn in parts.items()}


def bench_diffik(n: int, warmup: int) -> dict:
    case = PlannerCase(7, 0)
    dik = DiffIkCase(case)
    result = dik.step()
    counter = iter(range(10**9))
    stats = time_calls(lambda: dik.step(next(counter)), n, warmup)
    stats["status"] = str(result.status)
    return stats


def bench_scaling(joints, obstacles, n: int, warmup: int) -> list[dict]:
    rows = []
    for s in joints:
        for k in obstacles:
            case = PlannerCase(s, k, generated=True)
            stats = time_calls(case.step, n, warmup, before=case.nudge)
            rows.append({"joints": s, "obstacles": k, **stats})
    return rows
