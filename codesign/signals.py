"""The command line's one signal scope: SIGINT and SIGTERM as KeyboardInterrupt, remembered.

Installed by :mod:`codesign.entry` before NumPy, CasADi, torch or a problem file is imported, so
that an interrupt at any point (an import, a solve, a write) ends the process with status 130
and the message ``codesign: interrupted``, never a traceback. Files are written atomically, so
each is complete or absent. (Long solvers defer the interrupt to a safe point with
:func:`~codesign.interrupts.interrupts_handled_by`.)

An interrupt that lands inside an import ends the process at once instead (:func:`hard_exit`):
a KeyboardInterrupt raised inside a C extension's initialisation is not safe to unwind. Measured
on CPython 3.11 under load, one in about 40 signals there ended in ``terminate called after
throwing an instance of 'python_error'`` (torch, status -6), an ImportError in place of the
interrupt (NumPy), or death by SIGINT after the message (an extension's ``PyRun_String`` leaves
the interpreter's "unhandled KeyboardInterrupt" mark set). Nothing is written during an import
but the temporary files of :func:`codesign.io.atomic_file`, which are registered here and
removed before the exit.
"""

from __future__ import annotations

import os
import signal
import sys
import threading

__all__ = ["install", "interrupted", "signalled", "hard_exit", "temporary_files", "INTERRUPTED"]

#: The exit status of an interrupted command (128 + SIGINT, as a shell reports it).
INTERRUPTED = 130

#: Set once a SIGINT or SIGTERM has arrived: an error raised while the interrupt unwinds C++
#: code (CasADi turns it into a SystemError) is then the interrupt, not a bug.
signalled = threading.Event()

#: Temporary files being written (by :func:`codesign.io.atomic_file`), removed by :func:`hard_exit`.
temporary_files: set[str] = set()


def _inside_import(frame) -> bool:
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib._bootstrap"):
            return True
        frame = frame.f_back
    return False


def hard_exit(say: bool = True) -> None:
    """Remove the temporary files in flight, flush the standard streams, say ``codesign:
    interrupted`` (unless already said) and end the process with status 130 without the
    interpreter's finalisation (whose extensions' clean-up is what an interrupt can upset)."""
    for path in list(temporary_files):
        try:
            os.unlink(path)
        except OSError:
            pass
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # a closed or broken stream must not stop the exit
            pass
    if say:
        os.write(2, b"codesign: interrupted\n")
    os._exit(INTERRUPTED)


def _interrupt(signum, frame):
    signalled.set()
    if _inside_import(frame):
        hard_exit()
    raise KeyboardInterrupt


def install() -> dict:
    """SIGINT and SIGTERM raise KeyboardInterrupt in the main thread (and are remembered);
    returns the handlers they replace, for :func:`restore`."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {sig: signal.signal(sig, _interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}


def restore(previous: dict) -> None:
    """Put back the handlers that :func:`install` replaced (a caller of the command line from
    Python keeps its own handlers after the command)."""
    for sig, handler in previous.items():
        if handler is not None:
            signal.signal(sig, handler)


def interrupted() -> int:
    print("codesign: interrupted", file=sys.stderr)
    return INTERRUPTED
