"""Campaign engine: the same Monte Carlo in-process and on a LocalCluster of 1 and 2 workers.

Problem
    The paper's Table I design (``designs/zhu2018_table1.toml``), discrete LQR, its
    ``[requirements]`` scenario (2 s at 1 kHz) and ``[uncertainty]``: 10 000 runs in chunks of
    1000 (quick: 40 runs of 0.05 s in chunks of 10). Sizes can be raised with
    ``FPCONTROL_BENCH_CAMPAIGN_RUNS`` (e.g. 100000).
Ours
    ``fpcontrol.verify.run_monte_carlo`` through the campaign engine on a
    ``distributed.LocalCluster`` of 1 and of 2 worker processes (one thread each). The row's
    time is seconds per run over the run phase (cluster start excluded, reported apart).
Peer
    The same campaign in-process (``scheduler="in-process"``): the engine's own baseline,
    one core (the compiled closed loop's numba pool pinned to one thread, as in each worker
    process: ``fpcontrol.verify.campaign.WORKER_ENV``), no serialization. The in-process
    throughput with numba on every core is kept in the rows too. The ratio of the 2-worker
    row is ``in-process s/run over 2-worker s/run``; parallel efficiency = that ratio / 2.
Engine overhead
    Per chunk on the 1-worker cluster: ``(run time - compute time in the worker) / chunks``,
    as a share of one chunk's compute (target < 5 % for 1000-run chunks).
Memory
    ``memory`` row: a synthetic chunk with the Monte Carlo's column set (no simulation)
    streams 10^6 rows (quick 10^4) through the store; peak RSS of this process after minus
    before (the final table of every row stays in memory by design).
"""

from __future__ import annotations

import dataclasses
import os
import resource
import tempfile
from pathlib import Path

from _bench_chunks import sleeping_chunk, synthetic_chunk
from _harness import row

from fpcontrol.controllers.synthesis import synthesize
from fpcontrol.design import load_design
from fpcontrol.verify.campaign import Campaign, CampaignOptions, run_campaign, tables_identical
from fpcontrol.verify.montecarlo import run_monte_carlo

DESIGN = Path(__file__).resolve().parents[1] / "designs" / "zhu2018_table1.toml"
PEER = "the same campaign in-process (scheduler='in-process', one core: numba pinned to 1 thread)"


def _mc(design, cs, req, runs, chunk, scheduler, workers=None):
    r = run_monte_carlo(design, cs.plant, cs["dlqr"], req, design.uncertainty, runs=runs, seed=1,
                        campaign=CampaignOptions(scheduler=scheduler, workers=workers, chunk_size=chunk,
                                                 progress=False))
    return r


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run(quick: bool) -> list[dict]:
    design = load_design(DESIGN)
    cs = synthesize(design, mpc=False, nmpc=False)
    req = design.requirements
    runs = int(os.environ.get("FPCONTROL_BENCH_CAMPAIGN_RUNS", 40 if quick else 10_000))
    chunk = 10 if quick else 1000
    if quick:
        req = dataclasses.replace(req, duration=0.05)
    # the peer: in-process on one core. The compiled closed loop runs numba threads (all
    # cores by default): pinned to one here, as each worker process is
    import numba

    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        base = _mc(design, cs, req, runs, chunk, "in-process")
    finally:
        numba.set_num_threads(threads)
    default = _mc(design, cs, req, runs, chunk, "in-process")  # numba on every core
    one = _mc(design, cs, req, runs, chunk, "local", 1)
    two = _mc(design, cs, req, runs, chunk, "local", 2)
    b, c1, c2 = base.campaign, one.campaign, two.campaign
    assert tables_identical(base.table, one.table) and tables_identical(base.table, two.table), \
        "campaign results differ"
    s_base = b.run_s / runs
    rows = []
    for stats, w in ((c1, 1), (c2, 2)):
        ours = {"median": stats.run_s / runs, "spread": 0.0, "repeats": 1, "spread_kind": "iqr"}
        peer = {"median": s_base, "spread": 0.0, "repeats": 1}
        speedup = s_base / (stats.run_s / runs)
        over = (stats.run_s * stats.workers - stats.compute_s) / stats.chunks
        rows.append(row(
            f"campaign.montecarlo.table1.{runs}x{req.duration:g}s.localcluster{w}.vs_in_process", "s/run",
            ours, PEER, peer, ours_label=f"LocalCluster, {w} worker(s), chunks of {chunk} runs",
            work=runs, work_unit="runs", runs=runs, chunk_runs=chunk, workers=w,
            throughput_runs_per_s=runs / stats.run_s, in_process_runs_per_s=runs / b.run_s,
            parallel_efficiency=speedup / w, cluster_start_s=stats.startup_s,
            in_process_numba_threads=threads,
            in_process_all_threads_runs_per_s=runs / default.campaign.run_s,
            compute_s=stats.compute_s, run_s=stats.run_s,
            engine_overhead_per_chunk_s=over,
            engine_overhead_share_of_chunk=over / (stats.compute_s / stats.chunks),
            bit_identical_to_in_process=True,
            note="timed once (a full run takes minutes); the machine is shared, so compare ratios",
        ))
    # engine overhead alone: chunks that sleep (no CPU, so the machine's load hardly matters)
    n_sleep, nap = (4, 0.2) if quick else (20, 1.0)
    camp = Campaign(kind="bench", label="dispatch", chunk_fn=sleeping_chunk, payload=nap, size=n_sleep * 1000,
                    chunk_size=1000, identity={"bench": 2})
    res = run_campaign(camp, CampaignOptions(scheduler="local", workers=1, progress=False))
    over = (res.stats.run_s - res.stats.compute_s) / n_sleep
    ours = {"median": over, "spread": 0.0, "repeats": n_sleep, "spread_kind": "iqr"}
    rows.append(row(
        "campaign.dispatch.localcluster1.overhead_per_chunk", "s/chunk", ours, "none (overhead figure)", None,
        ours_label=f"LocalCluster, 1 worker, {n_sleep} chunks of {nap:g} s sleep, 1000 rows each",
        engine_overhead_per_chunk_s=over,
        share_of_1000_run_chunk=over / (1000 * s_base) if not quick else None,
        note="run time minus the chunks' own time, per chunk; share against a 1000-run chunk of "
             "the in-process row above"))
    # memory: rows streamed through the store
    n_mem = 10_000 if quick else 1_000_000
    camp = Campaign(kind="bench", label="memory", chunk_fn=synthetic_chunk, payload={"float_columns": 40},
                    size=n_mem, chunk_size=1000, identity={"bench": 1})
    before = _peak_rss_mib()
    with tempfile.TemporaryDirectory() as d:
        res = run_campaign(camp, CampaignOptions(scheduler="in-process", store=Path(d) / "s",
                                                 progress=False))
        store_mib = sum(p.stat().st_size for p in (Path(d) / "s" / "chunks").glob("*.parquet")) / 2**20
    after = _peak_rss_mib()
    ours = {"median": res.stats.run_s / n_mem, "spread": 0.0, "repeats": 1, "spread_kind": "iqr"}
    rows.append(row(
        f"campaign.store.synthetic.{n_mem}rows.memory", "s/row", ours, "none (memory figure)", None,
        ours_label="in-process, Parquet store, 42 columns", work=n_mem, work_unit="rows",
        peak_rss_before_mib=before, peak_rss_after_mib=after, peak_rss_growth_mib=after - before,
        table_in_memory_mib=res.table.nbytes / 2**20, store_on_disk_mib=store_mib,
        note="synthetic chunks with the Monte Carlo's column count: engine and store only",
    ))
    return rows
