"""The CLI as a user runs it: a subprocess, exit status 2 and one stderr line for bad input."""

import json
import os
import subprocess
import sys
import time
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
    assert printed and all(summary[k] == v for k, v in printed.items())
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


def _short_run(out, *extra, duration_s=0.5):
    return cli_args(
        REPO / "diagrams" / "fig8.yaml",
        out,
        scenario_text=f"{{duration_s: {duration_s}}}",
        extra=extra,
    )


def test_progress_into_a_log_file_is_a_few_plain_lines(tmp_path):
    # stderr is a file, as under nohup or CI: whole lines, no carriage-return redraws.
    log = tmp_path / "stderr.log"
    with log.open("wb") as stderr:
        proc = subprocess.run(
            _short_run(tmp_path / "out"),
            stdout=subprocess.PIPE,
            stderr=stderr,
            env=cli_env(),
            timeout=120,
        )
    assert proc.returncode == 0, log.read_text()
    data = log.read_bytes()
    assert b"\r" not in data
    progress = [line for line in data.decode().splitlines() if line.startswith("simulate:")]
    # 0.5 s in 5 chunks of 0.1 s: one line at each quarter it passes (4), not one per
    # chunk; a chunk slower than 30 s (a loaded machine) may add one more.
    assert 3 <= len(progress) <= 5, progress
    assert "100%" in progress[-1] and "0.5/0.5 s" in progress[-1]


def _read_until(stream, needle: str, timeout_s: float) -> list[str]:
    """Lines of ``stream`` up to and including the first that holds ``needle``.

    A reader thread does the blocking reads, so a process that never prints
    ``needle`` fails the test after ``timeout_s`` instead of hanging it.
    """
    import queue
    import threading

    lines: queue.Queue = queue.Queue()

    def read():
        for line in iter(stream.readline, ""):
            lines.put(line)
            if needle in line:
                return
        lines.put(None)

    threading.Thread(target=read, daemon=True).start()
    got, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            line = lines.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            break
        if line is None:
            break
        got.append(line)
        if needle in line:
            return got
    raise AssertionError(f"{needle!r} never printed; got {got}")


def test_meshcat_keeps_serving_the_replay_after_the_run_until_ctrl_c(tmp_path):
    import signal
    import urllib.request

    # Ctrl-C's default in the child, whatever this process inherited: a shell that
    # starts the test run in the background without job control (`.ci/run &`,
    # nohup) ignores SIGINT, Python then installs no KeyboardInterrupt handler,
    # and the server would never see the signal (the test timed out that way).
    proc = subprocess.Popen(
        _short_run(tmp_path / "out", "--meshcat", "--port", "0", "--realtime", "0"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=cli_env(),
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    try:
        lines = _read_until(proc.stderr, "the run has ended", 120)
        url_lines = [i for i, line in enumerate(lines) if line.startswith("Meshcat: http")]
        progress = [i for i, line in enumerate(lines) if line.startswith("simulate:")]
        assert url_lines and progress and url_lines[0] < progress[0], lines  # URL first
        url = lines[url_lines[0]].split()[1]
        time.sleep(1.0)  # the browser comes late: the run is over
        assert proc.poll() is None  # still serving
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200 and b"meshcat" in r.read().lower()
        # The run's replay is in the live scene: Meshcat's own snapshot holds the animation.
        with urllib.request.urlopen(f"{url}/download", timeout=30) as r:
            assert b"set_animation" in r.read()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert (tmp_path / "out" / "summary.json").is_file()


def test_meshcat_no_wait_exits_when_the_run_ends(tmp_path):
    proc = subprocess.run(
        _short_run(tmp_path / "out", "--meshcat", "--port", "0", "--realtime", "0", "--no-wait"),
        capture_output=True,
        text=True,
        env=cli_env(),
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    assert "the run has ended" not in proc.stderr
    assert json.loads(proc.stdout)["converged"] is False  # 0.5 s: far from converged


def test_progress_on_a_terminal_is_a_bar_with_an_eta(tmp_path):
    # stderr is a pseudo-terminal that reports no window size (as some CI runners do).
    # 2.5 s of fig8: tqdm redraws at most every 0.1 s, and 0.5 s simulated at 4-5x real
    # time on a quiet machine left room for no redraw between 0 % and 100 %.
    import pty

    leader, follower = pty.openpty()
    try:
        proc = subprocess.Popen(
            _short_run(tmp_path / "out", duration_s=2.5),
            stdout=subprocess.DEVNULL,
            stderr=follower,
            env=cli_env(),
        )
        os.close(follower)
        data = b""
        while True:
            try:
                chunk = os.read(leader, 4096)
            except OSError:  # the process closed its end
                break
            if not chunk:
                break
            data += chunk
        proc.wait(timeout=120)
    finally:
        os.close(leader)
    assert proc.returncode == 0, data
    redraws = data.decode(errors="replace").split("\r")
    bars = [r for r in redraws if r.startswith("simulate:")]
    assert len(bars) >= 3  # redrawn in place
    assert "<" in bars[1]  # [elapsed<remaining]: the ETA
    assert "100%" in bars[-1] and "2.5/2.5 s" in bars[-1]
