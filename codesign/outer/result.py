"""The result of a co-design run, shared by every strategy and solver."""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Mapping, Optional, Union

import numpy as np

from ..hjb.base import HJBSolution
from ..selfcheck import CheckOutcome
from ..vocabulary import SUCCEEDED, RunStatus, Status
from .design_interval import DesignInterval

__all__ = ["CoDesignResult", "errors_of"]


@dataclass(frozen=True, eq=False, kw_only=True)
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
    status, message
        What became of the run (a :class:`~codesign.vocabulary.RunStatus`, or a fixed design's :class:`~codesign.vocabulary.InnerStatus`), and why, in words.
    success
        Derived from ``status`` (:data:`~codesign.vocabulary.SUCCEEDED`): true for a run that
        finished and was checked, or a fixed design whose solve found its solution. Given, it
        must agree with the status.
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
    self_check
        What the self-check of the final design measured (:class:`~codesign.selfcheck.CheckOutcome`),
        ``"exact solution"`` for a closed form, or None where it did not run.
    polish
        The polish of a trained network's design: what it measured and did (None: not tried).
    polish_rounds
        A nested run's rounds of polish, one record each.
    rho_interval
        The designs the run's own closed-loop evidence cannot tell from the optimum, per
        parameter (:class:`~codesign.outer.design_interval.DesignInterval`; None where no
        such evidence was measured).
    noise_floor
        A nested run's measured noise of ∫ωV̂ and the IPOPT settings it led to.
    replayed_inner_solves
        Inner solves a resumed nested run replayed from its journal.
    reference
        The relative L² differences of V and of the feedback from a reference solver's solution
        (``reference``, ``value_rel_l2_difference``, ``control_rel_l2_difference``).
    outside_bounds
        Why the design is outside the problem's bounds, where it was evaluated there.
    details
        What the strategy and the solver report beyond these (the PINN's ``laplacian`` and
        ``stop``, the simultaneous NLP's ``nlp_objective``, distances from a closed form), read-only.

    Every field is set when the result is built and never changed after: a step that adds to a
    result (the self-check, the polish) returns a new one (``dataclasses.replace``).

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
    <RunStatus.UNVERIFIED: 'unverified'>
    """

    rho: np.ndarray
    fun: float
    integral_V: float
    design_cost: float
    jac: np.ndarray
    status: Status
    message: str
    nit: int
    nfev: int
    strategy: str
    solver: str
    history: tuple = ()
    wall_time: float = 0.0
    solution: Optional[HJBSolution] = None
    success: Optional[bool] = None
    self_check: Optional[Union[CheckOutcome, str]] = None
    polish: Optional[Mapping] = None
    polish_rounds: Optional[tuple] = None
    rho_interval: Optional[DesignInterval] = None
    noise_floor: Optional[Mapping] = None
    replayed_inner_solves: Optional[int] = None
    reference: Optional[Mapping] = None
    outside_bounds: Optional[str] = None
    details: Mapping = field(default_factory=dict)

    #: The typed fields that ``result.json`` records under their own names (where set).
    RECORDED = ("self_check", "polish", "polish_rounds", "rho_interval", "noise_floor", "replayed_inner_solves",
                "outside_bounds")

    def __post_init__(self):
        object.__setattr__(self, "details", MappingProxyType(dict(self.details)))
        derived = self.status in SUCCEEDED
        if self.success is not None and bool(self.success) != derived:
            raise ValueError(f"a result with status {self.status!r} cannot have success={self.success!r}: "
                             "success follows from the status")
        object.__setattr__(self, "success", derived)

    @property
    def extra(self) -> dict:
        """Everything ``result.json`` records beyond the core fields, as one new dict: the
        ``details``, the typed records that are set, and the reference differences (flat)."""
        out = dict(self.details)
        for key in self.RECORDED:
            value = getattr(self, key)
            if value is not None:
                out[key] = value.to_dict() if isinstance(value, (CheckOutcome, DesignInterval)) else value
        out.update(self.reference or {})
        return out

    @classmethod
    def interrupted(cls, problem, rho, *, message: str, strategy: str, solver: str, nit: int, nfev: int,
                    wall_time: float, solution: Optional[HJBSolution] = None, history=(),
                    **records) -> "CoDesignResult":
        """The partial result of an interrupted run: never a success; J, ∫ωV and dJ/dρ those of
        ``solution`` (the last design solved), NaN without one."""
        rho = np.asarray(rho, float)
        nan = float("nan")
        return cls(rho=rho, fun=solution.J if solution is not None else nan,
                   integral_V=solution.integral_V if solution is not None else nan,
                   design_cost=problem.evaluate_design_cost(rho),
                   jac=solution.grad_J if solution is not None else np.full(problem.l, nan),
                   status=RunStatus.INTERRUPTED, message=message, nit=nit, nfev=nfev,
                   strategy=strategy, solver=solver, history=tuple(history), wall_time=wall_time,
                   solution=solution, **records)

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
        if self.rho_interval is not None:
            rho += "   (" + ", ".join(f"± {h:.2g}" for h in self.rho_interval.half_width) + ": " + \
                self.rho_interval.describe(names) + ")"
        lines = [
            f"{self.strategy} / {self.solver}: {self.status} ({self.message})",
            f"  {rho}",
            f"  J = {self.fun:.12g}   ({self._terms(pb)})",
            f"  iterations {self.nit}, evaluations {self.nfev}, wall time {self.wall_time:.2f} s",
        ]
        if self.solution is not None and not self.solution.exact:
            lines.append(f"  inner: {self.solution.message}")
        return "\n".join(lines)


def errors_of(details, solution: HJBSolution) -> dict:
    """``details`` with the errors against an exact value (``*_error``) those of ``solution``:
    a result whose solution is replaced (the polish, the refinement) reports its new one's."""
    return {**details, **{k: v for k, v in solution.info.items() if k.endswith("_error")}}
