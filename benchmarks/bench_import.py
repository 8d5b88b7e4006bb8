"""Import time: ``import fpcontrol`` (budget 0.15 s) and its subpackages, in fresh interpreters.

Ours
    ``python -X importtime -c "import fpcontrol"`` in a fresh interpreter, repeated: the
    import time is the sum of the cumulative times (``-X importtime``, µs) of the top-level
    entries that belong to the imported package, i.e. everything that import pulled in,
    without the interpreter's own start-up. The top level is lazy (issue 10): CasADi,
    scipy, python-control, cvxpy, matplotlib and WeasyPrint load when first used, so
    ``import fpcontrol`` must stay within 0.15 s (``budget_s``, ``within_budget``).
    ``fpcontrol.plant`` (numpy and the image model) and ``fpcontrol.controllers`` are
    measured the same way, for information.
Peers
    ``import numpy``, measured the same way in the same run (every path of the toolkit
    needs it sooner or later); in a full run also ``import control`` (python-control, the
    library GNC engineers import beside this one).
Timing
    Samples are fresh processes, ours and the peer's interleaved so load drift falls on
    both alike; after one untimed warm-up process each (byte-code caches). The median and
    interquartile range are over the processes; ``process_wall_median_s`` adds the
    interpreter's start-up (the whole ``python -c`` process), for information.
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from pathlib import Path

from _harness import row

ROOT = Path(__file__).resolve().parents[1]
#: The issue-10 budget for ``import fpcontrol``, s.
BUDGET_S = 0.15


def import_seconds(stderr: str, module: str) -> float:
    """Seconds ``-X importtime`` attributes to importing ``module`` (and what it pulled in).

    Parameters
    ----------
    stderr : str
        The ``-X importtime`` report of one interpreter.
    module : str
        The dotted name that was imported.

    Returns
    -------
    float, s
        Sum of the cumulative times of the top-level report entries that are ``module``'s
        root package or one of its submodules.
    """
    root = module.split(".")[0]
    total_us = 0
    for line in stderr.splitlines():
        if not line.startswith("import time:"):
            continue
        parts = line.split("|")
        if len(parts) != 3:
            continue
        name = parts[2].rstrip()[1:]  # one space after the bar; nested entries indent more
        if name.startswith(" ") or name in ("", "imported package"):
            continue  # nested entries are inside their parent's cumulative time
        if name == root or name.startswith(root + "."):
            total_us += int(parts[1])
    if total_us == 0:
        raise RuntimeError(f"-X importtime reported no entry for {module!r}")
    return total_us * 1e-6


def _one(module: str) -> tuple[float, float]:
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-X", "importtime", "-c", f"import {module}"], cwd=ROOT,
                         capture_output=True, text=True, timeout=120, check=False)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f"python -c 'import {module}' failed: {out.stderr.strip().splitlines()[-1:]}")
    return import_seconds(out.stderr, module), wall


def _summary(samples: list[float]) -> dict:
    if len(samples) >= 2:
        q = statistics.quantiles(samples, n=4, method="inclusive")
        spread = q[2] - q[0]
    else:
        spread = 0.0
    return {"median": statistics.median(samples), "spread": spread, "spread_kind": "iqr",
            "min": min(samples), "max": max(samples), "repeats": len(samples), "number": 1}


def measure_imports(modules: list[str], repeats: int, warmup: int = 1) -> dict[str, dict]:
    """Import time and process wall time of each module over ``repeats`` fresh interpreters.

    Parameters
    ----------
    modules : list of str
        Dotted module names; their samples are interleaved.
    repeats : int
        Timed processes per module.
    warmup : int
        Untimed processes per module first.

    Returns
    -------
    dict
        Per module a :func:`_harness.measure`-style dict of the import time (s) with
        ``wall_median`` added (s per process).
    """
    for m in modules:
        for _ in range(warmup):
            _one(m)
    imp = {m: [] for m in modules}
    wall = {m: [] for m in modules}
    for _ in range(repeats):
        for m in modules:
            t, w = _one(m)
            imp[m].append(t)
            wall[m].append(w)
    return {m: dict(_summary(imp[m]), wall_median=statistics.median(wall[m])) for m in modules}


def run(quick: bool) -> list[dict]:
    repeats = 3 if quick else 15
    ours = ["fpcontrol", "fpcontrol.plant", "fpcontrol.controllers"]
    peers = ["numpy"] + ([] if quick else ["control"])
    t = measure_imports(ours + peers, repeats)
    rows = []
    for m in ours:
        for peer in peers:
            if peer == "control" and m != "fpcontrol":
                continue
            extra = {"module_imported": m, "process_wall_median_s": t[m]["wall_median"],
                     "peer_process_wall_median_s": t[peer]["wall_median"],
                     "note": "import time from -X importtime, without interpreter start-up"}
            if m == "fpcontrol":
                extra.update(budget_s=BUDGET_S, within_budget=bool(t[m]["median"] <= BUDGET_S))
            rows.append(row(f"import.{m.replace('.', '_')}.fresh_interpreter.vs_{peer}", "s/import", t[m],
                            f"import {peer} (python -X importtime, fresh interpreter)", t[peer],
                            ours_label=f"import {m}", **extra))
    return rows
