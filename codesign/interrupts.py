"""SIGINT and SIGTERM routed to a handler of our own for the length of a block.

Python runs signal handlers in the main thread, whichever thread the signal reached, and
only the main thread may install them; elsewhere the block runs with the handlers as
they are.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

__all__ = ["interrupts_handled_by"]

SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextmanager
def interrupts_handled_by(handler):
    """Inside the block SIGINT and SIGTERM call ``handler(signum, frame)``; the previous
    handlers are restored after it. Yields those previous handlers ({} off the main thread,
    where nothing is changed)."""
    if threading.current_thread() is not threading.main_thread():
        yield {}
        return
    old = {sig: signal.getsignal(sig) for sig in SIGNALS}
    for sig in SIGNALS:
        signal.signal(sig, handler)
    try:
        yield old
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
