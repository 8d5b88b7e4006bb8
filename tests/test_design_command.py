"""``fpcontrol design DESIGN --out DIR`` and the Python design script in designs/."""

from __future__ import annotations

import json
import runpy
import sys

import numpy as np
import pytest
from conftest import DESIGNS, ROOT

from fpcontrol.cli import main
from fpcontrol.design import load_design
from fpcontrol.plant.linearization import linearize

TABLE1 = next(p for p in DESIGNS if p.stem == "zhu2018_table1")
SCRIPT = ROOT / "designs" / "design_script_lqr_vs_mpc.py"


def test_design_command_writes_the_export_and_prints_poles(tmp_path, capsys):
    out = tmp_path / "table1"
    rc = main(["design", str(TABLE1), "--out", str(out), "--no-mpc"])
    text = capsys.readouterr().out
    assert rc == 0
    assert "dlqr: discrete LQR" in text and "closed-loop poles" in text
    assert "wn_rad_s" in text and "damping" in text
    # the versioned export directory (docs/export.md): the design's text and a .mat copy too
    assert sorted(p.name for p in out.iterdir()) == [
        "controllers.json", "controllers.mat", "controllers.npz", "design.toml", "plant.json", "plant.npz"]
    doc = json.loads((out / "controllers.json").read_text())
    assert doc["design"] == "zhu2018_table1" and doc["sample_time_s"] == 0.001
    plant = np.load(out / "plant.npz")
    np.testing.assert_array_equal(plant["A"], linearize(load_design(TABLE1)).A)
    # every printed discrete pole is inside the unit circle
    K = np.load(out / "controllers.npz")["dlqr/K"]
    eig = np.linalg.eigvals(plant["Ad"] - plant["Bd"] @ K)
    assert np.abs(eig).max() < 1.0


def test_design_command_prints_without_out(capsys):
    assert main(["design", str(TABLE1), "--no-mpc"]) == 0
    assert "wrote" not in capsys.readouterr().out


def _bad(tmp_path, old, new, name="bad.toml"):
    text = TABLE1.read_text()
    assert old in text
    p = tmp_path / name
    p.write_text(text.replace(old, new))
    return p


@pytest.mark.parametrize(
    ("old", "new", "expect"),
    [
        ("sample_time_s = 0.001", "sample_time_s = 0.01", "[control] sample_time_s = 0.01 is too long"),
        ("torque_limit_N_m = [2e-4, 2e-4, 2e-4]", "torque_limit_N_m = [2e-4, 2e-4, 0.0]",
         "the theta_z/omega_z mode (eigenvalue 0 1/s) is not controllable"),
        ("[control.lqi]\n", "[control.lqi]\nbogus = 1\n", "[control.lqi] unknown key 'bogus'"),
    ],
    ids=["sample_time", "uncontrollable_theta_z", "unknown_key"],
)
def test_bad_input_one_line_exit_2(tmp_path, capsys, old, new, expect):
    p = _bad(tmp_path, old, new)
    rc = main(["design", str(p), "--out", str(tmp_path / "out"), "--no-mpc"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "Traceback" not in err
    assert str(p) in err and expect in err
    assert not (tmp_path / "out").exists()


def test_out_is_a_file_is_exit_2(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("")
    assert main(["design", str(TABLE1), "--out", str(f), "--no-mpc"]) == 2
    assert "is a file" in capsys.readouterr().err


def test_design_script_runs_headless(tmp_path, monkeypatch, capsys):
    """The Python design script builds the design in code, synthesizes LQR and MPC, flies
    both on the linear plant and writes its plot (matplotlib Agg)."""
    png = tmp_path / "cmp.png"
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setattr(sys, "argv", [str(SCRIPT), "--out", str(png), "--steps", "120"])
    with pytest.raises(SystemExit) as e:
        runpy.run_path(str(SCRIPT), run_name="__main__")
    assert e.value.code == 0
    text = capsys.readouterr().out
    assert "dlqr" in text and "Riccati residual" in text
    assert ("mpc" in text) or ("dlqi" in text)
    assert png.stat().st_size > 0
