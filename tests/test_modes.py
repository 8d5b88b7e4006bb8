"""Modal analysis: frequencies, damping, rigid-body modes, names, CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from _linear_cases import ZHU_MASS_KG, grid, zhu2018

from fpcontrol.cli import main
from fpcontrol.plant.linearization import linearize
from fpcontrol.plant.modes import modal_analysis

DESIGN = Path(__file__).resolve().parents[1] / "designs" / "zhu2018_table1.toml"


def test_zhu2018_modes_physical():
    ma = modal_analysis(linearize(zhu2018()))
    assert len(ma.modes) == 12 and ma.states[0] == "x"
    assert ma.n_rigid_body == 2  # the spin about the magnet axis: a double zero
    rigid = [m for m in ma.modes if m.rigid_body]
    assert all("theta_z" in m.dominant_states or "omega_z" in m.dominant_states for m in rigid)
    f = ma.distinct_frequencies_rad_s()
    assert len(f) == 3 and abs(f[0] - 146.376) < 0.1  # Table II z mode
    top = ma.modes[0]
    assert set(top.dominant_states) <= {"vz", "z"}  # Table II: "ṙ_z, r_z"
    np.testing.assert_allclose(top.frequency_Hz, top.frequency_rad_s / (2 * np.pi), rtol=1e-15)
    # undamped: every damping ratio is zero to round-off
    assert max(abs(m.damping_ratio) for m in ma.modes if not m.rigid_body) < 1e-12


def test_zhu2018_modes_authors_convention_lists_table2():
    ma = modal_analysis(linearize(zhu2018(), convention="zhu2018"))
    np.testing.assert_allclose(ma.distinct_frequencies_rad_s(), [146.376, 108.508, 37.402],
                               atol=0.1)  # Zhu & Peck 2018 Table II
    assert ma.convention == "zhu2018"


def test_damping_ratio_of_the_z_mode_matches_the_oscillator_formula():
    c = 0.05  # N*s/m
    ma = modal_analysis(linearize(zhu2018(translational_damping=c)))
    z_mode = max((m for m in ma.modes if "vz" in m.dominant_states),
                 key=lambda m: m.frequency_rad_s)
    k = 582.78169  # N/m, K_zz of the Table I design (docs/linearization.md)
    zeta = c / (2.0 * np.sqrt(k * ZHU_MASS_KG))
    assert abs(z_mode.damping_ratio - zeta) < 1e-6  # K_zz quoted to 8 digits


def test_general_design_has_no_rigid_modes():
    ma = modal_analysis(linearize(grid(2, 2)))
    assert ma.n_rigid_body == 0
    assert np.all(ma.frequencies_rad_s > 0)


def test_cli_modes_json(capsys):
    assert main(["modes", str(DESIGN), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out["modes"]) == 12
    assert sum(m["rigid_body"] for m in out["modes"]) == 2
    assert abs(out["modes"][0]["frequency_rad_s"] - 146.376) < 0.1
    assert main(["modes", str(DESIGN)]) == 0
    text = capsys.readouterr().out
    assert "rigid-body" in text and "freq rad/s" in text
