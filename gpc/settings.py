"""Settings whose constraints are declared once, where they are defined (as scikit-learn's constraints).

A config is a frozen dataclass whose fields are made with ``setting(default, constraint, doc)``; its
``__post_init__`` calls ``validate(self)``, which checks and normalises every field (lists become tuples,
whole floats become ints) and raises a ``SettingError`` that names the field, what it expects and what
arrived. The same constraints read a ``KEY=VALUE`` from the command line (``parse_setting``), describe a
setting for ``--help`` and give a search its ranges.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

__all__ = [
    "Boolean",
    "Constraint",
    "Integer",
    "Options",
    "Real",
    "SettingError",
    "Settings",
    "Vector",
    "check",
    "describe",
    "parse_setting",
    "replace",
    "setting",
    "validate",
]


class SettingError(ValueError):
    """A setting with a value outside its declared constraint, or an unknown setting."""


class Constraint:
    """What values a setting takes; ``convert`` returns the normalised value or raises ``SettingError``."""

    def convert(self, name: str, value: Any) -> Any:  # pragma: no cover - every constraint overrides it
        """``value`` checked and normalised, or a ``SettingError`` about ``name``."""
        raise NotImplementedError

    def parse(self, name: str, text: str) -> Any:
        """A value from command-line text (JSON where it parses, the text itself otherwise), then converted."""
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        return self.convert(name, value)

    def text(self) -> str:  # pragma: no cover - every constraint overrides it
        """What the constraint expects, in words."""
        raise NotImplementedError

    def _fail(self, name: str, value: Any) -> SettingError:
        return SettingError(f"{name} must be {self.text()}, got {value!r}")


def _number(value: Any) -> float | None:
    if isinstance(value, bool | str) or value is None:
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


@dataclass(frozen=True)
class Real(Constraint):
    """A finite real number in an interval.

    Attributes:
        low: the lower bound (None: none).
        high: the upper bound (None: none).
        low_open: the lower bound itself is excluded.
        high_open: the upper bound itself is excluded.
        log: a search over it should be on a log scale (variances, length-scales).
    """

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    log: bool = False

    def convert(self, name: str, value: Any) -> float:
        """A float within the interval."""
        number = _number(value)
        if number is None or not math.isfinite(number) or not self._inside(number):
            raise self._fail(name, value)
        return number

    def _inside(self, x: float) -> bool:
        if self.low is not None and (x < self.low or (self.low_open and x == self.low)):
            return False
        return not (self.high is not None and (x > self.high or (self.high_open and x == self.high)))

    def text(self) -> str:
        """E.g. "a number > 0" or "a number in [0, 1]"."""
        if self.low is not None and self.high is not None:
            left, right = "(" if self.low_open else "[", ")" if self.high_open else "]"
            return f"a number in {left}{self.low:g}, {self.high:g}{right}"
        if self.low is not None:
            return f"a number {'>' if self.low_open else '≥'} {self.low:g}"
        if self.high is not None:
            return f"a number {'<' if self.high_open else '≤'} {self.high:g}"
        return "a finite number"


@dataclass(frozen=True)
class Integer(Constraint):
    """A whole number in ``[low, high]`` (a float such as 3.0 is taken as 3)."""

    low: int | None = None
    high: int | None = None

    def convert(self, name: str, value: Any) -> int:
        """An int within the bounds."""
        number = _number(value)
        if number is None or not math.isfinite(number) or not number.is_integer():
            raise self._fail(name, value)
        whole = int(number)
        if (self.low is not None and whole < self.low) or (self.high is not None and whole > self.high):
            raise self._fail(name, value)
        return whole

    def text(self) -> str:
        """E.g. "a whole number ≥ 1"."""
        if self.low is not None and self.high is not None:
            return f"a whole number from {self.low} to {self.high}"
        if self.low is not None:
            return f"a whole number ≥ {self.low}"
        return "a whole number"


@dataclass(frozen=True)
class Boolean(Constraint):
    """True or False; from text, ``true``/``false``/``1``/``0`` (any case) and nothing else."""

    def convert(self, name: str, value: Any) -> bool:
        """A bool (the ints 0 and 1 are accepted too)."""
        if isinstance(value, bool):
            return value
        if type(value).__name__ == "bool_":  # numpy's bool, without importing numpy here
            return bool(value)
        if isinstance(value, int) and value in (0, 1):
            return bool(value)
        raise self._fail(name, value)

    def parse(self, name: str, text: str) -> bool:
        """``true``/``false``/``1``/``0``."""
        words = {"true": True, "1": True, "false": False, "0": False}
        key = text.strip().lower()
        if key not in words:
            raise self._fail(name, text)
        return words[key]

    def text(self) -> str:
        """"true or false"."""
        return "true or false (1 or 0)"


@dataclass(frozen=True)
class Options(Constraint):
    """One of a fixed set of strings."""

    values: tuple[str, ...] = ()

    def convert(self, name: str, value: Any) -> str:
        """The value, if it is one of the options."""
        if not isinstance(value, str) or value not in self.values:
            raise self._fail(name, value)
        return value

    def text(self) -> str:
        """E.g. "one of 'custom', 'normalized'"."""
        return "one of " + ", ".join(repr(v) for v in self.values)


@dataclass(frozen=True)
class Vector(Constraint):
    """A sequence (stored as a tuple) whose items each meet ``item``.

    Attributes:
        item: the constraint on every item.
        optional: None is allowed (the learner then picks a default).
        scalar: a single item is allowed as it is (not wrapped in a tuple).
        min_length: the fewest items.
    """

    item: Constraint = dataclasses.field(default_factory=Real)
    optional: bool = False
    scalar: bool = False
    min_length: int = 1

    def convert(self, name: str, value: Any) -> Any:
        """A tuple of converted items (or None, or a lone converted item, where allowed)."""
        if value is None and self.optional:
            return None
        if self.scalar and not isinstance(value, list | tuple) and not hasattr(value, "__len__"):
            return self.item.convert(name, value)
        if isinstance(value, str) or not isinstance(value, Iterable):
            raise self._fail(name, value)
        items = tuple(self.item.convert(f"{name}[{i}]", v) for i, v in enumerate(value))
        if len(items) < self.min_length:
            raise self._fail(name, value)
        return items

    def parse(self, name: str, text: str) -> Any:
        """JSON (``[1, 2.5, 3]``), or the same numbers without brackets or in parentheses (``1,2.5,3``)."""
        stripped = text.strip()
        if stripped.startswith("(") and stripped.endswith(")"):
            stripped = "[" + stripped[1:-1] + "]"
        elif "," in stripped and not stripped.startswith("["):
            stripped = "[" + stripped + "]"
        return super().parse(name, stripped)

    def text(self) -> str:
        """E.g. "a list of numbers > 0, e.g. [1, 2, 3] (or null)"."""
        item = self.item.text().removeprefix("a ").removeprefix("an ")
        items = item.replace("number", "numbers", 1) if "number" in item else f"{item}s"
        text = f"a list of {items}, e.g. [1, 2, 3]"
        if self.scalar:
            text = f"{self.item.text()} or {text}"
        return text + (" (or null)" if self.optional else "")


class Settings:
    r"""The base of a frozen config dataclass whose fields are ``setting``\ s: validated when made."""

    def __post_init__(self) -> None:
        validate(self)

    def replace(self, **changes: Any) -> Any:
        """A copy with some fields changed (unknown names are an error that lists the known ones)."""
        return replace(self, changes)


def setting(default: Any, constraint: Constraint, doc: str = "") -> Any:
    """A dataclass field that carries its constraint and a one-line description."""
    return dataclasses.field(default=default, metadata={"constraint": constraint, "doc": doc})


def _owner(config: Any) -> str:
    return type(config).__name__


def validate(config: Any) -> None:
    """Check and normalise every declared field of a frozen dataclass in place (from ``__post_init__``)."""
    for f in dataclasses.fields(config):
        constraint = f.metadata.get("constraint")
        if constraint is None:
            continue
        value = constraint.convert(f"{_owner(config)}.{f.name}", getattr(config, f.name))
        object.__setattr__(config, f.name, value)


def check(name: str, value: Any, constraint: Constraint) -> Any:
    """One value against a constraint outside a config (for constructor arguments)."""
    return constraint.convert(name, value)


def _field(config_type: type, key: str) -> dataclasses.Field:
    fields = {f.name: f for f in dataclasses.fields(config_type)}
    if key not in fields:
        known = ", ".join(fields)
        raise SettingError(f"unknown {_label(config_type)} setting {key!r}; known: {known}")
    return fields[key]


def _label(config_type: type) -> str:
    return config_type.__name__.removesuffix("Config").upper() or config_type.__name__


def parse_setting(config_type: type, key: str, text: str) -> Any:
    """The value of ``KEY=VALUE`` from the command line, read by the field's constraint."""
    f = _field(config_type, key)
    constraint = f.metadata.get("constraint") or Real()
    return constraint.parse(f"--set {key}", text)


def replace(config: Any, changes: dict[str, Any]) -> Any:
    """``dataclasses.replace`` that refuses unknown names with a list of the known ones."""
    for key in changes:
        _field(type(config), key)
    return dataclasses.replace(config, **changes)


def describe(config: Any) -> list[tuple[str, Any, str, str]]:
    """Every setting of a config: (name, current value, what it takes, what it means)."""
    rows = []
    for f in dataclasses.fields(config):
        constraint = f.metadata.get("constraint")
        text = constraint.text() if constraint else ""
        rows.append((f.name, getattr(config, f.name), text, f.metadata.get("doc", "")))
    return rows
