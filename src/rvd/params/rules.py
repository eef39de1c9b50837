"""The one validator of every parameter: the scenario's dataclass fields and every node's table.

A :class:`Rule` says what a value may be, checks and coerces it (:meth:`Rule.check`: the value,
or :class:`ConfigError` ``<name>: <why>``) and describes itself for the generated parameter
tables of the docs (:meth:`Rule.describe`). The scenario's dataclasses carry their rule in the
field's metadata (:func:`number`, :func:`numbers`); a field without one gets the rule of its type
(:func:`rule_of`); the nodes' tables (:mod:`rvd.params.nodes`) are made of rules too.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from typing import Any


class ConfigError(ValueError):
    """A configuration value is missing, unknown or invalid; the message names the field."""


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _bounds_text(lo, hi, lo_open, hi_open) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo:g}"
    return f"{'<' if hi_open else '<='} {hi:g}"


class Rule:
    """What a parameter value may be."""

    def check(self, v: Any, name: str) -> Any:  # pragma: no cover - every rule overrides it
        raise NotImplementedError

    def describe(self) -> str:  # pragma: no cover
        raise NotImplementedError

    @staticmethod
    def fail(name: str, why: str):
        raise ConfigError(f"{name}: {why}")


@dataclass(frozen=True)
class Number(Rule):
    """A finite number (an integer is taken as the float it is), optionally bounded."""
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    unit: str = ""

    def check(self, v, name):
        if not _is_number(v):
            self.fail(name, f"expected a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            self.fail(name, f"must be finite, got {v!r}")
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo) or \
                self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi):
            self.fail(name, f"must be {_bounds_text(self.lo, self.hi, self.lo_open, self.hi_open)}, got {v!r}")
        return v

    def describe(self):
        if self.lo is None and self.hi is None:
            return "number"
        return f"number {_bounds_text(self.lo, self.hi, self.lo_open, self.hi_open)}"


POSITIVE = Number(lo=0.0, lo_open=True)
NON_NEGATIVE = Number(lo=0.0)
PROBABILITY = Number(lo=0.0, hi=1.0, hi_open=True)


@dataclass(frozen=True)
class Integer(Rule):
    """A whole number (a float with no fraction is taken), optionally bounded."""
    lo: int | None = None
    hi: int | None = None

    def check(self, v, name):
        if isinstance(v, bool) or not (isinstance(v, int) or (isinstance(v, float) and v.is_integer())):
            self.fail(name, f"expected an integer, got {v!r}")
        v = int(v)
        if self.lo is not None and v < self.lo or self.hi is not None and v > self.hi:
            self.fail(name, f"must be an integer {_bounds_text(self.lo, self.hi, False, False)}, got {v!r}")
        return v

    def describe(self):
        return "integer" + (f" {_bounds_text(self.lo, self.hi, False, False)}"
                            if self.lo is not None or self.hi is not None else "")


@dataclass(frozen=True)
class Boolean(Rule):
    def check(self, v, name):
        if not isinstance(v, bool):
            self.fail(name, f"expected true or false, got {v!r}")
        return v

    def describe(self):
        return "true / false"


@dataclass(frozen=True)
class Text(Rule):
    """A string (``pattern``: it must match it whole; ``what`` names what it must be)."""
    pattern: str | None = None
    what: str = ""
    numbers_as_text: bool = False      # a number is taken as its text (a gain preset "29" given as 29)

    def check(self, v, name):
        if self.numbers_as_text and _is_number(v) and not isinstance(v, float):
            v = str(v)
        if not isinstance(v, str):
            self.fail(name, f"expected a string, got {v!r}")
        if self.pattern is not None and not re.fullmatch(self.pattern, v):
            self.fail(name, f"must be {self.what or 'a string matching ' + self.pattern}, got {v!r}")
        return v

    def describe(self):
        return self.what or "string"


@dataclass(frozen=True)
class Choice(Rule):
    options: tuple

    def check(self, v, name):
        if v not in self.options:
            self.fail(name, f"must be one of {', '.join(map(str, self.options))}, got {v!r}")
        return v

    def describe(self):
        return "one of " + ", ".join(f"`{o}`" for o in self.options)


@dataclass(frozen=True)
class Regex(Rule):
    def check(self, v, name):
        if not isinstance(v, str):
            self.fail(name, f"expected a string (a regular expression), got {v!r}")
        try:
            re.compile(v)
        except re.error as exc:
            self.fail(name, f"not a valid regular expression ({exc}): {v!r}")
        return v

    def describe(self):
        return "regular expression"


@dataclass(frozen=True)
class Numbers(Rule):
    """A list of finite numbers: ``lengths`` the allowed lengths (None: any, at least one unless
    0 is allowed), each number by ``item``; ``nonzero``: not all zero (a direction)."""
    lengths: tuple | None = None
    item: Number = field(default_factory=Number)
    nonzero: bool = False

    def check(self, v, name):
        if not isinstance(v, (list, tuple)) or any(not _is_number(x) for x in v):
            self.fail(name, f"expected a list of numbers, got {v!r}")
        if self.lengths and len(v) not in self.lengths:
            self.fail(name, f"expected {' or '.join(map(str, self.lengths))} values, got {len(v)}")
        if not v and not (self.lengths and 0 in self.lengths):
            self.fail(name, "must not be empty")
        out = [self.item.check(x, name) for x in v]
        if self.nonzero and not any(out):
            self.fail(name, "must not be the zero vector")
        return out

    def describe(self):
        n = f"{' or '.join(map(str, self.lengths))} " if self.lengths else ""
        each = "" if self.item.describe() == "number" else f", each {self.item.describe()[len('number '):]}"
        return f"list of {n}numbers{each}" + (", not all 0" if self.nonzero else "")


@dataclass(frozen=True)
class Texts(Rule):
    """A list of strings, each matching ``pattern`` or among ``known``."""
    pattern: str | None = None
    known: tuple | None = None
    what: str = "strings"

    def check(self, v, name):
        if not isinstance(v, (list, tuple)) or not all(isinstance(s, str) for s in v):
            self.fail(name, f"must be a list of strings, got {v!r}")
        if self.pattern is not None:
            bad = [s for s in v if not re.fullmatch(self.pattern, s)]
            if bad:
                self.fail(name, f"not {self.what}: {bad}")
        if self.known is not None:
            bad = [s for s in v if s not in self.known]
            if bad:
                self.fail(name, f"not {self.what}: {bad} (known: {', '.join(self.known)})")
        return list(v)

    def describe(self):
        return f"list of {self.what}"


def number(default, *, positive=False, nonneg=False, lo=None, hi=None):
    """A float field of a scenario dataclass with its rule."""
    rule = Number(lo=0.0, lo_open=True) if positive else Number(lo=0.0) if nonneg else Number(lo=lo, hi=hi)
    return field(default=default, metadata={"rule": rule})


def numbers(default, n=None, *, positive=False, nonneg=False, lengths=None):
    """A list-of-floats field of a scenario dataclass (length n, or one of ``lengths``) with its rule."""
    item = Number(lo=0.0, lo_open=True) if positive else Number(lo=0.0) if nonneg else Number()
    return field(default_factory=lambda: list(default),
                 metadata={"rule": Numbers(lengths=lengths or ((n,) if n else None), item=item)})


_BY_TYPE = {float: Number(), int: Integer(), bool: Boolean(), str: Text(numbers_as_text=True), list: Numbers()}


def rule_of(f, type_hint) -> Rule:
    """The rule of a dataclass field: its own (metadata ``rule``), else its type's."""
    rule = f.metadata.get("rule")
    if rule is not None:
        if type_hint is int and isinstance(rule, Number):       # number() on an int field: its integer bounds
            lo = None if rule.lo is None else math.floor(rule.lo) + 1 if rule.lo_open else math.ceil(rule.lo)
            hi = None if rule.hi is None else math.ceil(rule.hi) - 1 if rule.hi_open else math.floor(rule.hi)
            return Integer(lo=lo, hi=hi)
        return rule
    if type_hint not in _BY_TYPE:
        raise TypeError(f"field {f.name}: no rule for type {type_hint}")
    return _BY_TYPE[type_hint]
