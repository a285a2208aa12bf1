"""The field rules of the fixed-size messages: each message's one validation.

A fixed-size message lists its :class:`Rule` objects in ``RULES``, in the order they are
checked. :func:`compile_rules` turns that one list into everything that checks a
message:

- a fast predicate over the field values (plain ``int``/``float`` values in range; a
  sum of floats stands for their finiteness), generated as Python source once per
  class, which the constructor runs first, and its twin for the decoder, whose values
  already have their types (so it checks ranges only);
- :meth:`Validation.explain`, run only when the predicate says no: each rule in order
  on any value (numpy numbers too), raising a :class:`~agent.errors.WireError` that
  names the first field that fails (a value the predicate refuses but every rule
  accepts, such as a numpy float, is valid);
- :meth:`Validation.rows`, the same rules over a structured array of payloads (what
  :func:`~agent.wire.messages.decode_batch` keeps).
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

from agent.errors import WireError

U16 = 0xFFFF
U32 = 0xFFFF_FFFF
I64_MIN, I64_MAX = -(2**63), 2**63 - 1
Rows = NDArray[np.void]
Mask = NDArray[np.bool_]


def fail(cls: type, problem: str, topic: str = "") -> WireError:
    """The error of ``cls`` for ``problem``, naming the ``topic`` if given."""
    return WireError(problem=f"{cls.__name__}: {problem}", topic=topic)


def check_int(cls: type, name: str, value: int, low: int, top: int) -> None:
    try:
        ok = low <= operator.index(value) <= top
    except TypeError:
        ok = False
    if not ok:
        raise fail(cls, f"{name}={value!r} is not an integer in [{low}, {top}]")


def check_not_nan(cls: type, name: str, value: float) -> None:
    try:
        ok = not math.isnan(value)
    except TypeError:
        ok = False
    if not ok:
        raise fail(cls, f"{name}={value!r} is not a number")


def is_finite(value: object) -> bool:
    try:
        return math.isfinite(value)  # type: ignore[arg-type]
    except TypeError:
        return False


def is_number(value: object) -> bool:
    try:
        math.isnan(value)  # type: ignore[arg-type]
    except TypeError:
        return False
    return True


class Rule:
    """One check of one or more fields: its scalar form (:meth:`explain`), its fast form
    (:meth:`fast`, Python source over the fields as local names) and its array form
    (:meth:`rows`)."""

    names: tuple[str, ...] = ()

    def explain(self, cls: type, values: dict[str, Any]) -> None:
        raise NotImplementedError

    def fast(self, typed: bool) -> str:
        """The check as an expression; with ``typed`` the values are known to have the
        types the decoder gives them (``int``, ``float``, the enum, a tuple), so only
        their ranges are checked."""
        raise NotImplementedError

    def rows(self, rows: Rows) -> Mask | None:
        """Which rows pass (``None``: every row, as the wire type already ensures)."""
        raise NotImplementedError


@dataclass(frozen=True)
class Integer(Rule):
    """``name`` is an integer in ``[low, top]``."""

    name: str
    low: int
    top: int

    @property
    def names(self) -> tuple[str, ...]:  # type: ignore[override]
        return (self.name,)

    def explain(self, cls: type, values: dict[str, Any]) -> None:
        check_int(cls, self.name, values[self.name], self.low, self.top)

    def fast(self, typed: bool) -> str:
        n = self.name
        in_range = f"{self.low} <= {n} <= {self.top}"
        return in_range if typed else f"type({n}) is int and {in_range}"

    def rows(self, rows: Rows) -> Mask | None:
        column = rows[self.name]
        info = np.iinfo(column.dtype)
        ok: Mask
        if info.min >= self.low:  # only the top can be passed (an unsigned field)
            if info.max <= self.top:
                return None
            ok = column <= self.top
        elif info.max <= self.top:
            ok = column >= self.low
        else:
            ok = (column >= self.low) & (column <= self.top)
        return ok


def unsigned(name: str, top: int = U32) -> Integer:
    return Integer(name, 0, top)


STAMP = Integer("stamp_ns", I64_MIN, I64_MAX)
"""A timestamp [ns]: any signed 64-bit integer."""


@dataclass(frozen=True)
class Finite(Rule):
    """Each of ``names`` is a finite number."""

    names: tuple[str, ...]

    def explain(self, cls: type, values: dict[str, Any]) -> None:
        for name in self.names:
            value = values[name]
            if not is_finite(value):
                raise fail(cls, f"{name}={value!r} is not a finite number")

    def fast(self, typed: bool) -> str:
        finite = f"_isfinite({' + '.join(self.names)})"
        if typed:
            return finite
        return " and ".join([*(f"type({n}) is float" for n in self.names), finite])

    def rows(self, rows: Rows) -> Mask | None:
        if not self.names:
            return None
        ok: Mask = np.isfinite(rows[self.names[0]])
        for name in self.names[1:]:
            ok &= np.isfinite(rows[name])
        return ok


@dataclass(frozen=True)
class NotNaN(Rule):
    """``name`` is a number, infinite or not."""

    name: str

    @property
    def names(self) -> tuple[str, ...]:  # type: ignore[override]
        return (self.name,)

    def explain(self, cls: type, values: dict[str, Any]) -> None:
        check_not_nan(cls, self.name, values[self.name])

    def fast(self, typed: bool) -> str:
        n = self.name
        return f"{n} == {n}" if typed else f"type({n}) is float and {n} == {n}"

    def rows(self, rows: Rows) -> Mask | None:
        ok: Mask = ~np.isnan(rows[self.name])
        return ok


@dataclass(frozen=True)
class NonNegative(Rule):
    """``name`` is not below zero (checked after the rule that makes it a number)."""

    name: str

    @property
    def names(self) -> tuple[str, ...]:  # type: ignore[override]
        return (self.name,)

    def explain(self, cls: type, values: dict[str, Any]) -> None:
        value = values[self.name]
        if value < 0:
            raise fail(cls, f"{self.name}={value!r} is negative")

    def fast(self, typed: bool) -> str:
        return f"{self.name} >= 0.0"

    def rows(self, rows: Rows) -> Mask | None:
        ok: Mask = rows[self.name] >= 0
        return ok


@dataclass(frozen=True)
class Member(Rule):
    """``name`` is a member of ``enum`` (on the wire, a byte no larger than its largest)."""

    name: str
    enum: type[IntEnum]

    @property
    def names(self) -> tuple[str, ...]:  # type: ignore[override]
        return (self.name,)

    def explain(self, cls: type, values: dict[str, Any]) -> None:
        value = values[self.name]
        if not isinstance(value, self.enum):
            raise fail(cls, f"{self.name}={value!r} is not a {self.enum.__name__}")

    def fast(self, typed: bool) -> str:
        return "True" if typed else f"type({self.name}) is _{self.enum.__name__}"

    def rows(self, rows: Rows) -> Mask | None:
        ok: Mask = rows[self.name] <= max(self.enum)
        return ok


@dataclass(frozen=True)
class Scales(Rule):
    """``name`` is a tuple of at most ``limit`` finite numbers (on the wire: ``count``
    and the columns ``name0``, ``name1``, ...)."""

    name: str
    limit: int
    count: str

    @property
    def names(self) -> tuple[str, ...]:  # type: ignore[override]
        return (self.name,)

    def explain(self, cls: type, values: dict[str, Any]) -> None:
        s = values[self.name]
        if not isinstance(s, tuple) or len(s) > self.limit:
            raise fail(cls, f"{self.name}={s!r} is not a tuple of at most {self.limit} scales")
        if not all(is_finite(v) for v in s):
            raise fail(cls, f"{self.name}={s!r} has a value that is not a finite number")

    def fast(self, typed: bool) -> str:
        n = self.name
        finite = f"len({n}) <= {self.limit} and _isfinite(sum({n}))"
        if typed:
            return finite
        return f"type({n}) is tuple and all(type(v) is float for v in {n}) and {finite}"

    def rows(self, rows: Rows) -> Mask | None:
        k = rows[self.count]
        ok: Mask = k <= self.limit
        for i in range(self.limit):
            ok &= (k <= i) | np.isfinite(rows[f"{self.name}{i}"])
        return ok


@dataclass(frozen=True)
class Flag(Rule):
    """``name`` is a flag: any value stands for its truth; on the wire a byte 0 or 1."""

    name: str

    @property
    def names(self) -> tuple[str, ...]:  # type: ignore[override]
        return (self.name,)

    def explain(self, cls: type, values: dict[str, Any]) -> None:
        return None

    def fast(self, typed: bool) -> str:
        return "True"

    def rows(self, rows: Rows) -> Mask | None:
        ok: Mask = rows[self.name] <= 1
        return ok


class Validation:
    """A message class's rules compiled (see the module docstring).

    ``fields`` the dataclass's field names in order; ``values(message)`` a message's
    field values in that order; ``ok(*values)`` the fast predicate over them, and
    ``decoded_ok(*values)`` the same for values of the decoder's types (their ranges
    only).
    """

    __slots__ = ("cls", "decoded_ok", "fields", "ok", "rules", "values")

    def __init__(self, cls: type, fields: Sequence[str], rules: Sequence[Rule]) -> None:
        self.cls = cls
        self.fields = tuple(fields)
        self.rules = tuple(rules)
        self.values: Callable[[Any], tuple[Any, ...]] = operator.attrgetter(*self.fields)
        self.ok = self._predicate(typed=False)
        self.decoded_ok = self._predicate(typed=True)

    def _predicate(self, *, typed: bool) -> Callable[..., bool]:
        """The rules' fast forms joined into one function of the fields."""
        enums = {f"_{r.enum.__name__}": r.enum for r in self.rules if isinstance(r, Member)}
        body = " and ".join(f"({r.fast(typed)})" for r in self.rules) or "True"
        source = f"def ok({', '.join(self.fields)}):\n    return {body}\n"
        namespace: dict[str, Any] = {"_isfinite": math.isfinite, **enums}
        exec(source, namespace)  # the rules' own expressions, nothing from outside
        predicate: Callable[..., bool] = namespace["ok"]
        return predicate

    def explain(self, values: dict[str, Any]) -> None:
        """Raise the error of the first rule that ``values`` break (none: they are valid)."""
        for rule in self.rules:
            rule.explain(self.cls, values)

    def rows(self, rows: Rows, ok: Mask | None = None) -> Mask:
        """Which rows of a structured array of payloads every rule accepts (and ``ok``
        marks, if given: it is updated in place)."""
        if ok is None:
            ok = np.ones(rows.shape[0], dtype=np.bool_)
        for rule in self.rules:
            passed = rule.rows(rows)
            if passed is not None:
                ok &= passed
        return ok


def compile_rules(cls: type, fields: Sequence[str], rules: Sequence[Rule]) -> Validation:
    """The :class:`Validation` of ``cls`` from its ``rules``."""
    return Validation(cls, fields, rules)
