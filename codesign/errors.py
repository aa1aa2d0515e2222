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
    """Base class of every error that codesign raises deliberately.

    Examples
    --------
    >>> import codesign
    >>> try:
    ...     codesign.solve("planar", "galerkn")
    ... except codesign.CodesignError as e:
    ...     print(type(e).__name__)
    UsageError
    """


class ProblemDefinitionError(CodesignError, ValueError):
    """A problem definition is malformed (shapes, bounds, costs, domain).

    Examples
    --------
    >>> import codesign
    >>> try:
    ...     codesign.UncertainParameter("mass", 2.0, 1.0)
    ... except codesign.ProblemDefinitionError as e:
    ...     print("low < high" in str(e))
    True
    """


class SolverNotApplicableError(CodesignError):
    """A solver was asked to solve a problem outside the class it handles.

    Examples
    --------
    >>> import codesign
    >>> try:
    ...     codesign.solve("planar", "lqr")
    ... except codesign.SolverNotApplicableError as e:
    ...     print("nonlinear" in str(e))
    True
    """


class UsageError(CodesignError, ValueError):
    """Bad arguments: unknown names, values of the wrong type, unavailable devices.

    Examples
    --------
    >>> import codesign
    >>> try:
    ...     codesign.evaluate("planar", [50.0])
    ... except codesign.UsageError as e:
    ...     print("outside its bounds" in str(e))
    True
    """


class SettingError(UsageError, SolverNotApplicableError):
    """A solver setting out of its range or not one of its choices, refused when the solver is
    built (before any problem is seen). It is a :class:`UsageError` (the caller's mistake) and,
    as earlier versions raised, a :class:`SolverNotApplicableError`.

    Examples
    --------
    >>> import codesign
    >>> try:
    ...     codesign.GalerkinSolver(degree=-2)
    ... except codesign.SettingError as e:
    ...     print(isinstance(e, codesign.UsageError), isinstance(e, codesign.SolverNotApplicableError))
    True True
    """
