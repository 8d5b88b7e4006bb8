"""Input checks shared by the design loader and the in-code constructors.

Each check takes a ``what`` label that ends up in the one-line error message: the loader
passes the file and key (``designs/x.toml: [body] mass_kg``), code constructors pass the
parameter (``RigidBody.mass``).
"""

from __future__ import annotations

import math
import unicodedata

import numpy as np

from ._limits import MESSAGE_CHARS, MIN_POSITIVE
from .errors import DesignError

#: Largest magnitude accepted for any number in SI units: beyond it a value is a typo (and
#: powers of it in the dipole formulas would overflow double precision).
MAX_MAGNITUDE = 1e9

__all__ = ["finite_scalar", "positive", "nonnegative", "vector", "spd_matrix", "unit_vector",
           "in_range", "show", "printable", "unprintable"]

_NUMBER = (int, float, np.floating, np.integer)


def show(value, limit: int = MESSAGE_CHARS) -> str:
    """A value for a one-line error message, at most about ``limit`` characters.

    Long lists and arrays show their length and first entries (``[1.0, 1.0, ... (100000
    entries)]``), long strings their head and length; nested lists deeper than two levels
    show their depth. Control characters are escaped (``repr``), so the message stays one
    line.

    Parameters
    ----------
    value : object
        What the user gave (a TOML value or a numpy array).
    limit : int
        Character budget.
    """
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, int) and not isinstance(value, bool) and abs(value) > 10**15:
        digits = len(str(abs(value)))
        return f"{'-' if value < 0 else ''}{str(abs(value))[:3]}... ({digits}-digit integer)"
    if isinstance(value, str):
        text = repr(value)
        return text if len(text) <= limit else f"{text[:limit - 24]}... ({len(value)} characters)"
    if isinstance(value, list | tuple):
        depth, inner = 0, value
        while isinstance(inner, list | tuple) and inner and depth < 64:
            inner, depth = inner[0], depth + 1
        if depth > 3:
            return f"[...] (an array nested {depth}{'+' if depth >= 64 else ''} levels deep)"
        parts, used = [], 1
        for v in value:
            item = show(v, max(8, limit // 2))
            if used + len(item) + 2 > limit - 20:
                break
            parts.append(item)
            used += len(item) + 2
        if len(parts) == len(value):
            return "[" + ", ".join(parts) + "]"
        return "[" + ", ".join(parts) + f", ... ({len(value)} entries)]"
    if isinstance(value, dict):
        text = repr(value)
        return text if len(text) <= limit else f"{{...}} (a table of {len(value)} keys)"
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


_fmt = show


def unprintable(ch: str) -> bool:
    """Whether one character is a control character (C0, DEL, C1), a lone surrogate or one
    of the non-characters U+FFFE, U+FFFF, U+FDD0..U+FDEF.

    Parameters
    ----------
    ch : str
        One character.
    """
    return (unicodedata.category(ch) in ("Cc", "Cs") or ch in ("\ufffe", "\uffff")
            or 0xFDD0 <= ord(ch) <= 0xFDEF)


def printable(text: str) -> str:
    """``text`` with every :func:`unprintable` character written as an escape (``\\x1b``,
    ``\\ufffe``): safe in a terminal line, in HTML and in XML 1.0.

    Parameters
    ----------
    text : str
    """
    if not any(unprintable(ch) for ch in text):
        return text
    return "".join(ch.encode("unicode_escape", "backslashreplace").decode("ascii")
                   if unprintable(ch) else ch for ch in text)


def _number(value, what: str, shown=None) -> float:
    """``value`` as a float, refusing non-numbers and integers beyond float range."""
    if isinstance(value, bool) or not isinstance(value, _NUMBER):
        raise DesignError(f"{what} = {show(shown if shown is not None else value)} must be a number")
    if isinstance(value, int | np.integer) and abs(int(value)) > MAX_MAGNITUDE:
        # an integer of 400 digits overflows float(); say so before converting
        raise DesignError(f"{what} = {show(shown if shown is not None else value)} is out of range "
                          f"(must be within ±{MAX_MAGNITUDE:g})")
    return float(value)


def finite_scalar(value, what: str) -> float:
    """A finite real number (bools are refused)."""
    value = _number(value, what)
    if not math.isfinite(value):
        raise DesignError(f"{what} = {show(value)} must be finite")
    if abs(value) > MAX_MAGNITUDE:
        raise DesignError(f"{what} = {show(value)} is out of range (must be within ±{MAX_MAGNITUDE:g})")
    return value


def in_range(value: float, lo: float, hi: float, what: str, unit: str = "") -> float:
    """Refuse a magnitude outside ``[lo, hi]`` (zero passes when ``lo`` is 0).

    Parameters
    ----------
    value : float
        An already finite number.
    lo, hi : float
        The accepted magnitudes.
    what : str
        The error label (file and key).
    unit : str
        Shown after the range.
    """
    mag = abs(float(value))
    if mag > hi or (mag < lo and not (lo == 0.0)):
        u = f" {unit}" if unit else ""
        raise DesignError(f"{what} = {show(value)} is out of range: its magnitude must be in "
                          f"[{lo:g}, {hi:g}]{u}")
    return value


def positive(value, what: str, minimum: float = MIN_POSITIVE) -> float:
    """A finite number ``>= minimum`` (a positive quantity that something is divided by)."""
    value = finite_scalar(value, what)
    if value <= 0.0:
        raise DesignError(f"{what} = {_fmt(value)} must be > 0")
    if value < minimum:
        raise DesignError(f"{what} = {_fmt(value)} is too small: must be >= {minimum:g}")
    return value


def nonnegative(value, what: str) -> float:
    value = finite_scalar(value, what)
    if value < 0.0:
        raise DesignError(f"{what} = {_fmt(value)} must be >= 0")
    return value


def vector(value, n: int, what: str) -> np.ndarray:
    """A finite real vector of length ``n``."""
    if isinstance(value, str | dict) or not hasattr(value, "__len__"):
        raise DesignError(f"{what} = {_fmt(value)} must be a list of {n} numbers")
    if len(value) != n:
        raise DesignError(f"{what} = {_fmt(value)} must have {n} entries, not {len(value)}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, _NUMBER):
            raise DesignError(f"{what} = {_fmt(value)} must be a list of {n} numbers")
    arr = np.array([_number(v, what, shown=value) for v in value], dtype=float)
    if not np.all(np.isfinite(arr)):
        raise DesignError(f"{what} = {_fmt(value)} must be finite")
    if np.any(np.abs(arr) > MAX_MAGNITUDE):
        raise DesignError(f"{what} = {_fmt(value)} is out of range (entries within ±{MAX_MAGNITUDE:g})")
    return arr


def spd_matrix(value, what: str) -> np.ndarray:
    """A symmetric positive-definite 3x3 matrix; a 3-vector is read as its diagonal."""
    if hasattr(value, "__len__") and len(value) == 3 and not any(
        hasattr(v, "__len__") for v in value
    ):
        diag = vector(value, 3, what)
        mat = np.diag(diag)
    else:
        if isinstance(value, str) or not hasattr(value, "__len__") or len(value) != 3:
            raise DesignError(f"{what} = {_fmt(value)} must be a 3x3 matrix or 3 diagonal entries")
        rows = [vector(row, 3, f"{what} row {i + 1}") for i, row in enumerate(value)]
        mat = np.array(rows)
    scale = max(float(np.max(np.abs(mat))), 1e-300)
    if not np.allclose(mat, mat.T, rtol=0.0, atol=1e-12 * scale):
        raise DesignError(f"{what} = {_fmt(mat)} must be symmetric")
    eig = np.linalg.eigvalsh(0.5 * (mat + mat.T))
    if eig.min() <= 1e-12 * scale:
        raise DesignError(
            f"{what} = {_fmt(mat)} must be positive definite (smallest eigenvalue {eig.min():.3g})"
        )
    return 0.5 * (mat + mat.T)


def unit_vector(value, what: str) -> np.ndarray:
    """A non-zero finite 3-vector, returned normalized."""
    arr = vector(value, 3, what)
    big = float(np.max(np.abs(arr)))
    if big < 1e-12:
        raise DesignError(f"{what} = {_fmt(value)} must be a non-zero direction")
    arr = arr / big  # scale first: the norm of huge entries would overflow
    return arr / float(np.linalg.norm(arr))
