"""A numeric error in the planner's maths holds the arm instead of ending the run.

The fault is injected into the real planner of the real fig8 diagram (MultibodyPlant,
SAP, the compiled period and the numpy core as they run): both of the planner's
numeric entry points raise ``ZeroDivisionError`` (what numba raises for a float
division by zero) for 20 consecutive periods from 1.0 s. The run completes; the
planner holds (mode ``HOLDING``, the commanded position that of the period before,
at rest) for those periods, plans again after them, and every command stays finite
and inside the limits. The counter-check: the same fault raised by a function the
planner does not guard ends the run with the error.
"""

import numpy as np
import pytest

from stap_drake.planner import MODE_HOLDING, MODE_PLANNING
from stap_drake.scenario import load_scenario, override_scenario
from stap_drake.simulate import run_scenario

FAULT_FROM_S, FAULT_PERIODS = 1.0, 20


def _scenario():
    return override_scenario(load_scenario("diagrams/fig8.yaml"), "{duration_s: 1.5}")


class _Faulty:
    """Wraps a planner entry point: raises for FAULT_PERIODS calls from FAULT_FROM_S."""

    def __init__(self, fn, clock):
        self.fn, self.clock, self.raised = fn, clock, 0

    def __call__(self, *args):
        if self.clock() >= FAULT_FROM_S and self.raised < FAULT_PERIODS:
            self.raised += 1
            raise ZeroDivisionError("float division by zero")
        return self.fn(*args)


def _injector(faults):
    def inject(built, context):
        planner = built.planner
        faults["step"] = _Faulty(planner._period_step, context.get_time)
        faults["core"] = _Faulty(planner._core, context.get_time)
        planner._period_step, planner._core = faults["step"], faults["core"]
        faults["planner"] = planner

    return inject


def test_a_numeric_error_holds_the_arm_and_planning_resumes():
    faults = {}
    r = run_scenario(
        _scenario(), None, progress=False, before_start=_injector(faults), log_period_s=0.001
    )
    log = r["log"]
    t, mode = log["t"], log["planner_mode"]
    # Every faulty period raised once, in one entry point (the compiled period; none of
    # the reference path's calls came first, so its wrapper never raised).
    assert faults["step"].raised + faults["core"].raised == FAULT_PERIODS
    assert faults["planner"].numeric_errors == FAULT_PERIODS
    held = (t >= FAULT_FROM_S) & (mode == MODE_HOLDING)
    # Each faulty period holds; the period after a hold resumes planning.
    assert held.sum() >= FAULT_PERIODS // 2, held.sum()
    assert mode[-1] == MODE_PLANNING and np.all(mode[t < FAULT_FROM_S - 0.01] == MODE_PLANNING)
    assert np.isfinite(log["q_d"]).all() and np.isfinite(log["qdot_d"]).all()
    assert np.abs(log["qdot_d"][held]).max() == 0.0  # held: at rest
    lo, hi = faults["planner"]._q_lo, faults["planner"]._q_hi
    assert np.all((log["q_d"] >= lo) & (log["q_d"] <= hi))
    # (A hold stops the plan within one period, as for a stale or non-finite input; on
    # fig8 at 1 s that is a planned step of about 230 rad/s^2, not a limited stop.)


def test_the_same_error_unguarded_ends_the_run(monkeypatch):
    # The counter-check: the periodic event calling the unguarded period directly (the
    # event is bound when the planner is built, so patch the class before that).
    from stap_drake.planner import StapPlanner

    monkeypatch.setattr(StapPlanner, "_update", StapPlanner._plan_period)
    with pytest.raises(ZeroDivisionError):
        run_scenario(_scenario(), None, progress=False, before_start=_injector({}))
