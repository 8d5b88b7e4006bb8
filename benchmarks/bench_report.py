"""Design reports (issue 18): ``fpcontrol report`` per shipped design, and where its time goes.

Ours
    ``fpcontrol report DESIGN --runs 100 --out TMP`` (what ``make report`` runs per design:
    HTML and PDF), one cold process per design, one after the other on an otherwise idle
    machine. The stage log the command prints when not on a terminal (``<stage> 12.3 s``
    lines, nested stages included) gives the split: the three longest stages are kept in
    the row (``stages``) as the measured profile behind a missed target.
Baseline
    The figures of the issue (the code before issue 18): 24-110 s per design; not re-run.
Target
    <= 20 s per design.

``make report`` runs the designs ``REPORT_JOBS`` at a time (one per core by default); the
last row times it on this machine with the same runs (wall of all designs together).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DESIGNS = ROOT / "designs"
#: Issue 18's figure for the reports before it (s), the slowest design.
BASELINE_S = {"cubesat_docking": 110.0}
TARGET_S = 20.0
_STAGE = re.compile(r"fpcontrol: (?P<name>.+?) (?P<s>\d+(?:\.\d+)?) s$")


def _fpcontrol() -> str:
    exe = Path(sys.executable).with_name("fpcontrol")
    return str(exe) if exe.exists() else "fpcontrol"


def _stages(stderr: str) -> list[tuple[str, float]]:
    out = []
    for line in stderr.splitlines():
        m = _STAGE.search(line.strip())
        if m and "stopped after" not in line:
            out.append((m.group("name"), float(m.group("s"))))
    return out


def _one(design: Path, runs: int, out: Path) -> dict:
    cmd = [_fpcontrol(), "report", str(design), "--runs", str(runs), "--out", str(out)]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, env={**os.environ, "COLUMNS": "200"})
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {p.returncode}: {p.stderr.strip().splitlines()[-1:]}")
    st = sorted(_stages(p.stderr), key=lambda s: -s[1])
    return {"wall_s": wall, "stages": st}


def run(quick: bool) -> list[dict]:
    from _harness import peer_unavailable, row

    runs = 4 if quick else 100
    designs = sorted(DESIGNS.glob("*.toml"))
    if quick:
        designs = [d for d in designs if d.stem == "zhu2018_table1"]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for d in designs:
            r = _one(d, runs, Path(tmp) / d.stem)
            top = r["stages"][:3]
            base = BASELINE_S.get(d.stem)
            peer = ({"median": base, "spread": 0.0, "repeats": 1} if base is not None else
                    peer_unavailable("the report before issue 18", "not re-run: the issue's figure is for "
                                     "the cubesat only"))
            rows.append(row(
                f"report.{d.stem}.runs{runs}.cli", "s/report",
                {"median": r["wall_s"], "spread": 0.0, "repeats": 1},
                "fpcontrol report before issue 18 (the issue's figure, not re-run)", peer,
                ours_label=f"fpcontrol report {d.name} --runs {runs} (HTML + PDF, cold process)",
                design=d.stem, runs=runs, target_s=TARGET_S,
                stages="; ".join(f"{n} {s:.1f} s" for n, s in top),
                stages_all=[[n, s] for n, s in r["stages"]],
                note="one cold process; stages: the three longest of the stage log (nested)"))
        if not quick:
            jobs = os.cpu_count() or 2
            t0 = time.perf_counter()
            p = subprocess.run(["make", "report", f"REPORT_RUNS={runs}"], capture_output=True, text=True,
                               cwd=ROOT)
            wall = time.perf_counter() - t0
            if p.returncode != 0:
                raise RuntimeError(f"make report exited {p.returncode}: {p.stderr.strip().splitlines()[-1:]}")
            serial = sum(r["ours_median"] for r in rows)
            rows.append(row(
                f"report.make_report.{len(designs)}designs.runs{runs}", "s/all reports",
                {"median": wall, "spread": 0.0, "repeats": 1},
                "the same reports one after the other (sum of the rows above)",
                {"median": serial, "spread": 0.0, "repeats": 1},
                ours_label=f"make report (REPORT_JOBS={jobs}, --strict-layout)", designs=len(designs),
                runs=runs, note="make report writes reports/<design>/; both from cold processes"))
    return rows


def summary_markdown(rows: list[dict]) -> str:
    lines = ["| design | wall (s) | target (s) | longest stages (the stage log) |", "|---|---|---|---|"]
    for r in rows:
        if "design" in r:
            lines.append(f"| {r['design']} | {r['ours_median']:.1f} | {r['target_s']:g} | {r['stages']} |")
    return "\n".join(lines)
