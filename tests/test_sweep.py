"""fpcontrol sweep: TOML-path parameters, a table per point, invalid points kept, bad input."""

import csv
import tomllib

import numpy as np
import pyarrow.parquet as pq
import pytest
from conftest import ROOT

from fpcontrol.cli import main
from fpcontrol.design import load_design
from fpcontrol.errors import CampaignError
from fpcontrol.plant.equilibrium import find_equilibrium
from fpcontrol.plant.linearization import linearize
from fpcontrol.plant.modes import modal_analysis
from fpcontrol.verify.sweep import parse_parameter

TABLE1 = ROOT / "designs" / "zhu2018_table1.toml"
DATA = tomllib.loads(TABLE1.read_text())


def test_parameters_by_toml_path():
    p = parse_parameter("field_cooling.position_m[2]=0.005:0.02:16", DATA, "t.toml")
    assert p.path == ("field_cooling", "position_m", 2) and p.values.size == 16
    assert p.values[0] == 0.005 and p.values[-1] == 0.02
    q = parse_parameter("magnets[0].moment_Am2=0.5:1.0:3", DATA)
    np.testing.assert_array_equal(q.values, [0.5, 0.75, 1.0])
    h = parse_parameter("control.mpc.horizon=10:30:3", DATA)
    assert h.integer and h.values.tolist() == [10, 20, 30]


@pytest.mark.parametrize("spec, message", [
    ("field_cooling.positon_m[2]=0:1:2", r"has no key field_cooling.positon_m \(keys of field_cooling: "
                                         r"position_m, quaternion_xyzw\)"),
    ("magnets[0].surface_field_T=0.1:0.2:2", r"has no key magnets\[0\]\.surface_field_T"),
    ("magnets[3].moment_Am2=0:1:2", r"magnets has 1 entries, index 3 is out of range"),
    ("control.mpc.solver=0:1:2", r"is a string \('osqp'\), not a number"),
    ("field_cooling.position_m=0:1:2", "is an array of 3; pick one element"),
    ("field_cooling.position_m[2]=0.01:0.02:0", "empty range"),
    ("field_cooling.position_m[2]=0.01:0.02", "START:STOP:N"),
    ("field_cooling.position_m[2]=a:0.02:3", "START and STOP must be numbers"),
    ("field_cooling.position_m[2]", "expected KEY=START:STOP:N"),
    ("control.mpc.horizon=10:20:4", "is an integer"),
])
def test_bad_parameters_name_key_and_what_is_allowed(spec, message):
    with pytest.raises(CampaignError, match=message):
        parse_parameter(spec, DATA, "t.toml")


def test_cli_bad_sweep_exit_2(capsys, tmp_path):
    rc = main(["sweep", str(TABLE1), "--param", "body.mass_kg=1:2:0", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "empty range" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_sweep_table_plots_and_invalid_point(tmp_path, capsys):
    out = tmp_path / "sw"
    rc = main(["sweep", str(TABLE1), "--param", "field_cooling.position_m[2]=0.005:0.01:2",
               "--scheduler", "in-process", "--out", str(out)])
    text = capsys.readouterr()
    assert rc == 0, text.err
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert [r["field_cooling.position_m[2]"] for r in rows] == ["0.005", "0.01"]
    bad, good = rows
    # 5 mm cooling height: the fastest mode outruns the 1 ms controller; recorded, not fatal
    assert bad["valid"] == "False" and "sample_time_s" in bad["reason"] and bad["mode1_Hz"] == ""
    assert good["valid"] == "True" and good["reason"] == ""
    assert "invalid: " in text.err and "sample_time_s" in text.err
    # the valid point is the design file itself: its modes from the plant pipeline directly
    d = load_design(TABLE1)
    ma = modal_analysis(linearize(d.interface, equilibrium=find_equilibrium(d.interface)))
    f = sorted(m.frequency_Hz for m in ma.modes if not m.rigid_body and m.eigenvalue.imag >= 0)
    got = [float(good[f"mode{j + 1}_Hz"]) for j in range(len(f))]
    np.testing.assert_allclose(got, f, rtol=1e-9)  # same computation, CSV round trip of 17 digits
    for col in ("stiffness_z_N_m", "envelope_5pct_z_mm", "gain_margin_dB", "phase_margin_deg",
                "equilibrium_z_mm", "disk_margin_1"):
        assert col in good and np.isfinite(float(good[col]))
    assert float(good["equilibrium_z_mm"]) == pytest.approx(10.0, abs=1e-9)  # no gravity: cooling pose
    t = pq.read_table(out / "sweep.parquet")
    assert t.num_rows == 2 and t.column("valid").to_pylist() == [False, True]
    assert (out / "sweep_field_cooling_position_m_2.png").stat().st_size > 1000
