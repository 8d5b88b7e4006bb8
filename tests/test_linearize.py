"""Linearization: closed form = CasADi AD = finite differences; Table II both ways;
StateSpace names, sensors, ZOH; the authors' stiffness is not symmetric."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from _linear_cases import grid, zhu2018

from fpcontrol.cli import main
from fpcontrol.design import load_design
from fpcontrol.errors import ModelError
from fpcontrol.plant.equilibrium import find_equilibrium
from fpcontrol.plant.linearization import (
    LINEAR_STATE_NAMES,
    deviation_dynamics,
    linearize,
    state_matrices,
    zhu2018_matrices,
)

DESIGNS = sorted((Path(__file__).resolve().parents[1] / "designs").glob("*.toml"))


def _rel(X, Y):
    return np.max(np.abs(X - Y)) / np.max(np.abs(Y))


CASES = {
    "zhu2018": lambda: zhu2018(),
    "zhu2018_gravity": lambda: zhu2018(-9.80665),
    "grid_2x2_gravity_loads": lambda: grid(2, 2),
    "grid_coil_input": lambda: grid(2, 2, coil=True),
    "grid_4x4_4sc": lambda: grid(4, 4),
}


@pytest.mark.parametrize("name", CASES)
def test_closed_form_matches_casadi_ad(name):
    itf = CASES[name]()
    eq = find_equilibrium(itf)
    A, B = state_matrices(itf, eq)
    Aa, Ba = state_matrices(itf, eq, method="casadi")
    # issue 3: closed form and AD of the one nonlinear model agree to 1e-9 relative
    assert _rel(A, Aa) < 1e-9
    assert _rel(B, Ba) < 1e-9


@pytest.mark.parametrize("path", DESIGNS, ids=[p.stem for p in DESIGNS])
def test_every_design_linearizes_and_matches_ad(path):
    design = load_design(path)
    plant = linearize(design)
    if design.free_target:  # the relative plant of two bodies (plant/relative_plant.py)
        from fpcontrol.plant.relative_plant import two_body_state_matrices

        Aa, Ba = two_body_state_matrices(design.model, plant.two_body_equilibrium, method="casadi")
    else:
        Aa, Ba = state_matrices(design.interface, plant.equilibrium, method="casadi")
    assert _rel(plant.A, Aa) < 1e-9  # issue 3 acceptance: closed form = AD everywhere
    assert _rel(plant.B, Ba) < 1e-9
    assert plant.equilibrium.residual < 1e-9 * max(1.0, design.interface.body.mass * 9.81)
    # marginally stable (undamped) or stable: no eigenvalue in the right half-plane beyond
    # round-off of the largest one
    ev = plant.eigenvalues
    assert np.max(ev.real) < 1e-6 * np.max(np.abs(ev))


def test_gravity_design_is_linearized_about_its_sag():
    gravity = [load_design(p) for p in DESIGNS if p.stem == "lab_gravity"]
    assert gravity, "designs/lab_gravity.toml must be shipped"
    plant = linearize(gravity[0])
    assert plant.equilibrium.displacement_m[2] < -1e-4  # sagged by ~0.39 mm
    z = max(abs(np.linalg.eigvals(plant.A)))
    assert z > 146.38 + 10  # the stiffer sagged well, not the field-cooled one


def test_finite_differences_converge_with_slope_two():
    itf = grid(2, 2)
    eq = find_equilibrium(itf)
    A, _ = state_matrices(itf, eq)
    steps = np.array([4e-2, 2e-2, 1e-2, 5e-3, 2.5e-3])
    errs = [_rel(state_matrices(itf, eq, method="finite_difference", fd_step=h)[0], A)
            for h in steps]
    slope = np.polyfit(np.log(steps), np.log(errs), 1)[0]
    assert 1.8 < slope < 2.2  # central differences: truncation error O(h^2)
    assert errs[-1] < 1e-4  # and small in absolute terms at the finest step


def test_linear_model_predicts_the_nonlinear_rate_to_first_order():
    itf = grid(2, 2, coil=True)
    eq = find_equilibrium(itf)
    A, B = state_matrices(itf, eq)
    f = deviation_dynamics(itf, eq)
    rng = np.random.default_rng(3)
    dx = rng.normal(size=12) * np.r_[[1e-6] * 6, [1e-5] * 6]
    du = rng.normal(size=itf.n_inputs) * 1e-4
    lin = A @ dx + B @ du
    # remainder is second order: ~|dx|/gap relative
    assert np.max(np.abs(f(dx, du) - f(np.zeros(12), np.zeros(itf.n_inputs)) - lin)) \
        < 1e-3 * np.max(np.abs(lin))


def test_table2_under_the_authors_convention():
    plant = linearize(zhu2018(), convention="zhu2018")
    w = np.unique(np.round(np.abs(plant.eigenvalues.imag), 6))
    w = w[w > 1.0]
    # Zhu & Peck 2018 Table II, as the issue states them to 3 decimals
    np.testing.assert_allclose(np.sort(w)[::-1], [146.376, 108.508, 37.402], atol=0.1)
    assert plant.states[6:10] == ("qx", "qy", "qz", "qw")
    assert plant.A.shape == (13, 13)


def test_physical_convention_frequencies():
    plant = linearize(zhu2018())
    w = np.unique(np.round(np.abs(plant.eigenvalues.imag), 6))
    w = np.sort(w[w > 1.0])[::-1]
    assert abs(w[0] - 146.38) < 0.1  # same z mode as the paper
    # lateral/tilt pair of the consistent model (docs/linearization.md): 112.48, 22.82 rad/s
    np.testing.assert_allclose(w[1:], [112.482, 22.820], atol=0.01)
    assert abs(w[1] - 108.508) > 1.0 and abs(w[2] - 37.402) > 1.0  # differs from Table II


def test_authors_stiffness_is_not_symmetric_and_physical_is():
    itf = zhu2018()
    eq = find_equilibrium(itf)
    m, J = itf.body.mass, itf.body.inertia[0, 0]
    A13, _ = zhu2018_matrices(itf, eq)
    # second-order form: translation (x) and the tilt coordinate about y, theta_y = -2 q_x
    # (dq_x/dt = -omega_y / 2 about q_e = [0, 0, 1, 0])
    k_x_thy = -m * A13[3, 6] * (-0.5)   # force_x per unit theta_y, N/rad
    k_thy_x = -J * A13[11, 0]           # torque_y per unit x, N*m/m
    assert abs(k_x_thy - k_thy_x) > 0.4 * abs(k_thy_x)  # a factor of two apart
    A, _ = state_matrices(itf, eq)
    K = -np.block([[m * A[3:6, 0:3], m * A[3:6, 6:9]], [J * A[9:12, 0:3], J * A[9:12, 6:9]]])
    assert np.max(np.abs(K - K.T)) < 1e-12 * np.max(np.abs(K))  # Hessian: round-off only


def test_state_space_names_sensors_and_zoh():
    itf = zhu2018()
    plant = linearize(itf, sample_time=1e-3, sensors=("x", "theta_y"))
    assert plant.states == LINEAR_STATE_NAMES
    assert plant.inputs == ("fx", "fy", "fz", "tx", "ty", "tz")
    assert plant.outputs == ("x", "theta_y")
    np.testing.assert_array_equal(plant.C[1], np.eye(12)[7])
    d = plant.discrete
    assert d.dt == 1e-3 and tuple(d.state_labels) == LINEAR_STATE_NAMES
    n, nu = 12, itf.n_inputs
    M = np.zeros((n + nu, n + nu))
    M[:n, :n], M[:n, n:] = plant.A, plant.B
    E = scipy.linalg.expm(M * 1e-3)
    np.testing.assert_allclose(d.A, E[:n, :n], rtol=1e-10, atol=1e-12)  # ZOH definition
    np.testing.assert_allclose(d.B, E[:n, n:], rtol=1e-10, atol=1e-14)
    assert linearize(itf, sample_time=None).discrete is None
    prefixed = linearize(itf, prefix="chaser_", sample_time=None)
    assert prefixed.states[0] == "chaser_x"


def test_bad_arguments_give_one_line_errors():
    itf = zhu2018()
    with pytest.raises(ModelError, match="sensors"):
        linearize(itf, sensors=("x", "altitude"))
    with pytest.raises(ModelError, match="convention"):
        linearize(itf, convention="matlab")
    with pytest.raises(ModelError, match="method"):
        linearize(itf, method="symbolic")
    with pytest.raises(ModelError, match="one magnet"):
        linearize(grid(2, 2), convention="zhu2018")
    with pytest.raises(ModelError, match="sample_time"):
        linearize(itf, sample_time=-1.0)


def test_cli_linearize_json_and_text(capsys, tmp_path):
    import json

    path = next(p for p in DESIGNS if p.stem == "zhu2018_table1")
    assert main(["linearize", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("states", "inputs", "outputs", "A", "B", "C", "D", "equilibrium",
                "eigenvalues", "convention"):
        assert key in out
    assert out["equilibrium"]["position_m"] == [0.0, 0.0, 0.01]
    assert len(out["equilibrium"]["quaternion_xyzw"]) == 4
    assert all(len(z) == 2 for z in out["eigenvalues"])
    assert main(["linearize", str(path), "--convention", "zhu2018"]) == 0
    text = capsys.readouterr().out
    assert "zhu2018" in text and "146.3755" in text and "qw" in text
    cubesat = [p for p in DESIGNS if p.stem == "cubesat_docking"]
    if cubesat:
        assert main(["linearize", str(cubesat[0]), "--convention", "zhu2018"]) == 2
        assert "one magnet" in capsys.readouterr().err


def test_electromagnet_current_input_column_matches_ad_and_fd():
    from fpcontrol import loads_design

    root = Path(__file__).resolve().parents[1]
    text = (root / "designs" / "zhu2018_table1.toml").read_text()
    text = text.replace("moment_Am2 = 0.8815", "voltage_V = 12.0\nloop_area_m2 = 0.001\nturns = 400\n"
                        "resistance_ohm = 6.0\ncurrent_limit_A = 1.5")
    text = text[:text.index("[control.weights]")]
    d = loads_design(text, where="em.toml")
    assert d.interface.input_names[-1] == "i_m1"
    closed = linearize(d, method="closed_form")
    ad = linearize(d, method="casadi")
    fd = linearize(d, method="finite_difference")
    b = closed.B[:, -1]
    # a stronger coil than field-cooled is pushed away from the surface: +z acceleration only
    assert b[5] > 0 and np.count_nonzero(np.abs(b) > 1e-9 * np.abs(b).max()) == 1
    np.testing.assert_allclose(b, ad.B[:, -1], rtol=1e-12, atol=1e-12 * np.abs(b).max())  # AD: round-off
    np.testing.assert_allclose(b, fd.B[:, -1], rtol=1e-6, atol=1e-6 * np.abs(b).max())  # FD truncation
