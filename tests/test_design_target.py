"""Design files with [target], [[target.superconductors]], [[target.coils]] and [orbit]: what
loads, and the one-line errors for bad input (file, key, value, what is allowed)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import ROOT

from fpcontrol.design import load_design, loads_design
from fpcontrol.errors import DesignError
from fpcontrol.plant.linearization import linearize
from fpcontrol.plant.twobody import TwoBody

CHASER = """
name = "t"
[body]
mass_kg = 4.0
inertia_kg_m2 = [0.03, 0.03, 0.007]
[[magnets]]
name = "m1"
position_m = [0.0, 0.0, -0.15]
direction = [0.0, 0.0, 1.0]
moment_Am2 = 3.0
[field_cooling]
position_m = [0.0, 0.0, 0.18]
[actuators]
force_limit_N = [0.1, 0.1, 0.1]
torque_limit_N_m = [5e-3, 5e-3, 5e-3]
[control]
sample_time_s = 0.01
"""

TARGET = """
[target]
mass_kg = 12.0
inertia_kg_m2 = [0.13, 0.13, 0.08]
[[target.superconductors]]
name = "puck"
point_m = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
"""

COIL = """
[[target.coils]]
name = "c1"
position_m = [0.05, 0.0, 0.005]
direction = [0.0, 0.0, 1.0]
turns = 200
loop_area_m2 = 1e-3
resistance_ohm = 4.0
current_limit_A = 1.0
"""


def _load(text):
    return loads_design(text, where="free.toml")


def _error(text) -> str:
    with pytest.raises(DesignError) as e:
        _load(text)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith("free.toml: ")  # one line, naming the file
    return msg


def test_a_free_target_design_loads_into_two_bodies():
    d = _load(CHASER + TARGET + COIL + "[target.actuators]\nforce_limit_N = [0.5, 0, 0]\n")
    assert d.free_target and isinstance(d.model, TwoBody)
    assert d.initial_state.shape == (26,)
    assert d.model.input_names == ("fx", "fy", "fz", "tx", "ty", "tz", "i_c1", "target_fx")
    np.testing.assert_array_equal(d.input_limits, [0.1, 0.1, 0.1, 5e-3, 5e-3, 5e-3, 1.0, 0.5])
    assert d.interface.coils[0].name == "c1"
    # [initial] and [field_cooling] of the chaser are relative to the target
    np.testing.assert_array_equal(d.initial_state[0:3], [0, 0, 0.18])
    np.testing.assert_array_equal(d.initial_state[13:16], 0.0)


def test_the_chaser_initial_pose_is_composed_with_the_targets():
    text = CHASER + TARGET.replace("inertia_kg_m2 = [0.13, 0.13, 0.08]",
                                   "inertia_kg_m2 = [0.13, 0.13, 0.08]\nposition_m = [1.0, 2.0, 3.0]\n"
                                   "quaternion_xyzw = [0.0, 0.0, 0.7071067811865476, 0.7071067811865476]\n"
                                   "velocity_m_s = [0.01, 0.0, 0.0]")
    text += "[initial]\nposition_m = [0.001, 0.0, 0.18]\nvelocity_m_s = [0.0, 0.002, 0.0]\n"
    d = _load(text)
    x = d.initial_state
    # target turned 90 deg about z: the relative x offset lies along inertial y
    np.testing.assert_allclose(x[0:3], [1.0, 2.001, 3.18], atol=1e-15)
    np.testing.assert_allclose(x[3:6], [0.01 - 0.002, 0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(d.model.relative_states(x)[0:6], [0.001, 0, 0.18, 0, 0.002, 0], atol=1e-15)


def test_fixed_true_is_todays_fixed_plane_bit_for_bit():
    fixed_plane = (CHASER + "[[superconductors]]\nname = \"puck\"\npoint_m = [0.0, 0.0, 0.0]\n"
                   "normal = [0.0, 0.0, 1.0]\n")
    a = _load(fixed_plane)
    b = _load(CHASER + "[target]\nfixed = true\n[[target.superconductors]]\nname = \"puck\"\n"
              "point_m = [0.0, 0.0, 0.0]\nnormal = [0.0, 0.0, 1.0]\n")
    assert not b.free_target and b.model is b.interface
    pa, pb = linearize(a), linearize(b)
    np.testing.assert_array_equal(pa.A, pb.A)
    np.testing.assert_array_equal(pa.B, pb.B)
    assert pb.frame == "inertial"
    # coils on a fixed target are coils fixed in the lab
    c = _load(CHASER + "[target]\nfixed = true\n[[target.superconductors]]\nname = \"puck\"\n"
              "point_m = [0.0, 0.0, 0.0]\nnormal = [0.0, 0.0, 1.0]\n" + COIL)
    assert c.interface.input_names[-1] == "i_c1" and not c.free_target


@pytest.mark.parametrize("change, expected", [
    (("mass_kg = 12.0", "mass_kg = -1.0"), r"\[target\] mass_kg = -1.0 must be > 0"),
    (("mass_kg = 12.0", "mass_kg = 0.0"), r"\[target\] mass_kg = 0.0 must be > 0"),
    (("inertia_kg_m2 = [0.13, 0.13, 0.08]", "inertia_kg_m2 = [0.13, -0.13, 0.08]"),
     r"\[target\] inertia_kg_m2 = .* must be positive definite"),
    (("inertia_kg_m2 = [0.13, 0.13, 0.08]", "inertia_kg_m2 = [[1, 2, 0], [2, 1, 0], [0, 0, 1]]"),
     r"\[target\] inertia_kg_m2 = .* must be positive definite"),
    (("inertia_kg_m2 = [0.13, 0.13, 0.08]", "inertia_kg_m2 = [[1, 2, 0], [0, 1, 0], [0, 0, 1]]"),
     r"\[target\] inertia_kg_m2 = .* must be symmetric"),
    (("mass_kg = 12.0\n", "mass_kg = 12.0\nmass_lb = 3\n"), r"\[target\] unknown key 'mass_lb'"),
])
def test_bad_target_body(change, expected):
    assert __import__("re").search(expected, _error(CHASER + TARGET.replace(*change)))


def test_superconductors_not_on_a_free_target_are_refused():
    text = CHASER + TARGET + "[[superconductors]]\npoint_m = [0.0, 0.0, 0.0]\nnormal = [0.0, 0.0, 1.0]\n"
    msg = _error(text)
    assert "[[superconductors]] #1 point_m = [0.0, 0.0, 0.0] is not on the target" in msg
    assert "[[target.superconductors]]" in msg
    msg = _error(CHASER + "[target]\nmass_kg = 12.0\ninertia_kg_m2 = [0.1, 0.1, 0.1]\n")
    assert "needs at least one [[target.superconductors]]" in msg


def test_coils_coincident_with_a_magnet_or_inside_a_superconductor_are_refused():
    on_magnet = COIL.replace("position_m = [0.05, 0.0, 0.005]", "position_m = [0.0, 0.0, 0.03]")
    msg = _error(CHASER + TARGET + on_magnet)
    assert '[[target.coils]] #1 "c1" position_m = [0.0, 0.0, 0.03] coincides with magnet \'m1\'' in msg
    assert "field-cooling pose" in msg and "more than 0.001 mm apart" in msg
    # at the initial pose too
    at_start = CHASER + TARGET + COIL.replace("[0.05, 0.0, 0.005]", "[0.01, 0.0, 0.03]")
    msg = _error(at_start + "[initial]\nposition_m = [0.01, 0.0, 0.18]\n")
    assert "coincides with magnet 'm1' at the initial pose" in msg
    inside = COIL.replace("position_m = [0.05, 0.0, 0.005]", "position_m = [0.05, 0.0, -0.002]")
    msg = _error(CHASER + TARGET + inside)
    assert '[[target.coils]] #1 "c1" position_m = [0.05, 0.0, -0.002] is 2 mm behind the surface' in msg
    assert "inside it" in msg and "in front of every superconductor surface" in msg


@pytest.mark.parametrize("key, value", [
    ("gravity_m_s2", "[0.0, 0.0, -9.81]"),
    ("translational_damping_N_s_m", "0.5"),
    ("rotational_damping_N_m_s_rad", "1e-4"),
    ("external_force_N", "[0.0, 0.01, 0.0]"),
    ("external_torque_N_m", "[0.0, 0.0, 1e-4]"),
])
def test_fixed_plane_keys_with_a_free_target_are_refused(key, value):
    msg = _error(CHASER + TARGET + f"[environment]\n{key} = {value}\n")
    assert f"[environment] {key} = " in msg
    assert "is for superconductors fixed in the lab, not a free [target]" in msg
    # the same key on a fixed plane is fine
    fixed = CHASER + "[[superconductors]]\npoint_m = [0.0, 0.0, 0.0]\nnormal = [0.0, 0.0, 1.0]\n"
    if key != "gravity_m_s2":  # 1 g would pull the chaser out of this weak well
        _load(fixed + f"[environment]\n{key} = {value}\n")


def test_fixed_target_keys_orbit_and_nmpc_are_checked():
    msg = _error(CHASER + "[target]\nfixed = true\nmass_kg = 12.0\n[[target.superconductors]]\n"
                 "point_m = [0.0, 0.0, 0.0]\nnormal = [0.0, 0.0, 1.0]\n")
    assert "[target] mass_kg is given but fixed = true" in msg
    fixed = CHASER + "[[superconductors]]\npoint_m = [0.0, 0.0, 0.0]\nnormal = [0.0, 0.0, 1.0]\n"
    assert "[orbit] mean_motion_rad_s = 0.0011 needs a free [target]" in _error(
        fixed + "[orbit]\nmean_motion_rad_s = 0.0011\n")
    assert "[orbit] mean_motion_rad_s = 0.5 is out of range" in _error(
        CHASER + TARGET + "[orbit]\nmean_motion_rad_s = 0.5\n")
    assert "[orbit] mean_motion_rad_s = -0.001 must be >= 0" in _error(
        CHASER + TARGET + "[orbit]\nmean_motion_rad_s = -0.001\n")
    assert "[control.nmpc] is not available with a free [target]" in _error(
        CHASER + TARGET + "[control.nmpc]\nhorizon = 10\n")


def test_bad_coils_are_refused_with_their_key():
    assert "give current_limit_A or voltage_limit_V, not both" in _error(
        CHASER + TARGET + COIL + "voltage_limit_V = 5.0\n")
    assert '[[target.coils]] #1 "c1" turns = -200.0 must be > 0' in _error(
        CHASER + TARGET + COIL.replace("turns = 200", "turns = -200.0"))
    assert "resistance_ohm required" in _error(
        CHASER + TARGET + COIL.replace("resistance_ohm = 4.0\n", ""))
    assert "[[target.coils]] names ['c1', 'c1'] must be unique" in _error(CHASER + TARGET + COIL + COIL)
    clash = COIL.replace('name = "c1"', 'name = "m1"')
    assert "name = 'm1' is also a magnet's name" in _error(CHASER + TARGET + clash)
    v = _load(CHASER + TARGET + COIL.replace("current_limit_A = 1.0", "voltage_limit_V = 5.0"))
    assert v.model.input_names[-1] == "v_c1" and v.model.actuators[-1].unit == "V"


def test_the_shipped_free_target_design():
    d = load_design(ROOT / "designs" / "cubesat_free_target.toml")
    assert d.free_target and d.model.mean_motion == pytest.approx(0.0011)
    assert d.model.target.mass == 12.0 and len(d.interface.coils) == 4
    assert d.interface.n_superconductors == 2


def test_cli_simulate_writes_both_bodies_with_units(tmp_path, capsys):
    import csv

    from fpcontrol.cli import main

    out = tmp_path / "run.csv"
    path = ROOT / "designs" / "cubesat_free_target.toml"
    assert main(["simulate", str(path), "--duration", "0.2", "--sample-time", "0.01",
                 "--initial-offset", "0", "0", "1", "--out", str(out)]) == 0
    assert "26 states (chaser and target, inertial)" in capsys.readouterr().out
    rows = list(csv.reader(out.open()))
    head = rows[0]
    assert len(head) == 27 and head[0] == "time_s"
    assert head[1:4] == ["chaser_x_m", "chaser_y_m", "chaser_z_m"]
    assert head[14:17] == ["target_x_m", "target_y_m", "target_z_m"]
    assert head[-1] == "target_omega_z_rad_s" and "target_qw" in head
    X = np.array(rows[1:], dtype=float)
    assert X.shape == (21, 27)
    # the 1 mm relative offset is along the target's docking axis, inertial +y (V-bar)
    np.testing.assert_allclose(X[0, 2] - X[0, 15], 0.331, atol=1e-15)
    # the chaser starts 1 mm farther out: the pin pulls the two together, the target along +y
    assert X[-1, 15] > 1e-5


def test_cli_linearize_json_says_the_frame(capsys):
    import json

    from fpcontrol.cli import main

    path = ROOT / "designs" / "cubesat_free_target.toml"
    assert main(["linearize", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["frame"] == "relative" and len(out["states"]) == 12
    assert out["inputs"][-4:] == ["i_coil_n", "i_coil_s", "i_coil_e", "i_coil_w"]
    assert out["two_body_equilibrium"]["target_position_m"][1] < 0  # pair's centre of mass on orbit
    assert main(["linearize", str(path), "--json", "--frame", "absolute"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["frame"] == "absolute" and out["states"][12] == "target_x"
    fixed = ROOT / "designs" / "cubesat_docking.toml"
    assert main(["linearize", str(fixed), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frame"] == "inertial"
    assert main(["linearize", str(fixed), "--frame", "relative"]) == 2
    assert "--frame relative needs a free [target]" in capsys.readouterr().err
