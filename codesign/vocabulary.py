"""The words every solver and strategy shares: the :class:`InnerStatus` of an inner solve, the
:class:`RunStatus` of a run, and the :class:`HistoryRecord` of one step of it.

Both serialise to the plain strings and dicts that ``result.json`` has always held: a
status member *is* its string (``RunStatus.SUCCESS == "success"``), and a history record is a
read-only mapping of its set fields.
"""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any, Optional, Union

__all__ = ["InnerStatus", "RunStatus", "Status", "HistoryRecord", "SUCCESSFUL", "SOLVED", "SUCCEEDED"]


class _Word(str, enum.Enum):
    """A status whose value is the word written to ``result.json``."""

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)


class InnerStatus(_Word):
    """What became of one inner solve (an :class:`~codesign.hjb.base.HJBSolution`)."""

    EXACT = "exact"  #: a closed form, exact to round-off
    APPROXIMATION = "approximation"  #: a closed form of an approximation (the LQR of a linearisation)
    CONVERGED = "converged"  #: an iteration met its tolerance (Galerkin)
    TRAINED = "trained"  #: a network trained for its budget, finite throughout
    SOLVED = "solved"  #: an inner NLP solved (trajopt)
    NOT_STABILISING = "not_stabilising"  #: the solution found does not stabilise the plant
    NOT_CONVERGED = "not_converged"  #: an iteration ran out of iterations
    DIVERGED = "diverged"  #: training or an iteration produced non-finite numbers
    FAILED = "failed"  #: no solution (the message says why; an inner NLP's own words are in it)


class RunStatus(_Word):
    """What became of a co-design run (a :class:`~codesign.outer.result.CoDesignResult`).

    A fixed-design result (``codesign.evaluate``) carries its inner solve's
    :class:`InnerStatus` instead, unless the check of the design adds a run's word."""

    SUCCESS = "success"  #: the optimiser met its tolerance (or Algorithm 1 finished)
    ACCEPTABLE = "acceptable"  #: IPOPT's acceptable level: the objective's noise floor
    INNER_FAILED = "inner_failed"  #: the inner solve at the final design failed
    INTERRUPTED = "interrupted"  #: Ctrl-C or SIGTERM; a partial result
    DIVERGED = "diverged"  #: training produced non-finite numbers
    UNVERIFIED = "unverified"  #: the optimiser finished, but the self-check found the feedback's cost ≠ V̂
    NOT_CONVERGED = "not_converged"  #: a polish stopped at its reach, or the outer loop stalled
    #: with the inputs' bounds, some states of ω are not brought to the origin (V = ∞ there): the actuator is too small
    NOT_NULL_CONTROLLABLE = "not_null_controllable"
    FAILED = "failed"  #: the run raised an error (a sweep's or a comparison's row)
    # IPOPT's own return statuses, lower-cased
    INFEASIBLE_PROBLEM_DETECTED = "infeasible_problem_detected"
    SEARCH_DIRECTION_BECOMES_TOO_SMALL = "search_direction_becomes_too_small"
    DIVERGING_ITERATES = "diverging_iterates"
    USER_REQUESTED_STOP = "user_requested_stop"
    FEASIBLE_POINT_FOUND = "feasible_point_found"
    MAXIMUM_ITERATIONS_EXCEEDED = "maximum_iterations_exceeded"
    RESTORATION_FAILED = "restoration_failed"
    ERROR_IN_STEP_COMPUTATION = "error_in_step_computation"
    MAXIMUM_CPUTIME_EXCEEDED = "maximum_cputime_exceeded"
    MAXIMUM_WALLTIME_EXCEEDED = "maximum_walltime_exceeded"
    NOT_ENOUGH_DEGREES_OF_FREEDOM = "not_enough_degrees_of_freedom"
    INVALID_PROBLEM_DEFINITION = "invalid_problem_definition"
    INVALID_OPTION = "invalid_option"
    INVALID_NUMBER_DETECTED = "invalid_number_detected"
    UNRECOVERABLE_EXCEPTION = "unrecoverable_exception"
    NONIPOPT_EXCEPTION_THROWN = "nonipopt_exception_thrown"
    INSUFFICIENT_MEMORY = "insufficient_memory"
    INTERNAL_ERROR = "internal_error"
    UNKNOWN = "unknown"

    @classmethod
    def from_ipopt(cls, return_status: str) -> "RunStatus":
        """IPOPT's ``return_status`` (e.g. ``Maximum_Iterations_Exceeded``) as a status; the two
        successful ones are :attr:`SUCCESS` and :attr:`ACCEPTABLE`."""
        if return_status == "Solve_Succeeded":
            return cls.SUCCESS
        if return_status == "Solved_To_Acceptable_Level":
            return cls.ACCEPTABLE
        try:
            return cls(str(return_status).lower())
        except ValueError:
            return cls.UNKNOWN


#: Either kind of status (a fixed-design result carries an inner one).
Status = Union[InnerStatus, RunStatus]

#: The statuses of a finished co-design run.
SUCCESSFUL = (RunStatus.SUCCESS, RunStatus.ACCEPTABLE)
#: The statuses of an inner solve that found its solution.
SOLVED = (InnerStatus.EXACT, InnerStatus.APPROXIMATION, InnerStatus.CONVERGED, InnerStatus.TRAINED,
          InnerStatus.SOLVED)
#: The statuses that are a success: a finished run, or (a fixed design's result) an inner solve
#: that found its solution. Every other status is not.
SUCCEEDED = SUCCESSFUL + SOLVED


@dataclass(frozen=True)
class HistoryRecord(Mapping):
    """One step of a run: an epoch of Algorithm 1, an inner solve of the nested strategy, an
    iteration of a simultaneous NLP or one evaluated design. Fields that do not apply are
    None and are left out of the mapping (and of ``result.json``)."""

    epoch: Optional[int] = None  #: Algorithm 1's epoch
    iter: Optional[int] = None  #: the simultaneous NLP's iteration
    rho: Optional[list] = None
    J: Optional[float] = None
    integral_V: Optional[float] = None
    residual: Optional[float] = None  #: RMS HJB residual of the inner solve
    success: Optional[bool] = None
    L_HJB: Optional[float] = None
    L_bdry: Optional[float] = None
    L_PINN: Optional[float] = None
    L_r: Optional[float] = None  #: Algorithm 1's ρ loss
    inf_pr: Optional[float] = None  #: IPOPT's primal infeasibility
    inf_du: Optional[float] = None  #: IPOPT's dual infeasibility
    wall_time_s: Optional[float] = None
    stopped: Optional[str] = None  #: why an inner training stopped early

    def _items(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self) if getattr(self, f.name) is not None}

    def __getitem__(self, key: str):
        value = getattr(self, key, None) if isinstance(key, str) else None
        if value is None:
            raise KeyError(key)
        return value

    def __iter__(self):
        return iter(self._items())

    def __len__(self) -> int:
        return len(self._items())

    def to_dict(self) -> dict[str, Any]:
        return self._items()

    @classmethod
    def from_mapping(cls, data: Mapping) -> "HistoryRecord":
        """A record from a dict such as ``result.json`` holds."""
        return cls(**dict(data))
