"""Long work says what it is doing: a stage log with wall times, quiet and verbose modes.

The stage log goes to stderr (results stay on stdout): timestamped lines when stderr is
not a terminal (``make``, CI), nothing with ``-q``, stage starts too with ``-v``; a library
caller sees nothing unless it configures :mod:`logging`.
"""

from __future__ import annotations

import logging
import re
import subprocess
from pathlib import Path

import pytest

from fpcontrol import _progress
from fpcontrol.cli import main

ROOT = Path(__file__).resolve().parents[1]
TABLE1 = str(ROOT / "designs" / "zhu2018_table1.toml")
STAMP = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ fpcontrol: ")


@pytest.fixture(autouse=True)
def _restore_logger():
    yield
    for h in [h for h in _progress.LOGGER.handlers if isinstance(h, _progress._Handler)]:
        _progress.LOGGER.removeHandler(h)
    _progress.LOGGER.setLevel(logging.NOTSET)
    _progress.LOGGER.propagate = True
    _progress._state.update(verbosity=None, stream=None)


@pytest.fixture(scope="module")
def runs():
    """(exit code, stdout, stderr) of `check` on Table I (1 Monte Carlo run) in the three
    modes, in-process: the handler writes to whatever sys.stderr is, here a capture."""
    import contextlib
    import io

    out = {}
    for mode in ("", "-q"):
        o, e = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(o), contextlib.redirect_stderr(e):
            rc = main(["check", TABLE1, "--runs", "1"] + ([mode] if mode else []))
        out[mode] = subprocess.CompletedProcess([], rc, o.getvalue(), e.getvalue())
    _progress.LOGGER.handlers[:] = [h for h in _progress.LOGGER.handlers
                                    if not isinstance(h, _progress._Handler)]
    _progress._state.update(verbosity=None, stream=None)
    return out


def test_default_logs_every_stage_with_its_time(runs):
    r = runs[""]
    assert r.returncode == 0, r.stderr
    lines = r.stderr.splitlines()
    for name in ("synthesize", "margins (discrete)", "margins (continuous)", "nominal run", "Monte Carlo"):
        hit = [ln for ln in lines if re.search(re.escape(name) + r".* \d+\.\d s$", ln)]
        assert hit, f"no timed line for {name!r} in {lines}"
    timed = [ln for ln in lines if ln.endswith(" s") and "fpcontrol: " in ln]
    assert timed and all(STAMP.match(ln) for ln in timed), timed  # not a terminal: timestamped
    assert "PASS" in r.stdout and not STAMP.search(r.stdout)  # the result stays on stdout


def test_quiet_prints_results_only(runs):
    r = runs["-q"]
    assert r.returncode == 0, r.stderr
    assert r.stderr.strip() == "", r.stderr
    assert "PASS" in r.stdout


def test_verbose_adds_stage_starts(capsys):
    assert main(["init", "--list", "-v"]) == 0  # -v is accepted by every command
    capsys.readouterr()
    _progress.configure(_progress.VERBOSE)
    with _progress.stage("synthesize"):
        pass
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2 and err[0].endswith("synthesize …") and STAMP.match(err[1]), err


def test_quiet_and_verbose_are_exclusive(capsys):
    assert main(["check", TABLE1, "-q", "-v"]) == 2
    assert "not allowed with" in capsys.readouterr().err


def test_library_use_prints_nothing(capsys):
    # without the command line's configure(), the logger's NullHandler swallows the stages
    with _progress.stage("synthesize"):
        _progress.Steps("manoeuvre")(0.5)
    assert capsys.readouterr().err == ""


def test_long_stage_reports_tenths(monkeypatch):
    lines = []

    class Keep(logging.Handler):
        def emit(self, record):
            lines.append(record.getMessage())

    _progress.configure(_progress.NORMAL, stream=open(__import__("os").devnull, "w"))
    keep = Keep()
    _progress.LOGGER.addHandler(keep)
    monkeypatch.setattr(_progress, "LINE_INTERVAL_S", 0.0)
    steps = _progress.Steps("manoeuvre")
    for k in range(1, 1001):
        steps(k / 1000)
    steps.close()
    assert lines == [f"manoeuvre {p} %" for p in range(10, 100, 10)]
    # and with the interval, a fast stage says nothing in between
    lines.clear()
    monkeypatch.setattr(_progress, "LINE_INTERVAL_S", 3600.0)
    steps = _progress.Steps("manoeuvre")
    for k in range(1, 101):
        steps(k / 100)
    assert lines == []
    _progress.LOGGER.removeHandler(keep)


def test_a_failing_stage_says_it_stopped():
    lines = []

    class Keep(logging.Handler):
        def emit(self, record):
            lines.append(record.getMessage())

    keep = Keep()
    _progress.LOGGER.addHandler(keep)
    _progress.LOGGER.setLevel(logging.INFO)
    with pytest.raises(ZeroDivisionError), _progress.stage("margins"):
        raise ZeroDivisionError("a stage that fails")
    _progress.LOGGER.removeHandler(keep)
    assert len(lines) == 1 and lines[0].startswith("margins stopped after ")
