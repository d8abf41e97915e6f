"""Configuration constraints declared once, in a table per section, and one checker.

scikit-learn's habit (``_parameter_constraints``): each config section declares, per key, the
constraints a value may satisfy (any one suffices); :func:`check` tests every key of a table
and raises one :class:`~dsreplay.errors.ConfigError` format,
``ConfigError("section.key", "must be <constraints>, got <value>")``. NaN and infinity are never
valid numbers. :func:`invalid_values` and :func:`valid_values` generate values that break or
satisfy a key's constraints, so every declared constraint is tested automatically
(tests/test_validation.py).

No dsreplay imports except :mod:`dsreplay.errors`: every layer may use this module.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any, Literal

from dsreplay.errors import ConfigError

Closed = Literal["both", "left", "right", "neither"]

__all__ = ["Boolean", "Constraint", "Interval", "NoneValue", "Options", "String", "Table",
           "Vector", "check", "check_keys", "describe", "invalid_values", "valid_values"]


class Constraint:
    """One thing a value may be; a key's value is valid when it meets any of its constraints."""

    def accepts(self, value: Any) -> bool:  # pragma: no cover - abstract
        raise NotImplementedError

    def describe(self) -> str:  # pragma: no cover - abstract
        raise NotImplementedError

    def valid(self) -> list[Any]:
        """Values (boundaries included) this constraint accepts."""
        return []

    def invalid(self) -> list[Any]:
        """Values near this constraint that it refuses (another constraint may accept them)."""
        return []


def _is_number(value: Any) -> bool:
    return isinstance(value, Real) and not isinstance(value, bool)


@dataclass(frozen=True)
class Interval(Constraint):
    """A finite number of ``kind`` (Real: int or float; Integral: int) between two bounds.

    ``None`` for a bound: unbounded on that side (still finite). ``closed`` says which bounds
    belong to the interval. A bool is never a number.
    """

    kind: type = Real
    left: float | None = None
    right: float | None = None
    closed: Closed = "both"

    def accepts(self, value: Any) -> bool:
        if not _is_number(value):
            return False
        if self.kind is Integral and not isinstance(value, Integral):
            return False
        if not math.isfinite(value):
            return False
        lo_out = self.left is not None and (
            value < self.left or (value == self.left and self.closed in ("right", "neither")))
        hi_out = self.right is not None and (
            value > self.right or (value == self.right and self.closed in ("left", "neither")))
        return not (lo_out or hi_out)

    def describe(self) -> str:
        what = "an integer" if self.kind is Integral else "a finite number"
        lo_in = self.closed in ("both", "left")
        hi_in = self.closed in ("both", "right")
        if self.left is not None and self.right is not None:
            return (f"{what} in {'[' if lo_in else '('}{self.left:g}, "
                    f"{self.right:g}{']' if hi_in else ')'}")
        if self.left is not None:
            return f"{what} {'>=' if lo_in else '>'} {self.left:g}"
        if self.right is not None:
            return f"{what} {'<=' if hi_in else '<'} {self.right:g}"
        return what

    def _inside(self, x: float) -> Any:
        return int(x) if self.kind is Integral else float(x)

    def valid(self) -> list[Any]:
        out: list[Any] = []
        lo, hi = self.left, self.right
        if lo is not None:
            out.append(lo if self.closed in ("both", "left") else
                       (lo + 1 if self.kind is Integral else math.nextafter(lo, math.inf)))
        if hi is not None:
            out.append(hi if self.closed in ("both", "right") else
                       (hi - 1 if self.kind is Integral else math.nextafter(hi, -math.inf)))
        if lo is not None and hi is not None:
            out.append((lo + hi) / 2 if self.kind is not Integral else (int(lo) + int(hi)) // 2)
        elif lo is not None:
            out.append(lo + 10 ** 6 if lo > -1 else 0)
        elif hi is not None:
            out.append(hi - 10 ** 6 if hi < 1 else 0)
        else:
            out.extend([0, -3, 7])
        return [self._inside(x) for x in out if self.accepts(self._inside(x))]

    def invalid(self) -> list[Any]:
        out: list[Any] = [math.nan, math.inf, -math.inf, True, "1", None, [1.0]]
        if self.kind is Integral:
            out.append(1.5)
        lo, hi = self.left, self.right
        if lo is not None:
            out.append(lo if self.closed in ("right", "neither") else
                       (lo - 1 if self.kind is Integral else math.nextafter(lo, -math.inf)))
        if hi is not None:
            out.append(hi if self.closed in ("left", "neither") else
                       (hi + 1 if self.kind is Integral else math.nextafter(hi, math.inf)))
        return out


@dataclass(frozen=True, init=False)
class Options(Constraint):
    """One of a fixed set of strings."""

    options: frozenset[str]

    def __init__(self, options: Iterable[str]) -> None:
        object.__setattr__(self, "options", frozenset(options))

    def accepts(self, value: Any) -> bool:
        return isinstance(value, str) and value in self.options

    def describe(self) -> str:
        return "one of " + ", ".join(repr(o) for o in sorted(self.options))

    def valid(self) -> list[Any]:
        return sorted(self.options)

    def invalid(self) -> list[Any]:
        return ["not-an-option", "", 1, None, True]


@dataclass(frozen=True)
class Boolean(Constraint):
    """true or false (not 0 or 1)."""

    def accepts(self, value: Any) -> bool:
        return isinstance(value, bool)

    def describe(self) -> str:
        return "true or false"

    def valid(self) -> list[Any]:
        return [True, False]

    def invalid(self) -> list[Any]:
        return [0, 1, "true", None]


@dataclass(frozen=True)
class String(Constraint):
    """A string (a topic, a frame, a field path)."""

    def accepts(self, value: Any) -> bool:
        return isinstance(value, str)

    def describe(self) -> str:
        return "a string"

    def valid(self) -> list[Any]:
        return ["/x", "a.b[0]"]

    def invalid(self) -> list[Any]:
        return [1, 1.5, True, ["/x"]]


@dataclass(frozen=True, init=False)
class Vector(Constraint):
    """A list of finite numbers whose length is one of ``lengths``."""

    lengths: tuple[int, ...]

    def __init__(self, *lengths: int) -> None:
        object.__setattr__(self, "lengths", tuple(lengths))

    def accepts(self, value: Any) -> bool:
        if isinstance(value, str | bytes | Mapping) or not hasattr(value, "__len__"):
            return False
        try:
            items = list(value)
        except TypeError:
            return False
        return len(items) in self.lengths and all(
            _is_number(x) and math.isfinite(x) for x in items)

    def describe(self) -> str:
        n = " or ".join(str(k) for k in self.lengths)
        return f"a list of {n} finite numbers"

    def valid(self) -> list[Any]:
        return [[0.5] * k for k in self.lengths]

    def invalid(self) -> list[Any]:
        k = self.lengths[0]
        return [[math.nan] * k, [math.inf] + [0.0] * (k - 1), [True] * k, ["1"] * k,
                [0.0] * (max(self.lengths) + 1), 1.0, "abc", None]


@dataclass(frozen=True)
class NoneValue(Constraint):
    """Omitted (``None``: the documented default applies)."""

    def accepts(self, value: Any) -> bool:
        return value is None

    def describe(self) -> str:
        return "omitted"

    def valid(self) -> list[Any]:
        return [None]


#: A section's declared constraints: key -> the constraints a value may satisfy (any one).
Table = Mapping[str, Sequence[Constraint]]


def describe(constraints: Sequence[Constraint]) -> str:
    """``"a finite number > 0"``; several: ``"omitted or a finite number > 0"``."""
    return " or ".join(c.describe() for c in constraints)


def check(section: str, table: Table, values: Any) -> None:
    """Check every key of ``table`` on ``values`` (a mapping or an object with attributes).

    Raises ConfigError(f"{section}.{key}", f"must be {describe(...)}, got {value!r}") for the
    first key whose value meets none of its constraints. Keys missing from a mapping are
    skipped (their defaults apply).
    """
    for key, constraints in table.items():
        if isinstance(values, Mapping):
            if key not in values:
                continue
            value = values[key]
        else:
            value = getattr(values, key)
        if not any(c.accepts(value) for c in constraints):
            raise ConfigError(f"{section}.{key}",
                              f"must be {describe(constraints)}, got {value!r}")


def check_keys(section: str, known: Iterable[str], values: Mapping[str, Any]) -> None:
    """Refuse a key of ``values`` not in ``known``: ConfigError(f"{section}.{key}", "unknown
    key; expected one of ...")."""
    names = set(known)
    for key in values:
        if key not in names:
            raise ConfigError(f"{section}.{key}",
                              f"unknown key; expected one of {', '.join(sorted(names))}")


def _accepted(constraints: Sequence[Constraint], value: Any) -> bool:
    try:
        return any(c.accepts(value) for c in constraints)
    except TypeError:
        return False


def invalid_values(constraints: Sequence[Constraint]) -> list[Any]:
    """Values that meet none of ``constraints``: NaN, inf, out of range, wrong type, bool for a
    number, unknown option (whichever apply)."""
    out: list[Any] = []
    for c in constraints:
        for v in c.invalid():
            if not _accepted(constraints, v) and not any(_same(v, w) for w in out):
                out.append(v)
    return out


def valid_values(constraints: Sequence[Constraint]) -> list[Any]:
    """Values (boundaries included) that meet ``constraints``."""
    return [v for c in constraints for v in c.valid()]


def _same(a: Any, b: Any) -> bool:
    if type(a) is not type(b):
        return False
    if isinstance(a, float) and math.isnan(a):
        return math.isnan(b)
    return bool(a == b)
