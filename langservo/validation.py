"""Checking a config dataclass's fields against their annotations, with messages that name the field.

    check_fields(self, "config.json clipu2net")         # in __post_init__: types from the annotations
    check_range(self, "train", ("lr", 0, None, False))  # lr > 0

Configs come from JSON/YAML files where any field can hold any value; a wrong type would otherwise
surface steps later as an unrelated TypeError (`"big" % 16`) or ZeroDivisionError.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any

__all__ = ["check_fields", "check_range", "describe"]


def describe(hint: Any) -> str:
    """An annotation in words: "a whole number", "a number or null", "3 numbers"."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(describe(a) for a in args)
    if hint is type(None):
        return "null"
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_plural(args[0])}"
        return f"{len(args)} {_plural(args[0])}"
    if origin is list:
        return f"a list of {_plural(args[0])}" if args else "a list"
    if origin is dict or hint is dict:
        return "a mapping"
    return {int: "a whole number", float: "a number", bool: "true or false", str: "a string"}.get(hint, str(hint))


def _plural(hint: Any) -> str:
    return {int: "whole numbers", float: "numbers", str: "strings", bool: "booleans"}.get(hint, describe(hint))


def _matches(value: Any, hint: Any) -> bool:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_matches(value, a) for a in args)
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if origin in (tuple, list):
        if not isinstance(value, (tuple, list)):
            return False
        if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
            return len(value) == len(args) and all(_matches(v, a) for v, a in zip(value, args))
        return not args or all(_matches(v, args[0]) for v in value)
    if origin is dict or hint is dict:
        return isinstance(value, dict)
    if isinstance(hint, type):
        return isinstance(value, hint)
    return True  # an annotation this checker does not read


def check_fields(obj: Any, where: str) -> None:
    """ValueError naming `where.field`, what it must be and what it is, for the first field whose value
    does not match its annotation."""
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if not _matches(value, hints[f.name]):
            raise ValueError(f"{where}: {f.name} must be {describe(hints[f.name])}, got {value!r}")


def check_range(obj: Any, where: str, *rules: tuple[str, float | None, float | None, bool]) -> None:
    """Each rule (field, low, high, inclusive): low <= value <= high (strict when not inclusive);
    None bounds are open, None values are skipped."""
    for name, low, high, inclusive in rules:
        value = getattr(obj, name)
        if value is None:
            continue
        below = low is not None and (value < low if inclusive else value <= low)
        above = high is not None and (value > high if inclusive else value >= high)
        if below or above:
            lo = "" if low is None else f"{'>=' if inclusive else '>'} {low:g}"
            hi = "" if high is None else f"{'<=' if inclusive else '<'} {high:g}"
            raise ValueError(f"{where}: {name} must be {' and '.join(x for x in (lo, hi) if x)}, got {value!r}")
