"""Progress on stderr: a live tqdm bar on a terminal, a few plain lines in a log.

tqdm redraws its bar with a carriage return on every update, whatever the
stream is, so a log file would collect one ``\\r`` update per refresh. When
the stream is not a terminal, :class:`Progress` therefore writes whole lines
instead (at each quarter of the work and at least every
``PLAIN_EVERY_S`` of wall time), formatted by tqdm's own ``format_meter`` so
they read like the bar: percentage, done/total, elapsed, ETA.
"""

from __future__ import annotations

import io
import os
import sys
import time

#: In a log, also write a line at least this often (seconds of wall time).
PLAIN_EVERY_S = 30.0
#: In a log, write a line at each of these fractions of the work.
PLAIN_FRACTIONS = (0.25, 0.5, 0.75, 1.0)


def _is_terminal(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):  # no isatty, or a closed stream
        return False


def _columns(stream) -> int:
    try:
        return os.get_terminal_size(stream.fileno()).columns
    except (AttributeError, ValueError, OSError, io.UnsupportedOperation):
        return 0


class Progress:
    """Progress of ``total`` units of work (simulated seconds, runs, ...).

    Args:
        total: the amount of work.
        desc: what is being done, printed before the bar.
        unit: the unit of ``total``, e.g. ``"s"`` or ``"runs"``.
        stream: where to write (default: ``sys.stderr``).
        terminal: force the terminal (True) or log (False) style; None: ask
            ``stream.isatty()``.
    """

    def __init__(self, total: float, desc: str, unit: str, *, stream=None, terminal=None):
        from tqdm import tqdm

        self._stream = sys.stderr if stream is None else stream
        self._terminal = _is_terminal(self._stream) if terminal is None else terminal
        self._total, self._desc, self._unit = float(total), desc, unit
        self._t0 = time.perf_counter()
        self._n, self._postfix = 0.0, ""
        self._next_fraction = 0
        self._last_line = self._t0
        self._format = tqdm.format_meter
        #: Seconds are shown with one decimal; anything else is counted.
        self._seconds = unit == "s"
        self._bar = None
        if self._terminal:
            sized = _columns(self._stream) > 0
            self._bar = tqdm(
                total=self._total if self._seconds else int(total),
                desc=desc,
                unit=unit,
                file=self._stream,
                # Follow the window's size. A terminal that reports none (a pty
                # opened without a size) would make tqdm print nothing at all.
                dynamic_ncols=sized,
                ncols=None if sized else 80,
                nrows=None if sized else 24,
                leave=True,
                bar_format=_SECONDS_FORMAT if self._seconds else None,
            )

    def update_to(self, n: float, postfix: str = "") -> None:
        """Reports that ``n`` units of the total are done (``postfix``: e.g. "1 failed")."""
        if self._bar is not None:
            self._bar.set_postfix_str(postfix, refresh=False)
            self._bar.update(n - self._bar.n)
            return
        self._n, self._postfix = float(n), postfix
        now = time.perf_counter()
        frac = n / self._total if self._total > 0 else 1.0
        due = False
        while (
            self._next_fraction < len(PLAIN_FRACTIONS)
            and frac >= PLAIN_FRACTIONS[self._next_fraction] - 1e-9
        ):
            self._next_fraction += 1
            due = True
        if due or now - self._last_line >= PLAIN_EVERY_S:
            self._last_line = now
            self._stream.write(self._line(now) + "\n")
            self._stream.flush()

    def _line(self, now: float) -> str:
        seconds = self._seconds
        return self._format(
            self._n if seconds else int(self._n),
            self._total if seconds else int(self._total),
            now - self._t0,
            prefix=self._desc,
            unit=self._unit,
            ascii=True,
            ncols=80,
            postfix=self._postfix or None,
            bar_format=_SECONDS_FORMAT if seconds else None,
        )

    def close(self) -> None:
        """Finishes the bar (a terminal's bar stays on its line)."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


_SECONDS_FORMAT = (
    "{desc}: {percentage:3.0f}%|{bar}| {n:.3g}/{total:.3g} s [{elapsed}<{remaining}{postfix}]"
)
