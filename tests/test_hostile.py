"""Issue 20: bad input never crashes, never lies, never escapes.

One reproducing test per defect found by fuzzing 10 000 mutated design files and 160 bad
command lines (each failed before its fix): deep nesting, integers beyond float range,
duplicate sensor names, one magnet over two superconductors in CasADi, silent non-finite
results, missing upper bounds, megabyte "one-line" messages, CLI crashes and tracebacks,
staging debris, a report published file by file, malformed JUnit and path traversal.
The generated-input fuzz test is ``tests/test_fuzz.py``.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from conftest import default_sigint

from fpcontrol import _files
from fpcontrol._limits import (
    MAX_CSV_ROWS,
    MAX_MPC_HORIZON,
    MAX_NMPC_HORIZON,
    MAX_RUN_SAMPLES,
    MAX_RUNS,
)
from fpcontrol.cli import main
from fpcontrol.design import Design, load_design, loads_design
from fpcontrol.errors import DesignError, FPControlError, ModelError, OutputError, ReportError

ROOT = Path(__file__).resolve().parents[1]
TABLE1 = ROOT / "designs" / "zhu2018_table1.toml"
GOOD = TABLE1.read_text(encoding="utf-8")
CORNER = ROOT / "tests" / "designs" / "one_magnet_two_superconductors.toml"
MESSAGE_LIMIT = 300  # characters: the bound on a one-line message


def _refused(text: str, *needles: str) -> str:
    with pytest.raises(DesignError) as exc:
        loads_design(text, where="h.toml")
    msg = str(exc.value)
    assert msg.startswith("h.toml") and "\n" not in msg and len(msg) < MESSAGE_LIMIT, msg
    for n in needles:
        assert n in msg, msg
    return msg


def _one_line_error(capsys, code_expected: int, argv) -> str:
    code = main(argv)
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert code == code_expected, err
    assert len(err) == 1 and "Traceback" not in err[0] and len(err[0]) < MESSAGE_LIMIT, err
    return err[0]


# ---------------------------------------------------------------------------- nesting, integers
def test_an_array_nested_500_deep_is_a_design_error():
    # tomllib recurses per level: 500 levels raised RecursionError out of the loader
    _refused("z = " + "[" * 500 + "]" * 500 + "\n" + GOOD, "nested too deeply")


def test_an_array_nested_beyond_the_schema_is_refused_where_it_is():
    _refused(GOOD.replace("mass_kg = 0.0272", "mass_kg = " + "[" * 20 + "1" + "]" * 20),
             "body.mass_kg", "nested more than 8 levels")


@pytest.mark.parametrize(("old", "new", "needle"), [
    ("mass_kg = 0.0272", "mass_kg = 1" + "0" * 400, "[body] mass_kg = 100... (401-digit integer)"),
    ("position_m = [0.0, 0.0, 0.01]", "position_m = [0.0, 0.0, -1" + "0" * 400 + "]",
     "[field_cooling] position_m"),
    ("horizon = 20\nsolver = \"osqp\"", "horizon = 1" + "0" * 400 + "\nsolver = \"osqp\"",
     f"must be <= {MAX_MPC_HORIZON}"),
    ("seed = 1", "seed = 1" + "0" * 400, "[uncertainty] seed"),
    ("max_fallbacks = 0", "max_fallbacks = 1" + "0" * 400, "[requirements] max_fallbacks"),  # make fuzz
])
def test_integers_beyond_float_range_are_design_errors(old, new, needle):
    # float(10**400) raised OverflowError in _checks (scalar and vector checks)
    assert old in GOOD
    _refused(GOOD.replace(old, new), needle)


# ---------------------------------------------------------------------------- names
@pytest.mark.parametrize("table", [
    '[sensors]\noutputs = ["x", "x"]\n',
    '[control.lqi]\noutputs = ["x", "y", "x"]\n',
])
def test_a_name_listed_twice_is_refused(table):
    text = GOOD.replace('[control.lqi]\noutputs = ["x", "y", "z"]\nbryson_integral_max = '
                        '{ x_m_s = 1e-5, y_m_s = 1e-5, z_m_s = 1e-5 }\n', "")
    _refused(text + "\n" + table, "twice")


def test_duplicate_sensors_in_code_are_a_model_error_not_a_python_control_crash():
    from fpcontrol.plant.linearization import linearize

    d = load_design(TABLE1)
    with pytest.raises(ModelError, match="more than once"):
        linearize(d, sensors=["x", "x"])


@pytest.mark.parametrize("name", ["../x", "/abs/dir", ".hidden", "a/b", "", "-rf", "ré", "x" * 65])
def test_a_design_name_that_is_not_a_plain_label_is_refused(name):
    why = "at most 64 characters" if len(name) > 64 else "names reports/<name>/"
    _refused(GOOD.replace('name = "zhu2018_table1"', f"name = {json.dumps(name)}"), "h.toml: name = ", why)


def test_control_characters_in_labels_are_refused():
    _refused(GOOD.replace('name = "m1"', 'name = "m\\u001b[31m1"'), "U+001B")
    _refused(GOOD.replace("description = ", 'description = "\\u0000" #'), "U+0000")
    _refused(GOOD.replace('name = "sc1"', 'name = "s\\uFFFE"'), "U+FFFE")


def test_the_default_report_folder_never_leaves_reports(tmp_path, monkeypatch):
    from fpcontrol.report.render import default_report_dir

    d = load_design(TABLE1)
    monkeypatch.chdir(tmp_path)
    assert default_report_dir(d) == Path("reports") / "zhu2018_table1"
    for bad in ("../x", "/abs/dir", ".."):  # a design built in code may carry any name
        with pytest.raises(ReportError, match="give --out DIR"):
            default_report_dir(Design.from_interface(d.interface, name=bad))
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports" / "zhu2018_table1").symlink_to(outside)
    with pytest.raises(ReportError, match="outside reports/"):
        default_report_dir(d)


def test_a_file_name_that_is_not_a_label_gives_the_default_name(tmp_path):
    path = tmp_path / "my design (v2).toml"
    path.write_text(GOOD.replace('name = "zhu2018_table1"\n', ""))
    assert load_design(path).name == "design"
    path = tmp_path / "plain-name.toml"
    path.write_text(GOOD.replace('name = "zhu2018_table1"\n', ""))
    assert load_design(path).name == "plain-name"


# ---------------------------------------------------------------------------- one magnet, two planes
def test_one_magnet_over_two_superconductors_in_casadi(tmp_path, capsys):
    """The 1x1 per-magnet CasADi expression, indexed by a list, came back as a row and met
    a column: 'Dimension mismatch 1x2 vs 2x1' broke simulate, verify and linearize --method
    casadi on this valid, physical design."""
    from fpcontrol.plant.linearization import linearize

    d = load_design(CORNER)
    assert len(d.interface.magnets) == 1 and len(d.interface.superconductors) == 2
    closed, ad = linearize(d), linearize(d, method="casadi")
    # AD and the closed form of the same Jacobians: round-off of stiffnesses ~1e3 N/m only
    np.testing.assert_allclose(ad.A, closed.A, rtol=1e-9, atol=1e-9 * np.abs(closed.A).max())
    np.testing.assert_allclose(ad.B, closed.B, rtol=1e-9, atol=1e-12)
    out = tmp_path / "corner.csv"
    assert main(["simulate", str(CORNER), "--duration", "0.05", "--initial-offset", "0.02", "0", "0",
                 "--out", str(out)]) == 0
    assert len(out.read_text().splitlines()) == 52  # header + 51 samples at 1 ms
    assert main(["verify", str(CORNER)]) == 0  # the nominal nonlinear run, judged
    assert "PASS: 15 of 15" in capsys.readouterr().out


def test_nmpc_builds_on_one_magnet_over_two_superconductors():
    from fpcontrol.controllers.synthesis import synthesize

    cs = synthesize(load_design(CORNER), mpc=False, nmpc=True)
    assert "nmpc" in cs


# ---------------------------------------------------------------------------- silent nonsense
@pytest.mark.parametrize(("old", "new", "needle"), [
    ("mass_kg = 0.0272", "mass_kg = 1e-300", "[body] mass_kg = 1e-300 is out of range"),
    ("mass_kg = 0.0272", "mass_kg = 5e-324", "in [1e-06, 1e+09] kg"),
    ("inertia_kg_m2 = [3.948e-6, 3.948e-6, 3.948e-6]", "inertia_kg_m2 = [1e-300, 1e-300, 1e-300]",
     "principal moments"),
    ("inertia_kg_m2 = [3.948e-6, 3.948e-6, 3.948e-6]", "inertia_kg_m2 = [1e-6, 1e-6, 3e-6]",
     "exceeds the sum of the other two"),
    ("moment_Am2 = 0.8815", "moment_Am2 = 1e30", "out of range"),
    ("force_limit_N = [0.05, 0.05, 0.05]", "force_limit_N = [0.05, 1e8, 0.05]", "within ±1e+06 N"),
    ("sample_time_s = 0.001", "sample_time_s = 1e-300", "must be in [1e-06, 10] s"),
])
def test_physical_inputs_outside_their_range_are_refused(old, new, needle):
    # mass 1e-300 loaded and linearize printed inf/NaN with exit 0; 5e-324 raised LinAlgError
    assert old in GOOD
    _refused(GOOD.replace(old, new), needle)


def test_linearize_refuses_a_non_finite_model(monkeypatch):
    """The last line of defence behind the ranges: inf or NaN in A, B or the discrete model
    is a ModelError, never a result."""
    from fpcontrol.plant import linearization

    d = load_design(TABLE1)
    real = linearization.state_matrices

    def overflowing(*a, **k):
        A, B = real(*a, **k)
        B = B.copy()
        B[3, 0] = np.inf
        return A, B

    monkeypatch.setattr(linearization, "state_matrices", overflowing)
    with pytest.raises(ModelError, match=r"the linear model is not finite \(B hold"):
        linearization.linearize(d)


@pytest.mark.parametrize("design", sorted((ROOT / "designs").glob("*.toml")) + [CORNER],
                         ids=lambda p: p.stem)
@pytest.mark.parametrize("command", ["linearize", "modes"])
def test_json_output_is_strict_json(design, command, capsys):
    # linearize --json printed bare NaN tokens: JSON parsers refuse them
    assert main([command, str(design), "--json"]) == 0

    def no_constants(token):
        raise AssertionError(f"non-JSON token {token}")

    json.loads(capsys.readouterr().out, parse_constant=no_constants)


# ---------------------------------------------------------------------------- upper bounds
@pytest.mark.parametrize(("old", "new", "needle"), [
    ('horizon = 20\nsolver = "osqp"', 'horizon = 1000000\nsolver = "osqp"', f"<= {MAX_MPC_HORIZON}"),
    ('horizon = 20\nsolver = "rti"', 'horizon = 1000000\nsolver = "rti"', f"<= {MAX_NMPC_HORIZON}"),
    ("runs = 100", "runs = 1000000000000", f"<= {MAX_RUNS}"),
    ("duration_s = 2.0", "duration_s = 1e7", "<= 3600 s"),
    ("duration_s = 2.0", "duration_s = 3000.0", f"at most {MAX_RUN_SAMPLES} per run"),
    ("delay_samples = 1", "delay_samples = 1000", "<= 100"),
])
def test_sizes_and_counts_have_a_stated_maximum(old, new, needle):
    # MPC horizon 1e6 asked for a 524 TiB allocation; NMPC 1e6 ran for minutes
    assert old in GOOD
    _refused(GOOD.replace(old, new), needle)


@pytest.mark.parametrize(("args", "needle"), [
    (["--duration", "1e7"], "--duration = 1e+07 must be > 0 and <= 3600 s"),
    (["--duration", "1e308"], "--duration = 1e+308"),
    (["--duration", "inf"], "must be finite"),
    (["--duration", "1", "--sample-time", "1e-300"], "--sample-time = 1e-300 must be in"),
    (["--duration", "1", "--sample-time", "1e-9"], "--sample-time = 1e-09 must be in"),
    (["--duration", "3600"], "--allow-large"),
    (["--duration", "1", "--initial-offset", "0", "0", "1e308"], "--initial-offset"),
    (["--duration", "1", "--initial-rotation", "0", "1e9", "0"], "--initial-rotation"),
])
def test_simulate_refuses_out_of_range_arguments_up_front(args, needle, tmp_path, capsys, monkeypatch):
    # 1e7 s asked for 74.5 GiB, 1e308 raised OverflowError, 1e-300 ValueError, 1e308 mm hung
    from fpcontrol.commands import simulate as cmd

    monkeypatch.setattr(cmd, "simulate", lambda *a, **k: pytest.fail("integrated before refusing"))
    line = _one_line_error(capsys, 2, ["simulate", str(TABLE1), *args, "--out", str(tmp_path / "o.csv")])
    assert needle in line
    assert list(tmp_path.iterdir()) == []


def test_allow_large_lifts_the_row_estimate_only():
    from fpcontrol.commands.simulate import check_arguments

    ns = argparse.Namespace(duration=3600.0, sample_time=1e-3, offset=(0, 0, 0), rotation=(0, 0, 0),
                            out="x.csv", allow_large=True)
    assert check_arguments(ns) > MAX_CSV_ROWS
    ns.duration = 1e7
    with pytest.raises(DesignError, match="<= 3600 s"):
        check_arguments(ns)


@pytest.mark.parametrize("command", ["verify", "check", "report"])
def test_run_counts_have_a_stated_maximum(command, capsys):
    line = _one_line_error(capsys, 2, [command, str(TABLE1), "--runs", str(MAX_RUNS + 1)])
    assert f"--runs = {MAX_RUNS + 1} must be in" in line
    assert main([command, str(TABLE1), "--runs", "1e9"]) == 2  # not an integer: argparse usage
    assert "invalid int value" in capsys.readouterr().err


def test_monte_carlo_runs_in_code_have_the_same_maximum():
    from fpcontrol.controllers.synthesis import synthesize
    from fpcontrol.verify.montecarlo import run_monte_carlo

    d = load_design(TABLE1)
    cs = synthesize(d, mpc=False, nmpc=False)
    with pytest.raises(DesignError, match="runs = 0 must be in"):
        run_monte_carlo(d, cs.plant, cs["dlqr"], d.requirements, d.uncertainty, runs=0)


# ---------------------------------------------------------------------------- messages
def test_a_100000_entry_array_gives_a_short_message():
    # the message was 500 KB long
    msg = _refused(GOOD.replace("position_m = [0.0, 0.0, 0.01]",
                                "position_m = [" + ", ".join(["1.0"] * 100_000) + "]"),
                   "(100000 entries)", "must have 3 entries, not 100000")
    assert len(msg) < 200


def test_long_keys_strings_and_key_lists_give_short_messages():
    _refused(GOOD.replace("[body]", "[body]\n" + "k" * 10_000 + " = 1"), "unknown key", "(10000 characters)")
    _refused(GOOD.replace('name = "m1"', 'name = "' + "m" * 5000 + '"'), "at most 64 characters")
    msg = _refused(GOOD.replace("[requirements]", "[requirements]\nbogus = 1"), "designs/README.md")
    assert "(24 in all" in msg or "in all, designs/README.md" in msg


# ---------------------------------------------------------------------------- limits, documented
def test_the_limits_are_documented_as_the_code_has_them(capsys):
    from fpcontrol import _limits as L
    from fpcontrol.verify import sweep

    doc = (ROOT / "designs" / "README.md").read_text(encoding="utf-8")
    rows = (f"| `[control.mpc] horizon` | {L.MAX_MPC_HORIZON} |",
            f"| `[control.nmpc] horizon` | {L.MAX_NMPC_HORIZON} |",
            f"| `[requirements] delay_samples` | {L.MAX_DELAY_SAMPLES} |",
            f"| `[control.nmpc] integrator_steps` | {L.MAX_NMPC_INTEGRATOR_STEPS} |")
    for row in rows:
        assert row in doc, row
    texts = (("1 000 000 bytes", L.MAX_DESIGN_BYTES), ("nested at most 8 levels", L.MAX_NESTING),
             ("at most 32 `[[magnets]]`", L.MAX_MAGNETS),
             ("and 8 `[[superconductors]]`", L.MAX_SUPERCONDUCTORS),
             ("| 3600 s |", L.MAX_DURATION_S), ("| 1 000 000 |", L.MAX_RUN_SAMPLES),
             ("| 100 000 000 |", L.MAX_RUNS), ("| 2 000 000 unless `--allow-large` |", L.MAX_CSV_ROWS),
             ("`--workers` (verify, check, report, sweep) | 256 |", L.MAX_WORKERS),
             ("`--chunk` | 1 000 000 |", L.MAX_CHUNK),
             ("every `--param` N) | 100 000 |", sweep.MAX_POINTS),
             ("`sweep --param` | 200 characters |", sweep.MAX_PARAM_CHARS))
    for text, value in texts:
        assert text in doc and str(int(value)) in text.replace(" ", "").replace("`", ""), (text, value)
    for key in L.RANGES:
        assert f"`{key}`" in doc or key.endswith("damping_N_s_m") or key.endswith("damping_N_m_s_rad"), key
    for argv, needles in ((["simulate", "--help"], ("3600", "--allow-large", "2000000")),
                          (["verify", "--help"], (str(L.MAX_RUNS), "designs/README.md")),
                          (["check", "--help"], (str(L.MAX_RUNS),)),
                          (["report", "--help"], (str(L.MAX_RUNS),)),
                          (["sweep", "--help"], (str(sweep.MAX_POINTS), str(sweep.MAX_PARAM_CHARS),
                                                 str(L.MAX_WORKERS), str(L.MAX_CHUNK))),
                          (["--help"], ("Limits",))):
        assert main(argv) == 0
        out = " ".join(capsys.readouterr().out.split())
        for n in needles:
            assert n in out, (argv, n)


# ---------------------------------------------------------------------------- command line
@pytest.mark.slow
def test_check_runs_0_skips_the_monte_carlo(capsys):
    # IndexError in closedloop.py: check passed 0 runs on, verify treated 0 as skip
    assert main(["check", str(TABLE1), "--runs", "0"]) == 0
    out = capsys.readouterr().out
    assert "min_pass_rate_pct" not in out and "1 passed, 0 failed" in out


def test_unwritable_outputs_are_one_line_before_any_computation(tmp_path, capsys, monkeypatch):
    from fpcontrol.commands import simulate as cmd
    from fpcontrol.verify import gate

    monkeypatch.setattr(cmd, "simulate", lambda *a, **k: pytest.fail("integrated before refusing"))
    monkeypatch.setattr(gate, "verify_design", lambda *a, **k: pytest.fail("verified before refusing"))
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    line = _one_line_error(capsys, 2, ["simulate", str(TABLE1), "--duration", "0.01", "--out",
                                       str(blocker / "sub" / "o.csv")])
    assert "is not a directory" in line
    (tmp_path / "adir").mkdir()
    line = _one_line_error(capsys, 2, ["simulate", str(TABLE1), "--duration", "0.01", "--out",
                                       str(tmp_path / "adir")])
    assert "is a directory" in line
    for command in ("verify", "check"):
        line = _one_line_error(capsys, 2, [command, str(TABLE1), "--junit", str(blocker / "j.xml")])
        assert "j.xml: cannot be created" in line
        line = _one_line_error(capsys, 2, [command, str(TABLE1), "--junit", str(tmp_path / "adir")])
        assert "is a directory" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["adir", "afile"]
    assert list((tmp_path / "adir").iterdir()) == []


def test_a_directory_that_refuses_new_files_is_refused_before_any_computation(tmp_path, capsys,
                                                                             monkeypatch):
    """os.access answers from the permission bits, and for root always yes: /proc, a FUSE
    mount or a quota still refuse a new file. ``check --junit /proc/j.xml`` ran the whole gate
    (207 s under load) before its one-line error. The output path is now probed by creating
    (and removing) a staging entry before anything runs; nothing is left."""
    import errno

    from fpcontrol.commands import simulate as cmd
    from fpcontrol.verify import gate

    monkeypatch.setattr(cmd, "simulate", lambda *a, **k: pytest.fail("integrated before refusing"))
    monkeypatch.setattr(gate, "verify_design", lambda *a, **k: pytest.fail("verified before refusing"))
    monkeypatch.setattr(gate, "check_designs", lambda *a, **k: pytest.fail("checked before refusing"))
    locked = tmp_path / "locked"
    locked.mkdir()
    real_open = os.open

    def refusing_open(path, *a, **k):
        if Path(path).parent == locked:
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr(os, "open", refusing_open)
    targets = [locked / "o.x", locked / "new" / "deep" / "o.x"]
    if Path("/proc/self").is_dir():  # the real thing on Linux: root may "write" /proc by its bits
        targets.append(Path("/proc/fpcontrol-probe.x"))
    for target in targets:
        for argv in (["simulate", str(TABLE1), "--duration", "0.01", "--out", str(target)],
                     ["verify", str(TABLE1), "--junit", str(target)],
                     ["check", str(TABLE1), "--junit", str(target)]):
            line = _one_line_error(capsys, 2, argv)
            assert f"{target}: cannot be written (" in line, line
    assert list(locked.iterdir()) == []


@pytest.mark.parametrize("name", ["n" * 300, "n" * 230])
def test_an_output_name_too_long_for_the_system_is_one_line(name, tmp_path, capsys):
    # found by make fuzz: OSError [Errno 36] File name too long, a traceback
    for argv in (["simulate", str(TABLE1), "--duration", "0.01", "--out", str(tmp_path / name)],
                 ["verify", str(TABLE1), "--junit", str(tmp_path / name)],
                 ["report", str(TABLE1), "--html-only", "--out", str(tmp_path / name)]):
        line = _one_line_error(capsys, 2, argv)
        assert "cannot be written (File name too long)" in line or "bytes long, at most 200" in line
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("out", [".", "..", "sub/.."])
def test_a_report_directory_must_have_a_name_of_its_own(out, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    line = _one_line_error(capsys, 2, ["report", str(TABLE1), "--html-only", "--out", out])
    assert "names no directory of its own" in line


def test_an_unwritable_default_report_folder_is_one_line(tmp_path, capsys, monkeypatch):
    import fpcontrol.report as report_pkg

    monkeypatch.setattr(report_pkg, "collect_report", lambda *a, **k: pytest.fail("computed first"))
    monkeypatch.chdir(tmp_path)
    (tmp_path / "reports").write_text("a file where the folder should be")
    line = _one_line_error(capsys, 2, ["report", str(TABLE1), "--html-only"])
    assert "reports/zhu2018_table1: cannot be created (reports is not a directory)" in line


def test_write_errors_at_the_end_are_one_line_and_leave_nothing(tmp_path):
    from fpcontrol.plant.simulation import simulate, write_csv

    d = load_design(TABLE1)
    traj = simulate(d.interface, d.initial_state, 0.002)
    target = tmp_path / "exists_as_dir"
    target.mkdir()
    with pytest.raises(OutputError, match="is a directory"):
        write_csv(traj, target)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exists_as_dir"]  # no X.part left
    path = write_csv(traj, tmp_path / "ok.csv")
    assert path.read_text().count("\n") == 4  # header + 3 samples
    assert sorted(p.name for p in tmp_path.iterdir()) == ["exists_as_dir", "ok.csv"]


def _fpcontrol_command() -> list[str]:
    script = Path(sys.executable).with_name("fpcontrol")
    return [str(script)] if script.exists() else [sys.executable, "-m", "fpcontrol.cli"]


def test_the_command_line_module_imports_nothing_outside_its_interrupt_guard():
    """Ctrl-C lands wherever the interpreter is: the entry point imports ``fpcontrol.cli``
    before ``main`` can catch anything, so that import must be near-instant. After the stage
    log came, ``logging`` imported there and a SIGINT 0.15 s in printed a traceback from
    ``tokenize``; now argparse, logging and the numerical stack import inside ``main``."""
    code = ("import sys; before = set(sys.modules); import fpcontrol.cli; "
            "print(' '.join(sorted(set(sys.modules) - before)))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    loaded = set(r.stdout.split())
    heavy = {"argparse", "logging", "numpy", "argcomplete", "tokenize", "re", "fpcontrol._progress"}
    assert not loaded & heavy, sorted(loaded & heavy)


def test_ctrl_c_during_the_imports_prints_no_traceback():
    """SIGINT during the first seconds (the scientific stack importing) printed a
    KeyboardInterrupt traceback. Interrupted at several moments, fpcontrol says
    'interrupted' in one line and exits 130."""
    interrupted = 0
    # from 0.3 s on: earlier, a loaded machine may still be starting the interpreter itself
    # (site, the console script's one import line), which no program can guard; that import
    # line is kept near-instant by the test above
    for delay in (0.3, 0.6, 1.0, 1.5):
        proc = subprocess.Popen([*_fpcontrol_command(), "modes", str(TABLE1)], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                preexec_fn=default_sigint)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=120)
        assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
        if proc.returncode == 130:
            interrupted += 1
            assert err.strip() in ("fpcontrol: interrupted", "fpcontrol modes: interrupted"), err
        else:
            assert proc.returncode == 0, err  # it finished before the signal came
    assert interrupted >= 2  # the first delays fall inside the imports on any machine


# ---------------------------------------------------------------------------- output safety
_KILLED_WRITER = """
import os, signal, sys
from pathlib import Path
from fpcontrol import _files
from fpcontrol.errors import ReportError, OutputError
kind, target = sys.argv[1], Path(sys.argv[2])
if kind == "directory":
    with _files.staged_directory(target, ["a.txt", "b.txt"], ReportError) as tmp:
        (tmp / "a.txt").write_text("new")
        os.kill(os.getpid(), signal.SIGKILL)
elif kind == "file":
    with _files.atomic_file(target, OutputError) as tmp:
        tmp.write_text("half")
        os.kill(os.getpid(), signal.SIGKILL)
elif kind == "between-renames":  # no atomic exchange: killed after the old target moved aside
    _files._EXCHANGE = None
    real = os.rename
    def rename(a, b):
        real(a, b)
        if ".old-" in str(b):
            os.kill(os.getpid(), signal.SIGKILL)
    os.rename = rename
    with _files.staged_directory(target, ["a.txt", "b.txt"], ReportError) as tmp:
        (tmp / "a.txt").write_text("new")
        (tmp / "b.txt").write_text("new")
"""


def _killed(kind: str, target: Path) -> None:
    r = subprocess.run([sys.executable, "-c", _KILLED_WRITER, kind, str(target)], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == -signal.SIGKILL, r.stderr


def _pair(d: Path) -> dict:
    return {p.name: p.read_text() for p in sorted(d.iterdir())}


def test_sigkill_debris_is_cleaned_by_the_next_run(tmp_path):
    target = tmp_path / "rep"
    _killed("directory", target)
    debris = [p.name for p in tmp_path.iterdir()]
    assert len(debris) == 1 and debris[0].startswith(".rep.tmp-")  # what a killed run leaves
    with _files.staged_directory(target, ["a.txt", "b.txt"], ReportError) as tmp:
        (tmp / "a.txt").write_text("1")
        (tmp / "b.txt").write_text("1")
    assert [p.name for p in tmp_path.iterdir()] == ["rep"]
    csv = tmp_path / "out.csv"
    _killed("file", csv)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out.csv.tmp-")]
    with _files.atomic_file(csv, OutputError) as tmp:
        tmp.write_text("whole")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv", "rep"] and csv.read_text() == "whole"


def test_a_live_writers_staging_is_left_alone(tmp_path):
    busy = tmp_path / f".rep.tmp-{os.getppid()}-abcd"  # owned by a live process (our parent)
    busy.mkdir()
    with _files.staged_directory(tmp_path / "rep", ["a.txt"], ReportError) as tmp:
        (tmp / "a.txt").write_text("1")
    assert busy.is_dir()


def test_a_report_directory_is_published_as_one_unit(tmp_path, monkeypatch):
    target = tmp_path / "rep"
    target.mkdir()
    (target / "a.txt").write_text("old")
    (target / "b.txt").write_text("old")

    def per_file(*a, **k):
        raise AssertionError("a file-by-file replace: a kill between two of them mixes two runs")

    monkeypatch.setattr(os, "replace", per_file)
    with _files.staged_directory(target, ["a.txt", "b.txt"], ReportError) as tmp:
        (tmp / "a.txt").write_text("new")
        (tmp / "b.txt").write_text("new")
    assert _pair(target) == {"a.txt": "new", "b.txt": "new"}
    assert [p.name for p in tmp_path.iterdir()] == ["rep"]


def test_a_kill_between_the_two_renames_is_repaired_by_the_next_run(tmp_path):
    target = tmp_path / "rep"
    target.mkdir()
    (target / "a.txt").write_text("old")
    (target / "b.txt").write_text("old")
    _killed("between-renames", target)
    assert not target.exists()  # the old pair was renamed aside, the new one not yet in place
    _files.clean_stale(tmp_path, "rep")  # what every writer does first
    assert _pair(target) == {"a.txt": "old", "b.txt": "old"}  # the old pair, whole
    assert [p.name for p in tmp_path.iterdir()] == ["rep"]


def test_a_directory_with_other_files_is_not_replaced(tmp_path):
    target = tmp_path / "rep"
    target.mkdir()
    (target / "notes.txt").write_text("mine")
    with pytest.raises(ReportError, match=r"holds files other than .*notes.txt"):
        with _files.staged_directory(target, ["a.txt"], ReportError) as tmp:
            (tmp / "a.txt").write_text("1")
    assert _pair(target) == {"notes.txt": "mine"}


# ---------------------------------------------------------------------------- JUnit
HOSTILE = ("esc\x1b[31m", "bel\x07", "nc\ufffe", "nc\uffff", "nul\x00")


def test_junit_is_well_formed_for_hostile_names(tmp_path):
    from fpcontrol.verify.gate import Verdict, write_junit
    from fpcontrol.verify.requirements import RequirementResult

    verdicts = [Verdict(design=h, source=f"/x/{h}.toml", controller="dlqr", results=[
        RequirementResult(name=f"req{h}", measured=2.0, threshold=1.0, unit="1", comparison="max",
                          passed=False, detail=f"detail {h}")]) for h in HOSTILE]
    out = write_junit(verdicts, tmp_path / "j.xml", errors=[(f"f{h}.toml", f"bad {h}") for h in HOSTILE])
    root = ET.parse(out).getroot()  # raised ParseError on NUL, ESC, BEL, U+FFFE, U+FFFF
    names = [s.get("name") for s in root.findall("testsuite")]
    assert names[:2] == ["esc\\x1b[31m", "bel\\x07"] and "nc\\ufffe" in names and "nul\\x00" in names
    assert root.get("failures") == "5" and root.get("errors") == "5"


@pytest.mark.slow
def test_check_and_verify_write_well_formed_junit_for_hostile_file_names(tmp_path, capsys):
    bad = []
    for h in HOSTILE[:4]:  # a file name cannot hold NUL
        p = tmp_path / f"bad{h}.toml"
        p.write_text("[body]\nmass_kg = 1.0\n")
        bad.append(str(p))
    junit = tmp_path / "check.xml"
    assert main(["check", *bad, "--junit", str(junit)]) == 2
    err = capsys.readouterr().err
    assert "\x1b" not in err and "\x07" not in err  # nor in the terminal
    root = ET.parse(junit).getroot()
    assert len(root.findall("testsuite/testcase/error")) == 4
    good = tmp_path / "t\x1b[0m\x07.toml"
    good.write_text(GOOD)
    junit = tmp_path / "verify.xml"
    assert main(["verify", str(good), "--runs", "0", "--junit", str(junit)]) == 0
    prop = ET.parse(junit).getroot().find("testsuite/properties/property")
    assert prop.get("value").endswith("t\\x1b[0m\\x07.toml")


def test_fpcontrol_errors_are_what_the_fuzz_test_accepts():
    assert issubclass(OutputError, FPControlError) and issubclass(ReportError, FPControlError)


def _count_chunk(payload, start, stop, progress=None):
    return {"item": np.arange(start, stop)}


@pytest.mark.parametrize(
    "manifest, needle",
    [
        (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
        (b"\xff\xfe not utf-8", "unreadable"),
        (b'{"format": "fpcontrol-campaign/1", "identity": 5, "created": "x"}', "no valid identity"),
        (b'{"format": "fpcontrol-campaign/1", "identity": {}}', "no valid created"),
        (b'{"format": "fpcontrol-campaign/1", "identity": [], "created": 1}', "identity, created"),
        (b'{"format": "fpcontrol-campaign/1", "identity": {}, "created": "x", "chunk_size": 1e999}',
         "holds another campaign"),
        (b" " * 1_000_001, "larger than"),
        (b"null", "is not an fpcontrol-campaign/1 manifest"),
    ],
)
def test_a_hostile_store_manifest_is_one_line(manifest, needle, tmp_path):
    """A damaged or foreign --store manifest: deep nesting (RecursionError), wrong types
    (TypeError, KeyError) and size are refused with one CampaignError line, not a traceback."""
    from fpcontrol.errors import CampaignError
    from fpcontrol.verify.campaign import Campaign, CampaignStore
    from fpcontrol.verify.montecarlo import _stored_chunk_size

    store = tmp_path / "s"
    store.mkdir()
    (store / "manifest.json").write_bytes(manifest)
    assert _stored_chunk_size(store) is None  # and it does not raise either
    camp = Campaign(kind="count", label="count", chunk_fn=_count_chunk, payload=None, size=3,
                    chunk_size=3, identity={})
    with pytest.raises(CampaignError) as exc:
        CampaignStore(store, camp)
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg and len(msg) < MESSAGE_LIMIT, msg


@pytest.mark.parametrize(
    "spec, needle",
    [
        ("a" * 400 + "=1:2:2", "at most 200 printable characters"),  # found by make fuzz: a 900-char line
        ("body.mass_kg=1:2:2\x1b[31m", "at most 200 printable characters"),
        ("description=1:2:2", "characters)), not a number"),  # a 3411-character string, shortened
        ("many.k=1:2:2", "... (300 keys)"),
        ("body.mass_kg=0.5:2:1", "N = 1 needs START = STOP"),
    ],
)
def test_sweep_parameter_messages_are_one_short_line(spec, needle, tmp_path, capsys):
    many = "\n[many]\n" + "".join(f"key_number_{i:04d} = 1.0\n" for i in range(300))
    text = GOOD.replace('description = "', 'description = "' + "long words " * 300, 1) + many
    assert "long words" in text
    design = tmp_path / "d.toml"
    design.write_text(text, encoding="utf-8")
    msg = _one_line_error(capsys, 2, ["sweep", str(design), "--param", spec, "--out", str(tmp_path / "o")])
    assert needle in msg, msg


def test_a_free_target_off_its_orbit_is_refused_in_one_short_line(tmp_path, capsys):
    """Found by make fuzz (case 4612 of seed 20): the target 1 km off the reference orbit
    has no rest state; the explanation was 326 characters."""
    text = (ROOT / "designs" / "cubesat_free_target.toml").read_text(encoding="utf-8")
    hostile = text.replace("position_m = [0.0, 0.0, 0.0]\nquaternion_xyzw", "position_m = [1_000, 0.0, 0.0]\n"
                           "quaternion_xyzw", 1)
    assert hostile != text
    design = tmp_path / "off_orbit.toml"
    design.write_text(hostile, encoding="utf-8")
    msg = _one_line_error(capsys, 2, ["linearize", str(design)])
    assert "no rest state of the pair" in msg, msg
