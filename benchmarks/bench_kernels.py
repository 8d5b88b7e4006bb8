"""Compiled batched wrench (issue 18): numba over poses against the numpy batch, 16x4 at 10^4 poses.

Ours
    ``fpcontrol.plant.compiled.wrench_batch``: the image model's own pair formulas
    (``plant/dipole.py``) compiled by numba, one pose per thread, on the 16-magnet ×
    4-superconductor array of ``bench_model.py`` (2048 pair interactions per pose).
Baseline (the code before issue 18)
    ``Interface.wrench`` on numpy batches of 64 poses (its best size: one call on 10^4
    poses is memory bound, 114 s on this machine).
Accuracy
    Both against the closed form in 80-bit ``numpy.longdouble`` (first 50 poses).
"""

from __future__ import annotations

from bench_model import _bench_compiled_wrench


def run(quick: bool) -> list[dict]:
    """The compiled-wrench row (``quick``: 8 poses)."""
    return _bench_compiled_wrench(quick)
