"""Chunk functions for the campaign-engine tests (importable by LocalCluster workers)."""

import os
import signal
import time
from pathlib import Path

import numpy as np


def counting_chunk(payload, start, stop, progress=None):
    """Rows that depend only on the item index; records each start; may kill its own worker.

    ``payload``: ``{"dir": marker directory, "kill_chunk_start": start of the chunk whose
    first attempt SIGKILLs its worker process mid-chunk, "sleep_s": compute time}``.
    """
    d = Path(payload["dir"])
    (d / f"start-{start}-{os.getpid()}-{time.monotonic_ns()}").touch()
    time.sleep(payload["sleep_s"] / 2)
    if start == payload.get("kill_chunk_start") and not (d / "killed").exists():
        (d / "killed").touch()
        os.kill(os.getpid(), signal.SIGKILL)
    time.sleep(payload["sleep_s"] / 2)
    i = np.arange(start, stop)
    return {"item": i, "value_m": np.sin(0.1 * i), "pid": np.full(i.size, os.getpid())}
