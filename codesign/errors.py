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
    "UsageError",
    "SettingError",
]


class CodesignError(Exception):
    """Base class of every error that codesign raises deliberately."""


class ProblemDefinitionError(CodesignError, ValueError):
    """A problem definition is malformed (shapes, bounds, costs, domain)."""


class SolverNotApplicableError(CodesignError):
    """A solver was asked to solve a problem outside the class it handles."""


class UsageError(CodesignError, ValueError):
    """Bad arguments: unknown names, values of the wrong type, unavailable devices."""


class SettingError(UsageError, SolverNotApplicableError):
    """A solver setting out of its range or not one of its choices, refused when the solver is
    built (before any problem is seen). It is a :class:`UsageError` (the caller's mistake) and,
    as earlier versions raised, a :class:`SolverNotApplicableError`."""
