"""What one evaluation of the planner's maths found, and the layout of its
``diagnostics`` output vector."""

from dataclasses import dataclass

import numpy as np

#: The planner's ``mode`` (a diagnostics entry and part of its state): not yet seeded
#: (waiting for a first valid status), planning, holding (stale or invalid inputs).
MODE_UNSEEDED, MODE_PLANNING, MODE_HOLDING = 0.0, 1.0, 2.0


@dataclass(slots=True)
class Evaluation:
    """Everything the planner computes from one Context (cached)."""

    alpha: np.ndarray
    beta: np.ndarray
    u: np.ndarray
    v: np.ndarray
    varrho: float
    zdot: np.ndarray
    wdot: np.ndarray
    qdot_cmd: np.ndarray
    e_pos: float
    e_att: float
    k_o: float
    clearance: float
    valid: bool
    #: The damper form found no safe motion and commanded a protective stop.
    protective_stop: bool = False
    #: The worst status of the period's damper QPs (:mod:`stap_drake.numerics.qp`: 0
    #: optimal or none, 1 cut off at the iteration limit, 2 a singular KKT system).
    qp_status: int = 0


class DiagnosticsLayout:
    """Names the entries of the planner's ``diagnostics`` output vector."""

    def __init__(self, num_joints: int, task_dim: int = 3):
        s, n = num_joints, task_dim
        names = [("alpha", n), ("beta", s), ("u", s), ("w", s), ("v", s)]
        names += [
            (k, 1)
            for k in (
                "varrho",
                "position_error_m",
                "attitude_error_rad",
                "k_o",
                "clearance_m",
                "mode",
                "fault",
                "protective_stop",
                "damper_qp_status",
                "damper_qp_failures",
            )
        ]
        self.slices = {}
        i = 0
        for name, size in names:
            self.slices[name] = (
                slice(i, i + size) if size > 1 or name in ("alpha", "beta", "u", "w", "v") else i
            )
            i += size
        self.size = i

    def get(self, data: np.ndarray, name: str) -> np.ndarray:
        """Entry ``name`` of a diagnostics vector (or of a (size, T) log)."""
        return data[self.slices[name]]

    def planning(self, ev: Evaluation, w, previous=None) -> np.ndarray:
        """The diagnostics vector of a planning period's evaluation ``ev`` (``w`` the
        integral it started from; ``previous`` the vector before it, which carries the
        running count of damper QP failures; None: none so far)."""
        failures = 0.0 if previous is None else previous[self.slices["damper_qp_failures"]]
        d = np.empty(self.size)
        d[self.slices["alpha"]] = ev.alpha
        d[self.slices["beta"]] = ev.beta
        d[self.slices["u"]] = ev.u
        d[self.slices["w"]] = w
        d[self.slices["v"]] = ev.v
        d[self.slices["varrho"]] = ev.varrho
        d[self.slices["position_error_m"]] = ev.e_pos
        d[self.slices["attitude_error_rad"]] = ev.e_att
        d[self.slices["k_o"]] = ev.k_o
        d[self.slices["clearance_m"]] = ev.clearance if np.isfinite(ev.clearance) else -1.0
        d[self.slices["mode"]] = MODE_PLANNING
        d[self.slices["fault"]] = 0.0
        d[self.slices["protective_stop"]] = 1.0 if ev.protective_stop else 0.0
        d[self.slices["damper_qp_status"]] = ev.qp_status
        d[self.slices["damper_qp_failures"]] = failures + (1.0 if ev.qp_status else 0.0)
        return d

    def at_rest(self, mode: float, previous=None) -> np.ndarray:
        """The diagnostics vector of a seed or a hold in ``mode`` (nothing evaluated;
        ``previous`` as for :meth:`planning`: its count of QP failures is carried)."""
        d = np.zeros(self.size)
        d[self.slices["position_error_m"]] = np.nan
        d[self.slices["attitude_error_rad"]] = np.nan
        d[self.slices["clearance_m"]] = -1.0
        d[self.slices["mode"]] = mode
        d[self.slices["fault"]] = 0.0 if mode == MODE_PLANNING else 1.0
        if previous is not None:
            d[self.slices["damper_qp_failures"]] = previous[self.slices["damper_qp_failures"]]
        return d
