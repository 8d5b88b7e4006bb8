"""Design files: the three shipped designs load; every bad input gives one DesignError line."""

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from fpcontrol import DesignError
from fpcontrol.design import load_design, loads_design
from fpcontrol.plant.dipole import moment_from_surface_field

ROOT = Path(__file__).resolve().parents[1]

GOOD = """
name = "t"
[body]
mass_kg = 0.0272
inertia_kg_m2 = [3.948e-6, 3.948e-6, 3.948e-6]
[[magnets]]
name = "m1"
position_m = [0.0, 0.0, 0.0]
direction = [0.0, 0.0, 1.0]
moment_Am2 = 0.8815
[[superconductors]]
name = "sc1"
point_m = [0.0, 0.0, 0.0]
normal = [0.0, 0.0, 1.0]
[field_cooling]
position_m = [0.0, 0.0, 0.01]
[actuators]
force_limit_N = [0.05, 0.05, 0.05]
torque_limit_N_m = [2e-4, 2e-4, 0]
"""


def test_shipped_designs_load(design_path):
    d = load_design(design_path)
    assert d.name == design_path.stem
    assert d.interface.n_magnets >= 1 and d.interface.n_superconductors >= 1
    # a free target adds its own 13 states (fpcontrol.plant.twobody)
    assert d.initial_state.shape == ((26,) if d.free_target else (13,))
    assert d.sample_time is not None and d.sample_time > 0


def test_table1_values():
    d = load_design(ROOT / "designs" / "zhu2018_table1.toml")
    it = d.interface
    assert it.body.mass == 0.0272
    np.testing.assert_array_equal(it.magnets[0].moment, [0, 0, 0.8815])
    np.testing.assert_array_equal(it.fc_position, [0, 0, 0.01])
    assert it.input_names == ("fx", "fy", "fz", "tx", "ty", "tz")
    assert np.all(it.gravity == 0)


def test_gravity_and_cubesat_designs():
    lab = load_design(ROOT / "designs" / "lab_gravity.toml")
    assert lab.interface.gravity[2] == pytest.approx(-9.80665)
    cs = load_design(ROOT / "designs" / "cubesat_docking.toml")
    it = cs.interface
    assert it.n_magnets >= 2 and it.n_superconductors >= 2
    # moments from surface field and radius, eq. (2)
    np.testing.assert_allclose(np.linalg.norm(it.magnets[0].moment), moment_from_surface_field(0.3, 0.0127),
                               rtol=1e-15)
    assert it.body.mass > 1.0


def test_defaults_and_zero_limit_drops_axis():
    d = loads_design(GOOD)
    assert d.interface.input_names == ("fx", "fy", "fz", "tx", "ty")
    np.testing.assert_array_equal(d.initial_state[:3], [0, 0, 0.01])  # initial = field cooling
    np.testing.assert_array_equal(d.interface.fc_quaternion, [0, 0, 0, 1])


def test_field_cooling_defaults_to_initial_pose():
    text = GOOD.replace("[field_cooling]", "[initial]")
    d = loads_design(text)
    np.testing.assert_array_equal(d.interface.fc_position, [0, 0, 0.01])


def _mut(old, new):
    assert old in GOOD, old
    return GOOD.replace(old, new, 1)


BAD = [
    (_mut("mass_kg = 0.0272", "mass_kg = -3"), "[body] mass_kg = -3.0 must be > 0"),
    (_mut("mass_kg = 0.0272", "mass_kg = 0"), "mass_kg = 0.0 must be > 0"),
    (_mut("mass_kg = 0.0272", 'mass_kg = "heavy"'), "[body] mass_kg = 'heavy' must be a number"),
    (_mut("mass_kg = 0.0272", "mass_kg = nan"), "[body] mass_kg = nan must be finite"),
    (_mut("mass_kg = 0.0272", "mass_kg = inf"), "mass_kg = inf must be finite"),
    (_mut("mass_kg = 0.0272", "mas_kg = 0.0272"), "unknown key 'mas_kg'; did you mean 'mass_kg'?"),
    (_mut("inertia_kg_m2 = [3.948e-6, 3.948e-6, 3.948e-6]",
          "inertia_kg_m2 = [[1e-5, 2e-6, 0], [0, 1e-5, 0], [0, 0, 1e-5]]"), "must be symmetric"),
    (_mut("inertia_kg_m2 = [3.948e-6, 3.948e-6, 3.948e-6]", "inertia_kg_m2 = [1e-5, -1e-5, 1e-5]"),
     "must be positive definite"),
    (_mut("inertia_kg_m2 = [3.948e-6, 3.948e-6, 3.948e-6]", "inertia_kg_m2 = [1e-5, 1e-5]"),
     "must be a 3x3 matrix or 3 diagonal entries"),
    (_mut('normal = [0.0, 0.0, 1.0]', 'normal = [0.0, 0.0, 0.0]'),
     '[[superconductors]] #1 "sc1" normal = [0.0, 0.0, 0.0] must be a non-zero direction'),
    (_mut("position_m = [0.0, 0.0, 0.01]", "position_m = [0.0, 0.0, 0.0]"),
     "magnet 'm1' is 0 mm from superconductor 'sc1' at the field-cooling pose"),
    (_mut("position_m = [0.0, 0.0, 0.01]", "position_m = [0.0, 0.0, -0.01]"),
     "must be in front of the surface"),
    (_mut("moment_Am2 = 0.8815", "moment_Am2 = 0.8815\nsurface_field_T = 1.0"), "give exactly one of"),
    (_mut("moment_Am2 = 0.8815", "moment_Am2 = -1"), "moment_Am2 = -1.0 must be > 0"),
    (_mut("moment_Am2 = 0.8815", "surface_field_T = 1.0"), "surface_field_T needs center_to_surface_m"),
    (_mut("direction = [0.0, 0.0, 1.0]", "direction = [0.0, 0.0, 1.0, 0.0]"), "must have 3 entries"),
    (_mut("direction = [0.0, 0.0, 1.0]", "direction = [0.0, true, 1.0]"), "must be a list of 3 numbers"),
    (_mut("[[superconductors]]", '[[magnets]]\nname = "m2"\nposition_m = [0.0, 0.0, 0.0]\n'
          'direction = [1.0, 0.0, 0.0]\nmoment_Am2 = 0.5\n[[superconductors]]'),
     "are at the same point"),
    (_mut("force_limit_N = [0.05, 0.05, 0.05]", "force_limit_N = [0.05, -0.05, 0.05]"),
     "entries must be >= 0"),
    (_mut("[actuators]", "[actuator]"), "unknown key 'actuator'; did you mean 'actuators'?"),
    (_mut('name = "t"', 'name = 3'), "name = 3 must be a string"),
    (_mut("[field_cooling]\nposition_m = [0.0, 0.0, 0.01]", ""), "position_m is required"),
    (_mut("[field_cooling]", "[field_cooling]\nquaternion_xyzw = [0.0, 0.0, 0.0, 2.0]"),
     "must be a unit quaternion"),
    (GOOD + "\n[environment]\ngravity_m_s2 = [0.0, 0.0]\n", "[environment] gravity_m_s2"),
    (GOOD + "\n[environment]\ntranslational_damping_N_s_m = -1\n", "must be >= 0"),
    (GOOD + "\n[initial]\nposition_m = [0.0, 0.0, -0.001]\n", "[initial] pose puts magnet 'm1'"),
    (GOOD + "\n[sensors]\noutputs = [\"x\", \"q\"]\n", "names 'q', which is not one of"),
    (GOOD + "\n[control]\nsample_time_s = 0\n", "[control] sample_time_s = 0.0 must be > 0"),
    (_mut("mass_kg = 0.0272", "mass_kg = = 3"), "invalid TOML"),
    ("[body]\nmass_kg = 1\n", "inertia_kg_m2 is required"),
    (GOOD.replace("[[magnets]]", "[[magnet]]"), "unknown key 'magnet'"),
]


@pytest.mark.parametrize(("text", "message"), BAD, ids=[m[:40] for _, m in BAD])
def test_bad_design_raises_one_line(text, message, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(DesignError) as exc:
        load_design(path)
    msg = str(exc.value)
    assert message in msg
    assert msg.startswith(str(path)), msg  # names the file
    assert "\n" not in msg


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(DesignError, match="no such design file"):
        load_design(tmp_path / "nope.toml")
    with pytest.raises(DesignError, match="is a directory"):
        load_design(tmp_path)


# ------------------------------------------------------------------ hypothesis: fuzzed files
def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(v)


scalars = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.integers(-10, 10),
    st.booleans(),
    st.text(alphabet="abcxyz_", max_size=5),
)
values = st.one_of(scalars, st.lists(scalars, max_size=4),
                   st.lists(st.lists(st.floats(-1, 1), min_size=3, max_size=3), min_size=3, max_size=3))
KEYS = ["mass_kg", "inertia_kg_m2", "position_m", "direction", "moment_Am2", "normal", "point_m",
        "surface_field_T", "center_to_surface_m", "force_limit_N", "gravity_m_s2", "quaternion_xyzw",
        "sample_time_s", "bogus"]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(edits=st.lists(st.tuples(st.sampled_from(KEYS), values), max_size=4), drop=st.integers(0, 40))
def test_fuzzed_design_files_load_or_raise_design_error(edits, drop):
    lines = GOOD.strip().splitlines()
    if drop < len(lines):
        del lines[drop]
    text = "\n".join(lines)
    for key, value in edits:
        # replace the first occurrence of key, or add it to a random-ish table
        new = f"{key} = {_toml_value(value)}"
        idx = next((i for i, ln in enumerate(text.splitlines()) if ln.startswith(key + " ")), None)
        ls = text.splitlines()
        if idx is None:
            ls.insert(min(3, len(ls)), new)
        else:
            ls[idx] = new
        text = "\n".join(ls)
    try:
        tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        pass  # still must come out as DesignError below
    try:
        d = loads_design(text, where="fuzz.toml")
    except DesignError as e:
        assert "\n" not in str(e)
        assert str(e).startswith("fuzz.toml")
    else:
        assert np.all(np.isfinite(d.initial_state))
        F, T = d.interface.wrench(d.initial_state[:3], d.initial_state[6:10])
        assert np.all(np.isfinite(F)) and np.all(np.isfinite(T))


def test_electromagnet_current_input_changes_the_wrench():
    text = GOOD.replace("moment_Am2 = 0.8815", "voltage_V = 12.0\nloop_area_m2 = 0.001\nturns = 400\n"
                        "resistance_ohm = 6.0\ncurrent_limit_A = 1.5")
    d = loads_design(text)
    it = d.interface
    assert it.input_names[-1] == "i_m1"
    assert it.actuators[-1].limit == 1.5
    # eq. (3): |m| = V A T / R at field cooling
    np.testing.assert_allclose(np.linalg.norm(it.magnets[0].moment), 12.0 * 0.001 * 400 / 6.0, rtol=1e-15)
    u = np.zeros(it.n_inputs)
    u[-1] = 0.5
    F0, _ = it.wrench(it.fc_position, it.fc_quaternion, u * 0)
    F1, _ = it.wrench(it.fc_position, it.fc_quaternion, u)
    assert np.all(F0 == 0) and F1[2] > 0  # a stronger moment than field-cooled is repelled


CONTROL_BAD = [
    ("[control.mpc]\nhorizon = 0\n", "[control.mpc] horizon = 0 must be >= 1"),
    ("[control.mpc]\nsolver = \"gurobi\"\n", "solver = 'gurobi' must be one of 'osqp', 'daqp'"),
    ("[control.weights]\ninput = { fx = -1.0 }\n", "[control.weights] input.fx = -1.0 must be > 0"),
    ("[control.weights]\ninput = { fx = 0.0 }\n", "input.fx = 0.0 must be > 0"),
    ("[control.weights]\nstate = { q = 1.0 }\n", "unknown name 'q'"),
    ("[control.weights]\nbryson_state_max = { x = 1e-3 }\n", "unknown name 'x' (allowed: x_m,"),
    ("[control.weights]\nbryson_input_max = { tx_N = 1e-3 }\n", "unknown name 'tx_N'"),
    ("[control.lqi]\noutputs = []\n", "outputs is required"),
    ("[control.nmpc]\nhorizon = 2.5\n", "horizon = 2.5 must be an integer"),
    ("[control]\nsample_time_s = nan\n", "sample_time_s = nan must be finite"),
    ("[control.maneuver]\ncontroller = \"mpc\"\n", "needs a [control.mpc] table"),
    ("[control.mpc]\ncorridor_half_angle_deg = 95.0\n", "must be < 90"),
    ("[control.mpcc]\nhorizon = 3\n", "unknown key 'mpcc'; did you mean 'mpc'?"),
]


@pytest.mark.parametrize(("extra", "message"), CONTROL_BAD, ids=[m[:40] for _, m in CONTROL_BAD])
def test_bad_control_settings(extra, message):
    with pytest.raises(DesignError) as exc:
        loads_design(GOOD + "\n" + extra, where="c.toml")
    assert message in str(exc.value) and str(exc.value).startswith("c.toml")


def test_control_settings_are_read_in_si():
    d = loads_design(GOOD + """
[control]
sample_time_s = 0.002
[control.weights]
bryson_state_max = { x_m = 1e-3, theta_x_rad = 0.02 }
bryson_input_max = { fx_N = 0.01, tx_N_m = 1e-4 }
[control.mpc]
horizon = 25
min_gap_mm = 2.0
[control.reference]
offset_mm = [0.0, 0.0, 1.0]
""")
    c = d.control
    assert d.sample_time == 0.002 and c.mpc.horizon == 25
    assert c.mpc.min_gap == pytest.approx(2e-3)
    assert c.weights.bryson_state_max == {"x": 1e-3, "theta_x": 0.02}
    assert c.weights.bryson_input_max == {"fx": 0.01, "tx": 1e-4}
    np.testing.assert_allclose(c.reference.offset, [0, 0, 1e-3])
