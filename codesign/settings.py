"""Settings dataclasses: their choices, and their nested groups by dotted name.

A solver's settings are a frozen dataclass whose fields are plain values or, for a solver
with many (the PINN), groups that are themselves frozen dataclasses. The command line and a
result folder name a field of a group by its dotted path (``stop.rho_tol``);
:func:`flatten` and :func:`from_dotted` translate between the two, and :func:`dotted_fields`
lists every leaf with its type and default.
"""

from __future__ import annotations

import dataclasses
import typing
from typing import Any

from .errors import SettingError
from .parsing import parse_value

__all__ = ["check_choices", "is_group", "dotted_fields", "flatten", "from_dotted", "parse_setting"]


def check_choices(settings, prefix: str) -> None:
    """Refuse a setting of the dataclass ``settings`` annotated ``Literal[...]`` whose value is
    not one of its choices (:class:`~codesign.errors.SettingError`, naming them): the choices
    live in the annotation alone, and the command line's help reads them from there."""
    hints = typing.get_type_hints(type(settings))
    for f in dataclasses.fields(settings):
        hint = hints.get(f.name)
        if typing.get_origin(hint) is typing.Literal:
            allowed = typing.get_args(hint)
            value = getattr(settings, f.name)
            if value not in allowed:
                words = ", ".join(map(str, allowed[:-1])) + f" or {allowed[-1]}"
                raise SettingError(f"{prefix}: {f.name} must be {words}, got {value!r}")


def is_group(hint) -> bool:
    """Whether a field's type is a group of settings (a dataclass) rather than a value."""
    return isinstance(hint, type) and dataclasses.is_dataclass(hint)


def dotted_fields(cls) -> dict[str, tuple[Any, Any]]:
    """Every leaf setting of the dataclass ``cls``: {dotted name: (type hint, default)}."""
    out = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        hint = hints[f.name]
        if is_group(hint):
            out.update({f"{f.name}.{k}": v for k, v in dotted_fields(hint).items()})
        else:
            default = f.default if f.default is not dataclasses.MISSING else (
                f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
            out[f.name] = (hint, default)
    return out


def flatten(settings) -> dict[str, Any]:
    """{dotted name: value} of every leaf setting of the dataclass instance ``settings``."""
    out = {}
    for f in dataclasses.fields(settings):
        if not f.init:
            continue
        value = getattr(settings, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out.update({f"{f.name}.{k}": v for k, v in flatten(value).items()})
        else:
            out[f.name] = value
    return out


def from_dotted(cls, values: dict[str, Any]) -> dict[str, Any]:
    """The keyword arguments of ``cls`` for ``{dotted name: value}``: a group's fields become
    an instance of the group, built over its defaults. Unknown names raise KeyError, naming
    the first."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.init}
    plain, grouped = {}, {}
    for key, value in values.items():
        head, _, rest = key.partition(".")
        if head not in names or (rest and not is_group(hints[head])):
            raise KeyError(key)
        if rest:
            grouped.setdefault(head, {})[rest] = value
        else:
            plain[head] = value
    for head, sub in grouped.items():
        try:
            plain[head] = hints[head](**from_dotted(hints[head], sub))
        except KeyError as e:
            raise KeyError(f"{head}.{e.args[0]}") from None
    return plain


def parse_setting(text: str, hint, what: str):
    """A command-line string as the setting of type ``hint``; ``none`` (or ``auto``) for an
    optional one is None."""
    optional = typing.get_origin(hint) is typing.Union and type(None) in typing.get_args(hint)
    if optional and str(text).strip().lower() in ("none", "auto"):
        return None
    return parse_value(text, _kind(hint), what)


def _kind(hint):
    origin = typing.get_origin(hint)
    if origin is tuple:
        args = typing.get_args(hint)
        return "tuple[float, ...]" if args and args[0] is float else "tuple[int, ...]"
    if origin is typing.Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return _kind(args[0]) if args else str
    if origin is typing.Literal:
        return type(typing.get_args(hint)[0])
    return hint
