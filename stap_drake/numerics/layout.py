"""The layout of the planner core's result buffer, written down once.

:func:`stap_drake.numerics.core.plan_core_into` fills one float64 buffer ``out`` per
period: ``alpha`` (N, in gain units), then the ``s``-vectors ``OUT_BETA`` ..
``OUT_QDOT_CMD`` in that order (:func:`out_vector`), then the scalars ``OUT_VARRHO`` ..
``OUT_QP_STATUS`` (:func:`out_scalar_index`). The core, the compiled period and the
Python backend read it only through these and :func:`split_output`.
"""

from stap_drake.numerics.jit import njit

#: The ``s``-vectors after ``alpha``, and the scalars after them, by position.
OUT_BETA, OUT_U, OUT_V, OUT_ZDOT, OUT_WDOT, OUT_QDOT_CMD = 0, 1, 2, 3, 4, 5
OUT_VARRHO, OUT_STOP, OUT_QP_STATUS = 0, 1, 2
_OUT_NUM_VECTORS, _OUT_NUM_SCALARS = 6, 3


@njit(cache=True)
def out_vector(out, n, s, k):
    """``out``'s ``s``-vector ``k`` (``OUT_BETA`` .. ``OUT_QDOT_CMD``), a view."""
    return out[n + k * s : n + (k + 1) * s]


@njit(cache=True)
def out_scalar_index(n, s, k):
    """The index in ``out`` of its scalar ``k`` (``OUT_VARRHO``: ``varrho``; ``OUT_STOP``:
    1.0 where a protective stop is commanded, else 0; ``OUT_QP_STATUS``: the worst
    damper QP status)."""
    return n + _OUT_NUM_VECTORS * s + k


@njit(cache=True)
def out_size(n, s):
    """The length of ``out`` for ``n`` task rows and ``s`` joints."""
    return out_scalar_index(n, s, _OUT_NUM_SCALARS)


def split_output(out, n: int, s: int):
    """The results in ``out`` as :func:`stap_drake.numerics.backend.plan_core` returns
    them: ``(alpha, beta, u, v, varrho, zdot, wdot, qdot_cmd)``, views of ``out``."""
    return (
        out[:n],
        out_vector(out, n, s, OUT_BETA),
        out_vector(out, n, s, OUT_U),
        out_vector(out, n, s, OUT_V),
        float(out[out_scalar_index(n, s, OUT_VARRHO)]),
        out_vector(out, n, s, OUT_ZDOT),
        out_vector(out, n, s, OUT_WDOT),
        out_vector(out, n, s, OUT_QDOT_CMD),
    )
