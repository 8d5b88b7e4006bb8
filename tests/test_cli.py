"""The fpcontrol command line: exit codes, one-line errors, CSV output."""

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fpcontrol.cli import main
from fpcontrol.commands import COMMANDS
from fpcontrol.plant.simulation import csv_header

ROOT = Path(__file__).resolve().parents[1]
TABLE1 = ROOT / "designs" / "zhu2018_table1.toml"


def _run(*args):
    return subprocess.run([sys.executable, "-m", "fpcontrol.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)


@pytest.mark.parametrize("command", COMMANDS)
def test_every_subcommand_has_help(command, capsys):
    assert main([command, "--help"]) == 0
    assert "usage: fpcontrol" in capsys.readouterr().out


def test_top_level_help_and_unknown_command(capsys):
    assert main(["--help"]) == 0
    assert main(["frobnicate"]) == 2


def test_simulate_writes_csv(tmp_path):
    out = tmp_path / "run.csv"
    r = _run("simulate", str(TABLE1), "--duration", "0.5", "--out", str(out),
             "--initial-offset", "0", "0", "0.1")
    assert r.returncode == 0, r.stderr
    with out.open() as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == csv_header()
    assert rows[0][:4] == ["time_s", "x_m", "y_m", "z_m"] and "omega_z_rad_s" in rows[0]
    data = np.array(rows[1:], dtype=float)
    assert data.shape == (501, 14)
    np.testing.assert_allclose(data[-1, 0], 0.5)
    # a 0.1 mm z offset oscillates about the field-cooled height at the 146 rad/s mode
    z = data[:, 3]
    assert z.max() == pytest.approx(0.0101, abs=1e-9) and z.min() < 0.01
    np.testing.assert_allclose(np.linalg.norm(data[:, 7:11], axis=1), 1.0, atol=1e-9)


def test_bad_design_gives_one_line_and_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(TABLE1.read_text().replace("mass_kg = 0.0272", "mass_kg = -3"))
    r = _run("simulate", str(bad), "--duration", "0.1", "--out", str(tmp_path / "x.csv"))
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "[body] mass_kg = -3.0 must be > 0" in lines[0] and str(bad) in lines[0]
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "x.csv").exists()


def test_offset_into_the_superconductor_is_bad_input(tmp_path, capsys):
    code = main(["simulate", str(TABLE1), "--duration", "0.1", "--out", str(tmp_path / "x.csv"),
                 "--initial-offset", "0", "0", "-15"])
    assert code == 2
    assert "must stay in front" in capsys.readouterr().err
