"""The command line's entry point (``codesign``, ``python -m codesign``).

It installs the signal scope (:mod:`codesign.signals`) first and imports the command line only
then, so that a Ctrl-C or SIGTERM while NumPy, CasADi, torch or a problem file is being imported
exits 130 like one at any later point. An interrupted command ends the process with
:func:`codesign.signals.hard_exit`, past the interpreter's finalisation, once its files are
complete or removed.
"""

from __future__ import annotations

import sys

from . import signals
from .heartbeat import Heartbeat, stage

__all__ = ["main"]


def main(argv=None) -> int:
    signals.install()
    args = sys.argv[1:] if argv is None else list(argv)
    try:
        with Heartbeat(" ".join(a for a in args[:2] if not a.startswith("-")) or "codesign"):
            stage("starting (importing NumPy, CasADi and torch)")
            from .cli import main as cli_main

            status = cli_main(args)
    except KeyboardInterrupt:
        signals.hard_exit()
    if status == signals.INTERRUPTED and signals.signalled.is_set():
        signals.hard_exit(say=False)
    return status
