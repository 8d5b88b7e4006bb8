"""Where the design works: a passive capture-basin atlas and worst-case margins over a box.

Atlas
    The paper's Table I design (``designs/zhu2018_table1.toml``) without control: 100 000
    scrambled Sobol states over its ``[basin]`` axes (vertical offset x vertical speed), 2 s
    of simulated time each, on the campaign engine (a LocalCluster of 2 workers, outcomes
    streamed to a Parquet store in chunks of 1000; quick: 40 states of 0.05 s in-process).
    Size: ``FPCONTROL_BENCH_BASIN_STATES``. The row's time is seconds per state over the run
    phase (cluster start reported apart); throughput in states/s; peak RSS of this process
    and of the worker processes.
    Peer: the same passive runs one state at a time with ``scipy.integrate.solve_ivp``
    (RK45, rtol 1e-8) on the same image model, on the first 20 states (quick: 3).
Worst case
    The cubesat design's discrete LQR on 1 000 Latin-hypercube plants of its 13-parameter
    ``[uncertainty]`` box (quick: 3 plants of a 2-parameter box of Table I), each with its own
    equilibrium and linearization, margins by the vectorized screen
    (:class:`fpcontrol.verify.robust.MarginScreen`), no refinement: in-process, then the same
    campaign on a LocalCluster of 2 workers (rows checked bit-identical; quick: in-process
    twice). Wall time (samples plus the final ``loop_margins`` of the worst points),
    plants/s, peak RSS, load average.
    Size: ``FPCONTROL_BENCH_ROBUST_PLANTS``. Peer: the reference path, re-derivation and
    ``fpcontrol.verify.margins.loop_margins`` (disk margin by slycot's ab13md), on the first
    5 samples (quick: 1); the row keeps the screen's relative disagreement with it.
"""

from __future__ import annotations

import dataclasses
import os
import resource
import tempfile
import time
from pathlib import Path

from _harness import row

from fpcontrol.controllers.synthesis import synthesize
from fpcontrol.design import load_design
from fpcontrol.verify.basin import run_basin_atlas
from fpcontrol.verify.campaign import CampaignOptions

ROOT = Path(__file__).resolve().parents[1]
TABLE1 = ROOT / "designs" / "zhu2018_table1.toml"
CUBESAT = ROOT / "designs" / "cubesat_docking.toml"


def _rss_mib(who=resource.RUSAGE_SELF) -> float:
    return resource.getrusage(who).ru_maxrss / 1024.0


def _atlas_rows(quick: bool) -> list[dict]:
    from fpcontrol.plant.simulation import EventIntegrator

    design = load_design(TABLE1)
    n = int(os.environ.get("FPCONTROL_BENCH_BASIN_STATES", 40 if quick else 100_000))
    limit = 0.05 if quick else 2.0
    settings = dataclasses.replace(design.basin, sampling="sobol", samples=n, time_limit=limit,
                                   controllers=("passive",))
    cs = synthesize(design, mpc=False, nmpc=False)
    with tempfile.TemporaryDirectory() as d:
        opts = CampaignOptions(scheduler="in-process" if quick else "local", workers=None if quick else 2,
                               store=Path(d) / "atlas", chunk_size=10 if quick else 1000, progress=False)
        before = _rss_mib()
        atlas = run_basin_atlas(design, controller_set=cs, settings=settings, campaign=opts,
                                level_set_samples=0)
        after = _rss_mib()
        store_mib = sum(p.stat().st_size for p in (Path(d) / "atlas").rglob("*.parquet")) / 2**20
    ca = atlas.controllers["passive"]
    st = ca.campaign
    # peer: the same states one at a time with solve_ivp on the same model and thresholds
    from fpcontrol.verify.basin import states_of
    from fpcontrol.verify.closedloop import loss_thresholds

    itf = design.interface
    cg, esc = loss_thresholds(itf)
    sim = EventIntegrator(itf, rtol=1e-8, atol=1e-12, method="RK45", contact_gap=cg, escape_distance=esc)
    k = 3 if quick else 20
    S0 = states_of(atlas.cells.deviations(0, k), cs.plant.equilibrium)
    t0 = time.perf_counter()
    for x in S0:
        sim.integrate(x, (0.0, limit))
    peer_s = (time.perf_counter() - t0) / k
    ours = {"median": st.run_s / n, "spread": 0.0, "repeats": 1, "spread_kind": "iqr"}
    peer = {"median": peer_s, "spread": 0.0, "repeats": 1}
    return [row(
        f"basin.atlas.passive.table1.{n}x{limit:g}s.{st.mode.replace(' ', '_').lower()}.vs_solve_ivp",
        "s/state",
        ours, "scipy.integrate.solve_ivp (RK45, rtol 1e-8), one state at a time", peer,
        ours_label=f"run_basin_atlas, {st.mode}, {st.workers} worker(s), chunks of {opts.chunk_size}, "
                   "batched RK4, Parquet store",
        work=n, work_unit="states", states=n, simulated_s=limit, peer_states=k,
        throughput_states_per_s=n / st.run_s, wall_s=st.wall_s, cluster_start_s=st.startup_s,
        counts=ca.counts, peak_rss_self_mib=after, peak_rss_self_growth_mib=after - before,
        peak_rss_children_mib=_rss_mib(resource.RUSAGE_CHILDREN), store_on_disk_mib=store_mib,
        note="timed once; outcomes streamed to the store, a few numbers per state, no trajectory kept; "
             "peak RSS of children covers exited worker processes only",
    )]


def _robust_rows(quick: bool) -> list[dict]:
    from fpcontrol.verify.margins import controller_state_space
    from fpcontrol.verify.robust import MarginScreen, RobustTask, _worst_point, worst_case_margins

    if quick:
        text = TABLE1.read_text(encoding="utf-8")
        for key in ("field_cooling_height_mm", "inertia_pct", "superconductor_tilt_deg"):
            text = "\n".join(ln for ln in text.splitlines() if not ln.startswith(key))
        from fpcontrol.design import loads_design

        design = loads_design(text, where=str(TABLE1))
    else:
        design = load_design(CUBESAT)
    n = int(os.environ.get("FPCONTROL_BENCH_ROBUST_PLANTS", 3 if quick else 1000))
    cs = synthesize(design, mpc=False, nmpc=False)
    ctrl = cs["dlqr"]

    def search(opts):
        before = _rss_mib()
        t0 = time.perf_counter()
        wc = worst_case_margins(design, ctrl, controller_name="dlqr", plant=cs.plant, samples=n,
                                refine_starts=0, campaign=opts)
        return wc, time.perf_counter() - t0, before, _rss_mib()

    # in-process first (one core), then the same campaign on a LocalCluster of 2 workers
    # (quick: in-process twice, no cluster); the rows of both must be bit-identical
    wc, wall, before, after = search(CampaignOptions(scheduler="in-process", progress=False))
    opts2 = CampaignOptions(scheduler="in-process" if quick else "local", workers=None if quick else 2,
                            progress=False)
    wc2, wall2, before2, after2 = search(opts2)
    from fpcontrol.verify.campaign import tables_identical

    identical = bool(tables_identical(wc.table, wc2.table))
    if not identical:
        raise AssertionError("worst-case rows differ between in-process and 2 workers")
    st, st2 = wc.campaign[0], wc2.campaign[0]
    # peer: the reference path on the first k samples (re-derivation + loop_margins)
    k = 1 if quick else 5
    itf = design.interface
    eq = cs.plant.equilibrium
    ss = controller_state_space(ctrl, discrete=True, sample_time=wc.sample_time, n_states=12)
    screen = MarginScreen(ss, sample_time=wc.sample_time, delay_samples=wc.delay_samples,
                          inputs=itf.input_names, input_scale=itf.input_limits)
    task = RobustTask(nominal=itf, params=wc.parameters, screen=screen, eq_position=eq.position.copy(),
                      eq_quaternion=eq.quaternion.copy(), points=wc.points, evaluations=1)
    t1 = time.perf_counter()
    ref = [_worst_point(task, ctrl, "disk_margin", wc.points[i], "", wc.sample_time, itf.input_limits)
           for i in range(k)]
    peer_s = (time.perf_counter() - t1) / k
    err = max(abs(p.screen.disk_margin - p.value) / p.value for p in ref if p.margins is not None)
    peer = {"median": peer_s, "spread": 0.0, "repeats": 1}
    w = wc.worst["disk_margin"]
    final_s = wall - st.wall_s  # step 3: loop_margins at the worst points (once per distinct point)
    common = dict(work=n, work_unit="plants", plants=n, parameters=len(wc.parameters),
                  worst_disk_margin=w.value, worst_disk_parameters=w.values,
                  screen_vs_loop_margins_disk_rel_diff=err, load_average=list(os.getloadavg()))
    rows = [row(
        f"robust.worst_case.{design.name}.{n}plants.screen.vs_loop_margins", "s/plant",
        {"median": st.run_s / n, "spread": 0.0, "repeats": 1, "spread_kind": "iqr"},
        "fpcontrol.verify.margins.loop_margins (slycot ab13md disk margin) on each re-derived plant",
        peer, ours_label="worst_case_margins in-process: re-derived equilibrium + linearization + "
                         "vectorized screen (modal sensitivity)",
        wall_s=wall, samples_wall_s=st.wall_s, final_loop_margins_s=final_s,
        throughput_plants_per_s=n / st.run_s, throughput_wall_plants_per_s=n / wall,
        peak_rss_self_mib=after, peak_rss_self_growth_mib=after - before, **common,
        note="timed once, in-process (one core, single-threaded BLAS); wall_s covers the samples and "
             "the final loop_margins of the worst points; both sides re-derive the equilibrium and "
             "the linearization of every plant",
    ), row(
        f"robust.worst_case.{design.name}.{n}plants.screen.{'in_process' if quick else 'local2'}"
        ".vs_loop_margins", "s/plant",
        {"median": st2.wall_s / n, "spread": 0.0, "repeats": 1, "spread_kind": "iqr"},
        "fpcontrol.verify.margins.loop_margins (slycot ab13md disk margin) on each re-derived plant, "
        "one core", peer,
        ours_label=f"worst_case_margins on {st2.mode}, {st2.workers} worker(s), {st2.chunks} chunks: "
                   "the same campaign",
        wall_s=wall2, samples_wall_s=st2.wall_s, cluster_start_s=st2.startup_s,
        final_loop_margins_s=wall2 - st2.wall_s, throughput_wall_plants_per_s=n / wall2,
        throughput_samples_plants_per_s=n / st2.wall_s, rows_identical_to_in_process=identical,
        peak_rss_self_mib=after2, peak_rss_self_growth_mib=after2 - before2,
        peak_rss_children_mib=_rss_mib(resource.RUSAGE_CHILDREN), **common,
        note="timed once; the time per plant is the samples' wall time (cluster start included) over the "
             "plants; wall_s adds the final loop_margins in this process; peak RSS of children covers "
             "exited worker processes only",
    )]
    return rows


def run(quick: bool) -> list[dict]:
    return _atlas_rows(quick) + _robust_rows(quick)
