"""The damper QPs' status reaches the diagnostics and the summary.

A solve cut off at its iteration limit (or stopped by a singular KKT system) still
returns a feasible point and the period goes on with it; the planner reports it: the
period's worst status in ``damper_qp_status``, a running count in
``damper_qp_failures`` (summary.json, with the first time). Shown on the squeeze of
tests/test_protective_stop.py (two spheres closing on link 3 from both sides, the
dampers active from the first periods):

- with the shipped iteration limit (60) every solve is optimal: no failure;
- with the limit forced to 1 iteration (in the uncompiled period, the only place a
  module constant can be changed at run time), the same run reports failures, on
  both planner paths: the Python one (``backend: reference``) and the compiled
  period's code (``period_step``, run uncompiled), and the count is the number of
  periods with a non-zero status (the log period is the control period here).
"""

import numpy as np
import pytest

from stap_drake.numerics import escape
from stap_drake.numerics.jit import uncompiled
from stap_drake.planner import period
from stap_drake.scenario import load_scenario
from stap_drake.simulate import run_scenario

MID = np.array([0.2357, 0.0721])  # link 3's middle at q0 (tests/test_protective_stop.py)
NORMAL = np.array([-0.1736, 0.9848])


def _ob(name, a, b, t1):
    return (
        f"{{name: {name}, shape: !Sphere {{radius_m: 0.01}}, motion: !Waypoints {{times_s:"
        f" [0.0, {t1}, 9.0], points: [[{a[0]}, {a[1]}, 0.0], [{b[0]}, {b[1]}, 0.0],"
        f" [{b[0]}, {b[1]}, 0.0]]}}}}"
    )


def _squeeze(backend="compiled"):
    obstacles = [_ob("up", MID + 0.2 * NORMAL, MID, 0.2), _ob("down", MID - 0.2 * NORMAL, MID, 0.2)]
    text = (
        "{model: planar7, q0_deg: [10, 20, -20, 20, -20, 20, -20], track_attitude: false,"
        " duration_s: 0.25, target: {motion: !Static {position: [0.56, 0.20, 0.0]}},"
        f" planner: {{backend: {backend}}}, obstacles: [" + ", ".join(obstacles) + "]}"
    )
    return run_scenario(load_scenario(scenario_text=text), None, progress=False, log_period_s=0.001)


def _check_reported(r):
    log = r["log"]
    status = log["damper_qp_status"]
    failed = int(np.sum(status != 0.0))
    print(f"\n{failed} periods cut off, first at {r['damper_qp_first_failure_s']} s")
    assert failed > 0 and set(np.unique(status)) <= {0.0, 1.0}
    assert r["damper_qp_failures"] == failed  # one logged sample per period
    assert np.all(np.diff(log["damper_qp_failures"]) >= 0.0)  # a running count
    assert r["damper_qp_first_failure_s"] == pytest.approx(log["t"][np.argmax(status != 0.0)])
    assert np.all(np.isfinite(log["q_d"])) and np.all(np.isfinite(log["qdot_d"]))


def test_the_shipped_limit_reports_no_failure():
    r = _squeeze()
    assert r["damper_qp_failures"] == 0 and r["damper_qp_first_failure_s"] is None
    assert np.all(r["log"]["damper_qp_status"] == 0.0)
    assert r["min_clearance_m"] < 0.03  # the dampers were active


@pytest.fixture
def one_iteration(monkeypatch):
    """The uncompiled damper QP with an iteration limit of 1."""
    qp_globals = uncompiled(escape._damper_qp).__globals__
    monkeypatch.setitem(qp_globals, "DAMPER_QP_MAX_ITER", 1)


def test_a_cut_off_solve_is_reported_on_the_python_path(one_iteration):
    _check_reported(_squeeze("reference"))


def test_a_cut_off_solve_is_reported_by_the_compiled_period(one_iteration, monkeypatch):
    # The planner picks period_step up when it is built: its uncompiled clone runs the
    # compiled period's code, diagnostics included, with the clone's QP.
    monkeypatch.setattr(period, "period_step", uncompiled(period.period_step))
    _check_reported(_squeeze())
