"""Shared helpers for the benchmarks: timing, peer availability and the row schema.

Every ``benchmarks/bench_*.py`` module imports from here (the runner and the tests put
``benchmarks/`` on ``sys.path``; the folder is not a package). See ``README.md`` beside this
file for the conventions.

Timing convention
-----------------
:func:`measure` times ``fn()`` in ``repeats`` samples after ``warmup`` untimed calls. Each
sample runs ``fn`` ``number`` times back to back (chosen automatically so a sample lasts at
least ``min_sample_s``) and records the mean time per call. The *median* is the median of
the samples; the *spread* is their **interquartile range** (75th minus 25th percentile),
both in seconds per call. The minimum and maximum are kept as well.
"""

from __future__ import annotations

import importlib
import math
import statistics
import time
from collections.abc import Callable
from typing import Any

__all__ = [
    "ROW_KEYS",
    "Unavailable",
    "measure",
    "measure_interleaved",
    "optional_import",
    "peer_unavailable",
    "relative_error",
    "row",
]

#: Keys every row carries (``ours_error``/``peer_error`` only where accuracy is compared).
ROW_KEYS = ("name", "unit", "ours", "ours_median", "ours_spread", "peer", "peer_median",
            "peer_spread", "ratio")


class Unavailable:
    """Stands in for a peer that could not be imported or run; carries the reason."""

    def __init__(self, what: str, reason: str):
        self.what = what
        self.reason = reason

    def __bool__(self) -> bool:
        return False

    def __repr__(self) -> str:
        return f"Unavailable({self.what!r}: {self.reason})"


def optional_import(module: str):
    """Import ``module`` or return an :class:`Unavailable` saying why it could not be."""
    try:
        return importlib.import_module(module)
    except Exception as e:  # a peer may fail on import for reasons other than absence
        return Unavailable(module, f"{type(e).__name__}: {e}")


def peer_unavailable(peer, reason: str) -> dict:
    """A peer measurement that records why the peer could not run."""
    return {"available": False, "peer": peer, "reason": reason}


def measure(
    fn: Callable[[], Any],
    repeats: int = 15,
    warmup: int = 2,
    *,
    number: int | None = None,
    min_sample_s: float = 0.02,
) -> dict:
    """Time ``fn()``: median and interquartile range of seconds per call.

    Parameters
    ----------
    fn : callable
        Called with no arguments; its result is discarded.
    repeats : int
        Number of timed samples (at least 1; 3 or more for a meaningful spread).
    warmup : int
        Untimed calls first (JIT, caches, lazy imports, solver set-up).
    number : int, optional
        Calls per sample. By default the smallest power of two that makes one sample last
        at least ``min_sample_s`` seconds, so microsecond calls are not dominated by the
        timer's own cost.
    min_sample_s : float, s
        Target duration of one sample when ``number`` is chosen automatically.

    Returns
    -------
    dict
        ``median`` and ``spread`` (IQR) in s/call, ``min``, ``max``, ``repeats``, ``number``
        and ``spread_kind = "iqr"``.
    """
    if repeats < 1:
        raise ValueError(f"repeats = {repeats} must be >= 1")
    if warmup < 0:
        raise ValueError(f"warmup = {warmup} must be >= 0")
    for _ in range(warmup):
        fn()
    if number is None:
        number = 1
        while True:
            t0 = time.perf_counter()
            for _ in range(number):
                fn()
            if time.perf_counter() - t0 >= min_sample_s or number >= 1 << 20:
                break
            number *= 2
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        samples.append((time.perf_counter() - t0) / number)
    return _summary(samples, number)


def measure_interleaved(
    fns: dict[str, Callable[[], Any]],
    repeats: int | dict[str, int] = 15,
    warmup: int | dict[str, int] = 2,
    *,
    min_sample_s: float = 0.02,
) -> dict[str, dict]:
    """Time several callables with their samples interleaved (A, B, C, A, B, C, ...).

    On a shared machine the load drifts during a run; interleaving makes the drift fall on
    every side alike, so the ratios are fairer than with back-to-back :func:`measure` calls.
    ``repeats`` and ``warmup`` may be dicts giving slow peers fewer calls. Returns one
    :func:`measure`-style dict per key.
    """
    reps = {k: (repeats[k] if isinstance(repeats, dict) else repeats) for k in fns}
    numbers = {}
    for k, fn in fns.items():
        if reps[k] < 1:
            raise ValueError(f"repeats[{k!r}] = {reps[k]} must be >= 1")
        w = warmup.get(k, 2) if isinstance(warmup, dict) else warmup
        numbers[k] = measure(fn, 1, w, min_sample_s=min_sample_s)["number"]
    samples = {k: [] for k in fns}
    for i in range(max(reps.values())):
        for k, fn in fns.items():
            if i >= reps[k]:
                continue
            n = numbers[k]
            t0 = time.perf_counter()
            for _ in range(n):
                fn()
            samples[k].append((time.perf_counter() - t0) / n)
    return {k: _summary(v, numbers[k]) for k, v in samples.items()}


def _summary(samples: list[float], number: int) -> dict:
    if len(samples) >= 2:
        q = statistics.quantiles(samples, n=4, method="inclusive")
        spread = q[2] - q[0]
    else:
        spread = 0.0
    return {
        "median": statistics.median(samples),
        "spread": spread,
        "spread_kind": "iqr",
        "min": min(samples),
        "max": max(samples),
        "repeats": len(samples),
        "number": number,
    }


def relative_error(value, reference) -> float:
    """Max absolute difference over the largest reference magnitude (a scalar >= 0)."""
    import numpy as np

    value = np.asarray(value, dtype=float)
    reference = np.asarray(reference, dtype=np.longdouble)
    scale = float(np.max(np.abs(reference)))
    if scale == 0.0:
        return float(np.max(np.abs(value)))
    return float(np.max(np.abs(value - reference)) / scale)


def row(
    name: str,
    unit: str,
    ours: dict,
    peer: str,
    peer_result: dict | None,
    *,
    ours_label: str = "fpcontrol",
    ours_error: float | None = None,
    peer_error: float | None = None,
    work: float | None = None,
    work_unit: str | None = None,
    **extra,
) -> dict:
    """Build one result row.

    Parameters
    ----------
    name : str
        Unique, stable identifier, dotted: ``model.wrench.single.1x1.loop``.
    unit : str
        Unit of the medians and spreads, e.g. ``"s/call"``.
    ours : dict
        Result of :func:`measure` for fpcontrol.
    peer : str
        Human-readable peer name (package and how it is used).
    peer_result : dict or None
        Result of :func:`measure` for the peer, or of :func:`peer_unavailable`.
    ours_label : str
        Which fpcontrol path was timed (``"numpy batch"``, ``"CasADi Function"``).
    ours_error, peer_error : float, optional
        Accuracy of each side against a stated reference (``error_reference`` in ``extra``).
    work, work_unit : optional
        Work done per call (e.g. pair interactions); adds ``ours_throughput`` and
        ``peer_throughput`` in ``work_unit`` per second.
    **extra
        Anything else worth keeping in the JSON (sizes, notes, error reference).

    Returns
    -------
    dict
        The row: ``ratio`` is peer median over ours (> 1: fpcontrol is faster); ``None``
        when the peer is unavailable.
    """
    peer_ok = bool(peer_result) and peer_result.get("available", True)
    r = {
        "name": name,
        "unit": unit,
        "ours": ours_label,
        "ours_median": float(ours["median"]),
        "ours_spread": float(ours["spread"]),
        "ours_repeats": int(ours["repeats"]),
        "peer": peer,
        "peer_available": peer_ok,
        "peer_median": float(peer_result["median"]) if peer_ok else None,
        "peer_spread": float(peer_result["spread"]) if peer_ok else None,
        "peer_repeats": int(peer_result["repeats"]) if peer_ok else None,
        "ratio": float(peer_result["median"]) / float(ours["median"]) if peer_ok else None,
        "spread_kind": ours.get("spread_kind", "iqr"),
    }
    if not peer_ok:
        r["peer_unavailable_reason"] = (peer_result or {}).get("reason", "not measured")
    if ours_error is not None or peer_error is not None:
        r["ours_error"] = None if ours_error is None else float(ours_error)
        r["peer_error"] = None if (peer_error is None or not peer_ok) else float(peer_error)
    if work is not None:
        r["work_per_call"] = float(work)
        r["work_unit"] = work_unit
        r["ours_throughput"] = work / r["ours_median"]
        r["peer_throughput"] = work / r["peer_median"] if peer_ok else None
    for k, v in extra.items():
        if k in r:
            raise ValueError(f"row {name!r}: extra key {k!r} clashes with a schema key")
        r[k] = v
    if not (math.isfinite(r["ours_median"]) and r["ours_median"] > 0.0):
        raise ValueError(f"row {name!r}: ours_median = {r['ours_median']} must be finite and > 0")
    return r
