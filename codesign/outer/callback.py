"""The one CasADi Callback adapter between an inner HJB solver and the outer NLP.

``InnerSolveCallback(ρ) = ∫ωV(ρ)``, with its Jacobian d∫ωV/dρ supplied by the inner
solver (closed form, implicit differentiation or torch autograd) through a second
Callback. Solutions are cached by ρ, so IPOPT's value and gradient requests at the
same point cost one inner solve, and each solve is warm-started from the last good one.

CasADi pitfalls handled here: ``Callback.__init__`` is
called first and ``construct`` last; the Jacobian Callback is kept referenced by its
parent for as long as the parent lives (CasADi does not own it: freed early, it crashes); a failed inner solve
returns NaN, which IPOPT treats as an invalid point and backtracks from, instead of an
exception through CasADi's C++ layer.

Long inner solves (the PINN) can be journalled: with ``journal=DIR`` every solve's
result is appended to ``DIR/solves.json`` (atomically) and its trained model saved
beside it. With ``resume=True`` the journal is replayed: IPOPT, fed the same numbers,
proposes the same designs, which are answered from the journal until the first design
not in it, which is solved warm-started from the last journalled model, exactly as the
uninterrupted run would have. A finished solve is journalled with SIGINT and SIGTERM
held back (in the main thread), so a signal that arrives while its model and record are
being written takes effect once both are on disk and the solve is never lost.
An interrupt (Ctrl-C, SIGTERM) inside a solve marks the
callback ``interrupted``; later evaluations return NaN at once and
:meth:`InnerSolveCallback.iteration_callback` stops IPOPT.
"""

from __future__ import annotations

import dataclasses
import signal
import time
from collections import OrderedDict
from contextlib import contextmanager
from pathlib import Path

import casadi as ca
import numpy as np

from ..errors import UsageError
from ..heartbeat import stage
from ..hjb.base import HJBSolution, HJBSolver
from ..interrupts import SignalStop, interrupts_handled_by
from ..io import read_json, write_json_atomic
from ..problem import Problem
from ..vocabulary import HistoryRecord, Status

__all__ = ["SignalStop", "InnerSolveCallback"]


def _key(rho, again: bool = False) -> bytes:
    """The cache and journal key of a solve at ρ (a repeated solve, :meth:`InnerSolveCallback.resolve`, apart)."""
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


class InnerSolveCallback(ca.Callback):
    """CasADi function ρ (l×1) ↦ ∫ωV(ρ) (1×1) backed by an inner solver.

    Parameters
    ----------
    problem, solver
        The problem and the inner solver.
    name
        The CasADi function name.
    cache_size
        Number of recent solutions kept.
    journal
        A folder for the journal of inner solves (None: no journal); the solver then
        journals its solutions (:class:`~codesign.hjb.base.JournalledSolver`, as
        :func:`~codesign.outer.nested.solve_nested` checks).
    resume
        Replay the journal found in ``journal``.

    Attributes
    ----------
    history
        One :class:`~codesign.vocabulary.HistoryRecord` per inner solve: rho, J, integral_V,
        residual, success, wall_time_s.
    nsolves
        Number of inner solves performed.
    """

    def __init__(self, problem: Problem, solver: HJBSolver, name: str = "inner_solve", cache_size: int = 8,
                 journal=None, resume: bool = False):
        ca.Callback.__init__(self)
        self.problem = problem
        self.solver = solver
        self.history: list[dict] = []
        self.nsolves = 0
        self.replayed = 0
        self.last_error: str | None = None
        self.interrupted = False
        #: a noisy solver's line-search stall: more than ``stall_trials`` inner solves within one
        #: IPOPT iteration (0: never) sets ``stalled``; later evaluations return NaN at once and
        #: the next iteration stops IPOPT, whose last iterate the strategy then hands on
        self.stall_trials = 0
        self.stalled = False
        self._trials = 0
        self._cache: OrderedDict[bytes, HJBSolution] = OrderedDict()
        self._cache_size = cache_size
        self._warm: HJBSolution | None = None
        #: an optional d∫ωV/dρ of a fresh solution that replaces the solver's own (the
        #: closed loop's, for a network: :mod:`codesign.outer.polish`), set by the strategy:
        #: sol ↦ a :class:`~codesign.outer.polish.ClosedLoopGradient`, or None
        self.gradient = None
        #: a warm-started solve whose closed loop realises a cost more than this fraction away
        #: from its ∫ωV̂ (``gradient``'s realised and predicted) is solved again from scratch
        #: (None: never), set by the strategy
        self.verify_tolerance = None
        self._jacobian_callback = None
        self.journal = None if journal is None else Path(journal)
        self._records: list[dict] = []
        self._replay: dict[bytes, dict] = {}
        if self.journal is not None:
            self._open_journal(resume)
        self.construct(name, {})

    # ---------------------------------------------------------------- the journal
    def _open_journal(self, resume: bool) -> None:
        index = self.journal / "solves.json"
        fingerprint = self.solver.fingerprint(self.problem, self.problem.rho0)
        if resume and index.is_file():
            try:
                data = read_json(index)
                records = data["solves"]
            except (OSError, ValueError, KeyError, TypeError) as e:
                raise UsageError(f"cannot read the journal {index}: {e}; delete {self.journal} to start afresh") \
                    from None
            if data.get("fingerprint") != fingerprint:
                raise UsageError(f"the journal {index} was written by a different run (problem, parameters, "
                                 f"options or seed differ); resume with the same ones, or delete {self.journal}")
            self._records = records
            self._replay = {_key(np.array([float.fromhex(v) for v in r["rho_hex"]]), r.get("again", False)): r
                            for r in records}
        self._fingerprint = fingerprint
        self._write_journal()

    def _write_journal(self) -> None:
        write_json_atomic(self.journal / "solves.json", {"fingerprint": self._fingerprint, "solves": self._records})

    def _from_record(self, rec: dict) -> HJBSolution:
        vf = None
        if rec.get("model"):
            vf = self.solver.load_journalled(self.journal / rec["model"], self.problem)
        nan = float("nan")
        return HJBSolution(
            self.problem, np.array([float.fromhex(v) for v in rec["rho_hex"]]),
            float.fromhex(rec["integral_V_hex"]) if rec["success"] else nan,
            np.array([float.fromhex(v) for v in rec["grad_hex"]]) if rec["success"] else np.full(self.problem.l, nan),
            vf, rec["residual"] if rec["residual"] is not None else nan, rec["success"], Status(rec["status"]),
            rec["message"], False, self.solver.name, nit=rec.get("nit", 0), info=rec.get("info", {}))

    def _journal(self, rho, sol: HJBSolution, ok: bool, again: bool) -> None:
        with _signals_held():
            self._journal_now(rho, sol, ok, again)

    def _journal_now(self, rho, sol: HJBSolution, ok: bool, again: bool) -> None:
        k = len(self._records)
        model = None
        if ok and sol.value_function is not None:
            model = f"{k:04d}"
            self.solver.save_journalled(sol, self.journal / model)
        self._records.append({
            "rho_hex": [float(v).hex() for v in rho], "rho": rho.tolist(), "success": bool(ok),
            "integral_V_hex": float(sol.integral_V).hex() if ok else None,
            "grad_hex": [float(v).hex() for v in sol.grad_integral_V] if ok else None,
            "residual": float(sol.residual), "status": sol.status, "message": sol.message, "nit": sol.nit,
            "info": sol.info, "model": model, "wall_time_s": self.history[-1].wall_time_s, "again": again,
        })
        self._write_journal()

    # ---------------------------------------------------------------- the solves
    def solution_at(self, rho) -> HJBSolution | None:
        """The inner solution at ρ (cached); None once a line search has stalled (``stalled``)."""
        rho = np.asarray(rho, dtype=float).ravel()
        key = rho.tobytes()
        if key in self._cache:
            self._cache.move_to_end(key)
            return self._cache[key]
        return self._solve(rho, key)

    def resolve(self, rho) -> HJBSolution:
        """Solve at ρ once more, warm-started from the last solution (not from the cache): the
        nested strategy's measurement of a noisy solver's noise. Journalled like any solve."""
        rho = np.asarray(rho, dtype=float).ravel()
        return self._solve(rho, _key(rho, again=True))

    def _solve(self, rho, key) -> HJBSolution | None:
        """The solve under ``key``: replayed from the journal, or solved warm-started; None
        (not solved) where it would be one trial too many of a stalled line search."""
        t0 = time.perf_counter()
        stage(f"nested: inner solve {self._trials + 1} at ρ = {np.round(rho, 6).tolist()}")
        if self.stall_trials and self._trials >= self.stall_trials:
            self.stalled = True
            return None
        self._trials += 1
        rec = self._replay.get(key)
        if rec is not None:
            sol = self._from_record(rec)
            self.replayed += 1
            wall = rec.get("wall_time_s", 0.0)
        else:
            sol = self._with_gradient(self.solver.solve(self.problem, rho, warm_start=self._warm))
            warm = sol.info.get("warm_started", self._warm is not None)  # the solver may have started afresh
            if warm and key != _key(rho, again=True) and self._unverified(sol):
                sol = self._solved_afresh(rho, sol)
            wall = time.perf_counter() - t0
        return self._record(rho, key, sol, wall, rec)

    def _with_gradient(self, sol: HJBSolution) -> HJBSolution:
        if self.gradient is None or not sol.success:
            return sol
        loop = self.gradient(sol)
        if loop is None:
            return sol
        info = {**sol.info, "closed_loop": loop.to_dict()}
        g = np.asarray(loop.gradient, float)
        if not np.all(np.isfinite(g)):
            return dataclasses.replace(sol, info=info)
        return dataclasses.replace(sol, grad_integral_V=g,
                                   info={**info, "grad_integral_V_network": [float(v) for v in sol.grad_integral_V]})

    def _unverified(self, sol: HJBSolution) -> bool:
        """Whether a solve's closed loop disagrees with its ∫ωV̂ by more than ``verify_tolerance``."""
        loop = sol.info.get("closed_loop")
        if self.verify_tolerance is None or not sol.success or loop is None:
            return False
        return not abs(loop["relative_difference"]) <= self.verify_tolerance

    def _solved_afresh(self, rho, warm: HJBSolution) -> HJBSolution:
        """A warm-started solve that its own closed loop contradicts, solved again from scratch.

        Warm starts carry a network from design to design along IPOPT's path; a chain's policy
        iteration can settle on a V̂ several percent above what its feedback realises, at
        residuals a fresh solve also has, so no residual bar tells them apart, while the
        closed loop (integrated for the gradient anyway) does."""
        fresh = self._with_gradient(self.solver.solve(self.problem, rho, warm_start=None))
        return dataclasses.replace(fresh, nit=warm.nit + fresh.nit, info={
            **fresh.info, "warm_start_unverified": {"epochs": warm.nit, "integral_V": float(warm.integral_V),
                                                    **warm.info["closed_loop"]}})

    def _record(self, rho, key, sol, wall, rec) -> HJBSolution:
        self.nsolves += 1
        ok = sol.success and np.isfinite(sol.integral_V)
        if ok:
            self._warm = sol
        else:
            self.last_error = sol.message
        self.history.append(HistoryRecord(rho=rho.tolist(), J=float(sol.J) if ok else float("nan"),
                                          integral_V=float(sol.integral_V), residual=float(sol.residual),
                                          success=bool(ok), wall_time_s=wall))
        if self.journal is not None and rec is None:
            self._journal(rho, sol, ok, again=key == _key(rho, again=True))
        self._cache[key] = sol
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return sol

    def _guarded(self, rho) -> HJBSolution | None:
        if self.interrupted or self.stalled:
            return None
        try:
            return self.solution_at(rho)
        except KeyboardInterrupt:
            self.interrupted = True
            return None

    def _value(self, rho) -> float:
        sol = self._guarded(rho)
        return float(sol.integral_V) if sol is not None and sol.success else float("nan")

    def _gradient(self, rho) -> np.ndarray:
        sol = self._guarded(rho)
        ok = sol is not None and sol.success
        return np.asarray(sol.grad_integral_V, float) if ok else np.full(self.problem.l, np.nan)

    def next_iteration(self) -> bool:
        """IPOPT finished an iteration: whether to stop it (a stall); the trials count afresh."""
        self._trials = 0
        return self.stalled

    def last_good(self) -> HJBSolution | None:
        """The most recent successful inner solution."""
        return self._warm

    def iteration_callback(self) -> "SignalStop":
        """An IPOPT ``iteration_callback`` that stops the solve once this callback is interrupted
        (by an inner solve, or by a signal inside its ``handling()``)."""
        self._stop_callback = SignalStop(self.problem.l, owner=self)
        return self._stop_callback

    # ---------------------------------------------------------------- CasADi API
    def get_n_in(self):
        return 1

    def get_n_out(self):
        return 1

    def get_name_in(self, i):
        return "rho"

    def get_name_out(self, i):
        return "integral_V"

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.problem.l, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, 1)

    def eval(self, arg):
        # a signal that arrives while IPOPT runs is acted on at the next Python bytecode, which
        # may be here, outside the inner solve's own handling: it marks the run interrupted
        try:
            return [ca.DM(self._value(np.asarray(arg[0])))]
        except KeyboardInterrupt:
            self.interrupted = True
            return [ca.DM(float("nan"))]

    def has_jacobian(self):
        return True

    def get_jacobian(self, name, inames, onames, opts):
        self._jacobian_callback = _JacobianCallback(self, name, opts)
        return self._jacobian_callback


class _JacobianCallback(ca.Callback):
    """Inputs (ρ, nominal output); output d∫ωV/dρ as a 1×l row."""

    def __init__(self, parent: InnerSolveCallback, name, opts):
        ca.Callback.__init__(self)
        self.parent = parent
        self.construct(name, opts)

    def get_n_in(self):
        return 2

    def get_n_out(self):
        return 1

    def get_sparsity_in(self, i):
        return ca.Sparsity.dense(self.parent.problem.l, 1) if i == 0 else ca.Sparsity.dense(1, 1)

    def get_sparsity_out(self, i):
        return ca.Sparsity.dense(1, self.parent.problem.l)

    def eval(self, arg):
        try:
            return [ca.DM(self.parent._gradient(np.asarray(arg[0])).reshape(1, -1))]
        except KeyboardInterrupt:
            self.parent.interrupted = True
            return [ca.DM(np.full((1, self.parent.problem.l), np.nan))]
