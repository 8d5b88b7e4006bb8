"""Run every ``benchmarks/bench_*.py`` and write ``results.json`` and ``RESULTS.md``.

Usage::

    .venv/bin/python benchmarks/run.py            # full run (make bench)
    .venv/bin/python benchmarks/run.py --quick    # smallest sizes, to check it all runs
    .venv/bin/python benchmarks/run.py --only model --out /tmp/bench
    .venv/bin/python benchmarks/run.py --only export --merge   # replace one module's rows

Each module exposes ``run(quick: bool) -> list[dict]`` returning rows built with
``_harness.row``, and optionally ``summary_markdown(rows) -> str``: a text (e.g. a table
of extra row keys) printed under the module's table in ``RESULTS.md``. A module that
raises is reported (traceback on stderr, listed under ``failures`` in the JSON) and the
others still run; the exit code is then 1.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import importlib.util
import json
import math
import os
import platform
import subprocess
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

#: Distributions whose versions go in the machine record (those installed).
PACKAGES = ("fpcontrol", "numpy", "scipy", "control", "slycot", "casadi", "osqp", "cvxpy",
            "clarabel", "daqp", "do-mpc", "magpylib")


def discover(only: str | None = None) -> list[Path]:
    """``bench_*.py`` files beside this script, sorted; ``only`` filters by substring (several
    substrings separated by commas: a module matching any of them)."""
    files = sorted(HERE.glob("bench_*.py"))
    if only:
        keys = [k.strip() for k in only.split(",") if k.strip()]
        files = [f for f in files if any(k in f.stem for k in keys)]
    return files


def load(path: Path):
    """Import a benchmark module from its file (the folder is not a package)."""
    name = f"_fpcontrol_bench_{path.stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    if not callable(getattr(module, "run", None)):
        raise TypeError(f"{path.name} must define run(quick: bool) -> list[dict]")
    return module


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(HERE), "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, timeout=10, check=True)
        return out.stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        return None


def machine_info() -> dict:
    """CPU model, core counts, OS, python and the versions of installed packages."""
    from importlib import metadata

    versions = {}
    for dist in PACKAGES:
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpu_usable": usable,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "python_implementation": platform.python_implementation(),
        "packages": versions,
        "git_commit": _git_commit(),
        "load_average_start": _loadavg(),
    }


def _loadavg():
    try:
        return [round(v, 2) for v in os.getloadavg()]
    except OSError:
        return None


def collect(quick: bool, only: str | None = None, *, echo=print) -> dict:
    """Run the benchmarks; return the whole results document (not yet written)."""
    machine = machine_info()
    rows, failures, modules = [], [], []
    for path in discover(only):
        t0 = time.perf_counter()
        echo(f"[bench] {path.name} (quick={quick}) ...")
        summary = None
        try:
            module = load(path)
            mod_rows = list(module.run(quick=quick))
            if mod_rows and callable(getattr(module, "summary_markdown", None)):
                summary = module.summary_markdown(mod_rows)
        except Exception as e:
            traceback.print_exc()
            failures.append({"module": path.name, "error": f"{type(e).__name__}: {e}"})
            mod_rows = []
        dt = time.perf_counter() - t0
        for r in mod_rows:
            r.setdefault("module", path.stem)
        rows += mod_rows
        modules.append({"module": path.stem, "rows": len(mod_rows), "wall_s": round(dt, 2),
                        "doc": _first_line(sys.modules.get(f"_fpcontrol_bench_{path.stem}")),
                        **({"summary": summary} if summary else {})})
        echo(f"[bench] {path.name}: {len(mod_rows)} rows in {dt:.1f} s")
    machine["load_average_end"] = _loadavg()
    return {
        "generated_utc": _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        "quick": quick,
        "machine": machine,
        "modules": modules,
        "failures": failures,
        "rows": rows,
    }


def _first_line(module) -> str:
    doc = (getattr(module, "__doc__", None) or "").strip()
    return doc.splitlines()[0] if doc else ""


# ---------------------------------------------------------------------------- markdown
def fmt_time(seconds) -> str:
    """Seconds with an SI prefix: ``27.1 µs``."""
    if seconds is None or not math.isfinite(seconds):
        return "—"
    for scale, unit in ((1.0, "s"), (1e-3, "ms"), (1e-6, "µs"), (1e-9, "ns")):
        if abs(seconds) >= scale:
            return f"{seconds / scale:.3g} {unit}"
    return f"{seconds / 1e-9:.3g} ns"


def fmt_value(v, unit: str) -> str:
    if unit.startswith("s"):
        return fmt_time(v)
    if v is None:
        return "—"
    return f"{v:.4g} {unit}"


def fmt_ratio(r) -> str:
    if r is None:
        return "n/a"
    return f"**{r:.3g}×**" if r >= 1.0 else f"{r:.3g}× (slower)"


def fmt_err(e) -> str:
    return "—" if e is None else f"{e:.1e}"


def fmt_rate(v) -> str:
    if v is None:
        return "—"
    for scale, unit in ((1e9, "G"), (1e6, "M"), (1e3, "k")):
        if v >= scale:
            return f"{v / scale:.3g} {unit}"
    return f"{v:.3g}"


def render_markdown(doc: dict) -> str:
    """The human-readable table of a results document."""
    m = doc["machine"]
    lines = [
        "# fpcontrol benchmarks",
        "",
        f"Generated {doc['generated_utc']} by `make bench` (`benchmarks/run.py`"
        f"{' --quick' if doc['quick'] else ''}); machine-readable copy in "
        "[`results.json`](results.json). Conventions: [`README.md`](README.md).",
        "",
        "**Ratio** = peer median / our median in the same run: above 1 means fpcontrol is "
        "faster. **Median** and **IQR** (interquartile range) are over repeated samples, "
        "each the mean of several back-to-back calls. **Error** is the max absolute difference "
        "from the stated reference over the largest reference component.",
        "",
        "## Machine",
        "",
        "| | |",
        "|---|---|",
        f"| CPU | {m['cpu_model']} |",
        f"| cores | {m['cpu_count']} ({m['cpu_usable']} usable) |",
        f"| load average (1, 5, 15 min) at start / end | {m.get('load_average_start')} / "
        f"{m.get('load_average_end')} |",
        f"| OS | {m['platform']} |",
        f"| Python | {m['python']} ({m['python_implementation']}) |",
        f"| fpcontrol commit | {m.get('git_commit') or 'unknown'} |",
        "",
        "| package | version |",
        "|---|---|",
    ]
    for k, v in m["packages"].items():
        lines.append(f"| {k} | {v or 'not installed'} |")
    if doc.get("failures"):
        lines += ["", "## Failures", ""]
        for f in doc["failures"]:
            lines.append(f"- `{f['module']}`: {f['error']}")
    lines += _targets(doc)
    for mod in doc["modules"]:
        mod_rows = [r for r in doc["rows"] if r.get("module") == mod["module"]]
        lines += ["", f"## `{mod['module']}` — {mod['doc']}", "",
                  f"{len(mod_rows)} rows, {mod['wall_s']} s wall time.", ""]
        if not mod_rows:
            continue
        has_err = any("ours_error" in r for r in mod_rows)
        has_rate = any("ours_throughput" in r for r in mod_rows)
        head = ["benchmark", "ours", "median", "IQR", "peer", "peer median", "ratio"]
        if has_err:
            head += ["error ours", "error peer"]
        if has_rate:
            units = {r.get("work_unit") for r in mod_rows if r.get("work_unit")}
            u = units.pop() if len(units) == 1 else "work"
            head += [f"ours {u}/s", f"peer {u}/s"]
        lines.append("| " + " | ".join(head) + " |")
        lines.append("|" + "---|" * len(head))
        for r in mod_rows:
            peer = r["peer"] if r.get("peer_available", True) else (
                f"{r['peer']} — unavailable: {r.get('peer_unavailable_reason', '')}")
            cells = [f"`{r['name']}`", r.get("ours", "fpcontrol"),
                     fmt_value(r["ours_median"], r["unit"]), fmt_value(r["ours_spread"], r["unit"]),
                     peer, fmt_value(r["peer_median"], r["unit"]), fmt_ratio(r["ratio"])]
            if has_err:
                cells += [fmt_err(r.get("ours_error")), fmt_err(r.get("peer_error"))]
            if has_rate:
                cells += [fmt_rate(r.get("ours_throughput")), fmt_rate(r.get("peer_throughput"))]
            lines.append("| " + " | ".join(str(c).replace("|", "\\|") for c in cells) + " |")
        refs = sorted({r["error_reference"] for r in mod_rows if r.get("error_reference")})
        for ref in refs:
            lines.append(f"\nError reference: {ref}.")
        if mod.get("summary"):
            lines += ["", mod["summary"].rstrip()]
    lines.append("")
    return "\n".join(lines)


#: Issue 18's targets: (workload, row name, key of our figure, its unit, target, key of the
#: baseline figure). Figures are read from the rows of this run; absent rows are skipped.
def _why_montecarlo(r: dict) -> str:
    steps = r["runs"] * round(r["duration_s"] / r["sample_time_s"]) * 4
    return (f"compute-bound in the fused kernel: {r['ours_cpu_s']:.2f} CPU-s on "
            f"{r['ours_cpu_s'] / r['ours_total_s']:.2f} cores for {steps:.3g} right-hand sides "
            f"(4 per RK4 step), {1e9 * r['ours_cpu_s'] / steps:.0f} ns each")


def _why_mpc(r: dict) -> str:
    if "split_solve_s" not in r:
        return ""
    return (f"medians per step: DAQP's C solve {1e6 * r['split_solve_s']:.1f} us, the QP update "
            f"{1e6 * r['split_update_s']:.1f} us, the rest of the step {1e6 * r['split_rest_s']:.1f} us")


def _why_report(r: dict) -> str:
    return f"longest stages (stage log): {r.get('stages', '')}"


def _why_suite(r: dict) -> str:
    return f"{r.get('tests')} tests; slowest: {r.get('slowest', '')}"


#: Issue 18's targets: (workload, row, key, baseline key, target, sense, why). ``why`` says
#: from the row's own measurements where the time goes (shown for a missed target).
TARGETS = (
    ("1000-run nonlinear LQR Monte Carlo, Table I, 2 s at 1 kHz (wall, s)",
     "montecarlo.lqr.table1.1000x2s.compiled.vs_numpy_kernel", "ours_total_s", "baseline_total_s", 1.0, "<=",
     _why_montecarlo),
    ("same, process CPU time (s, both cores)",
     "montecarlo.lqr.table1.1000x2s.compiled.vs_numpy_kernel", "ours_cpu_s", "baseline_cpu_s", 2.0, "<=",
     _why_montecarlo),
    ("batched wrench 16x4, 1e4 poses (pairs per CPU-second)",
     "model.wrench.batch10k.16x4.compiled.vs_numpy", "ours_pairs_per_cpu_second",
     "peer_pairs_per_cpu_second", 5e7, ">=", None),
    ("batched wrench 16x4, 1e4 poses (pairs/s per thread, wall)",
     "model.wrench.batch10k.16x4.compiled.vs_numpy", "ours_throughput_per_core", "peer_throughput", 5e7,
     ">=", None),
    ("linear MPC step, DAQP, Table I, N 20, Ts 5 ms (s)",
     "mpc.step.table1.N20.dt5ms.daqp.vs_daqp_model", "ours_median", "peer_median", 30e-6, "<=", _why_mpc),
    ("linear MPC step, DAQP, Table I, N 20, Ts 1 ms (s)",
     "mpc.step.table1.N20.dt1ms.daqp.vs_daqp_model", "ours_median", "peer_median", 30e-6, "<=", _why_mpc),
    ("same, Ts 5 ms, CPU time of the stepping thread (s)",
     "mpc.step.table1.N20.dt5ms.daqp.vs_daqp_model", "ours_cpu_median_s", "peer_cpu_median_s", 30e-6,
     "<=", _why_mpc),
    ("same, Ts 1 ms, CPU time of the stepping thread (s)",
     "mpc.step.table1.N20.dt1ms.daqp.vs_daqp_model", "ours_cpu_median_s", "peer_cpu_median_s", 30e-6,
     "<=", _why_mpc),
    ("linear MPC step, the exported C library (DAQP compiled in), Table I, N 20, Ts 1 ms (s)",
     "export.step.zhu2018_table1.mpc.c.vs_python", "ours_median", "peer_median", 30e-6, "<=", None),
    ("NMPC RTI step, Table I, N 20 (s)",
     "nmpc.step.table1.h20.rti_jit.vs_interpreted", "ours_median", "peer_median", 2e-3, "<=", None),
    ("same, CPU time of the stepping thread (s)",
     "nmpc.step.table1.h20.rti_jit.vs_interpreted", "ours_cpu_median_s", "peer_cpu_median_s", 2e-3, "<=",
     None),
    ("NMPC RTI step, cubesat, N 20 (s)",
     "nmpc.step.cubesat.h20.rti_jit.vs_interpreted", "ours_median", "peer_median", 5e-3, "<=", None),
    ("same, CPU time of the stepping thread (s)",
     "nmpc.step.cubesat.h20.rti_jit.vs_interpreted", "ours_cpu_median_s", "peer_cpu_median_s", 5e-3, "<=",
     None),
    *((f"`fpcontrol report` {name}, 100 runs, HTML + PDF (s)", f"report.{name}.runs100.cli", "ours_median",
       "peer_median", 20.0, "<=", _why_report)
      for name in ("zhu2018_table1", "lab_gravity", "cubesat_docking", "cubesat_free_target",
                   "cubesat_capture")),
    ("`make test` quick tier, this checkout (s)", "suite.make_test.quick_tier", "ours_median", None, 180.0,
     "<=", _why_suite),
)


def _targets(doc: dict) -> list[str]:
    """The issue-18 target table of the rows present in this run."""
    by_name = {r["name"]: r for r in doc["rows"]}
    out, runs = [], set()
    for what, name, key, base_key, target, sense, why in TARGETS:
        r = by_name.get(name)
        if r is None or r.get(key) is None:
            continue
        if "run_generated_utc" in r:  # merged from a separate --only run: its own load
            runs.add((r["run_generated_utc"], r.get("run_commit"), str(r.get("run_load_average_start")),
                      str(r.get("run_load_average_end"))))
        v, b = float(r[key]), (r.get(base_key) if base_key else None)
        met = v <= target if sense == "<=" else v >= target
        by = v / target if sense == "<=" else target / v
        verdict = "met" if met else f"missed by {by:.2g}x"
        base = "—" if b is None else f"{float(b):.3g}"
        where = (why(r) if why is not None else "") or "—"
        out.append(f"| {what} | {base} | {v:.3g} | {sense} {target:.3g} | {verdict} | {where} | `{name}` |")
    if not out:
        return []
    m = doc["machine"]
    if runs:
        where = "; ".join(f"run {t} (commit {c}): load average {a} / {b} at start / end"
                          for t, c, a, b in sorted(runs))
        load = f"Rows of a separate `--only` run: {where}, on {m['cpu_count']} cores"
    else:
        load = (f"Load average at start / end of this run: {m.get('load_average_start')} / "
                f"{m.get('load_average_end')} on {m['cpu_count']} cores")
    return ["", "## Targets of issue 18", "",
            f"{load} (a shared machine: wall-clock figures include waiting for cores other users "
            "hold).", "",
            "| workload | baseline (code before) | now | target | verdict | where the time goes (measured) "
            "| row |",
            "|---|---|---|---|---|---|---|",
            *out]


def write(doc: dict, out: Path) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    js, md = out / "results.json", out / "RESULTS.md"
    js.write_text(json.dumps(doc, indent=2, allow_nan=False) + "\n")
    md.write_text(render_markdown(doc))
    return js, md


def merge(old: dict, new: dict, only: str) -> dict:
    """``old`` with the modules of ``new`` (a ``--only`` run) replacing their rows.

    The machine record, the other modules and their rows stay ``old``'s; each replaced
    module's title says when, at which commit and under which load its rows were run.

    Parameters
    ----------
    old, new : dict
        Results documents (``results.json``).
    only : str
        The ``--only`` filter of the new run, for the note.
    """
    m = new["machine"]
    note = (f" (Rows from a separate `run.py --only {only}` run at {new['generated_utc']}, commit "
            f"{m.get('git_commit')}, load average {m.get('load_average_start')} / "
            f"{m.get('load_average_end')}; the machine record above is the main run's.)")
    names = {mod["module"] for mod in new["modules"]}
    out = dict(old)
    run = {"run_generated_utc": new["generated_utc"], "run_commit": m.get("git_commit"),
           "run_load_average_start": m.get("load_average_start"),
           "run_load_average_end": m.get("load_average_end")}
    out["rows"] = [r for r in old["rows"] if r.get("module") not in names] + \
        [{**run, **r} for r in new["rows"]]  # rows merged before keep their own run
    mods = [mod for mod in old["modules"] if mod["module"] not in names]
    mods += [dict(mod, doc=mod["doc"] + note) for mod in new["modules"]]
    out["modules"] = mods
    out["failures"] = [f for f in old.get("failures", []) if Path(f["module"]).stem not in names] + \
        new["failures"]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="smallest sizes and few repeats")
    ap.add_argument("--only", help="run only bench_*.py modules whose name contains this "
                                   "(comma-separated: any of these)")
    ap.add_argument("--out", type=Path, default=HERE,
                    help="folder for results.json and RESULTS.md (default: benchmarks/)")
    ap.add_argument("--merge", action="store_true",
                    help="with --only: replace those modules' rows in the results.json already in --out "
                         "(machine record and other modules kept; the section notes the separate run)")
    args = ap.parse_args(argv)
    if args.merge and not args.only:
        ap.error("--merge replaces the rows of the modules chosen by --only; give --only")
    old = None
    if args.merge:
        try:
            old = json.loads((args.out / "results.json").read_text())
        except (OSError, ValueError) as e:
            ap.error(f"--merge: cannot read {args.out / 'results.json'}: {e}")
        if old.get("quick") != args.quick:
            ap.error(f"--merge: {args.out / 'results.json'} is a {'quick' if old.get('quick') else 'full'} "
                     "run; merge a run of the same kind")
    t0 = time.perf_counter()
    doc = collect(args.quick, args.only)
    doc["wall_s"] = round(time.perf_counter() - t0, 1)
    if old is not None:
        doc = merge(old, doc, args.only)
    js, md = write(doc, args.out)
    print(f"[bench] wrote {js} and {md} ({len(doc['rows'])} rows, {doc['wall_s']} s)")
    for r in doc["rows"]:
        print(f"  {r['name']:<48} ours {fmt_value(r['ours_median'], r['unit']):>10}  "
              f"peer {fmt_value(r['peer_median'], r['unit']):>10}  ratio {fmt_ratio(r['ratio'])}")
    if doc["failures"]:
        print(f"[bench] {len(doc['failures'])} module(s) failed: "
              + ", ".join(f["module"] for f in doc["failures"]), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
