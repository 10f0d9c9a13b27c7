"""The constant arguments of the planner's compiled period.

:func:`period_arguments` reads, once, what :func:`stap_drake.planner.period.period_step`
takes besides the period's inputs: the arm's serial chain, the task's kind, rows and
scaling, the limits, and the spatial task's wrap joints and flip triples;
:class:`PeriodRows` reads the avoidance's rows for it each period.
"""

import math

import numpy as np

from stap_drake.planner.diagnostics import DiagnosticsLayout
from stap_drake.ports import OBSTACLE_STRIDE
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


class PeriodRows:
    """The avoidance's rows as the compiled period takes them: ``(J_obs, xdot_obs, k_o,
    clearance, gamma, margin)``, or None where the measured state is not finite (the
    period then holds).

    The damper form's come straight from its kernel's buffers, in one compiled call
    that also checks the state
    (:meth:`~stap_drake.avoidance.limits.compiled.DamperKernel.period`); any other
    form's (or the damper form's on the Python path) through ``Avoidance.rows``.
    ``tests/test_compiled_dampers.py`` checks that both give the same update.

    Args:
        avoidance: the planner's avoidance (:class:`stap_drake.avoidance.Avoidance`).
        s: the number of joints.
    """

    def __init__(self, avoidance, s: int):
        self._avoidance = avoidance
        self._s = s
        #: The damper kernel the rows come from (None: not looked up yet, at the first
        #: period, where the avoidance checks its self pairs; False: none).
        self.kernel = None

    def __call__(self, xs, obstacles):
        """The rows at the measured state ``xs = [q, qdot]`` and the ``obstacles``
        port's vector."""
        s = self._s
        q, qdot = xs[:s], xs[s:]
        if self.kernel is None:
            self.kernel = self._avoidance.damper_kernel(q) or False
        kernel = self.kernel
        if kernel:
            count = kernel.period(q, qdot, obstacles)
            if count < 0:
                return None
            G, h, margin = kernel.G[:count], kernel.h[:count], kernel.margin[:count]
            return G, h, 0.0, kernel.clearance, float(count), margin
        if not math.isfinite(xs.sum()):
            return None
        rows = self._avoidance.rows(q, np.reshape(obstacles, (-1, OBSTACLE_STRIDE)), qdot)
        return (
            np.ascontiguousarray(rows.J_obs, dtype=float),
            np.ascontiguousarray(rows.xdot_obs, dtype=float),
            rows.k_o,
            rows.clearance,
            rows.priority,
            np.ascontiguousarray(rows.margin, dtype=float),
        )
