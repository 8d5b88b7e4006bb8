"""LQR / LQI synthesis: closed-loop eigenvalues, Riccati residuals, PBH checks, drop_states."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from conftest import DESIGNS
from helpers import six_inputs, table1

from fpcontrol import Design, load_design, loads_design
from fpcontrol.controllers.checks import (
    check_stabilizable,
    partner_state,
    uncontrollable_modes,
    unobservable_modes,
)
from fpcontrol.controllers.lqr import LQRSettings, augment_integrators, lqi, lqr
from fpcontrol.controllers.riccati import riccati_residual
from fpcontrol.controllers.synthesis import synthesize
from fpcontrol.controllers.weights import weight_matrices
from fpcontrol.design.control import ControlSettings, LQISettings, WeightSettings
from fpcontrol.errors import SynthesisError
from fpcontrol.plant.linearization import linearize

TABLE1 = next(p for p in DESIGNS if p.stem == "zhu2018_table1")

#: Riccati residual bound in the scaled coordinates the solver works in: slycot/scipy
#: reach ~1e-13 on these order-one problems; 1e-10 catches a wrong or unscaled solution.
RESIDUAL_RTOL = 1e-10


def _plant_and_weights(path=TABLE1, text=None):
    d = load_design(path) if text is None else loads_design(text, where="designs/case.toml")
    p = linearize(d)
    w = weight_matrices(p.states, p.inputs, d.interface.input_limits, d.control.weights)
    return d, p, w


def _scaled(A, B, Q, R, w, n_extra=0, extra_scale=()):
    Tx = np.diag(np.r_[w.state_scale, extra_scale])
    Tu = np.diag(w.input_scale)
    Ti = np.linalg.inv(Tx)
    return Ti @ A @ Tx, Ti @ B @ Tu, Tx @ Q @ Tx, Tu @ R @ Tu, Tx


@pytest.mark.parametrize("path", DESIGNS, ids=[p.stem for p in DESIGNS])
@pytest.mark.parametrize("discrete", [False, True], ids=["continuous", "discrete"])
def test_lqr_closed_loop_is_stable_and_solves_riccati(path, discrete):
    d, p, w = _plant_and_weights(path)
    c = lqr(p, LQRSettings(discrete=discrete), w, where=path.name)
    A = np.asarray(p.discrete.A) if discrete else p.A
    B = np.asarray(p.discrete.B) if discrete else p.B
    eig = np.linalg.eigvals(A - B @ c.K)
    if discrete:
        assert np.abs(eig).max() < 1.0
    else:
        assert eig.real.max() < 0.0
    # the reported poles are eig(A - BK)
    np.testing.assert_allclose(np.sort_complex(eig), np.sort_complex(c.poles), rtol=1e-9, atol=1e-9)
    # Riccati equation in the solver's scaled coordinates, and P congruent back
    As, Bs, Qs, Rs, Tx = _scaled(A, B, w.Q, w.R, w)
    Ps = Tx @ c.P @ Tx
    res = riccati_residual(As, Bs, Qs, Rs, Ps, discrete=discrete)
    assert res < RESIDUAL_RTOL, f"relative Riccati residual {res:.3g}"
    assert c.riccati_residual < RESIDUAL_RTOL
    # the gain is the Riccati gain of that P
    if discrete:
        K = np.linalg.solve(w.R + B.T @ c.P @ B, B.T @ c.P @ A)
    else:
        K = np.linalg.solve(w.R, B.T @ c.P)
    np.testing.assert_allclose(K, c.K, rtol=1e-8, atol=1e-12 * np.abs(c.K).max())
    # P symmetric positive definite (every state weighted)
    np.testing.assert_allclose(c.P, c.P.T, rtol=1e-8, atol=1e-12 * np.abs(c.P).max())
    assert np.linalg.eigvalsh(Ps).min() > 0


@pytest.mark.parametrize("discrete", [False, True], ids=["continuous", "discrete"])
def test_lqr_matches_an_independent_scipy_riccati_solve(discrete):
    _, p, w = _plant_and_weights()
    c = lqr(p, LQRSettings(discrete=discrete, method="slycot"), w)
    A = np.asarray(p.discrete.A) if discrete else p.A
    B = np.asarray(p.discrete.B) if discrete else p.B
    As, Bs, Qs, Rs, Tx = _scaled(A, B, w.Q, w.R, w)
    solve = scipy.linalg.solve_discrete_are if discrete else scipy.linalg.solve_continuous_are
    Ps = solve(As, Bs, Qs, Rs)
    P = np.linalg.inv(Tx) @ Ps @ np.linalg.inv(Tx)
    # two solvers on a well-scaled problem: agreement to ~1e-10 relative, 1e-7 leaves margin
    np.testing.assert_allclose(c.P, P, rtol=1e-7, atol=1e-7 * np.abs(P).max())


@pytest.mark.parametrize("discrete", [False, True], ids=["continuous", "discrete"])
def test_lqi_augmented_loop_and_integrator_form(discrete):
    d, p, w = _plant_and_weights()
    c = lqi(p, d.control.lqi, w, lqr_settings=LQRSettings(discrete=discrete))
    assert c.integrated == ("x", "y", "z")
    A = np.asarray(p.discrete.A) if discrete else p.A
    B = np.asarray(p.discrete.B) if discrete else p.B
    Aa, Ba, C_I = augment_integrators(A, B, p.states, c.integrated, discrete=discrete,
                                      sample_time=p.sample_time)
    if discrete:  # z[k+1] = z[k] + T x_I[k]
        np.testing.assert_array_equal(Aa[12:, 12:], np.eye(3))
        np.testing.assert_allclose(Aa[12:, :12], p.sample_time * C_I, rtol=0, atol=0)
    Ka = np.hstack([c.K, c.K_i])
    eig = np.linalg.eigvals(Aa - Ba @ Ka)
    assert (np.abs(eig).max() < 1.0) if discrete else (eig.real.max() < 0.0)
    assert c.riccati_residual < RESIDUAL_RTOL
    assert np.abs(c.K_i).max() > 0


def test_lqi_removes_the_offset_that_lqr_leaves_against_a_constant_load():
    """Discrete loop on the linear plant with a constant 5 mN force along z (a tenth of the
    actuator limit): the proportional law settles off target, the integral one on it."""
    d, p, w = _plant_and_weights()
    Ad, Bd = np.asarray(p.discrete.A), np.asarray(p.discrete.B)
    load = np.zeros(6)
    load[2] = 5e-3  # N along z, applied like an input
    final = {}
    sampled = LQRSettings(discrete=True)
    for name, ctrl in (("dlqr", lqr(p, sampled, w)),
                       ("dlqi", lqi(p, d.control.lqi, w, lqr_settings=sampled))):
        ctrl.reset()
        x = np.zeros(12)
        for _ in range(4000):  # 4 s; slowest integrator pole ~6.5 rad/s
            u = ctrl.step(x).u
            x = Ad @ x + Bd @ (u + load)
        final[name] = x[2]
    # LQR: offset = load / (spring + gain); of order 1e-6 m here
    assert abs(final["dlqr"]) > 1e-7
    # LQI: the integrator drives it to zero (exponential decay over 4 s: < 1e-3 of the LQR offset)
    assert abs(final["dlqi"]) < 1e-3 * abs(final["dlqr"])


def test_reference_feedforward_holds_an_offset_against_the_spring():
    d, p, w = _plant_and_weights()
    ctrl = lqr(p, LQRSettings(discrete=True), w)
    r = np.zeros(12)
    r[2] = 5e-5  # m
    Ad, Bd = np.asarray(p.discrete.A), np.asarray(p.discrete.B)
    x = np.zeros(12)
    for _ in range(2000):
        x = Ad @ x + Bd @ ctrl.step(x, r).u
    # nominal linear loop with exact steady-state feedforward: converges to r (decay of the
    # slowest pole, ~26 rad/s, over 2 s: far below 1e-12 m)
    np.testing.assert_allclose(x, r, atol=1e-12)


# ---------------------------------------------------------------------------- PBH checks
def test_pbh_names_the_uncontrollable_and_unobservable_mode():
    # two undamped oscillators; the input drives only the first, the output sees only it
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    A[2, 0] = -4.0
    A[3, 1] = -9.0
    B = np.array([[0.0], [0.0], [1.0], [0.0]])
    names = ["x", "y", "vx", "vy"]
    modes = uncontrollable_modes(A, B, names)
    assert len(modes) == 1 and set(modes[0].states) == {"y", "vy"}
    assert abs(abs(modes[0].eigenvalue) - 3.0) < 1e-9
    C = np.array([[1.0, 0.0, 0.0, 0.0]])
    modes = unobservable_modes(A, C, names)
    assert len(modes) == 1 and set(modes[0].states) == {"y", "vy"}
    # a damped (stable) uncontrollable mode is stabilizable
    A[3, 3] = -0.5
    assert uncontrollable_modes(A, B, names) == []
    assert len(uncontrollable_modes(A, B, names, all_modes=True)) == 1


def test_partner_states():
    assert partner_state("theta_z") == "omega_z"
    assert partner_state("vx") == "x"
    assert partner_state("chaser_theta_x") == "chaser_omega_x"
    assert partner_state("int_q") is None


def test_check_stabilizable_message_suggests_actuator_and_drop():
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    with pytest.raises(SynthesisError, match=r"theta_z/omega_z.*torque actuator about z.*drop_states"):
        check_stabilizable(A, np.zeros((2, 1)), ["theta_z", "omega_z"], ["fx"], where="f.toml")


def test_check_stabilizable_does_not_suggest_an_actuator_the_design_has():
    """make fuzz: a torque input tz whose column does not reach theta_z (a zero limit, a
    geometry without lever arm) got the hint 'add a torque actuator about z'."""
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    with pytest.raises(SynthesisError) as e:
        check_stabilizable(A, np.zeros((2, 2)), ["theta_z", "omega_z"], ["fx", "tz"], where="f.toml")
    msg = str(e.value)
    assert "torque actuator about z" not in msg and "an actuator that moves these states" in msg, msg
    with pytest.raises(SynthesisError, match="torque actuator about z"):  # tx does not count for z
        check_stabilizable(A, np.zeros((2, 2)), ["theta_z", "omega_z"], ["fx", "chaser_tx"], where="f.toml")


def test_check_stabilizable_message_stays_short_with_many_inputs_and_modes():
    """make fuzz (seed 20, case 540): a free target with four coils listed ten inputs and
    the message reached 300 characters. Twelve free states, twelve long input names: one
    line under 300 characters that still names the first inputs and states to drop."""
    names = ["x", "y", "z", "vx", "vy", "vz", "theta_x", "theta_y", "theta_z",
             "omega_x", "omega_y", "omega_z"]
    A = np.zeros((12, 12))
    A[:3, 3:6] = A[6:9, 9:12] = np.eye(3)
    inputs = ["fx", "fy", "fz"] + [f"i_coil_{'c' * 40}{k}" for k in range(9)]
    with pytest.raises(SynthesisError) as e:
        check_stabilizable(A, np.zeros((12, 12)), names, inputs, where="f.toml")
    msg = str(e.value)
    assert len(msg) < 300 and "\n" not in msg, (len(msg), msg)
    assert "inputs fx, fy, fz, i_coil_" in msg and " more: add " in msg and "drop_states = [" in msg


_NO_TZ = TABLE1.read_text().replace("torque_limit_N_m = [2e-4, 2e-4, 2e-4]",
                                    "torque_limit_N_m = [2e-4, 2e-4, 0.0]")


def test_no_z_torque_makes_theta_z_uncontrollable_one_line_error():
    assert _NO_TZ != TABLE1.read_text()
    d = loads_design(_NO_TZ, where="designs/no_tz.toml")
    with pytest.raises(SynthesisError) as e:
        synthesize(d)
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith("designs/no_tz.toml: the theta_z/omega_z mode")
    assert "torque_limit_N_m" in msg and 'drop_states = ["theta_z", "omega_z"]' in msg


def test_drop_states_reduces_the_plant_and_synthesizes():
    text = _NO_TZ.replace("[control.weights]\n", '[control.weights]\ndrop_states = ["theta_z", "omega_z"]\n')
    assert "drop_states" in text
    d = loads_design(text, where="designs/no_tz.toml")
    cs = synthesize(d)
    keep = np.array([s not in ("theta_z", "omega_z") for s in cs.plant.states])
    for name in ("lqr", "dlqr", "lqi", "dlqi"):
        c = cs[name]
        assert c.dropped == ("theta_z", "omega_z")
        assert np.all(c.K[:, ~keep] == 0.0)
        assert c.poles.size == 10 + len(c.integrated)
        A = np.asarray(cs.plant.discrete.A) if c.discrete else cs.plant.A
        B = np.asarray(cs.plant.discrete.B) if c.discrete else cs.plant.B
        Ak, Bk = A[np.ix_(keep, keep)], B[keep]
        eig = np.linalg.eigvals(Ak - Bk @ c.K[:, keep]) if not c.integrated else c.poles
        assert (np.abs(eig).max() < 1.0) if c.discrete else (eig.real.max() < 0.0)


def test_dropping_a_coupled_state_is_refused():
    text = TABLE1.read_text().replace("[control.weights]\n", '[control.weights]\ndrop_states = ["x"]\n')
    d = loads_design(text, where="designs/drop_x.toml")
    with pytest.raises(SynthesisError, match=r"drop_states = \['x'\] cannot be dropped"):
        synthesize(d)


def test_unweighted_boundary_mode_is_named():
    ws = WeightSettings(state={"x": 1e8, "y": 1e8, "z": 1e8, "vx": 1.0, "vy": 1.0, "vz": 1.0,
                               "theta_x": 1.0, "theta_y": 1.0, "omega_x": 1.0, "omega_y": 1.0})
    d = Design.from_interface(table1(actuators=six_inputs()), sample_time=1e-3,
                              control=ControlSettings(sample_time=1e-3, weights=ws))
    with pytest.raises(SynthesisError, match=r"theta_z/omega_z mode .* not detectable from the lqr state"):
        synthesize(d)


def test_lqi_settings_reject_a_dropped_output():
    _, p, w = _plant_and_weights()
    w2 = weight_matrices(p.states, p.inputs, np.r_[[0.05] * 3, [2e-4] * 3],
                         WeightSettings(drop_states=("theta_z", "omega_z")))
    with pytest.raises(SynthesisError, match="dropped by drop_states"):
        lqi(p, LQISettings(outputs=("theta_z",)), w2)


def test_weights_keep_mask_follows_plant_order():
    from fpcontrol.controllers.weights import weight_matrices
    from fpcontrol.design.control import WeightSettings

    states = ("x", "y", "z", "theta_z", "omega_z")
    w = weight_matrices(states, ("fx",), [1.0], WeightSettings(drop_states=("theta_z",)))
    assert w.states == ("x", "y", "z", "omega_z")
    assert w.keep_mask(states).tolist() == [True, True, True, False, True]
