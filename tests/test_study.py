"""compare and sweep: files, one row per run, failures as rows, caching, executors, bad input."""

import concurrent.futures as cf
import json
import multiprocessing as mp
import shutil
from pathlib import Path

import pytest

import stap_drake
from stap_drake import cli
from stap_drake.experiments.study.params import parse_laws, parse_param
from stap_drake.experiments.study.runs import code_id, run_key, run_study, source_digest
from stap_drake.scenario import ScenarioError, load_scenario

DIAGRAMS = Path(__file__).resolve().parent.parent / "diagrams"
FIG8 = DIAGRAMS / "fig8.yaml"
FIG5 = DIAGRAMS / "fig5.yaml"
SHORT = "{duration_s: 0.3}"


def _main(capsys, *argv):
    rc = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_compare_writes_one_row_per_law(tmp_path, capsys):
    laws = "sta_tanh,sta_sign,fixed_proportion,drake_diffik"
    rc, out, _ = _main(
        capsys,
        "compare",
        FIG8,
        "--scenario-text",
        SHORT,
        "--laws",
        laws,
        "--out",
        tmp_path,
        "--jobs",
        "2",
    )
    assert rc == 0
    doc = json.loads((tmp_path / "comparison.json").read_text())
    assert [r["law"] for r in doc["rows"]] == laws.split(",")
    assert all(r["status"] == "ok" for r in doc["rows"])
    for key in ("path_length_m", "jerk_rms_rad_s3", "accel_high_frequency_share"):
        assert all(key in r for r in doc["rows"])
    md = (tmp_path / "comparison.md").read_text()
    rows = [line for line in md.splitlines() if line.startswith("| ") and "status" not in line]
    assert len(rows) == 4
    assert (tmp_path / "compare.png").stat().st_size > 10_000
    for r in doc["rows"]:
        assert (tmp_path / "runs" / r["run"] / "plots.png").is_file()
    assert "drake_diffik" in out


def test_sweep_process_pool_failed_run_and_cache(tmp_path):
    base = load_scenario(FIG5, scenario_text=SHORT)
    sets = [{"planner.k_a": 5.0}, {"planner.k_a": 10.0}, {"planner.k_a": -1.0}]
    with cf.ProcessPoolExecutor(2, mp_context=mp.get_context("spawn")) as ex:
        first = run_study(base, sets, tmp_path, executor=ex, progress=False)
    assert [r["status"] for r in first] == ["ok", "ok", "failed"]
    assert "planner.k_a" in first[2]["error"]
    assert not any(r["cached"] for r in first)
    assert first[0]["summary"]["path_length_m"] != first[1]["summary"]["path_length_m"]
    # Re-run: the done runs come from the cache (no executor needed), the failed one runs again.
    with cf.ThreadPoolExecutor(1) as ex:
        again = run_study(base, sets, tmp_path, executor=ex, progress=False)
    assert [r["cached"] for r in again] == [True, True, False]
    assert again[0]["summary"] == first[0]["summary"]
    assert again[2]["status"] == "failed"
    # A different base scenario is a different run.
    other = load_scenario(FIG5, scenario_text="{duration_s: 0.2}")
    assert run_key(other, sets[0]) != run_key(base, sets[0])


def test_sweep_on_dask_local_cluster(tmp_path):
    distributed = pytest.importorskip("distributed")
    base = load_scenario(FIG5, scenario_text="{duration_s: 0.2}")
    sets = [{"planner.rho": 10.0}, {"planner.rho": 20.0}]
    with (
        distributed.LocalCluster(
            processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        records = run_study(base, sets, tmp_path, executor=client.get_executor(), progress=False)
    assert [r["status"] for r in records] == ["ok", "ok"]
    assert len(list((tmp_path / "runs").glob("*.json"))) == 2


def test_sweep_cli_writes_table_and_plot(tmp_path, capsys):
    rc, out, _ = _main(
        capsys,
        "sweep",
        FIG5,
        "--scenario-text",
        SHORT,
        "--param",
        "k_a=5,-1",
        "--param",
        "eta_d=0.1",
        "--out",
        tmp_path,
        "--jobs",
        "2",
    )
    assert rc == 0
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert [(r["param"], r["value"], r["status"]) for r in doc["rows"]] == [
        ("planner.k_a", 5.0, "ok"),
        ("planner.k_a", -1.0, "failed"),
        ("planner.eta_d", 0.1, "ok"),
    ]
    md = (tmp_path / "sweep.md").read_text()
    assert "## planner.k_a" in md and "failed: ScenarioError" in md
    assert (tmp_path / "sweep.png").stat().st_size > 5_000


@pytest.mark.parametrize(
    "argv",
    [
        ["sweep", FIG5, "--param", "k_a"],
        ["sweep", FIG5, "--param", "no_such=1,2"],
        ["sweep", FIG5, "--param", "k_a=1,abc"],
        ["sweep", FIG5, "--param", "k_a=1", "--param", "k_a=2"],
        ["sweep", FIG5, "--param", "q0_deg=1,2"],
        ["compare", FIG8, "--laws", "sta_tanh,bogus"],
        ["compare", FIG8, "--laws", ","],
        ["compare", FIG8, "--jobs", "0"],
    ],
)
def test_bad_input_exits_2_with_one_line(argv, tmp_path, capsys):
    rc, _, err = _main(capsys, *argv, "--out", tmp_path)
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("stap-drake: error: --")
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


def test_parsers():
    base = load_scenario(FIG5)
    assert parse_param(base, "k_a=1,5") == ("planner.k_a", [1.0, 5.0])
    assert parse_param(base, "duration_s=3") == ("duration_s", [3.0])
    assert parse_param(base, "planner.form=robust,literal") == (
        "planner.form",
        ["robust", "literal"],
    )
    assert parse_param(base, "track_attitude=true")[1] == [True]
    assert parse_laws("sta_tanh, drake_diffik") == ["sta_tanh", "drake_diffik"]
    with pytest.raises(ScenarioError):
        parse_param(base, "track_attitude=maybe")


def test_cache_is_keyed_by_the_code_and_the_table_says_what_was_reused(tmp_path, capfd):
    argv = ["sweep", FIG5, "--scenario-text", "{duration_s: 0.05}", "--param", "k_a=5"]
    argv += ["--out", tmp_path, "--jobs", "1"]

    def table():
        rc = cli.main([str(a) for a in argv])
        out, err = capfd.readouterr()
        assert rc == 0, err
        assert "\r" not in err  # stderr is not a terminal here: plain progress lines
        (row,) = [line for line in out.splitlines() if line.startswith("| 5.0 ")]
        header = next(line for line in out.splitlines() if "from cache" in line)
        column = [c.strip() for c in header.split("|")].index("from cache")
        return [c.strip() for c in row.split("|")][column]

    assert table() == "no"
    assert table() == "yes"
    doc = json.loads((tmp_path / "sweep.json").read_text())
    assert doc["rows"][0]["cached"] is True and doc["rows"][0]["code"] == code_id()
    # Other code (another version or source hash) never reuses these results.
    base = load_scenario(FIG5, scenario_text="{duration_s: 0.05}")
    with cf.ThreadPoolExecutor(1) as ex:
        same = run_study(base, [{"planner.k_a": 5.0}], tmp_path, executor=ex, progress=False)
        other = run_study(
            base, [{"planner.k_a": 5.0}], tmp_path, executor=ex, progress=False, code="0.0+edited"
        )
    assert same[0]["cached"] is True and other[0]["cached"] is False


def test_source_digest_follows_the_source_not_its_location(tmp_path):
    package = Path(stap_drake.__file__).resolve().parent
    copy = tmp_path / "stap_drake"
    shutil.copytree(package, copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert source_digest(copy) == source_digest(package)
    with (copy / "laws.py").open("a") as f:
        f.write("\n# an edit\n")
    assert source_digest(copy) != source_digest(package)
    assert code_id().endswith("+" + source_digest()[:12])
