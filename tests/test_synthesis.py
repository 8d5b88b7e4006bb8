"""synthesize(): every declared controller for every design, checks that need the plant,
the common step interface, and the JSON + npz export."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import DESIGNS
from helpers import six_inputs, table1

from fpcontrol import Design, load_design, loads_design
from fpcontrol.controllers import SolveStatus, StepResult
from fpcontrol.controllers.base import Controller
from fpcontrol.controllers.export import export_controllers
from fpcontrol.controllers.synthesis import (
    SAMPLES_PER_PERIOD,
    reference_state,
    synthesize,
)
from fpcontrol.design.control import ControlSettings, ReferenceSettings, WeightSettings
from fpcontrol.errors import DesignError, ExportError, SynthesisError

TABLE1 = next(p for p in DESIGNS if p.stem == "zhu2018_table1")


@pytest.fixture(scope="module")
def table1_set():
    return synthesize(load_design(TABLE1), mpc=False, nmpc=False)


def test_every_design_declares_controllers_and_lqr_lqi_synthesize(design_path):
    d = load_design(design_path)
    assert d.control.sample_time is not None
    assert d.control.weights.bryson_state_max, "every design declares [control.weights]"
    assert d.control.lqi is not None, "every design declares [control.lqi]"
    cs = synthesize(d, mpc=False, nmpc=False)
    for name in ("lqr", "dlqr", "lqi", "dlqi"):
        c = cs[name]
        assert isinstance(c, Controller)
        poles = c.poles
        assert (np.abs(poles).max() < 1.0) if c.discrete else (poles.real.max() < 0.0)
    if d.control.mpc is not None:
        assert any("MPC skipped on request" in n for n in cs.notes)


def test_lab_gravity_is_designed_about_the_sagged_equilibrium():
    d = load_design(next(p for p in DESIGNS if p.stem == "lab_gravity"))
    cs = synthesize(d, mpc=False, nmpc=False)
    sag = cs.plant.equilibrium.position - d.interface.fc_position
    assert sag[2] < -1e-5  # m: it sags below the field-cooling pose in 1 g


def test_sample_time_longer_than_the_fastest_mode_allows(tmp_path):
    text = TABLE1.read_text().replace("sample_time_s = 0.001", "sample_time_s = 0.01")
    assert text != TABLE1.read_text()
    d = loads_design(text, where="designs/slow.toml")
    with pytest.raises(SynthesisError) as e:
        synthesize(d)
    msg = str(e.value)
    assert msg.startswith("designs/slow.toml: [control] sample_time_s = 0.01 is too long")
    assert f"{SAMPLES_PER_PERIOD} samples per period" in msg and "\n" not in msg
    # the fastest Table I mode is ~146 rad/s: limit 2*pi/(10*146) ~ 4.3 ms
    assert "<= 0.004" in msg


@pytest.mark.parametrize("bad", [math.nan, math.inf, -1e-3])
def test_sample_time_not_finite_or_not_positive(bad):
    d = Design.from_interface(table1(actuators=six_inputs()),
                              control=ControlSettings(sample_time=bad), name="bad_dt")
    msg = r"design 'bad_dt': \[control\] sample_time_s = .* must be finite"
    with pytest.raises(SynthesisError, match=msg):
        synthesize(d)


def test_missing_sample_time():
    d = Design.from_interface(table1(actuators=six_inputs()), name="no_dt")
    with pytest.raises(SynthesisError, match=r"\[control\] sample_time_s is required"):
        synthesize(d)


def test_R_not_positive_definite():
    d = Design.from_interface(
        table1(actuators=six_inputs()), sample_time=1e-3, name="zero_r",
        control=ControlSettings(sample_time=1e-3, weights=WeightSettings(input={"fx": 0.0})),
    )
    msg = r"\[control.weights\] input.fx = 0.0 must be .*R must be positive definite"
    with pytest.raises(DesignError, match=msg):
        synthesize(d)


def test_no_actuators():
    d = Design.from_interface(table1(), sample_time=1e-3, name="bare")
    with pytest.raises(SynthesisError, match="declares no actuators"):
        synthesize(d)


def test_undetectable_from_the_sensors():
    # velocities only: the free rotation angle theta_z cannot be reconstructed
    text = TABLE1.read_text().replace(
        "[control]",
        '[sensors]\noutputs = ["vx", "vy", "vz", "omega_x", "omega_y", "omega_z"]\n\n[control]', 1)
    d = loads_design(text, where="designs/rates.toml")
    with pytest.raises(SynthesisError, match=r"theta_z/omega_z mode .* not detectable from \[sensors\]"):
        synthesize(d)


def test_reference_state_from_settings():
    r = reference_state(("x", "y", "z", "vx", "theta_z"),
                        ReferenceSettings(offset=np.array([1e-3, 0, 2e-3]), rotation=np.array([0, 0, 0.1])))
    np.testing.assert_array_equal(r, [1e-3, 0, 2e-3, 0, 0.1])


def test_design_in_code_synthesizes_with_default_weights():
    d = Design.from_interface(table1(actuators=six_inputs()), sample_time=1e-3)
    cs = synthesize(d)
    assert cs.names == ("lqr", "dlqr") and cs.weights.source == "default"


# ---------------------------------------------------------------------------- step interface
def test_step_interface(table1_set):
    c = table1_set["dlqi"]
    x = np.zeros(12)
    x[2] = 1e-5
    res = c.step(x)
    assert isinstance(res, StepResult)
    assert res.u.shape == (6,) and res.status is SolveStatus.CLOSED_FORM and not res.fallback
    assert res.iterations == 0
    assert res.solve_time >= 0.0
    assert np.abs(c.integrator_state).max() > 0
    c.reset()
    assert np.all(c.integrator_state == 0)
    with pytest.raises(SynthesisError, match="12 states"):
        c.step(np.zeros(13))


def test_step_saturates_and_flags_it(table1_set):
    c = table1_set["dlqr"]
    x = np.zeros(12)
    x[2] = 5e-3  # 5 mm: far outside what 50 mN can hold
    res = c.step(x)
    assert res.info["saturated"]
    assert np.all(np.abs(res.u) <= c.input_limits)
    np.testing.assert_array_less(np.abs(c.law(x)[2]), np.inf)
    assert abs(c.law(x)[2]) > c.input_limits[2]


# ---------------------------------------------------------------------------- export
def test_export_writes_json_and_npz_with_the_plant(table1_set, tmp_path):
    out = export_controllers(table1_set, tmp_path / "ctrl")
    doc = json.loads((out / "controllers.json").read_text())
    assert set(doc["controllers"]) == {"lqr", "dlqr", "lqi", "dlqi"}
    dl = doc["controllers"]["dlqr"]
    assert dl["states"][0] == "x" and dl["inputs"][-1] == "tz" and dl["discrete"]
    assert dl["riccati_residual_rel"] < 1e-10
    assert {"wn_rad_s", "damping"} <= set(dl["pole_table"][0])
    arrays = np.load(out / "controllers.npz")
    np.testing.assert_array_equal(arrays["dlqr/K"], table1_set.dlqr.K)
    np.testing.assert_array_equal(arrays["dlqi/K_i"], table1_set.dlqi.K_i)
    plant = np.load(out / "plant.npz")
    np.testing.assert_array_equal(plant["A"], table1_set.plant.A)
    np.testing.assert_array_equal(plant["Bd"], np.asarray(table1_set.plant.discrete.B))
    assert list(plant["states"]) == list(table1_set.plant.states)
    pj = json.loads((out / "plant.json").read_text())
    assert {"A", "B", "C", "D", "Ad", "Bd", "equilibrium", "states", "inputs"} <= set(pj)
    # a second export replaces the first, leaving no temporary directories behind
    export_controllers(table1_set, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ctrl"]


def test_export_refuses_a_foreign_directory_or_a_file(table1_set, tmp_path):
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "keep.txt").write_text("mine")
    with pytest.raises(ExportError, match="not an fpcontrol export"):
        export_controllers(table1_set, tmp_path / "other")
    assert (tmp_path / "other" / "keep.txt").read_text() == "mine"
    (tmp_path / "f").write_text("")
    with pytest.raises(ExportError, match="is a file"):
        export_controllers(table1_set, tmp_path / "f")


def test_scipy_and_default_riccati_solvers_agree():
    d = load_design(TABLE1)
    a = synthesize(d, mpc=False, nmpc=False)
    b = synthesize(d, method="scipy", mpc=False, nmpc=False)
    for name in ("lqr", "dlqr", "lqi", "dlqi"):
        assert b[name].method == "scipy"
        # two Riccati solvers on the scaled, order-one problem: ~1e-10 relative agreement
        np.testing.assert_allclose(a[name].K, b[name].K, rtol=1e-6, atol=1e-9 * np.abs(a[name].K).max())


def test_declared_mpc_and_nmpc_are_built(design_path):
    d = load_design(design_path)
    cs = synthesize(d)
    for name, declared in (("mpc", d.control.mpc), ("nmpc", d.control.nmpc)):
        if declared is not None:
            assert name in cs, cs.notes
            assert isinstance(cs[name], Controller)
