"""The key-tracking TOML table the design loader reads every section through.

Private to :mod:`fpcontrol.design`: it labels every error with the file, the table and the
key, refuses unknown keys (with a suggestion for a near miss) and delegates value checks to
:mod:`fpcontrol._checks`.
"""

from __future__ import annotations

import difflib
import math

import numpy as np

from .. import _checks
from ..errors import DesignError

__all__ = ["Table", "show"]


class Table:
    """A TOML table being read: tracks which keys were consumed, labels errors."""

    def __init__(self, data: dict, label: str, where: str):
        self.data = data
        self.label = label  # e.g. "[body]" or '[[magnets]] #1 "m1"'
        self.where = where  # file path
        self.used: set[str] = set()

    def what(self, key: str) -> str:
        return f"{self.where}: {self.label} {key}".replace(": [top] ", ": ")

    def error(self, key: str, value, message: str) -> DesignError:
        return DesignError(f"{self.what(key)} = {show(value)} {message}")

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default=None):
        self.used.add(key)
        return self.data.get(key, default)

    def string(self, key: str, default: str | None = None) -> str | None:
        if key not in self.data:
            return default
        v = self.raw(key)
        if not isinstance(v, str):
            raise self.error(key, v, "must be a string")
        return v

    def number(self, key: str, default: float | None = None, *, positive=False, nonneg=False):
        if key not in self.data:
            return default
        v = self.raw(key)
        what = self.what(key)
        if positive:
            return _checks.positive(v, what)
        if nonneg:
            return _checks.nonnegative(v, what)
        return _checks.finite_scalar(v, what)

    def integer(self, key: str, default: int | None = None, *, minimum: int | None = None):
        if key not in self.data:
            return default
        v = self.raw(key)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, v, "must be an integer")
        if minimum is not None and v < minimum:
            raise self.error(key, v, f"must be >= {minimum}")
        return v

    def boolean(self, key: str, default: bool | None = None):
        if key not in self.data:
            return default
        v = self.raw(key)
        if not isinstance(v, bool):
            raise self.error(key, v, "must be true or false")
        return v

    def vector(self, key: str, n: int, default=None):
        if key not in self.data:
            return None if default is None else np.asarray(default, dtype=float)
        return _checks.vector(self.raw(key), n, self.what(key))

    def direction(self, key: str, default=None):
        if key not in self.data:
            return None if default is None else np.asarray(default, dtype=float)
        return _checks.unit_vector(self.raw(key), self.what(key))

    def names(self, key: str, allowed, default=None) -> tuple[str, ...] | None:
        if key not in self.data:
            return default
        v = self.raw(key)
        if not isinstance(v, list) or not all(isinstance(s, str) for s in v):
            raise self.error(key, v, "must be a list of names")
        for s in v:
            if s not in allowed:
                raise self.error(key, v, f"names {s!r}, which is not one of {', '.join(allowed)}")
        return tuple(v)

    def table(self, key: str, label: str | None = None) -> Table | None:
        if key not in self.data:
            return None
        v = self.raw(key)
        lab = label or (f"[{key}]" if self.label == "[top]" else f"{self.label[:-1]}.{key}]")
        if not isinstance(v, dict):
            raise DesignError(f"{self.where}: {lab} must be a table, got {show(v)}")
        return Table(v, lab, self.where)

    def array_of_tables(self, key: str) -> list[Table]:
        if key not in self.data:
            return []
        v = self.raw(key)
        if not isinstance(v, list) or not all(isinstance(t, dict) for t in v):
            path = key if self.label == "[top]" else f"{self.label.strip('[]')}.{key}"
            raise DesignError(f"{self.where}: {path} must be an array of tables [[{path}]]")
        path = key if self.label == "[top]" else f"{self.label.strip('[]')}.{key}"
        out = []
        for i, t in enumerate(v):
            nm = t.get("name")
            tag = f' "{nm}"' if isinstance(nm, str) else ""
            out.append(Table(t, f"[[{path}]] #{i + 1}{tag}", self.where))
        return out

    def check_keys(self, allowed: tuple[str, ...]) -> None:
        """Refuse unknown keys up front, with a suggestion for a near miss."""
        for key in self.data:
            if key not in allowed:
                close = difflib.get_close_matches(key, allowed, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                raise DesignError(
                    f"{self.where}: {self.label} unknown key {key!r}{hint} (allowed: {', '.join(allowed)})"
                )

    def finish(self, allowed: tuple[str, ...] | None = None):
        """Refuse keys that were not read."""
        for key in self.data:
            if key not in self.used:
                known = allowed if allowed is not None else tuple(sorted(self.used))
                close = difflib.get_close_matches(key, known, n=1)
                hint = f"; did you mean {close[0]!r}?" if close else ""
                allowed_txt = ", ".join(known) if known else "none"
                raise DesignError(
                    f"{self.where}: {self.label} unknown key {key!r}{hint} (allowed: {allowed_txt})"
                )


def show(v) -> str:
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    if isinstance(v, np.ndarray):
        v = v.tolist()
    text = repr(v)
    return text if len(text) <= 80 else text[:77] + "..."
