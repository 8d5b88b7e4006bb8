"""The campaign engine: reproducible chunks in-process and on dask, a resumable store,
a worker killed mid-chunk, SIGINT, a separate scheduler on the loopback address, bad input.

Sizes are small (0.1-0.2 s runs) so the file takes well under a minute of compute; every
cluster and process started here is shut down in a ``finally``.
"""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import ROOT, default_sigint

from fpcontrol.cli import main
from fpcontrol.controllers.synthesis import synthesize
from fpcontrol.design import load_design
from fpcontrol.errors import CampaignError
from fpcontrol.verify.campaign import Campaign, CampaignOptions, design_hash, run_campaign, tables_identical
from fpcontrol.verify.montecarlo import monte_carlo_campaign, run_monte_carlo

TABLE1 = ROOT / "designs" / "zhu2018_table1.toml"
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def table1():
    d = load_design(TABLE1)
    return d, synthesize(d, mpc=False, nmpc=False)


@pytest.fixture(scope="module")
def short_design(tmp_path_factory):
    """Table I with a 0.2 s verification scenario (same physics, less compute) and without
    the capture-basin requirements (their certificate and atlas run before the Monte Carlo
    and are not what these tests are about)."""
    text = TABLE1.read_text().replace("duration_s = 2.0", "duration_s = 0.2")
    assert "duration_s = 0.2" in text
    text = "\n".join(ln for ln in text.splitlines()
                     if not ln.startswith(("min_certified_offset_mm", "min_basin_box_mm")))
    p = tmp_path_factory.mktemp("designs") / "table1_short.toml"
    p.write_text(text)
    return p


def _mc(d, cs, opts, runs=200, seed=3):
    req = dataclasses.replace(d.requirements, duration=0.1)
    return run_monte_carlo(d, cs.plant, cs["dlqr"], req, d.uncertainty, runs=runs, seed=seed,
                           campaign=opts)


@pytest.mark.slow
def test_bit_identical_in_process_one_two_workers_and_after_resume(table1, tmp_path):
    d, cs = table1
    base = dict(chunk_size=25, progress=False)
    ref = _mc(d, cs, CampaignOptions(scheduler="in-process", **base))
    assert ref.table.num_rows == 200 and ref.campaign.chunks == 8 and ref.campaign.mode == "in-process"
    np.testing.assert_array_equal(ref.table.column("run").to_numpy(), np.arange(200))
    one = _mc(d, cs, CampaignOptions(scheduler="local", workers=1, **base))
    two = _mc(d, cs, CampaignOptions(scheduler="local", workers=2, store=tmp_path / "s", **base))
    assert (one.campaign.mode, one.campaign.workers) == ("LocalCluster", 1)
    assert (two.campaign.mode, two.campaign.workers) == ("LocalCluster", 2)
    assert tables_identical(one.table, ref.table) and tables_identical(two.table, ref.table)  # every bit
    # resume: three chunk files lost, the rest read back, the same rows
    files = sorted((tmp_path / "s" / "chunks").glob("chunk-*.parquet"))
    assert len(files) == 8
    for f in files[2:5]:
        f.unlink()
    again = _mc(d, cs, CampaignOptions(scheduler="in-process", store=tmp_path / "s", **base))
    assert again.campaign.chunks_from_store == 5 and again.campaign.items_from_store == 125
    assert tables_identical(again.table, ref.table)
    assert json.dumps(again.per_requirement) == json.dumps(ref.per_requirement)  # NaN-safe
    # a resume computes nothing when everything is there
    done = _mc(d, cs, CampaignOptions(store=tmp_path / "s", **base))
    assert done.campaign.chunks_from_store == 8 and done.campaign.compute_s == 0.0
    # run i does not depend on the campaign's size: the first 100 runs of 200 are the 100 runs
    first = _mc(d, cs, CampaignOptions(scheduler="in-process", **base), runs=100)
    assert tables_identical(first.table, ref.table.slice(0, 100))


def test_metrics_round_trip_and_statistics(table1):
    d, cs = table1
    r = _mc(d, cs, CampaignOptions(scheduler="in-process", chunk_size=10, progress=False), runs=20)
    m = r.metrics
    assert len(m) == 20 and m[0].impulse.shape == (6,)
    assert {"impulse[fx]_N_s", "impulse[tz]_N_m_s", "settling_time_s", "pass[pinning]", "passed"} \
        <= set(r.table.column_names)
    vals = [x.settling_time_s for x in m]
    s = r.per_requirement["settling_time_s"]
    assert s["worst"] == max(vals) and s["worst_run"] == int(np.argmax(vals))
    assert s["p50"] == pytest.approx(np.median(vals), rel=1e-12)  # same numbers, numpy's median
    assert r.pass_rate_pct == 100.0 * np.mean(r.table.column("passed").to_numpy())


def test_killed_worker_costs_only_its_chunk(tmp_path):
    marks = tmp_path / "marks"
    marks.mkdir()
    from _campaign_chunks import counting_chunk

    camp = Campaign(kind="test", label="kill test", chunk_fn=counting_chunk,
                    payload={"dir": str(marks), "kill_chunk_start": 30, "sleep_s": 0.4}, size=60,
                    chunk_size=10, identity={"test": 1}, unit="item")
    res = run_campaign(camp, CampaignOptions(scheduler="local", workers=2, store=tmp_path / "s",
                                             progress=False))
    assert (marks / "killed").exists()  # the worker running chunk 3 died mid-chunk
    np.testing.assert_array_equal(res.column("item"), np.arange(60))
    np.testing.assert_array_equal(res.column("value_m"), np.sin(0.1 * np.arange(60)))
    starts = {}
    for p in marks.glob("start-*"):
        s = int(p.name.split("-")[1])
        starts[s] = starts.get(s, 0) + 1
    assert starts.pop(30) == 2  # the killed chunk ran again
    assert all(n == 1 for n in starts.values()) and len(starts) == 5  # nothing else recomputed
    assert len(list((tmp_path / "s" / "chunks").glob("chunk-*.parquet"))) == 6


def test_store_refuses_another_campaign_unless_fresh(table1, tmp_path):
    d, cs = table1
    opts = CampaignOptions(scheduler="in-process", store=tmp_path / "s", chunk_size=5, progress=False)
    _mc(d, cs, opts, runs=5, seed=1)
    manifest = json.loads((tmp_path / "s" / "manifest.json").read_text())
    assert manifest["identity"]["seed"] == 1 and manifest["chunk_size"] == 5
    assert manifest["identity"]["design_sha256"] == design_hash(d)
    with pytest.raises(CampaignError, match=r"holds another campaign \(seed 1 here, 2 now\).*--fresh"):
        _mc(d, cs, opts, runs=5, seed=2)
    other = dataclasses.replace(d, uncertainty=dataclasses.replace(d.uncertainty, mass=0.03))
    with pytest.raises(CampaignError, match="design_sha256"):
        _mc(other, cs, opts, runs=5, seed=1)
    fresh = _mc(d, cs, dataclasses.replace(opts, fresh=True), runs=5, seed=2)
    assert fresh.campaign.chunks_from_store == 0
    assert json.loads((tmp_path / "s" / "manifest.json").read_text())["identity"]["seed"] == 2
    foreign = tmp_path / "notes"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("x")
    for f in (False, True):  # never deletes what is not a campaign store
        with pytest.raises(CampaignError, match="holds no campaign manifest"):
            _mc(d, cs, dataclasses.replace(opts, store=foreign, fresh=f), runs=5)
    assert (foreign / "thesis.tex").exists()


def test_monte_carlo_identity_names_what_changes_rows(table1):
    d, cs = table1
    req, unc = d.requirements, d.uncertainty
    a = monte_carlo_campaign(d, cs.plant, cs["dlqr"], req, unc, runs=10, seed=1)
    b = monte_carlo_campaign(d, cs.plant, cs["dlqr"], req, unc, runs=99, seed=1)
    c = monte_carlo_campaign(d, cs.plant, cs["dlqi"], req, unc, runs=10, seed=1)
    moved = dataclasses.replace(d, name="renamed", description="other words")
    assert a.identity == b.identity  # the size is not part of it: a campaign can grow
    assert a.identity["controller_sha256"] != c.identity["controller_sha256"]
    assert design_hash(moved) == design_hash(d)
    assert a.chunk_size == 1000 and a.n_chunks == 1 and b.n_chunks == 1


def _cli(argv, capsys):
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_bad_input_exit_2_one_line(short_design, tmp_path, capsys):
    rc, _, err = _cli(["verify", str(short_design), "--scheduler", "tcp://127.0.0.1:9"], capsys)
    assert rc == 2 and "cannot reach the Dask scheduler" in err and err.count("\n") == 1
    rc, _, err = _cli(["verify", str(short_design), "--scheduler", "somewhere"], capsys)
    assert rc == 2 and "tcp://HOST:PORT" in err
    rc, _, err = _cli(["verify", str(short_design), "--fresh"], capsys)
    assert rc == 2 and "--fresh needs --store" in err
    rc, _, err = _cli(["check", str(short_design), "--chunk", "0", "--junit", str(tmp_path / "j.xml")],
                      capsys)
    assert rc == 2 and "--chunk = 0 must be in [1, 1000000]" in err


def _wait_for(pred, timeout_s, what):
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout_s:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(0.1)


def _stop(proc):
    if proc is not None and proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)


@pytest.mark.slow
def test_sigint_keeps_finished_chunks_and_resumes_to_the_same_numbers(short_design, tmp_path, capsys):
    store = tmp_path / "s"
    # 120 chunks of 5 runs: ~10 s of Monte Carlo, so the signal lands inside it however fast
    # the machine (120 runs in 12 chunks all finished 0.7 s after the first two were written)
    runs, chunk = 600, 5
    cmd = [str(BIN / "fpcontrol"), "verify", str(short_design), "--runs", str(runs), "--chunk", str(chunk),
           "--store", str(store), "--scheduler", "in-process", "--json"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True, preexec_fn=default_sigint)
    try:
        def two_chunks():
            return len(list((store / "chunks").glob("chunk-*.parquet"))) >= 2 or proc.poll() is not None

        _wait_for(two_chunks, 120, "two chunks in the store")
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        _stop(proc)
    assert proc.returncode == 130, err
    assert "stopped" in err and f"kept in {store}" in err
    kept = sorted((store / "chunks").glob("chunk-*.parquet"))
    assert 2 <= len(kept) < runs // chunk and not list((store / "chunks").glob(".tmp-*"))
    for f in kept:
        assert pq.read_table(f).num_rows == chunk  # whole chunks only
    rc, out, _ = _cli(["verify", str(short_design), "--runs", str(runs), "--chunk", str(chunk), "--store",
                       str(store), "--json"], capsys)
    resumed = json.loads(out)["monte_carlo"]
    assert resumed["campaign"]["chunks_from_store"] == len(kept)
    rc2, out2, _ = _cli(["verify", str(short_design), "--runs", str(runs), "--chunk", str(chunk),
                         "--scheduler", "in-process", "--json"], capsys)
    straight = json.loads(out2)["monte_carlo"]
    assert rc == rc2 and resumed["per_requirement"] == straight["per_requirement"]
    assert resumed["failed_runs"] == straight["failed_runs"]


@pytest.mark.slow
def test_separate_scheduler_and_worker_on_loopback(short_design, tmp_path, capsys):
    """`dask scheduler` and `dask worker` processes; the CLI reaches them with --scheduler."""
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    sched = worker = None
    try:
        sched = subprocess.Popen(
            [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
             "--scheduler-file", str(sched_file)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True, env=env)
        _wait_for(lambda: sched_file.is_file() and sched_file.stat().st_size > 0, 60, "the scheduler")
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = subprocess.Popen(
            [str(BIN / "dask"), "worker", address, "--nworkers", "1", "--nthreads", "1",
             "--no-dashboard", "--host", "127.0.0.1"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True, env=env)
        args = ["verify", str(short_design), "--runs", "40", "--chunk", "20", "--json"]
        rc, out, err = _cli(args + ["--scheduler", address], capsys)
        remote = json.loads(out)["monte_carlo"]
    finally:
        _stop(worker)
        _stop(sched)
    assert remote["campaign"]["mode"] == address and remote["campaign"]["workers"] == 1
    assert remote["campaign"]["chunks"] == 2
    rc2, out2, _ = _cli(args + ["--scheduler", "in-process"], capsys)
    here = json.loads(out2)["monte_carlo"]
    assert rc == rc2 and remote["per_requirement"] == here["per_requirement"]


@pytest.mark.slow
def test_check_keeps_one_store_per_design(short_design, tmp_path, capsys):
    store = tmp_path / "ci"
    rc, out, err = _cli(["check", str(short_design), "--runs", "6", "--chunk", "3", "--store", str(store),
                         "--scheduler", "in-process", "--junit", str(tmp_path / "j.xml")], capsys)
    assert rc in (0, 1), err
    m = json.loads((store / "zhu2018_table1" / "manifest.json").read_text())
    assert m["kind"] == "monte_carlo" and m["size"] == 6 and m["n_chunks"] == 2
    assert len(list((store / "zhu2018_table1" / "chunks").glob("chunk-*.parquet"))) == 2


@pytest.mark.slow
def test_unpicklable_mpc_is_rebuilt_on_the_worker_with_the_same_rows(tmp_path):
    """The linear MPC holds an OSQP solver (not picklable): workers synthesize it from the design."""
    d = load_design(TABLE1)
    cs = synthesize(d, mpc=True, nmpc=False)
    req = dataclasses.replace(d.requirements, duration=0.03)
    camp = monte_carlo_campaign(d, cs.plant, cs["mpc"], req, d.uncertainty, runs=4, seed=2)
    assert camp.payload.rebuild and camp.chunk_size == 10  # stepped controllers: small chunks
    tables = [run_monte_carlo(d, cs.plant, cs["mpc"], req, d.uncertainty, runs=4, seed=2,
                              campaign=CampaignOptions(scheduler=s, workers=1, chunk_size=2,
                                                       progress=False)).table
              for s in ("in-process", "local")]
    assert tables_identical(tables[0], tables[1])
