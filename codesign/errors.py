"""Exception types.

Every error that codesign raises on purpose derives from :class:`CodesignError`, so
that the command line can print its message, without a traceback, and exit non-zero.
Each message says what is wrong and how to fix it.
"""

from __future__ import annotations

__all__ = [
    "CodesignError",
    "ProblemDefinitionError",
    "SolverNotApplicableError",
    "SolverFailedError",
    "UsageError",
]


class CodesignError(Exception):
    """Base class of every error that codesign raises deliberately."""


class ProblemDefinitionError(CodesignError, ValueError):
    """A problem definition is malformed (shapes, bounds, costs, domain)."""


class SolverNotApplicableError(CodesignError):
    """A solver was asked to solve a problem outside the class it handles."""


class SolverFailedError(CodesignError):
    """A solve ran but did not succeed; ``result`` carries what it reached."""

    def __init__(self, message: str, result=None):
        super().__init__(message)
        self.result = result


class UsageError(CodesignError, ValueError):
    """Bad arguments: unknown names, values of the wrong type, unavailable devices."""
