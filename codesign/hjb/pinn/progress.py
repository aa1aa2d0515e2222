"""A dependency-free progress bar for long training runs.

On a terminal it redraws one line (at most five times a second); on a file or a pipe
(a log, CI) it writes a plain line at every tenth of the run, so logs stay readable.
"""

from __future__ import annotations

import sys
import time

from ...heartbeat import wrote_progress

__all__ = ["ProgressBar"]


def _duration(seconds: float) -> str:
    seconds = max(0, int(round(seconds)))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h:d}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class ProgressBar:
    """``[#####.....] 5000/10000 50% 00:21<00:21 ρ=[2.13] L_PINN=1.2e-03``.

    Parameters
    ----------
    total
        Number of steps.
    start
        Steps already done (a resumed run).
    enabled
        Draw nothing when False.
    stream
        Where to draw (default ``sys.stderr``).
    width
        Characters of the bar.
    """

    def __init__(self, total: int, start: int = 0, enabled: bool = True, stream=None, width: int = 24):
        self.total = max(int(total), 1)
        self.start = int(start)
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self._last_draw = -1.0
        self._last_tenth = int(10 * self.start / self.total)
        self._drawn = False

    def line(self, done: int, text: str = "") -> str:
        frac = min(max(done / self.total, 0.0), 1.0)
        full = int(frac * self.width)
        elapsed = time.perf_counter() - self.t0
        rate = (done - self.start) / elapsed if elapsed > 0 else 0.0
        eta = (self.total - done) / rate if rate > 0 else float("nan")
        eta_s = _duration(eta) if eta == eta else "--:--"
        bar = "#" * full + "." * (self.width - full)
        return f"[{bar}] {done}/{self.total} {100 * frac:3.0f}% {_duration(elapsed)}<{eta_s} {text}".rstrip()

    def update(self, done: int, text: str = "", force: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if self.tty:
            if not force and now - self._last_draw < 0.2 and done < self.total:
                return
            self._last_draw = now
            self.stream.write("\r\x1b[K" + self.line(done, text))
            self._drawn = True
        else:
            tenth = int(10 * done / self.total)
            if not force and tenth <= self._last_tenth:
                return
            self._last_tenth = tenth
            self.stream.write(self.line(done, text) + "\n")
        self.stream.flush()
        wrote_progress()

    def close(self) -> None:
        if self.enabled and self.tty and self._drawn:
            self.stream.write("\n")
            self.stream.flush()
