"""The constant arguments of the planner's compiled period.

:func:`period_arguments` reads, once, what :func:`stap_drake.planner.period.period_step`
takes besides the period's inputs: the arm's serial chain, the task's kind, rows and
scaling, the limits, and the spatial task's wrap joints and flip triples.
"""

import numpy as np

from stap_drake.planner.diagnostics import DiagnosticsLayout
from stap_drake.task import TaskSpace


def period_arguments(
    task: TaskSpace, layout: DiagnosticsLayout, q_lo, q_hi, v_max, a_max
) -> tuple | None:
    """The arguments of :func:`stap_drake.planner.period.period_step` that never change
    (compiling it, or loading it from the cache), or None where the period is not
    compiled end to end (a task other than planar or spatial, or an arm without a
    serial chain, see :func:`stap_drake.task.chain.serial_chain`).

    Args:
        task: the planner's task space.
        layout: the planner's diagnostics layout (``period_step`` writes in its order).
        q_lo, q_hi: the joint position limits.
        v_max, a_max: the planner's velocity and acceleration limits.
    """
    if task.name not in ("planar", "spatial"):
        return None
    from stap_drake.planner import period
    from stap_drake.task.chain import serial_chain

    chain = serial_chain(task.plant, task.frame_name)
    if chain is None:
        return None
    L, s = layout, len(q_lo)
    n = task.target_size
    # period_step writes the diagnostics in DiagnosticsLayout's order.
    expected = (n, n + 4 * s + 6, n + 4 * s + 10)
    if (L.slices["beta"].start, L.slices["fault"], L.size) != expected:
        raise RuntimeError("DiagnosticsLayout and stap_drake.planner.period disagree")
    kind = period.TASK_PLANAR if task.name == "planar" else period.TASK_SPATIAL
    if getattr(task, "limit_aware", False):
        kind = period.TASK_SPATIAL_LIMIT_AWARE
    wrap = getattr(task, "wrap", None)
    if getattr(task, "joint_wrap", False):
        kind = period.TASK_SPATIAL_JOINT_WRAP
    else:
        wrap = None
    if wrap is None:  # no wrap joints (unused by the other task kinds)
        wrap = (
            -np.ones(2, dtype=np.int64),
            np.zeros((2, 3)),
            np.zeros((2, 3)),
            np.ones((2, 2)),
        )
    flip = getattr(task, "flip", None)
    if flip is None:  # no flip triples (joint_flip off)
        flip = (np.zeros((0, 3), dtype=np.int64), np.ones(s), np.ones(s), np.zeros(s))
    period.warm_up()
    return (
        chain.A,
        chain.axis,
        chain.kind,
        chain.qidx,
        chain.T_E,
        kind,
        np.asarray(task.rows, dtype=np.int64),
        np.asarray(task.S, dtype=float),
        q_lo,
        q_hi,
        v_max,
        a_max,
        *wrap,
        *flip,
    )
