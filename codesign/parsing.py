"""The one parser of command-line numbers, lists and ``NAME=VALUE`` settings.

Every string a user types that is meant as a number goes through :func:`parse_number`:
empty fields, NaN and infinities (``1e400`` overflows to one) are refused with the flag's
name, before any work starts. Lists (``--rho 1,2``, a tuple option) go through
:func:`parse_list`, which refuses an empty field (``1,,2``, a trailing comma).
"""

from __future__ import annotations

import math

from .errors import UsageError

__all__ = ["parse_number", "parse_list", "parse_value", "parse_assignments"]


def parse_number(text, what: str, kind=float, *, finite: bool = True):
    """``text`` as a finite ``kind`` (int or float), or a :class:`UsageError` that names ``what``."""
    s = str(text).strip()
    name = f"a value of type {kind.__name__} ({'a whole number' if kind is int else 'a number'})"
    if not s:
        raise UsageError(f"{what} expects {name}, got an empty value")
    try:
        value = int(s) if kind is int else float(s)
    except ValueError:
        raise UsageError(f"{what} expects {name}, got {text!r}") from None
    if finite and kind is float and not math.isfinite(value):
        raise UsageError(f"{what} must be a finite number, got {text!r}"
                         + (" (it overflows a float)" if s.lower().lstrip("+-") not in ("inf", "infinity", "nan")
                            else ""))
    return value


def parse_list(text, what: str, kind=float) -> list:
    """Comma-separated numbers (``"1,2.5"``); an empty field or list is refused."""
    fields = str(text).split(",")
    if any(not f.strip() for f in fields):
        raise UsageError(f"{what} expects comma-separated numbers with none empty, got {text!r}")
    try:
        return [parse_number(f, what, kind) for f in fields]
    except UsageError as e:
        raise UsageError(f"{e} (it expects comma-separated numbers)") from None


def parse_value(text: str, kind, what: str):
    """Parse a command-line string as ``kind`` (bool, int, float, str, tuple of ints/floats)."""
    if kind is bool:
        low = str(text).strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise UsageError(f"{what} expects a value of type bool (true or false), got {text!r}")
    if kind in (int, float):
        return parse_number(text, what, kind)
    if kind in (tuple, "tuple[int, ...]"):
        return tuple(parse_list(text, what, int))
    if kind == "tuple[float, ...]":
        return tuple(parse_list(text, what, float))
    return str(text)


def parse_assignments(items, flag: str) -> dict[str, str]:
    """``["a=1", "b=x"]`` → ``{"a": "1", "b": "x"}``, refusing malformed items and repeats."""
    out: dict[str, str] = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise UsageError(f"{flag} expects NAME=VALUE, got {item!r}")
        if name in out:
            raise UsageError(f"{flag} {name} is given twice")
        out[name] = value.strip()
    return out
