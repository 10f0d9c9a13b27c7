"""The benchmark runs end to end in --smoke mode (no timing assertions: CI machines vary)."""

import importlib.util
import json
import math
from pathlib import Path

import pytest

RUN = Path(__file__).resolve().parent.parent / "benchmarks" / "run.py"


def _load_benchmark():
    spec = importlib.util.spec_from_file_location("stap_benchmarks_run", RUN)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _numbers(obj):
    if isinstance(obj, dict):
        for v in obj.values():
            yield from _numbers(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _numbers(v)
    elif isinstance(obj, float):
        yield obj


def _check_timing(stats, where):
    for key in ("median_us", "p99_us", "max_us"):
        value = stats[key]
        assert math.isfinite(value) and value > 0.0, f"{where}.{key} = {value}"
    assert stats["median_us"] <= stats["p99_us"] <= stats["max_us"], where


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    out = tmp_path_factory.mktemp("bench")
    assert _load_benchmark().main(["--smoke", "--out", str(out)]) == 0
    return out, json.loads((out / "results.json").read_text())


def test_writes_every_artefact(smoke):
    out, _ = smoke
    for name in ("results.json", "results.md", "scaling.png", "fig8.prof", "fig8_profile.txt"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name


def test_results_have_expected_keys_and_finite_positive_timings(smoke):
    _, res = smoke
    assert res["smoke"] is True
    assert set(res["step"]) == {"0", "1", "4", "16"}
    for k, r in res["step"].items():
        _check_timing(r["planner_step"], f"step[{k}].planner_step")
        _check_timing(r["planner_maths"], f"step[{k}].planner_maths")
    assert set(res["damper_step"]) == {"1", "4", "16"}
    for k, r in res["damper_step"].items():
        _check_timing(r["planner_step"], f"damper_step[{k}].planner_step")
    # The damper step interleaved with Drake's DIK: every round timed both.
    inter = res["damper_vs_dik"]
    _check_timing(inter["drake_diffik"], "damper_vs_dik.drake_diffik")
    for k in ("1", "4", "16"):
        r = inter[k]
        _check_timing(r["planner_step"], f"damper_vs_dik[{k}].planner_step")
        assert 0.0 < r["ratio_min"] <= r["ratio_median"] <= r["ratio_max"], k
        assert res["headline"][f"damper_ratio_{k}_obstacles_median"] == r["ratio_median"]
    assert set(res["robust_vs_dik"]) == {"0", "1", "4", "16", "rounds", "drake_diffik"}
    assert res["headline"]["ratio_median"] == res["robust_vs_dik"]["0"]["ratio_median"]
    _check_timing(res["drake_diffik"], "drake_diffik")
    for name, r in res["breakdown"].items():
        _check_timing(r, f"breakdown[{name}]")
    h = res["headline"]
    for key in (
        "ratio_median",
        "floor_ratio_median",
        "ratio_4_obstacles_median",
        "damper_ratio_4_obstacles_median",
        "planner_median_us",
        "planner_p99_us",
        "diffik_median_us",
    ):
        assert math.isfinite(h[key]) and h[key] > 0.0, key
    assert any("ratio" in key for key in h)
    for key in ("cached_start_s", "reference_start_s"):
        assert res["compile"][key] > 0.0, key
    # The empty-cache compile (about 105 s on 2 cores) is the full run's alone.
    assert res["compile"]["first_run_compile_s"] is None
    fig8 = res["closed_loop"]["fig8"]
    assert fig8["runs"], "no closed-loop run"
    assert fig8["arm_alone_real_time_factor"] > 0.0
    for run in fig8["runs"].values():
        assert math.isfinite(run["real_time_factor"]) and run["real_time_factor"] > 0.0
        assert run["ratio_to_arm_alone"] > 0.0
    # The LCM runs ran (or say why not: no loopback multicast on this host).
    for label in ("no_faults", "status_faults", "no_faults_normal_priority", "fig11_no_faults"):
        r = res["lcm"][label]
        if "skipped" not in r:
            assert r["planner_periods"] > 0 and 0.0 <= r["missed_deadline_share"] <= 1.0, label
            assert 0.0 <= r["lateness_p50_s"] <= r["lateness_p99_s"], label
            assert r["planner_process_cpu_per_period_us"] > 0.0, label
    # fig11 over LCM runs the default (damper) avoidance against its two obstacles.
    fig11 = res["lcm"]["fig11_no_faults"]
    if "skipped" not in fig11:
        assert fig11["scenario"] == "fig11" and fig11["avoidance_form"] == "damper"
        assert fig11["min_clearance_m"] > 0.0 and not fig11["collided"]
    # The per-period budget: each diagram ran, and the closed loop costs more
    # CPU than the arm alone (it is the arm plus a planner).
    budget = res["loop_budget"]["us_per_period"]
    assert set(budget) == {"arm_alone", "structure_only", "closed_loop"}
    assert all(v > 0.0 for v in budget.values())
    assert budget["closed_loop"] > budget["arm_alone"]
    shares = fig8["profile"]["shares"]
    assert all(0.0 <= v <= 1.0 for v in shares.values())
    assert res["scaling"], "no scaling rows"
    for row in res["scaling"]:
        assert row["joints"] >= 7 and row["obstacles"] >= 0
        _check_timing(row, f"scaling[{row['joints']}, {row['obstacles']}]")
    assert all(math.isfinite(x) for x in _numbers(res))


def _perf_sample(*frames_root_first):
    """One sample of ``perf script`` text: a header line, then frames leaf first."""
    lines = ["python 1234 100.0: 2500000 cpu-clock:"]
    lines += [f"\t    7f00 {f}+0x10 (/lib/libdrake.so)" for f in reversed(frames_root_first)]
    return "\n".join(lines) + "\n\n"


def test_perf_loop_charges_each_sample_to_its_simulator_step():
    """``benchmarks/perf_loop.py`` attributes a sample to the outermost loop step on its
    stack, a part to the first of its parts on the stack (SAP builds its model inside its
    solve: counted once, as the model), and leaves out samples outside AdvanceTo.
    Exact shares (sample counts, no timing), so any misattribution fails."""
    spec = importlib.util.spec_from_file_location("stap_perf_loop", RUN.parent / "perf_loop.py")
    perf_loop = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(perf_loop)
    loop = "drake::systems::Simulator<double>::AdvanceTo"
    sap = "drake::systems::Simulator<double>::HandleDiscreteUpdate"
    text = (
        _perf_sample("main", loop, sap, "SapSolver<double>::SolveWithGuess")
        + _perf_sample(
            "main", loop, sap, "SapSolver<double>::SolveWithGuess", "SapModel<double>::SapModel"
        )
        + _perf_sample("main", loop, sap, "CalcStepDiscrete")
        + _perf_sample(
            "main",
            loop,
            "drake::systems::Simulator<double>::IntegrateContinuousState",
            "Diagram<double>::DoCalcTimeDerivatives",
            "_PyEval_EvalFrameDefault",
        )
        + _perf_sample(
            "main", loop, "Simulator<double>::HandleUnrestrictedUpdate", "_PyEval_EvalFrameDefault"
        )
        + _perf_sample("main", loop, "EventCollection::Clear")
        + _perf_sample("main", "import_module")  # outside the loop: not counted
    )
    res = perf_loop.split(text)
    assert (res["samples"], res["samples_in_loop"]) == (7, 6)
    steps = res["steps"]
    sap_step = steps["discrete updates: the plant's SAP step (and the bus ZOH)"]
    assert sap_step["share"] == pytest.approx(3 / 6)
    assert list(sap_step["parts"].values()) == pytest.approx([1 / 6, 1 / 6, 1 / 6])
    integ = steps["continuous-state integration of [z, w] (explicit Euler)"]
    assert integ["share"] == pytest.approx(1 / 6)
    assert integ["parts"]["the planner's DoCalcTimeDerivatives (Python)"] == pytest.approx(1 / 6)
    assert steps["other (event bookkeeping)"]["share"] == pytest.approx(1 / 6)
    assert sum(s["share"] for s in steps.values()) == pytest.approx(1.0)
