"""The fuzz test: generated hostile design files and command lines (issue 20).

Each generated design either loads and gives finite results (equilibrium, continuous and
discrete linear model, strict JSON), or is refused with one of the project's own errors in
one line under 300 characters naming the file, within a time bound; each command line
returns an exit code with one line of explanation and leaves no staging debris. The
generator and the oracle are in ``tests/fuzz_designs.py``; ``make fuzz`` runs 100 000
designs and 2 000 command lines with a fixed seed and prints the class counts.
"""

from __future__ import annotations

import io

import fuzz_designs as fz
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

DESIGN_CASES = 2000  # the issue asks for >= 2000 per `make test`
CLI_CASES = 300

_SETTINGS = dict(deadline=None, derandomize=True, database=None, suppress_health_check=list(HealthCheck))


@pytest.fixture(scope="module", autouse=True)
def _imported():
    """The libraries imported before any case is timed (see ``fz.warm_up``)."""
    fz.warm_up()


# in `make test` itself, as the issue asks (about a minute); the command lines are slow
@settings(max_examples=DESIGN_CASES, **_SETTINGS)
@given(st.data())
def test_generated_designs_load_finitely_or_are_refused_in_one_line(data):
    text, how = fz.generate(fz.HypothesisSource(data))
    outcome = fz.check_case(text)
    assert outcome.ok, f"{outcome.kind} ({how}): {outcome.detail}"


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    work = tmp_path_factory.mktemp("cli")
    fz.prepare_workdir(work)
    return work


@pytest.mark.slow
@settings(max_examples=CLI_CASES, **_SETTINGS)
@given(data=st.data())
def test_generated_command_lines_answer_in_one_line_and_leave_no_debris(data, workdir):
    argv = fz.generate_argv(fz.HypothesisSource(data), workdir)
    with fz.stand_ins():
        outcome = fz.check_argv(argv, workdir)
    assert outcome.ok, f"{outcome.kind} {argv!r}: {outcome.detail}"


@pytest.mark.slow
def test_the_generator_mutates_every_table_of_every_base_design():
    fz.HITS.clear()
    fz.RECORD = True
    try:
        # enough draws that every table of every base is hit (the trace tables of
        # cubesat_docking are small and many: 4000 missed one)
        for i in range(8000):
            fz.generate(fz.RandomSource(f"coverage:{i}"))
    finally:
        fz.RECORD = False
    for base in fz.BASES:
        missing = {t for t in fz.table_paths(base.doc) | {()} if (base.name, t) not in fz.HITS}
        assert not missing, (base.name, sorted(missing))


def test_the_oracle_catches_each_defect_class(monkeypatch):
    """The oracle is not a rubber stamp: an uncaught exception, a non-finite model, a long
    or multi-line message and a hang are each classified as defects."""
    from fpcontrol.errors import DesignError
    from fpcontrol.plant import linearization

    good = fz.BASES[0].text
    assert fz.check_case(good).kind == fz.LOADED
    assert fz.check_case("[body]\nmass_kg = 1\n").kind == fz.REFUSED

    import fpcontrol.design as design_pkg

    def raiser(exc):
        def f(*a, **k):
            raise exc
        return f

    with monkeypatch.context() as m:
        m.setattr(design_pkg, "loads_design", raiser(KeyError("deep inside")))
        assert fz.check_case(good).kind == fz.UNCAUGHT
        m.setattr(design_pkg, "loads_design", raiser(DesignError("fuzz.toml: two\nlines")))
        assert fz.check_case(good).kind == fz.BAD_MESSAGE
        m.setattr(design_pkg, "loads_design", raiser(DesignError("fuzz.toml: " + "x" * 300)))
        assert fz.check_case(good).kind == fz.BAD_MESSAGE
        m.setattr(design_pkg, "loads_design", raiser(DesignError("other.toml: names no file")))
        assert fz.check_case(good).kind == fz.BAD_MESSAGE
    with monkeypatch.context() as m:
        real = linearization.linearize

        def nan_plant(*a, **k):
            p = real(*a, **k)
            p.continuous.B[0, 0] = float("nan")
            return p

        m.setattr(linearization, "linearize", nan_plant)
        assert fz.check_case(good).kind == fz.NONFINITE
    with monkeypatch.context() as m:
        import time

        m.setattr(design_pkg, "loads_design", lambda *a, **k: time.sleep(5))
        assert fz.check_case(good, deadline_s=0.2).kind == fz.TIMEOUT


def test_make_fuzz_prints_the_class_counts():
    out = io.StringIO()
    counts = fz.run(60, 20, cli_cases=20, report_every=0, out=out)
    text = out.getvalue()
    assert "fuzz: 60 generated designs, seed 20" in text and "fuzz: 20 command lines" in text
    for k in fz.CLASSES:
        assert k in text
    assert sum(v for k, v in counts.items() if not k.startswith("cli ")) == 60
    assert sum(v for k, v in counts.items() if k.startswith("cli ")) == 20
    assert not any(k.endswith(d) for k in counts for d in fz.DEFECTS), counts


def test_command_lines_write_inside_the_work_directory(tmp_path, monkeypatch):
    """``init`` (DIR ``.``, ``""`` or ``../x``) writes relative to the working directory: the fuzz runs
    it in ``workdir/cwd``, so nothing lands where the suite was started (the repository), and
    a command that writes to the caller's directory anyway is a defect."""
    caller, work = tmp_path / "caller", tmp_path / "work"
    caller.mkdir()
    work.mkdir()
    fz.prepare_workdir(work)
    monkeypatch.chdir(caller)
    for argv in (["init", "zhu2018_table1", ""], ["init", "../x"]):
        outcome = fz.check_argv(argv, work)
        assert outcome.ok, (argv, outcome)
    assert (work / "cwd" / "zhu2018_table1.toml").is_file()
    assert (work / "x" / "zhu2018_table1.toml").is_file()
    assert list(caller.iterdir()) == []

    import fpcontrol.cli

    def stray(argv):
        (caller / "stray.toml").write_text("")
        return 0

    monkeypatch.setattr(fpcontrol.cli, "main", stray)
    assert fz.check_argv(["init", "--list"], work).kind == fz.ESCAPED


def test_the_command_line_oracle_reads_past_the_stage_log_only(tmp_path, monkeypatch):
    """The stage log (timestamped lines on stderr, :mod:`fpcontrol._progress`) is progress,
    not part of an error: the oracle passes a one-line refusal behind it, but still catches
    a traceback or a second error line behind it, a log line under ``-q`` and a log line
    carrying a control character."""
    import contextlib
    import sys

    import fpcontrol.cli
    from fpcontrol._progress import NORMAL, configure, stage
    from fpcontrol.errors import DesignError

    fz.prepare_workdir(tmp_path)

    def fake(*lines, note="synthesize"):
        def main(argv):
            configure(NORMAL)  # the command line's own log set-up and format
            with contextlib.suppress(DesignError), stage(note):
                raise DesignError("refused in the middle")
            for ln in lines:
                print(ln, file=sys.stderr)
            return 2

        return main

    refusal = ("fpcontrol verify: error: a.toml: [body] mass_kg must be > 0",)
    traceback = ("Traceback (most recent call last):", '  File "x.py", line 1, in <module>',
                 "ValueError: deep")
    cases = [
        (["verify", "a.toml"], fake(*refusal), fz.REFUSED),
        (["verify", "a.toml"], fake(*traceback), fz.UNCAUGHT),
        (["verify", "a.toml"], fake(*refusal, "  and a second line"), fz.BAD_MESSAGE),
        (["verify", "a.toml", "-q"], fake(*refusal), fz.BAD_MESSAGE),
        (["verify", "a.toml"], fake(*refusal, note="synth\x1b[31mesize"), fz.BAD_MESSAGE),
    ]
    for argv, main, kind in cases:
        monkeypatch.setattr(fpcontrol.cli, "main", main)
        outcome = fz.check_argv(argv, tmp_path)
        assert outcome.kind == kind, (argv, outcome)
    # the real format is what the oracle recognises: one log line, then the error line
    import io

    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        fake(*refusal)([])
    log, rest = fz.split_stderr(err.getvalue())
    assert len(log) == 1 and "synthesize stopped after" in log[0] and rest == list(refusal), err.getvalue()


def test_real_command_lines_under_the_stage_log(tmp_path):
    """Real commands behind the stage log: ``-q`` prints nothing but results, a refusal is one
    line with or without the log, ``schema`` prints JSON and refuses a stray argument."""
    fz.prepare_workdir(tmp_path)
    design = str(fz.BASE_FILES[0])
    for argv, kind in (
        (["linearize", design, "-q"], fz.LOADED),
        (["modes", design, "-v", "--frame", "x"], fz.REFUSED),
        (["simulate", design, "--duration", "1e7", "--out", str(tmp_path / "o.csv")], fz.REFUSED),
        (["simulate", design, "-q", "--duration", "1e7", "--out", str(tmp_path / "o.csv")], fz.REFUSED),
        (["schema", "-q"], fz.LOADED),
        (["schema", design], fz.REFUSED),
    ):
        outcome = fz.check_argv(argv, tmp_path)
        assert outcome.kind == kind, (argv, outcome)


def test_the_command_line_fuzz_covers_every_command_and_option():
    """A command or option added to the command line is fuzzed too: each subcommand is in
    ``fz.COMMANDS`` and each of its options (one spelling of it) in ``fz.OPTIONS`` or
    ``fz.REQUIRED``; this fails until the generator learns a new one."""
    import argparse

    from fpcontrol.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert set(sub.choices) == set(fz.COMMANDS)
    for name, parser in sub.choices.items():
        fuzzed = {o for o, _ in fz.OPTIONS[name] + fz.REQUIRED.get(name, ())}
        missing = [a.option_strings for a in parser._actions
                   if a.option_strings and a.dest != "help" and not set(a.option_strings) & fuzzed]
        assert not missing, (name, missing)


# ---------------------------------------------------------------------------- make fuzz finds
# Cases of `make fuzz` (100 000 designs, seed 20) on 2026-12-22, each replayed here through
# the oracle from the edit that made it (the case numbers moved when the shipped designs did).
def _edited(name: str, old: str, new: str) -> str:
    text = (fz.ROOT / "designs" / name).read_text(encoding="utf-8")
    assert old in text, old
    return text.replace(old, new, 1)


def test_a_coil_named_with_a_dot_is_refused_not_a_numpy_crash():
    """Case 30677: a target coil named ``..`` loaded and the linearization raised
    python-control's ValueError (a '.' in the signal name ``i_..``)."""
    text = _edited("cubesat_free_target.toml", 'name = "coil_s"', 'name = ".."')
    o = fz.check_case(text)
    assert o.ok and o.kind == fz.REFUSED, o
    assert "must not contain '.'" in o.detail and "[[target.coils]] #2" in o.detail


def test_the_free_target_environment_message_stays_short():
    """Case 34054: a 5000-character value under [environment] of a free target gave a
    302-character message (limit 300)."""
    text = _edited("cubesat_free_target.toml", "[orbit]", "[environment]\ngravity_m_s2 = '" + "y" * 5000
                   + "'\n\n[orbit]")
    o = fz.check_case(text)
    assert o.ok and o.kind == fz.REFUSED, o
    assert "is for superconductors fixed in the lab" in o.detail and len(o.detail) < 300
