"""The command line's entry point (``codesign``, ``python -m codesign``).

It installs the signal scope (:mod:`codesign.signals`) first and imports the command line only
then, so that a Ctrl-C or SIGTERM while NumPy, CasADi, torch or a problem file is being imported
exits 130 like one at any later point.
"""

from __future__ import annotations

from . import signals

__all__ = ["main"]


def main(argv=None) -> int:
    signals.install()
    try:
        from .cli import main as cli_main

        return cli_main(argv)
    except KeyboardInterrupt:
        return signals.interrupted()
