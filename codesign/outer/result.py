"""The result of a co-design run, shared by every strategy and solver."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..hjb.base import HJBSolution, HJBSolver
from ..problem import Problem
from ..selfcheck import SelfCheck, check_solution, null_controllability_probe
from ..vocabulary import HistoryRecord, Status

__all__ = ["CoDesignResult", "evaluate_design", "ipopt_status", "ipopt_settings", "self_checked"]


@dataclass(frozen=True, eq=False)
class CoDesignResult:
    """The outcome of a co-design run (scipy.optimize vocabulary where it fits).

    Attributes
    ----------
    rho
        The design reached, shape (l,).
    fun
        J(ρ) = w_p J_p(ρ) + w_c ∫ωV there.
    integral_V, design_cost
        ∫ωV and J_p(ρ).
    jac
        dJ/dρ there.
    success, status, message
        Whether the run met its tolerance; the optimiser's status word; a message.
    nit
        Outer iterations.
    nfev
        Inner HJB solves (nested) or NLP function evaluations (simultaneous).
    strategy, solver
        ``nested`` or ``simultaneous``; the solver's registry name.
    history
        :class:`~codesign.vocabulary.HistoryRecord` per epoch, inner solve or NLP iteration.
    wall_time
        Seconds.
    solution
        The inner solution at ρ.
    """

    rho: np.ndarray
    fun: float
    integral_V: float
    design_cost: float
    jac: np.ndarray
    success: bool
    status: Status
    message: str
    nit: int
    nfev: int
    strategy: str
    solver: str
    history: tuple = ()
    wall_time: float = 0.0
    solution: Optional[HJBSolution] = None
    extra: dict = field(default_factory=dict)

    def _terms(self, pb) -> str:
        """The weighted terms of J as they add up: w_c·∫ωV, and w_p·J_p where w_p ≠ 0."""
        if pb is None:
            return f"∫ωV = {self.integral_V:.12g}, J_p = {self.design_cost:.12g}"
        terms = f"w_c·∫ωV = {pb.w_c:g} × {self.integral_V:.12g}"
        if pb.w_p:
            terms += f" + w_p·J_p = {pb.w_p:g} × {self.design_cost:.12g}"
        return terms

    def summary(self) -> str:
        pb = self.solution.problem if self.solution is not None else None
        names = pb.rho_names if pb is not None else [f"rho{i + 1}" for i in range(len(self.rho))]
        rho = ", ".join(f"{k} = {v:.10g}" for k, v in zip(names, self.rho))
        lines = [
            f"{self.strategy} / {self.solver}: {self.status} ({self.message})",
            f"  {rho}",
            f"  J = {self.fun:.12g}   ({self._terms(pb)})",
            f"  iterations {self.nit}, evaluations {self.nfev}, wall time {self.wall_time:.2f} s",
        ]
        if self.solution is not None and not self.solution.exact:
            lines.append(f"  inner: {self.solution.message}")
        return "\n".join(lines)


def ipopt_settings(tol: float, max_iter: int, verbose: bool, *overrides: Optional[dict]) -> dict:
    """``nlpsol`` options: quiet IPOPT with ``tol`` (acceptable at 100·tol), then the overrides in order."""
    opts = {
        "ipopt.tol": tol,
        "ipopt.acceptable_tol": max(tol, 1e-8) * 100,
        "ipopt.max_iter": max_iter,
        "ipopt.print_level": 5 if verbose else 0,
        "ipopt.sb": "yes",
        "print_time": False,
        # a failed inner solve returns NaN, which IPOPT backtracks from; the failure is in
        # the run's history, so CasADi's per-evaluation warning is only noise (unless verbose)
        "show_eval_warnings": bool(verbose),
    }
    for extra in overrides:
        for k, v in (extra or {}).items():
            opts[f"ipopt.{k}"] = v
    return opts


def check_ipopt_options(options: Optional[dict]) -> None:
    """Refuse IPOPT options that IPOPT does not know or accept, and non-finite numbers
    (``tol=inf`` is accepted by IPOPT and turns every run into a success), before any work:
    they are tried on a one-variable NLP, IPOPT's printout captured for the reason."""
    import math

    from ..errors import UsageError

    if not options:
        return
    for key, value in options.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise UsageError(f"--ipopt {key}={value}: IPOPT options must be finite numbers")
    import casadi as ca

    x = ca.SX.sym("x")
    opts = {f"ipopt.{k}": v for k, v in options.items()}
    opts.update({"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False})
    out = _captured_stdout()
    try:
        with out:
            ca.nlpsol("ipopt_options_check", "ipopt", {"x": x, "f": x * x}, opts)(x0=1.0)
    except RuntimeError as e:
        lines = [ln.strip() for ln in (out.text + "\n" + str(e)).splitlines() if ln.strip()]
        why = next((ln for ln in lines if "No such IPOPT option" in ln or "not a valid setting" in ln
                    or "type mismatch" in ln), lines[-1] if lines else "rejected")
        why = why.split(": ", 1)[-1] if why.startswith(".../") else why
        raise UsageError(f"--ipopt {', '.join(f'{k}={v}' for k, v in options.items())}: IPOPT refuses it "
                         f"({why}); see IPOPT's option list") from None


class _captured_stdout:
    """Standard output, Python's (where CasADi sends IPOPT's printout) and file descriptor 1,
    into buffers for the block; ``text`` holds what was printed."""

    def __enter__(self):
        import io
        import os
        import sys
        import tempfile

        sys.stdout.flush()
        self._file = tempfile.TemporaryFile()
        self._saved = os.dup(1)
        os.dup2(self._file.fileno(), 1)
        self._py, self._buffer = sys.stdout, io.StringIO()
        sys.stdout = self._buffer
        self.text = ""
        return self

    def __exit__(self, *exc):
        import os
        import sys

        sys.stdout = self._py
        os.dup2(self._saved, 1)
        os.close(self._saved)
        self._file.seek(0)
        self.text = self._buffer.getvalue() + self._file.read().decode("utf-8", "replace")
        self._file.close()
        return False


def ipopt_status(stats: dict) -> tuple[bool, Status, str]:
    """(success, status, message) from IPOPT's stats."""
    rs = stats.get("return_status", "unknown")
    status = Status.from_ipopt(rs)
    if status == Status.SUCCESS:
        return True, status, "IPOPT: optimal solution found"
    if status == Status.ACCEPTABLE:
        return True, status, "IPOPT: solved to acceptable level (the objective's noise floor was reached)"
    return False, status, f"IPOPT stopped with status {rs}"


#: Inner statuses that say no admissible (stabilising, finite-cost) feedback was found.
_INADMISSIBLE = (Status.NOT_STABILISING, Status.DIVERGED, Status.NOT_CONVERGED, Status.FAILED)


def evaluate_design(problem: Problem, solver: HJBSolver, rho) -> CoDesignResult:
    """Solve the HJB at a fixed design and report J there, with no optimisation."""
    t0 = time.perf_counter()
    rho = problem.check_rho(rho)
    sol = solver.solve(problem, rho)
    ok = bool(sol.success)
    J = sol.J if ok else float("nan")
    jac = sol.grad_J if ok else np.full(problem.l, np.nan)
    status, message = sol.status, sol.message
    if ok and not (np.isfinite(J) and np.all(np.isfinite(jac))):  # never a NaN reported as success
        ok, status = False, Status.FAILED
        message = (f"the {solver.name} solve at rho = {rho.tolist()} returned a non-finite "
                   f"{'J' if not np.isfinite(J) else 'dJ/drho'} (J = {J}); {message}")
        J, jac = float("nan"), np.full(problem.l, np.nan)
    if not ok and sol.status in _INADMISSIBLE and problem.is_bounded:
        probe = null_controllability_probe(problem, rho)
        if probe:
            status = Status.NOT_NULL_CONTROLLABLE
            message = (f"design rho = {rho.tolist()} appears not null-controllable on ω with the inputs' bounds: {probe}, "
                       f"and the {solver.name} solve found no admissible feedback ({message})")
    outside = (rho < problem.rho_lower) | (rho > problem.rho_upper)
    if outside.any():
        message += (f"; note: {', '.join(np.asarray(problem.rho_names)[outside])} outside the design bounds "
                    f"[{problem.rho_lower.tolist()}, {problem.rho_upper.tolist()}]")
    return CoDesignResult(
        rho=rho, fun=J, integral_V=float(sol.integral_V), design_cost=problem.evaluate_design_cost(rho),
        jac=jac, success=ok, status=status, message=message, nit=0, nfev=1,
        strategy="evaluate", solver=solver.name,
        history=(HistoryRecord(rho=rho.tolist(), J=J, integral_V=float(sol.integral_V), residual=sol.residual),),
        wall_time=time.perf_counter() - t0, solution=sol,
    )


def self_checked(problem: Problem, result: CoDesignResult, check: Optional[SelfCheck]) -> CoDesignResult:
    """The result with its self-check (:mod:`codesign.selfcheck`): a successful run whose
    feedback does not realise the cost V̂ predicts becomes :attr:`Status.UNVERIFIED`.

    A run that ended at its iteration or epoch maximum is checked too, and keeps its status
    with the verdict in its message (one whose polish was cut off at its reach becomes
    unverified where the check fails). Exact solutions (closed forms, checked by their own residual) and failed runs
    are returned as they are; the outcome is recorded in ``extra["self_check"]``.
    """
    sol = result.solution
    checkable = result.success or result.status in (Status.MAXIMUM_ITERATIONS_EXCEEDED, Status.NOT_CONVERGED)
    if check is None or not check.enabled or not checkable or sol is None or sol.value_function is None:
        return result
    if sol.exact:
        return dataclasses.replace(result, extra={**result.extra, "self_check": "exact solution"})
    out = check_solution(problem, result.rho, sol.value_function, check)
    extra = {**result.extra, "self_check": out.to_dict()}
    if out.passed or result.status == Status.MAXIMUM_ITERATIONS_EXCEEDED:  # a run stopped at its maximum keeps it
        return dataclasses.replace(result, extra=extra, message=f"{result.message}; {out.message}")
    if out.not_null_controllable:  # bounded inputs: states of ω the feedback does not bring back
        return dataclasses.replace(
            result, success=False, status=Status.NOT_NULL_CONTROLLABLE, extra=extra,
            message=(f"design rho = {np.round(result.rho, 6).tolist()} is not null-controllable on ω with the inputs' "
                     f"bounds {problem.control_limit_at(result.rho).tolist()}: {out.message}; J = {result.fun:.6g} "
                     f"is not a finite cost; {result.message}"))
    return dataclasses.replace(result, success=False, status=Status.UNVERIFIED, extra=extra,
                               message=f"{out.message}: J = {result.fun:.6g} is not confirmed; {result.message}")
