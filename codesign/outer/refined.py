"""The inner solution refined at the design the outer loop settled on.

Algorithm 1 trains V̂ over the designs it explores around ρ, and the polish then moves ρ and
evaluates the same network there; a nested run's polish does the same. A solver that can
refine its solution at one design (:class:`~codesign.hjb.base.RefiningSolver`: the PINN's
L-BFGS finish) does so once the design is final, before the self-check judges it, so that
the value, the feedback and J reported are those of a network fitted at that design.
"""

from __future__ import annotations

import dataclasses

from ..hjb.base import HJBSolver, RefiningSolver
from .result import CoDesignResult, errors_of

__all__ = ["refined"]


def refined(solver: HJBSolver, result: CoDesignResult) -> CoDesignResult:
    """``result`` with its solution refined at its design (module docstring); as it was where
    the solver does not refine, the run did not succeed, or the refinement changed nothing."""
    sol = result.solution
    if not isinstance(solver, RefiningSolver) or sol is None or not result.success:
        return result
    new = solver.refined(sol)
    if new is sol:
        return result
    record = new.info.get("finish") or {}
    seconds = float(record.get("seconds_total") or 0.0)
    if new.value_function is sol.value_function:  # not refined: the record says why
        return dataclasses.replace(result, solution=new, wall_time=result.wall_time + seconds)
    if not new.success:
        return dataclasses.replace(result, wall_time=result.wall_time + seconds)
    note = (f"V̂ refined at the design by {record.get('iterations')} L-BFGS iterations on {record.get('points')} points "
            f"(held-out relative HJB residual {record.get('held_out_relative_before', float('nan')):.3g} → "
            f"{record.get('held_out_relative_after', float('nan')):.3g})")
    return dataclasses.replace(result, fun=new.J, integral_V=new.integral_V, jac=new.grad_J, solution=new,
                               wall_time=result.wall_time + seconds, message=f"{result.message}; {note}",
                               details=errors_of(result.details, new))
