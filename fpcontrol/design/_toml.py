"""The key-tracking TOML table the design loader reads every section through.

Private to :mod:`fpcontrol.design`: it labels every error with the file, the table and the
key, refuses unknown keys (with a suggestion for a near miss) and delegates value checks to
:mod:`fpcontrol._checks`.
"""

from __future__ import annotations

import difflib

import numpy as np

from .. import _checks
from .._limits import MAX_NAME_CHARS, range_of
from ..errors import DesignError

__all__ = ["Table", "show", "listed", "printable_problem"]

#: Characters of allowed names listed in an "unknown key" message before it points to the
#: README for the rest.
_LISTED_CHARS = 120


def printable_problem(text: str) -> str | None:
    """What makes ``text`` unfit for a label shown in messages, HTML and XML, or None.

    Control characters (C0 except tab and newline, DEL and C1), lone surrogates and the
    non-characters U+FFFE, U+FFFF and U+FDD0..U+FDEF are refused: XML 1.0 forbids most
    of them and none of them shows as text.

    Parameters
    ----------
    text : str
    """
    for i, ch in enumerate(text):
        if ch not in "\t\n" and _checks.unprintable(ch):
            return f"contains the control or non-character U+{ord(ch):04X} at position {i + 1}"
    return None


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

    def string(self, key: str, default: str | None = None, *, max_chars: int | None = MAX_NAME_CHARS,
               multiline: bool = False) -> str | None:
        """A string of at most ``max_chars`` characters without control characters (a
        newline and tab only when ``multiline``)."""
        if key not in self.data:
            return default
        v = self.raw(key)
        if not isinstance(v, str):
            raise self.error(key, v, "must be a string")
        if max_chars is not None and len(v) > max_chars:
            raise self.error(key, v, f"is too long: at most {max_chars} characters")
        bad = printable_problem(v)
        if bad is None and not multiline and ("\n" in v or "\t" in v):
            bad = "contains a newline or tab"
        if bad is not None:
            raise self.error(key, v, f"{bad}: labels are shown in messages, reports and JUnit XML")
        return v

    def signal_name(self, key: str, default: str | None = None) -> str | None:
        """:meth:`string` for a name that becomes part of the linear plant's signal names
        (``i_<coil>``, ``<sensor>_x``): python-control refuses a ``.`` in those (make fuzz
        found a coil named ``..`` crashing the linearization)."""
        v = self.string(key, default)
        if v is not None and "." in v:
            raise self.error(key, v, "must not contain '.': it names signals of the linear plant")
        return v

    def number(self, key: str, default: float | None = None, *, positive=False, nonneg=False):
        if key not in self.data:
            return default
        v = self.raw(key)
        what = self.what(key)
        r = range_of(key)
        if positive:  # a key with its own range says it below, the others have the floor
            out = _checks.positive(v, what, minimum=0.0 if r else _checks.MIN_POSITIVE)
        elif nonneg:
            out = _checks.nonnegative(v, what)
        else:
            out = _checks.finite_scalar(v, what)
        if r is not None:
            _checks.in_range(out, r[0], r[1], what, r[2])
        return out

    def integer(self, key: str, default: int | None = None, *, minimum: int | None = None,
                maximum: int | None = None):
        if key not in self.data:
            return default
        v = self.raw(key)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(key, v, "must be an integer")
        if minimum is not None and v < minimum:
            raise self.error(key, v, f"must be >= {minimum}")
        if maximum is not None and v > maximum:
            raise self.error(key, v, f"must be <= {maximum} (the stated maximum, designs/README.md)")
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
        out = _checks.vector(self.raw(key), n, self.what(key))
        r = range_of(key)
        if r is not None and out.size:
            big = float(np.max(np.abs(out)))
            if big > r[1]:
                raise self.error(key, out, f"is out of range: entries within ±{r[1]:g} {r[2]}")
        return out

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
        seen = set()
        for s in v:
            if s not in allowed:
                raise self.error(key, v, f"names {show(s, 40)}, which is not one of {listed(allowed)}")
            if s in seen:
                raise self.error(key, v, f"names {s!r} twice: each name at most once")
            seen.add(s)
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
            ok = isinstance(nm, str) and len(nm) <= MAX_NAME_CHARS and printable_problem(nm) is None \
                and "\n" not in nm
            tag = f' "{nm}"' if ok else ""
            out.append(Table(t, f"[[{path}]] #{i + 1}{tag}", self.where))
        return out

    def check_keys(self, allowed: tuple[str, ...]) -> None:
        """Refuse unknown keys up front, with a suggestion for a near miss."""
        for key in self.data:
            if key not in allowed:
                raise self._unknown(key, allowed)

    def _unknown(self, key: str, known) -> DesignError:
        close = difflib.get_close_matches(key[:200], known, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        return DesignError(f"{self.where}: {self.label} unknown key {show(key, 40)}{hint} "
                           f"(allowed: {listed(known) if known else 'none'})")

    def finish(self, allowed: tuple[str, ...] | None = None):
        """Refuse keys that were not read."""
        for key in self.data:
            if key not in self.used:
                known = allowed if allowed is not None else tuple(sorted(self.used))
                raise self._unknown(key, known)


def listed(names) -> str:
    """Names joined for a message: all of them, or the first ones and where the rest are."""
    names = list(names)
    text = ", ".join(names)
    if len(text) <= _LISTED_CHARS:
        return text
    shown, used = [], 0
    for n in names:
        if used + len(n) + 2 > _LISTED_CHARS - 40:
            break
        shown.append(n)
        used += len(n) + 2
    return ", ".join(shown) + f", ... ({len(names)} in all, designs/README.md)"


def show(v, limit: int | None = None) -> str:
    """A value for a one-line message (:func:`fpcontrol._checks.show`)."""
    return _checks.show(v) if limit is None else _checks.show(v, limit)
