"""JSON output of numbers and results: the one place that decides how non-finite numbers look.

JSON has no infinity or NaN. fpcontrol writes them as the strings ``"inf"``, ``"-inf"`` and
``"nan"`` (a margin that is unbounded stays readable and keeps its sign) and everything
else as plain JSON numbers, lists and objects.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np

__all__ = ["json_number", "jsonable", "dumps"]


def json_number(v):
    """A float for JSON: itself when finite, else ``"inf"``, ``"-inf"`` or ``"nan"``."""
    f = float(v)
    if math.isfinite(f):
        return f
    if math.isnan(f):
        return "nan"
    return "inf" if f > 0 else "-inf"


def jsonable(v):
    """Recursively convert numpy arrays and scalars, complex numbers, tuples and dataclasses
    (their public fields) into JSON-ready values; non-finite floats by :func:`json_number`."""
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist())
    if isinstance(v, complex | np.complexfloating):
        return [json_number(v.real), json_number(v.imag)]
    if isinstance(v, bool | np.bool_):
        return bool(v)
    if isinstance(v, np.floating | float):
        return json_number(v)
    if isinstance(v, np.integer):
        return int(v)
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return {f.name: jsonable(getattr(v, f.name)) for f in dataclasses.fields(v)
                if not f.name.startswith("_")}
    if v is None or isinstance(v, str | int):
        return v
    return repr(v)


def dumps(v, **kwargs) -> str:
    """Strict JSON text of ``v`` (through :func:`jsonable`): never a bare ``NaN`` or
    ``Infinity`` token, which JSON parsers refuse.

    Parameters
    ----------
    v : object
        What :func:`jsonable` accepts.
    **kwargs
        Passed to :func:`json.dumps` (``indent``...).
    """
    return json.dumps(jsonable(v), allow_nan=False, **kwargs)
