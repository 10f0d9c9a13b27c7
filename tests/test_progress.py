"""Progress: a tqdm bar with an ETA on a terminal, a few whole lines in a log."""

import io

from stap_drake.progress import Progress


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def _run(stream, total=2.0, chunks=100):
    with Progress(total, "simulate", "s", stream=stream) as bar:
        for k in range(1, chunks + 1):
            bar.update_to(total * k / chunks)
    return stream.getvalue()


def test_terminal_gets_a_redrawn_bar_with_an_eta():
    text = _run(_Terminal())
    assert text.count("\r") >= 2  # redrawn in place
    assert "<" in text  # [elapsed<remaining]: the ETA
    assert "100%" in text.split("\r")[-1]  # the last redraw is the finished bar


def test_a_log_gets_one_line_per_quarter_and_no_carriage_returns():
    text = _run(io.StringIO())
    assert "\r" not in text
    lines = text.splitlines()
    assert [line.split("|")[0] for line in lines] == [
        "simulate:  25%",
        "simulate:  50%",
        "simulate:  75%",
        "simulate: 100%",
    ]
    assert "2/2 s" in lines[-1]


def test_counted_work_shows_counts_and_postfix_in_a_log():
    stream = io.StringIO()
    with Progress(3, "runs", "runs", stream=stream) as bar:
        bar.update_to(0)
        bar.update_to(1)
        bar.update_to(3, "1 failed")
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2  # 1/3 passes the first quarter; 3/3 the rest at once
    assert "1/3" in lines[0] and "3/3" in lines[1] and "1 failed" in lines[1]
