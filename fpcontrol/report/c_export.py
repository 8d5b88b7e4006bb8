"""The exported C controllers' measured figures for the report's controller section.

The figures come from ``benchmarks/results.json`` of an fpcontrol checkout (rows of
``benchmarks/bench_export.py``, ``make bench``): the C step time (median, p99, max over a
10 000-step closed loop) next to the Python step, the worst solver iterations, the stack
of ``fpcontrol_step``'s deepest call chain and the solver arena. The report computes
nothing here: it shows what the benchmark measured for this design, or says where to get it.
"""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["c_export_rows", "RESULTS"]

#: Where ``make bench`` writes its rows in a checkout.
RESULTS = Path(__file__).resolve().parents[2] / "benchmarks" / "results.json"


def c_export_rows(design_name: str, results=None) -> dict:
    """``{"rows": [...], "source": str}`` for the design, or ``{"rows": [], "source": why}``.

    Parameters
    ----------
    design_name : str
        The design's ``name``.
    results : str or Path, optional
        A ``results.json``; :data:`RESULTS` by default.
    """
    path = Path(results) if results is not None else RESULTS
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError):
        return {"rows": [], "source": "not measured here: run `make bench` in an fpcontrol checkout "
                                      "(benchmarks/bench_export.py)"}
    rows = [r for r in doc.get("rows", []) if r.get("name", "").startswith("export.step.")
            and r.get("design") == design_name]
    stamp = doc.get("generated_utc", "?")
    for m in doc.get("modules", []):
        if m.get("module") == "bench_export":
            stamp = m.get("doc", stamp)
    return {"rows": rows, "source": f"benchmarks/results.json ({stamp})" if rows else
            "benchmarks/results.json has no bench_export rows for this design"}
