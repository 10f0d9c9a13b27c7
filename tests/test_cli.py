"""The CLI as a user runs it: a subprocess, exit status 2 and one stderr line for bad input."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_scenario import BAD_INPUTS, REPO, materialise, write_named_file

EXIT_BAD_INPUT = 2


def cli_args(filename, out, *, scenario_name=None, scenario_text=None, extra=()):
    args = [sys.executable, "-m", "stap_drake.cli", "simulate", str(filename), "--out", str(out)]
    if scenario_name is not None:
        args += ["--scenario-name", scenario_name]
    if scenario_text is not None:
        args += ["--scenario-text", scenario_text]
    return args + list(extra)


def cli_env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    return env


@pytest.fixture(scope="module")
def bad_input_runs(tmp_path_factory):
    """Starts one CLI process per bad input, all at once (each mostly waits on imports)."""
    procs = {}
    for case_id in BAD_INPUTS:
        folder = tmp_path_factory.mktemp(case_id)
        kwargs = materialise(case_id, folder)
        out = folder / "out"
        args = cli_args(
            kwargs["filename"],
            out,
            scenario_name=kwargs.get("scenario_name"),
            scenario_text=kwargs.get("scenario_text"),
        )
        procs[case_id] = (
            subprocess.Popen(
                args,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                cwd=folder,
                env=cli_env(),
            ),
            out,
        )
    results = {}
    for case_id, (proc, out) in procs.items():
        stdout, stderr = proc.communicate(timeout=120)
        results[case_id] = (proc.returncode, stdout, stderr, out)
    return results


@pytest.mark.parametrize("case_id", sorted(BAD_INPUTS))
def test_cli_bad_input_exits_2_with_one_line(bad_input_runs, case_id):
    rc, stdout, stderr, out = bad_input_runs[case_id]
    assert rc == EXIT_BAD_INPUT, stderr
    assert "Traceback" not in stderr and "Traceback" not in stdout
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    (line,) = lines
    assert line.startswith("stap-drake: error: ")
    for part in BAD_INPUTS[case_id][2]:
        assert part in line, f"{part!r} not in {line!r}"
    # Nothing was simulated or written.
    assert stdout == ""
    assert not (out / "summary.json").exists()


def test_cli_runs_named_scenario_from_map_file(tmp_path):
    path = write_named_file(tmp_path)
    out = tmp_path / "out"
    proc = subprocess.run(
        cli_args(path, out, scenario_name="short"),
        capture_output=True,
        text=True,
        env=cli_env(),
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    printed = json.loads(proc.stdout)
    summary = json.loads((out / "summary.json").read_text())
    # The entry "short" was used: 0.05 s of simulated time (logged at the 1 ms planner
    # period, so to within one sample).
    assert summary["sim_time_s"] == pytest.approx(0.05, abs=1e-3)
    assert printed["converged"] == summary["converged"]
    assert (out / "log.npz").is_file() and (out / "plots.png").is_file()
    assert not (out / "recording.html").exists()  # only with --record


def test_cli_help_lists_simulate():
    proc = subprocess.run(
        [sys.executable, "-m", "stap_drake.cli", "--help"],
        capture_output=True,
        text=True,
        env=cli_env(),
        timeout=60,
    )
    assert proc.returncode == 0
    assert "simulate" in proc.stdout


def test_cli_unknown_argument_is_a_usage_error(tmp_path):
    # argparse's own errors also exit 2 (usage line + error line, no traceback).
    proc = subprocess.run(
        cli_args(Path(REPO / "diagrams" / "fig8.yaml"), tmp_path / "o", extra=["--bogus"]),
        capture_output=True,
        text=True,
        env=cli_env(),
        timeout=60,
    )
    assert proc.returncode == EXIT_BAD_INPUT
    assert "Traceback" not in proc.stderr
    assert "--bogus" in proc.stderr
