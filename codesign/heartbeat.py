"""A line of progress from every long command, even while C++ (IPOPT, CasADi) holds the work.

Library code names what it is doing with :func:`stage` (``"nested: inner solve 3 at ρ =
[2.1]"``, ``"galerkin: iteration 7, residual 3e-4"``); that costs one assignment. The command
line runs a :class:`Heartbeat` beside the work, a daemon thread that writes the current stage
and the elapsed time to stderr when nothing else has written progress for a while: every
:data:`TTY_INTERVAL` seconds on a terminal, every :data:`PIPE_INTERVAL` on a file or a pipe
(a log stays readable). CasADi releases the GIL while IPOPT runs, so the thread is heard there.
"""

from __future__ import annotations

import sys
import threading
import time

__all__ = ["stage", "current_stage", "wrote_progress", "Heartbeat", "TTY_INTERVAL", "PIPE_INTERVAL"]

#: Seconds of silence after which the heartbeat speaks, on a terminal and elsewhere.
TTY_INTERVAL = 5.0
PIPE_INTERVAL = 60.0

_state = {"stage": "", "since": time.monotonic(), "last_output": time.monotonic()}


def stage(text: str) -> None:
    """Name what the run is doing now (shown by a running :class:`Heartbeat`)."""
    _state["stage"] = text
    _state["since"] = time.monotonic()


def current_stage() -> str:
    return _state["stage"]


def wrote_progress() -> None:
    """Say that progress was just written (a progress bar's redraw): the heartbeat stays quiet."""
    _state["last_output"] = time.monotonic()


def _duration(seconds: float) -> str:
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h:d}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class Heartbeat:
    """``with Heartbeat("solve planar"):`` writes ``codesign: <stage> (01:05 elapsed)`` to
    ``stream`` after each interval without other progress."""

    def __init__(self, label: str, stream=None, interval: float | None = None):
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = interval if interval is not None else (TTY_INTERVAL if tty else PIPE_INTERVAL)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="codesign-heartbeat", daemon=True)
        self.t0 = time.monotonic()

    def __enter__(self):
        self._nested = _state.get("running", False)
        if self._nested:  # one heartbeat per process: the outer one goes on
            return self
        _state["running"] = True
        stage("")
        wrote_progress()
        self._thread.start()
        return self

    def __exit__(self, *exc):
        if self._nested:
            return False
        self._stop.set()
        self._thread.join(timeout=1.0)
        _state["running"] = False
        return False

    def _run(self):
        while not self._stop.wait(min(1.0, self.interval / 4)):
            now = time.monotonic()
            if now - _state["last_output"] < self.interval:
                continue
            text = _state["stage"] or "working"
            try:
                self.stream.write(f"codesign: {self.label}: {text} ({_duration(now - self.t0)} elapsed)\n")
                self.stream.flush()
            except (OSError, ValueError):  # a closed stream: nothing more to say
                return
            wrote_progress()
