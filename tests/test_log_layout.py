"""log.npz has the layout the README documents, and numpy.load alone reads it."""

from pathlib import Path

import numpy as np

from stap_drake.scenario import load_scenario
from stap_drake.simulate import run_scenario

REPO = Path(__file__).resolve().parent.parent


def _shapes(T, s, k):
    shapes = {
        "t": (T,),
        "q": (T, s),
        "qdot": (T, s),
        "q_d": (T, s),
        "qdot_d": (T, s),
        "u": (T, s),
        "beta": (T, s),
        "alpha": (T, 3),
        "varrho": (T,),
        "k_o": (T,),
        "clearance_m": (T,),
        "planner_mode": (T,),
        "protective_stop": (T,),
        "damper_qp_status": (T,),
        "damper_qp_failures": (T,),
        "ee_pose": (T, 3),
        "target_pose": (T, 3),
        "status_age_s": (T,),
    }
    if k:
        shapes.update(obstacles=(T, 7 * k), clearance_true_m=(T,))
    return shapes


def test_log_npz_layout_every_planner_period(tmp_path):
    scenario = load_scenario(REPO / "diagrams" / "fig11.yaml", scenario_text="{duration_s: 0.05}")
    run_scenario(scenario, tmp_path, progress=False)
    with np.load(tmp_path / "log.npz", allow_pickle=False) as log:
        T = log["t"].size
        expected = _shapes(T, 7, len(scenario.obstacles))
        assert set(log.files) == set(expected)
        for key, shape in expected.items():
            assert log[key].shape == shape, key
            assert log[key].dtype == np.float64, key
        # One sample per planner period (1 ms), from 0 to the end.
        np.testing.assert_allclose(np.diff(log["t"]), scenario.planner.period_s, atol=1e-9)
        assert T == round(scenario.duration_s / scenario.planner.period_s) + 1
        # The planner plans from the first period (mode 1) and its diagnostics are finite.
        assert np.all(log["planner_mode"][1:] == 1.0)
        for key in ("u", "beta", "alpha", "varrho"):
            assert np.all(np.isfinite(log[key])), key
