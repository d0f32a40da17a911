"""Options declared once, with the constraints of ``gpc.settings``: read from a command line or a TOML table.

Rerun's examples read their flags with ``script_add_args(parser)`` and ``script_setup(args)``, CleanRL's scripts
into one ``Args`` dataclass: a command here reads its flags once into small frozen option groups and hands
those on, so that nothing below a command sees an ``argparse.Namespace``. ``read_table`` does the same for a
table of a TOML file (a study's protocol).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from gpc.settings import Constraint, SettingError

__all__ = ["OrNone", "Text", "read_table"]


@dataclass(frozen=True)
class OrNone(Constraint):
    """A value that meets ``inner``, or None (the option is not given)."""

    inner: Constraint

    def convert(self, name: str, value: Any) -> Any:
        """None as it is, anything else through ``inner``."""
        return None if value is None else self.inner.convert(name, value)

    def text(self) -> str:
        """What ``inner`` expects."""
        return self.inner.text()


@dataclass(frozen=True)
class Text(Constraint):
    """A string; ``strip`` removes the whitespace around it."""

    strip: bool = False

    def convert(self, name: str, value: Any) -> str:
        """The string (stripped, with ``strip``)."""
        if not isinstance(value, str):
            raise self._fail(name, value)
        return value.strip() if self.strip else value

    def parse(self, name: str, text: str) -> str:
        """Command-line text is already a string."""
        return self.convert(name, text)

    def text(self) -> str:
        """"a string"."""
        return "a string"


def read_table(cls: type, table: Mapping[str, Any], where: str) -> dict[str, Any]:
    """The values of a TOML table for the declared fields of ``cls``, each converted by its constraint.

    Args:
        cls: a dataclass whose fields carry a ``constraint`` (``gpc.settings.setting``); the others are not read.
        table: the table.
        where: the table's name in messages ("[study]").

    Raises:
        ValueError: in one line, for an unknown key or a value its constraint refuses.
    """
    fields = {f.name: f.metadata["constraint"] for f in dataclasses.fields(cls) if "constraint" in f.metadata}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ValueError(f"{where}: unknown key(s) {', '.join(unknown)} (known: {', '.join(sorted(fields))})")
    values = {}
    for key, value in table.items():
        constraint = fields[key]
        try:
            values[key] = constraint.convert(key, value)
        except SettingError:
            raise ValueError(f"{where} {key} must be {constraint.text()}, got {value!r}") from None
    return values
