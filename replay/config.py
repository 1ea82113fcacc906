"""Strict reading of replay's TOML files (controller settings, scenarios).

Every key is read through a `Section`, which remembers what was read; `finish()` then
rejects any key nobody asked for, so a typo in a file is an error, not a silent default.
Every problem is one `InputError` line naming the file and the dotted key.
"""

from __future__ import annotations

import difflib
import math
import tomllib
from pathlib import Path

from .errors import InputError

_MISSING = object()


def read_toml(path: str | Path, what: str = "TOML file") -> dict:
    """The parsed document, or InputError naming the file."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a folder, not a {what}") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file (expected a {what})") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None


class Section:
    """A table of a TOML document, read key by key.

    `path` is the file (for messages), `prefix` the dotted name of this table.
    """

    def __init__(self, path: str | Path, table: dict, prefix: str = ""):
        self.path = Path(path)
        self.table = table
        self.prefix = prefix
        self.used: set[str] = set()
        self.children: list[Section] = []

    def key(self, name: str) -> str:
        return f"{self.prefix}.{name}" if self.prefix else name

    def fail(self, name: str, problem: str) -> InputError:
        return InputError(f"{self.path}: {self.key(name)}: {problem}")

    def has(self, name: str) -> bool:
        return name in self.table

    def raw(self, name: str, default=_MISSING):
        self.used.add(name)
        if name not in self.table:
            if default is _MISSING:
                near = difflib.get_close_matches(name, [k for k in self.table if k not in self.used], n=1)
                hint = f" (found '{self.key(near[0])}': a typo?)" if near else ""
                raise InputError(f"{self.path}: missing value '{self.key(name)}'{hint}")
            return default
        return self.table[name]

    def section(self, name: str, optional: bool = False) -> Section | None:
        value = self.raw(name, None if optional else _MISSING)
        if value is None:
            return None
        if not isinstance(value, dict):
            raise self.fail(name, "must be a table")
        child = Section(self.path, value, self.key(name))
        self.children.append(child)
        return child

    def number(self, name: str, default=_MISSING, low: float | None = None, high: float | None = None,
               low_open: bool = False, high_open: bool = False) -> float:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise self.fail(name, f"must be a finite number, got {value!r}")
        value = float(value)
        if low is not None and (value <= low if low_open else value < low):
            raise self.fail(name, f"must be {'>' if low_open else '>='} {low:g}, got {value:g}")
        if high is not None and (value >= high if high_open else value > high):
            raise self.fail(name, f"must be {'<' if high_open else '<='} {high:g}, got {value:g}")
        return value

    def integer(self, name: str, default=_MISSING, low: int | None = None) -> int:
        value = self.raw(name, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(name, f"must be an integer, got {value!r}")
        if low is not None and value < low:
            raise self.fail(name, f"must be >= {low}, got {value}")
        return value

    def numbers(self, name: str, length: int | None = None, default=_MISSING) -> list[float]:
        value = self.raw(name, default)
        if not isinstance(value, list) or any(
                isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) for v in value):
            raise self.fail(name, f"must be a list of finite numbers, got {value!r}")
        if length is not None and len(value) != length:
            raise self.fail(name, f"must have {length} numbers, got {len(value)}")
        return [float(v) for v in value]

    def string(self, name: str, default=_MISSING, choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(name, default)
        if not isinstance(value, str):
            raise self.fail(name, f"must be a string, got {value!r}")
        if choices is not None and value not in choices:
            raise self.fail(name, f"must be one of {', '.join(choices)}, got {value!r}")
        return value

    def strings(self, name: str, default=_MISSING) -> list[str]:
        value = self.raw(name, default)
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise self.fail(name, f"must be a list of strings, got {value!r}")
        return list(value)

    def boolean(self, name: str, default=_MISSING) -> bool:
        value = self.raw(name, default)
        if not isinstance(value, bool):
            raise self.fail(name, f"must be true or false, got {value!r}")
        return value

    def finish(self) -> None:
        """Raise InputError for the first key of this table (or its read sub-tables) nobody read."""
        unknown = [k for k in self.table if k not in self.used]
        if unknown:
            raise InputError(f"{self.path}: unknown key '{self.key(unknown[0])}'"
                             + (f" (and {len(unknown) - 1} more)" if len(unknown) > 1 else ""))
        for child in self.children:
            child.finish()
