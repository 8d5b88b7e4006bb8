"""Input checks shared by the design loader and the in-code constructors.

Each check takes a ``what`` label that ends up in the one-line error message: the loader
passes the file and key (``designs/x.toml: [body] mass_kg``), code constructors pass the
parameter (``RigidBody.mass``).
"""

from __future__ import annotations

import math

import numpy as np

from .errors import DesignError

#: Largest magnitude accepted for any number in SI units: beyond it a value is a typo (and
#: powers of it in the dipole formulas would overflow double precision).
MAX_MAGNITUDE = 1e9

__all__ = ["finite_scalar", "positive", "nonnegative", "vector", "spd_matrix", "unit_vector"]


def _fmt(value) -> str:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    return repr(value)


def finite_scalar(value, what: str) -> float:
    """A finite real number (bools are refused)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise DesignError(f"{what} = {_fmt(value)} must be a number")
    value = float(value)
    if not math.isfinite(value):
        raise DesignError(f"{what} = {_fmt(value)} must be finite")
    if abs(value) > MAX_MAGNITUDE:
        raise DesignError(f"{what} = {_fmt(value)} is out of range (must be within ±{MAX_MAGNITUDE:g})")
    return value


def positive(value, what: str) -> float:
    value = finite_scalar(value, what)
    if value <= 0.0:
        raise DesignError(f"{what} = {_fmt(value)} must be > 0")
    return value


def nonnegative(value, what: str) -> float:
    value = finite_scalar(value, what)
    if value < 0.0:
        raise DesignError(f"{what} = {_fmt(value)} must be >= 0")
    return value


def vector(value, n: int, what: str) -> np.ndarray:
    """A finite real vector of length ``n``."""
    if isinstance(value, str) or not hasattr(value, "__len__"):
        raise DesignError(f"{what} = {_fmt(value)} must be a list of {n} numbers")
    if len(value) != n:
        raise DesignError(f"{what} = {_fmt(value)} must have {n} entries, not {len(value)}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
            raise DesignError(f"{what} = {_fmt(value)} must be a list of {n} numbers")
    arr = np.asarray(value, dtype=float)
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
