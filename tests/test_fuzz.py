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


@settings(max_examples=CLI_CASES, **_SETTINGS)
@given(data=st.data())
def test_generated_command_lines_answer_in_one_line_and_leave_no_debris(data, workdir):
    argv = fz.generate_argv(fz.HypothesisSource(data), workdir)
    with fz.stand_ins():
        outcome = fz.check_argv(argv, workdir)
    assert outcome.ok, f"{outcome.kind} {argv!r}: {outcome.detail}"


def test_the_generator_mutates_every_table_of_every_base_design():
    fz.HITS.clear()
    fz.RECORD = True
    try:
        for i in range(4000):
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
