"""Chunk functions of ``bench_campaign.py``, in a module the LocalCluster workers can import
(the bench files themselves are loaded under private module names)."""

import numpy as np


def synthetic_chunk(payload, start, stop, progress=None):
    """Monte-Carlo-shaped columns (about 40 floats, flags and a message), no simulation."""
    n = stop - start
    rng = np.random.default_rng(start)
    cols = {"run": np.arange(start, stop)}
    for k in range(payload["float_columns"]):
        cols[f"f{k}"] = rng.random(n)
    cols["passed"] = rng.random(n) > 0.05
    cols["message"] = np.array(["completed 2 s"] * n, dtype=object)
    return cols


def sleeping_chunk(payload, start, stop, progress=None):
    """A chunk that takes ``payload`` seconds without using the CPU (dispatch overhead)."""
    import time

    time.sleep(payload)
    return {"item": np.arange(start, stop)}
