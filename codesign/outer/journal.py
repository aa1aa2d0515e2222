"""The journal of a nested run's inner solves: every finished solve's result, appended to
``DIR/solves.json`` atomically with its trained model beside it, and replayed on resume.

IPOPT, fed the same numbers, proposes the same designs, which are answered from the journal
until the first design not in it, which is solved warm-started from the last journalled model,
exactly as the uninterrupted run would have. A finished solve is journalled with SIGINT and
SIGTERM held back (in the main thread), so a signal that arrives while its model and record are
being written takes effect once both are on disk, and the solve is never lost.
"""

from __future__ import annotations

import signal
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..errors import UsageError
from ..hjb.base import HJBSolution, JournalledSolver
from ..interrupts import interrupts_handled_by
from ..io import read_json, write_json_atomic
from ..problem import Problem
from ..vocabulary import SOLVED, InnerStatus

__all__ = ["SolveJournal", "solve_key"]


def solve_key(rho, again: bool = False) -> bytes:
    """The cache and journal key of a solve at ρ (a repeated solve apart: :meth:`InnerSolves.resolve`)."""
    return np.asarray(rho, dtype=float).ravel().tobytes() + (b"#again" if again else b"")


@contextmanager
def _signals_held():
    """Hold SIGINT and SIGTERM back for the block: one that arrives meanwhile is acted on
    after it, by the handler that was installed before (main thread only)."""
    caught: list[int] = []
    try:
        with interrupts_handled_by(lambda signum, frame: caught.append(signum)) as old:
            yield
    finally:
        if caught:
            handler = old[caught[0]]
            if callable(handler):
                handler(caught[0], None)
            elif handler == signal.SIG_DFL:
                signal.raise_signal(caught[0])


class SolveJournal:
    """The journal in ``folder`` of ``solver``'s solves on ``problem``; with ``resume``, the
    records of an earlier run of the same fingerprint, to replay."""

    def __init__(self, folder, problem: Problem, solver: JournalledSolver, resume: bool = False):
        self.folder, self.problem, self.solver = Path(folder), problem, solver
        self._records: list[dict] = []
        self._replay: dict[bytes, dict] = {}
        index = self.folder / "solves.json"
        self._fingerprint = solver.fingerprint(problem, problem.rho0)
        if resume and index.is_file():
            try:
                data = read_json(index)
                records = data["solves"]
            except (OSError, ValueError, KeyError, TypeError) as e:
                raise UsageError(f"cannot read the journal {index}: {e}; delete {self.folder} to start afresh") \
                    from None
            if data.get("fingerprint") != self._fingerprint:
                raise UsageError(f"the journal {index} was written by a different run (problem, parameters, "
                                 f"options or seed differ); resume with the same ones, or delete {self.folder}")
            self._records = records
            self._replay = {solve_key(np.array([float.fromhex(v) for v in r["rho_hex"]]), r.get("again", False)): r
                            for r in records}
        self._write()

    def _write(self) -> None:
        write_json_atomic(self.folder / "solves.json", {"fingerprint": self._fingerprint, "solves": self._records})

    def replayed(self, key: bytes):
        """(solution, its recorded wall time) of the journalled solve under ``key``, or None."""
        rec = self._replay.get(key)
        return None if rec is None else (self._from_record(rec), rec.get("wall_time_s", 0.0))

    def _from_record(self, rec: dict) -> HJBSolution:
        vf = None
        if rec.get("model"):
            vf = self.solver.load_journalled(self.folder / rec["model"], self.problem)
        nan = float("nan")
        ok = rec["success"]
        return HJBSolution(
            problem=self.problem, rho=np.array([float.fromhex(v) for v in rec["rho_hex"]]),
            integral_V=float.fromhex(rec["integral_V_hex"]) if ok else nan,
            grad_integral_V=np.array([float.fromhex(v) for v in rec["grad_hex"]]) if ok else np.full(self.problem.l, nan),
            value_function=vf, residual=rec["residual"] if rec["residual"] is not None else nan,
            status=_inner_status(rec["status"], ok), message=rec["message"], solver=self.solver.name,
            nit=rec.get("nit", 0), info=rec.get("info", {}))

    def record(self, rho, sol: HJBSolution, ok: bool, again: bool, wall_time_s: float) -> None:
        """Append a finished solve (and its model), with the interrupts held back meanwhile."""
        with _signals_held():
            k = len(self._records)
            model = None
            if ok and sol.value_function is not None:
                model = f"{k:04d}"
                self.solver.save_journalled(sol, self.folder / model)
            self._records.append({
                "rho_hex": [float(v).hex() for v in rho], "rho": rho.tolist(), "success": bool(ok),
                "integral_V_hex": float(sol.integral_V).hex() if ok else None,
                "grad_hex": [float(v).hex() for v in sol.grad_integral_V] if ok else None,
                "residual": float(sol.residual), "status": sol.status, "message": sol.message, "nit": sol.nit,
                "info": sol.info, "model": model, "wall_time_s": wall_time_s, "again": again,
            })
            self._write()


def _inner_status(word: str, ok: bool) -> InnerStatus:
    """A journalled solve's status (a journal of version 0.5 may hold an inner NLP's own word
    for a failed trajopt solve: that is :attr:`InnerStatus.FAILED` now)."""
    try:
        status = InnerStatus(word)
    except ValueError:
        return InnerStatus.FAILED
    return InnerStatus.FAILED if (status in SOLVED) != bool(ok) else status
