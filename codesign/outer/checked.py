"""A strategy's result with its self-check: success only where the feedback realises the cost
V̂ predicts (:mod:`codesign.selfcheck`)."""

from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from ..problem import Problem
from ..selfcheck import SelfCheck, check_solution
from ..vocabulary import RunStatus
from .result import CoDesignResult

__all__ = ["self_checked"]


def self_checked(problem: Problem, result: CoDesignResult, check: Optional[SelfCheck]) -> CoDesignResult:
    """The result with its self-check (:mod:`codesign.selfcheck`): a successful run whose
    feedback does not realise the cost V̂ predicts becomes :attr:`RunStatus.UNVERIFIED`.

    A run that ended at its iteration or epoch maximum is checked too, and keeps its status
    with the verdict in its message (one whose polish was cut off at its reach becomes
    unverified where the check fails). Exact solutions (closed forms, checked by their own residual) and failed runs
    are returned as they are; the outcome is recorded in ``self_check``.
    """
    sol = result.solution
    checkable = result.success or result.status in (RunStatus.MAXIMUM_ITERATIONS_EXCEEDED, RunStatus.NOT_CONVERGED)
    if check is None or not check.enabled or not checkable or sol is None or sol.value_function is None:
        return result
    if sol.exact:
        return dataclasses.replace(result, self_check="exact solution")
    out = check_solution(problem, result.rho, sol.value_function, check)
    if out.passed or result.status == RunStatus.MAXIMUM_ITERATIONS_EXCEEDED:  # a run stopped at its maximum keeps it
        return dataclasses.replace(result, self_check=out, message=f"{result.message}; {out.message}")
    if out.not_null_controllable:  # bounded inputs: states of ω the feedback does not bring back
        return dataclasses.replace(
            result, success=None, status=RunStatus.NOT_NULL_CONTROLLABLE, self_check=out,
            message=(f"design rho = {np.round(result.rho, 6).tolist()} is not null-controllable on ω with the inputs' "
                     f"bounds {problem.control_limit_at(result.rho).tolist()}: {out.message}; J = {result.fun:.6g} "
                     f"is not a finite cost; {result.message}"))
    return dataclasses.replace(result, success=None, status=RunStatus.UNVERIFIED, self_check=out,
                               message=f"{out.message}: J = {result.fun:.6g} is not confirmed; {result.message}")
