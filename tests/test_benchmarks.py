"""Every benchmark runs once at its smallest size and returns well-formed rows.

Benchmarks are not tests: nothing here looks at a timing beyond "finite and positive".
This only keeps ``benchmarks/bench_*.py`` from rotting (issue 7, rule 3). A peer package
missing from the environment must show up in the row as unavailable, never as a crash or
a silent skip.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

BENCH_DIR = Path(__file__).resolve().parents[1] / "benchmarks"
if str(BENCH_DIR) not in sys.path:
    sys.path.insert(0, str(BENCH_DIR))

import run as bench_run  # noqa: E402  (benchmarks/ is a plain folder, not a package)

# end-to-end: `make test-slow` (CI runs it after `make test`)
pytestmark = pytest.mark.slow

MODULES = bench_run.discover()

REQUIRED = {
    "name": str,
    "unit": str,
    "ours_median": float,
    "ours_spread": float,
    "peer": str,
}


def test_benchmarks_are_discovered():
    assert any(p.stem == "bench_model" for p in MODULES), [p.name for p in MODULES]


@pytest.fixture(scope="module")
def quick_rows():
    """Rows of every benchmark module at quick size, run once for all tests here."""
    return {path.stem: bench_run.load(path).run(quick=True) for path in MODULES}


def _finite_positive(v) -> bool:
    return isinstance(v, float) and math.isfinite(v) and v >= 0.0


@pytest.mark.parametrize("path", MODULES, ids=[p.stem for p in MODULES])
def test_rows_have_the_schema(path, quick_rows):
    rows = quick_rows[path.stem]
    assert isinstance(rows, list) and rows, f"{path.name}: run(quick=True) returned no rows"
    names = [r["name"] for r in rows]
    assert len(set(names)) == len(names), f"{path.name}: duplicate row names {names}"
    for r in rows:
        where = f"{path.name} row {r.get('name')!r}"
        for key, typ in REQUIRED.items():
            assert isinstance(r.get(key), typ), f"{where}: {key} = {r.get(key)!r} is not {typ.__name__}"
        for key in ("peer_median", "ratio"):
            assert key in r, f"{where}: missing {key}"
        assert r["ours_median"] > 0.0 and math.isfinite(r["ours_median"]), where
        assert _finite_positive(r["ours_spread"]), f"{where}: ours_spread = {r['ours_spread']!r}"
        if r.get("peer_available", True):
            assert _finite_positive(r["peer_median"]) and r["peer_median"] > 0.0, where
            assert _finite_positive(r["ratio"]) and r["ratio"] > 0.0, where
            assert r["ratio"] == pytest.approx(r["peer_median"] / r["ours_median"], rel=1e-12)
        else:
            # an unavailable peer is reported, with its reason, not dropped
            assert r["peer_median"] is None and r["ratio"] is None, where
            assert r.get("peer_unavailable_reason"), f"{where}: unavailable peer without a reason"
        if "ours_error" in r:
            assert "peer_error" in r, f"{where}: ours_error without peer_error"
            assert _finite_positive(r["ours_error"]), f"{where}: ours_error = {r['ours_error']!r}"
            if r.get("peer_available", True):
                assert r["peer_error"] is None or _finite_positive(r["peer_error"]), where
        json.dumps(r, allow_nan=False)  # every row must serialize as strict JSON


def test_model_rows_agree_with_the_closed_form(quick_rows):
    """The image-model peers compute the same force: round-off for ours and the plain loop,
    the central-difference truncation (~1e-8 at a 1 µm step over 10 mm) for magpylib."""
    rows = quick_rows["bench_model"]
    for r in rows:
        assert r["ours_error"] < 1e-12, r["name"]  # float64 round-off vs an 80-bit reference
        if r["peer_available"] and r["peer_error"] is not None:
            bound = 1e-6 if "magpylib" in r["name"] else 1e-12  # FD truncation / round-off
            assert r["peer_error"] < bound, (r["name"], r["peer_error"])


def test_runner_writes_json_and_markdown(quick_rows, tmp_path):
    doc = {
        "generated_utc": "2000-01-01T00:00:00Z",
        "quick": True,
        "machine": bench_run.machine_info(),
        "modules": [{"module": k, "rows": len(v), "wall_s": 0.0, "doc": k}
                    for k, v in quick_rows.items()],
        "failures": [],
        "rows": [dict(r, module=k) for k, v in quick_rows.items() for r in v],
    }
    doc["machine"]["load_average_end"] = None
    js, md = bench_run.write(doc, tmp_path)
    back = json.loads(js.read_text())
    assert set(back) >= {"machine", "rows"}
    for key in ("cpu_model", "cpu_count", "python", "packages"):
        assert key in back["machine"], key
    assert back["machine"]["packages"]["numpy"]
    text = md.read_text()
    for r in doc["rows"]:
        assert f"`{r['name']}`" in text
    assert "ratio" in text and back["machine"]["cpu_model"] in text


#: Peers that only the ``bench`` extra installs; a dev environment may lack them.
BENCH_ONLY_PEERS = ("magpylib", "do_mpc", "daqp", "cvxpy", "clarabel")
_PATCHABLE = [p for p in MODULES if "optional_import" in p.read_text()]


@pytest.mark.parametrize("path", _PATCHABLE, ids=[p.stem for p in _PATCHABLE])
def test_missing_peer_is_reported_not_fatal(path, monkeypatch):
    """With every bench-only peer "missing", the module still runs and says so per row."""
    import _harness

    mod = bench_run.load(path)
    real = mod.optional_import

    def fake(name):
        if name.split(".")[0] in BENCH_ONLY_PEERS:
            return _harness.Unavailable(name, "ModuleNotFoundError: hidden by the test")
        return real(name)

    monkeypatch.setattr(mod, "optional_import", fake)
    rows = mod.run(quick=True)
    assert rows
    for r in rows:
        assert r["ours_median"] > 0.0 and math.isfinite(r["ours_median"]), r["name"]
        if not r["peer_available"]:
            assert r["peer_median"] is None and r["ratio"] is None
            assert "hidden by the test" in r["peer_unavailable_reason"]
    if path.stem == "bench_model":
        assert any("magpylib" in r["name"] and not r["peer_available"] for r in rows)


def test_import_rows_cover_the_package_and_its_budget(quick_rows):
    """bench_import: one row per measured import, the 0.15 s budget stated (never asserted)."""
    rows = {r["module_imported"]: r for r in quick_rows["bench_import"]}
    assert set(rows) == {"fpcontrol", "fpcontrol.plant", "fpcontrol.controllers"}
    for r in rows.values():
        assert r["unit"] == "s/import" and r["ours_repeats"] >= 3, r["name"]
        assert _finite_positive(r["process_wall_median_s"]), r["name"]
    top = rows["fpcontrol"]
    assert top["budget_s"] == 0.15 and isinstance(top["within_budget"], bool)


def test_importtime_report_is_read_per_package():
    """Only the imported package's top-level entries count; nested ones are inside them."""
    import bench_import

    report = "\n".join([
        "import time: self [us] | cumulative | imported package",
        "import time:       500 |       2000 | site",
        "import time:       100 |        100 |   numpy._core",
        "import time:       300 |        900 |   numpy",
        "import time:        40 |       1040 | fpcontrol",
        "import time:        60 |        260 | fpcontrol.plant",
        "import time:        10 |         10 | fpcontrolx",
    ])
    assert bench_import.import_seconds(report, "fpcontrol.plant") == pytest.approx(1300e-6, rel=1e-12)
    assert bench_import.import_seconds(report, "fpcontrol") == pytest.approx(1300e-6, rel=1e-12)
    with pytest.raises(RuntimeError, match="no entry for 'numpy'"):
        bench_import.import_seconds(report, "numpy")  # numpy only nested here


def test_module_summary_is_printed_under_its_table(quick_rows, tmp_path):
    """A module's ``summary_markdown`` (bench_export's per-controller table) reaches RESULTS.md."""
    mod = bench_run.load(BENCH_DIR / "bench_export.py")
    rows = [dict(r, module="bench_export") for r in quick_rows["bench_export"]]
    summary = mod.summary_markdown(rows)
    for r in rows:
        if r["name"].startswith("export.step."):
            # one line per controller, with the stack and the worst iterations measured
            assert f"| {r['design']} | {r['controller']} | {r['c_steps']} |" in summary
            assert f"| {r['worst_iterations']} | {r['stack_bytes']} |" in summary
    doc = {"generated_utc": "2000-01-01T00:00:00Z", "quick": True, "machine": bench_run.machine_info(),
           "modules": [{"module": "bench_export", "rows": len(rows), "wall_s": 0.0, "doc": "export",
                        "summary": summary}], "failures": [], "rows": rows}
    doc["machine"]["load_average_end"] = None
    _, md = bench_run.write(doc, tmp_path)
    assert summary.strip() in md.read_text()


def test_merge_replaces_the_rows_of_the_modules_run_again():
    def doc(stamp, commit, modules):
        return {"generated_utc": stamp, "quick": False, "failures": [],
                "machine": {"git_commit": commit, "load_average_start": [1.0], "load_average_end": [2.0]},
                "modules": [{"module": m, "rows": 1, "wall_s": 1.0, "doc": m} for m in modules],
                "rows": [{"name": f"{m}.{commit}", "module": m} for m in modules]}

    old, new = doc("T0", "aaa", ["bench_model", "bench_export"]), doc("T1", "bbb", ["bench_export"])
    out = bench_run.merge(old, new, "export")
    assert [r["name"] for r in out["rows"]] == ["bench_model.aaa", "bench_export.bbb"]
    assert out["machine"]["git_commit"] == "aaa"  # the main run's record stays
    mods = {m["module"]: m["doc"] for m in out["modules"]}
    assert mods["bench_model"] == "bench_model"
    assert "separate `run.py --only export` run at T1, commit bbb" in mods["bench_export"]


def test_target_table_of_merged_rows_states_their_own_run_load():
    """Issue-18 rows merged from a separate --only run carry that run's load average into the
    target table, not the main run's machine record (whose load may be a quiet machine's)."""
    name = "mpc.step.table1.N20.dt5ms.daqp.vs_daqp_model"

    def doc(stamp, load, rows):
        return {"generated_utc": stamp, "quick": False, "failures": [],
                "machine": {"git_commit": "c", "load_average_start": load, "load_average_end": load,
                            "cpu_count": 2},
                "modules": [{"module": "bench_mpc", "rows": len(rows), "wall_s": 1.0, "doc": "mpc"}],
                "rows": rows}

    row = {"name": name, "module": "bench_mpc", "ours_median": 4e-5, "peer_median": 6e-5}
    old = doc("T0", [0.5, 0.5, 0.5], [])
    new = doc("T1", [8.5, 8.0, 7.0], [row])
    table = "\n".join(bench_run._targets(bench_run.merge(old, new, "_mpc")))
    assert "run T1" in table and "[8.5, 8.0, 7.0]" in table
    assert "[0.5, 0.5, 0.5]" not in table
    assert "missed by 1.3x" in table  # 40 µs against the 30 µs target
    # an unmerged run states its own machine record
    assert "[8.5, 8.0, 7.0]" in "\n".join(bench_run._targets(new))
