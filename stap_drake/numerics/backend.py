"""The period's core called from Python: compiled, or the same code uncompiled.

``PlannerParams.backend`` selects one (:func:`plan_core_function`): ``compiled``
runs :func:`stap_drake.numerics.core.plan_core_into` as numba compiled it;
``reference`` runs the same functions as plain Python
(:func:`stap_drake.numerics.jit.uncompiled`), slow but open to a debugger's
breakpoints and prints. There is no second implementation: the two agree to the
last bit (``tests/test_kernel.py``).
"""

from __future__ import annotations

import numpy as np

from stap_drake.numerics.core import plan_core_into
from stap_drake.numerics.jit import uncompiled
from stap_drake.numerics.layout import (
    OUT_QP_STATUS,
    OUT_STOP,
    out_scalar_index,
    out_size,
    split_output,
)
from stap_drake.numerics.params import AVOID_NONE, F_AVOIDANCE, NUM_FLAGS, NUM_GAINS

#: Values of ``PlannerParams.backend``.
BACKENDS = ("compiled", "reference")


def plan_core_function(backend: str):
    """The period's core for ``backend``, called as
    ``core(e, J, xdot_t, S, q, qdot, z, w, q_d, q_lo, q_hi, v_max, a_max, J_obs, xdot_obs,
    gamma, gains, flags, v_ref, damper_margin)`` and returning ``(alpha, beta, u, v,
    varrho, zdot, wdot, qdot_cmd)`` (:func:`plan_core`).

    ``compiled`` loads (or compiles) the machine code now, not in the first period;
    ``reference`` is the same code uncompiled.
    """
    if backend == "compiled":
        warm_up()
        return PlanCore()
    if backend == "reference":
        return PlanCore(uncompiled(plan_core_into))
    raise ValueError(f"backend {backend!r} is not one of {BACKENDS}")


def plan_core(
    e,
    J,
    xdot_t,
    S,
    q,
    qdot,
    z,
    w,
    q_d,
    q_lo,
    q_hi,
    v_max,
    a_max,
    J_obs,
    xdot_obs,
    gamma,
    gains,
    flags,
    v_ref=None,
    damper_margin=None,
):
    """:func:`~stap_drake.numerics.core.plan_core_into` with its results returned.

    Same arguments (without ``out``; ``v_ref`` None: zeros; ``damper_margin`` None:
    none, so no protective stop). Returns ``(alpha, beta, u,
    v, varrho, zdot, wdot, qdot_cmd)``: the task error (N, in gain units), the system
    error, the control input, the avoidance velocity, the S-function, the derivatives
    of ``z`` and ``w``, and the planned velocity command (s each; ``varrho`` a float).
    """
    n, s = J.shape
    out = np.empty(out_size(n, s))
    v_ref = np.zeros(s) if v_ref is None else np.asarray(v_ref, dtype=float)
    margin = _NO_MARGIN if damper_margin is None else np.asarray(damper_margin, dtype=float)
    plan_core_into(
        e,
        J,
        xdot_t,
        S,
        q,
        qdot,
        z,
        w,
        q_d,
        q_lo,
        q_hi,
        v_max,
        a_max,
        J_obs,
        xdot_obs,
        gamma,
        gains,
        flags,
        v_ref,
        margin,
        out,
    )
    return split_output(out, n, s)


#: No damper margins (no protective stop; :func:`plan_core`).
_NO_MARGIN = np.zeros(0)


class PlanCore:
    """:func:`plan_core` for a caller that runs it every period: a reused output buffer.

    Same arguments and results as :func:`plan_core`; the results are views of
    one fresh copy of the buffer, so they stay valid after the next call.
    ``into`` is the function that fills the buffer (default the compiled
    :func:`~stap_drake.numerics.core.plan_core_into`).
    """

    def __init__(self, into=None):
        self._out = np.empty(0)
        self.protective_stop = False
        self.qp_status = 0
        self._into = plan_core_into if into is None else into

    def __call__(self, *args):
        n, s = args[1].shape
        if self._out.size != out_size(n, s):
            self._out = np.empty(out_size(n, s))
        v_ref = args[18] if len(args) > 18 and args[18] is not None else np.zeros(s)
        margin = args[19] if len(args) > 19 and args[19] is not None else _NO_MARGIN
        self._into(*args[:18], v_ref, margin, self._out)
        #: Whether the last call commanded a protective stop (damper form).
        self.protective_stop = bool(self._out[out_scalar_index(n, s, OUT_STOP)] > 0.5)
        #: The worst status of the last call's damper QPs (:mod:`stap_drake.numerics.qp`).
        self.qp_status = int(self._out[out_scalar_index(n, s, OUT_QP_STATUS)])
        return split_output(self._out.copy(), n, s)


def warm_up() -> None:
    """Compiles (or loads from the cache) :func:`plan_core_into` now, not in the first period.

    A real-time loop must not pay the one-time cost (seconds to compile, a
    fraction of a second to load the cache) inside its first deadline.
    """
    s, n = 2, 2
    gains = np.ones(NUM_GAINS)
    flags = np.zeros(NUM_FLAGS, dtype=np.int64)
    flags[F_AVOIDANCE] = AVOID_NONE
    v = np.zeros(s)
    # The planner passes z, w and q_d as read-only views of its Context: that
    # signature (numba compiles one per read-only/writable pattern) is the one
    # to have ready; other callers (tests, benchmarks) load theirs on first use.
    frozen = np.zeros(s)
    frozen.setflags(write=False)
    for state in (frozen,):
        plan_core_into(
            np.zeros(n),
            np.ones((n, s)),
            np.zeros(n),
            np.ones(n),
            v,
            v,
            state,
            state,
            state,
            -np.ones(s),
            np.ones(s),
            np.ones(s),
            np.ones(s),
            np.zeros((0, s)),
            np.zeros(0),
            0.0,
            gains,
            flags,
            np.zeros(s),
            _NO_MARGIN,
            np.empty(out_size(n, s)),
        )
