"""The result of a co-design run, shared by every strategy and solver."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from ..hjb.base import HJBSolution
from ..vocabulary import Status

__all__ = ["CoDesignResult"]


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

    Examples
    --------
    Planar with Galerkin degree 8 (the published optimum at that degree: ρ* = 2.125,
    J* = 4.639). At degree 4 the same call ends ``unverified``: that V̂ is more than 2% off its
    own closed loop.

    >>> import codesign
    >>> res = codesign.solve("planar", codesign.GalerkinSolver(degree=8))
    >>> res.success, round(float(res.rho[0]), 3), round(res.fun, 3)
    (True, 2.125, 4.639)
    >>> codesign.solve("planar", codesign.GalerkinSolver(degree=4)).status
    <Status.UNVERIFIED: 'unverified'>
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

    @classmethod
    def interrupted(cls, problem, rho, *, message: str, strategy: str, solver: str, nit: int, nfev: int,
                    wall_time: float, solution: Optional[HJBSolution] = None, history=(),
                    extra: Optional[dict] = None) -> "CoDesignResult":
        """The partial result of an interrupted run: never a success; J, ∫ωV and dJ/dρ those of
        ``solution`` (the last design solved), NaN without one."""
        rho = np.asarray(rho, float)
        nan = float("nan")
        return cls(rho=rho, fun=solution.J if solution is not None else nan,
                   integral_V=solution.integral_V if solution is not None else nan,
                   design_cost=problem.evaluate_design_cost(rho),
                   jac=solution.grad_J if solution is not None else np.full(problem.l, nan),
                   success=False, status=Status.INTERRUPTED, message=message, nit=nit, nfev=nfev,
                   strategy=strategy, solver=solver, history=tuple(history), wall_time=wall_time,
                   solution=solution, extra=dict(extra or {}))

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
