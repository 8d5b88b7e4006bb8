"""The quick test tier (issue 18): ``make test``'s pytest run, and its slowest tests.

Ours
    ``python -m pytest -q -m "not slow" --durations=8`` in this checkout (what ``make test``
    runs after ``ruff``), in a subprocess; the row keeps the wall time, the test count and
    the eight slowest test phases (pytest's ``--durations``) as the measured profile.
Baseline
    The issue's figure for the suite before it: about 3 min (not re-run).
Target
    <= 3 min while the suite grows.

Quick mode runs one small test file only (the command and its parsing are what it checks).
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGET_S = 180.0
_DUR = re.compile(r"^(?P<s>\d+(?:\.\d+)?)s (?P<phase>call|setup|teardown)\s+(?P<test>\S+)")
_PASSED = re.compile(r"(?P<n>\d+) passed")


def run(quick: bool) -> list[dict]:
    from _harness import peer_unavailable, row

    cmd = [sys.executable, "-m", "pytest", "-q", "-m", "not slow", "--durations=8", "-p", "no:cacheprovider"]
    if quick:
        cmd.append("tests/test_rotations.py")
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        tail = p.stdout.strip().splitlines()[-1:] if p.stdout.strip() else p.stderr.strip().splitlines()[-1:]
        raise RuntimeError(f"{' '.join(cmd)} exited {p.returncode}: {tail}")
    slow = []
    for line in p.stdout.splitlines():
        m = _DUR.match(line.strip())
        if m:
            slow.append([m.group("test"), m.group("phase"), float(m.group("s"))])
    passed = _PASSED.search(p.stdout)
    n = int(passed.group("n")) if passed else 0
    top = "; ".join(f"{t.split('::')[-1]} ({ph}) {s:.0f} s" for t, ph, s in slow[:3])
    return [row(
        "suite.make_test.quick_tier" + (".one_file" if quick else ""), "s/suite",
        {"median": wall, "spread": 0.0, "repeats": 1},
        "the quick tier before issue 18",
        peer_unavailable("the quick tier before issue 18", "not re-run (the issue quotes ~3 min, "
                         "its target; the suite has grown since)"),
        ours_label="python -m pytest -q -m 'not slow' (make test after ruff)", tests=n,
        target_s=TARGET_S, slowest=top, slowest_all=slow,
        note="this checkout with its installed .venv (a fresh clone adds the install); --durations=8")]
