"""The command line's one signal scope: SIGINT and SIGTERM as KeyboardInterrupt, remembered.

Installed by :mod:`codesign.entry` before NumPy, CasADi, torch or a problem file is imported, so
that an interrupt at any point (an import, a solve, a write) ends the process with status 130
and the message ``codesign: interrupted``, never a traceback. Files are written atomically, so
each is complete or absent. (Long solvers defer the interrupt to a safe point with
:func:`~codesign.interrupts.interrupts_handled_by`.)
"""

from __future__ import annotations

import signal
import sys
import threading

__all__ = ["install", "interrupted", "signalled", "INTERRUPTED"]

#: The exit status of an interrupted command (128 + SIGINT, as a shell reports it).
INTERRUPTED = 130

#: Set once a SIGINT or SIGTERM has arrived: an error raised while the interrupt unwinds C++
#: code (CasADi turns it into a SystemError) is then the interrupt, not a bug.
signalled = threading.Event()


def _interrupt(signum, frame):
    signalled.set()
    raise KeyboardInterrupt


def install() -> None:
    """SIGINT and SIGTERM raise KeyboardInterrupt in the main thread (and are remembered)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _interrupt)
        signal.signal(signal.SIGTERM, _interrupt)


def interrupted() -> int:
    print("codesign: interrupted", file=sys.stderr)
    return INTERRUPTED
