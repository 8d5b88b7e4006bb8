"""Issue 15's scale figure: a 100 000-run Monte Carlo of zhu2018_table1 on a LocalCluster of
2 workers against the in-process throughput of one core (numba pinned to 1 thread), measured
over 20 000 runs (the in-process throughput per run does not depend on the campaign's size:
the process is warm). Prints one JSON line; ``RESULTS.md`` in this folder keeps a run.

    .venv/bin/python benchmarks/issue15/run_100k.py
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))


def main() -> None:
    import numba
    from bench_campaign import _mc

    from fpcontrol.controllers.synthesis import synthesize
    from fpcontrol.design import load_design

    design = load_design(ROOT / "designs" / "zhu2018_table1.toml")
    cs = synthesize(design, mpc=False, nmpc=False)
    req = design.requirements
    n_base = int(os.environ.get("FPCONTROL_ISSUE15_BASE_RUNS", 20_000))
    n_big = int(os.environ.get("FPCONTROL_ISSUE15_RUNS", 100_000))
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        _mc(design, cs, req, 1000, 1000, "in-process")  # warm: JIT cache loaded in this process
        base = _mc(design, cs, req, n_base, 1000, "in-process")
    finally:
        numba.set_num_threads(threads)
    t0 = time.perf_counter()
    two = _mc(design, cs, req, n_big, 1000, "local", 2)
    wall = time.perf_counter() - t0
    in_rate = n_base / base.campaign.run_s
    rate = n_big / two.campaign.run_s
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                            cwd=ROOT).stdout.strip()
    print(json.dumps({
        "commit": commit, "machine": platform.processor() or platform.machine(),
        "load_average_end": os.getloadavg(),
        "in_process_runs": n_base, "in_process_one_core_runs_per_s": in_rate,
        "cluster_runs": n_big, "cluster_workers": 2, "cluster_runs_per_s": rate,
        "cluster_run_s": two.campaign.run_s, "cluster_start_s": two.campaign.startup_s,
        "wall_s_with_start": wall, "parallel_efficiency": rate / (2 * in_rate),
        "pass_rate_pct": two.pass_rate_pct,
    }))


if __name__ == "__main__":
    main()
