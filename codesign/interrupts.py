"""SIGINT and SIGTERM routed to a handler of our own for the length of a block.

Python runs signal handlers in the main thread, whichever thread the signal reached, and
only the main thread may install them; elsewhere the block runs with the handlers as
they are. :class:`SignalStop` carries a signal into an IPOPT solve, which runs in C++.
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager

import casadi as ca

__all__ = ["interrupts_handled_by", "SignalStop"]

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


class SignalStop(ca.Callback):
    """An IPOPT ``iteration_callback`` for one NLP solve: SIGINT or SIGTERM during the solve
    (inside :meth:`handling`) sets ``interrupted``, and the next iteration stops IPOPT
    (User_Requested_Stop). IPOPT runs in C++, where Python's handlers cannot run; they run
    when this callback is called, at every iteration, so the stop comes within one. With an
    ``owner`` (an :class:`InnerSolveCallback`) the flag is the owner's ``interrupted``."""

    def __init__(self, n_x: int, owner=None):
        ca.Callback.__init__(self)
        self.n_x = int(n_x)
        self._owner = owner
        self._interrupted = False
        self.construct("stop_on_signal", {})

    @property
    def interrupted(self) -> bool:
        return self._owner.interrupted if self._owner is not None else self._interrupted

    @interrupted.setter
    def interrupted(self, value: bool) -> None:
        if self._owner is not None:
            self._owner.interrupted = bool(value)
        else:
            self._interrupted = bool(value)

    def handling(self):
        """The block in which SIGINT and SIGTERM mark the solve interrupted."""

        def request(signum, frame):
            self.interrupted = True

        return interrupts_handled_by(request)

    def get_n_in(self):
        return ca.nlpsol_n_out()

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return ca.nlpsol_out(i)

    def get_name_out(self, i):
        return "ret"

    def get_sparsity_in(self, i):
        name = ca.nlpsol_out(i)
        if name == "f":
            return ca.Sparsity.scalar()
        if name in ("x", "lam_x"):
            return ca.Sparsity.dense(self.n_x)
        return ca.Sparsity(0, 0)

    def eval(self, arg):
        try:
            stop = self._owner.next_iteration() if self._owner is not None else False
            return [1 if self.interrupted or stop else 0]
        except KeyboardInterrupt:
            self.interrupted = True
            return [1]
