"""One copy of the controller maths (issue 10 §3): one scaled Riccati solve with one error
type serves LQR/LQI, the MPC terminal cost and the NMPC; one dropped-state coupling check
serves LQR and the MPC; one input allocation serves the model, equilibrium and linearization."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from conftest import DESIGNS

from fpcontrol import load_design, synthesize
from fpcontrol.controllers.checks import COUPLING_RTOL, check_decoupled
from fpcontrol.controllers.mpc import MPCProblem, build_mpc
from fpcontrol.controllers.riccati import solve_riccati
from fpcontrol.controllers.weights import weight_matrices
from fpcontrol.design.control import MPCSettings, WeightSettings
from fpcontrol.errors import SynthesisError

TABLE1 = next(p for p in DESIGNS if p.stem == "zhu2018_table1")


@pytest.mark.parametrize("discrete", [False, True], ids=["CARE", "DARE"])
def test_scaled_solve_matches_scipy_on_ten_decades(discrete):
    """A stiff spring (141 rad/s) with a 0.1 mm position and a 14 mm/s velocity scale and a
    0.05 N input: Q and R span ten decades; the scaled solve agrees with an independent
    scipy solve of the same scaled problem and its residual is round-off."""
    A = np.array([[0.0, 1.0], [-2.0e4, -1.0]])
    B = np.array([[0.0], [1.0]])
    if discrete:  # ZOH at 1 ms (ωT = 0.14)
        E = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, 3))]]) * 1e-3)
        A, B = E[:2, :2], E[:2, 2:]
    xs = np.array([1e-4, 1.4e-2])
    Q = np.diag(1.0 / xs**2)
    R = np.array([[1.0 / 0.05**2]])
    sol = solve_riccati(A, B, Q, R, discrete=discrete, state_scale=xs, input_scale=[0.05])
    # independent reference: scipy on the same scaled (order-one) problem, unscaled by hand
    Ts, Ti = np.diag(xs), np.diag(1.0 / xs)
    scaled = (Ti @ A @ Ts, Ti @ B * 0.05, Ts @ Q @ Ts, R * 0.05**2)
    ref = Ti @ (scipy.linalg.solve_discrete_are if discrete else scipy.linalg.solve_continuous_are)(
        *scaled) @ Ti
    # two solvers on an order-one problem: ~1e-12 relative; 1e-9 leaves margin
    np.testing.assert_allclose(sol.P, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())
    np.testing.assert_allclose(sol.P, sol.P.T, rtol=0, atol=0)  # symmetrized
    np.testing.assert_allclose(sol.poles, np.linalg.eigvals(A - B @ sol.K), rtol=1e-12)
    assert sol.residual < 1e-12  # round-off of an order-one solve (~1e-15)
    assert sol.method in ("slycot", "scipy")


@pytest.mark.parametrize("discrete", [False, True], ids=["CARE", "DARE"])
def test_an_unstabilizable_plant_is_one_synthesis_error(discrete):
    A = np.diag([1.5, 0.5]) if discrete else np.diag([1.0, -1.0])  # an unstable mode ...
    B = np.array([[0.0], [1.0]])  # ... that the input cannot reach
    with pytest.raises(SynthesisError, match=r"designs/x.toml: dlqr Riccati solve failed") as info:
        solve_riccati(A, B, np.eye(2), np.eye(1), discrete=discrete, where="designs/x.toml", name="dlqr")
    assert "\n" not in str(info.value)


def test_the_mpc_terminal_cost_fails_with_the_same_error():
    A = np.diag([1.5, 0.5])
    B = np.array([[0.0], [1.0]])
    with pytest.raises(SynthesisError, match="linear MPC: terminal cost"):
        MPCProblem(A, B, np.eye(2), np.eye(1), [1.0], horizon=3, sample_time=0.01)


def test_lqr_mpc_and_nmpc_share_one_riccati_solution():
    """dlqr, the MPC terminal cost and the NMPC roll-out gain come from one solve (each with
    its own scaling): the DARE has one stabilizing solution, so they agree to round-off."""
    from fpcontrol.controllers.nmpc import build_nmpc
    from fpcontrol.design.control import NMPCSettings

    d = load_design(TABLE1)
    cs = synthesize(d, mpc=False, nmpc=False)
    keep = cs.weights.keep_mask(cs.plant.states)
    dlqr = cs["dlqr"]
    mpc = build_mpc(cs.plant, MPCSettings(horizon=5, solver="daqp"), cs.weights, interface=d.interface)
    # the MPC scales inputs by their limits, dlqr by the Bryson input maxima: 1e-8 relative
    np.testing.assert_allclose(mpc.P, dlqr.P[np.ix_(keep, keep)], rtol=1e-8,
                               atol=1e-10 * np.abs(dlqr.P).max())
    np.testing.assert_allclose(mpc.K, dlqr.K[:, keep], rtol=1e-8, atol=1e-10 * np.abs(dlqr.K).max())
    nmpc = build_nmpc(d, NMPCSettings(horizon=3), cs.weights)
    np.testing.assert_allclose(nmpc.lqr_gain, dlqr.K, rtol=1e-8, atol=1e-10 * np.abs(dlqr.K).max())


# ---------------------------------------------------------------------------- coupling
def test_coupling_check_uses_one_relative_tolerance():
    A = np.zeros((4, 4))
    A[0, 1] = 1.0e3  # the largest entry
    names = ("x", "vx", "theta_z", "omega_z")
    keep = np.array([True, True, False, False])
    A[1, 2] = 0.1 * COUPLING_RTOL * 1.0e3  # below the tolerance: accepted
    check_decoupled(A, names, keep, where="d.toml")
    A[1, 2] = 10.0 * COUPLING_RTOL * 1.0e3  # above: refused, naming the states
    with pytest.raises(SynthesisError, match=r"d.toml: \[control.weights\] drop_states = \['theta_z', "
                                             r"'omega_z'\] cannot be dropped"):
        check_decoupled(A, names, keep, where="d.toml")


def test_the_mpc_refuses_a_coupled_dropped_state_like_the_lqr():
    d = load_design(TABLE1)
    cs = synthesize(d, mpc=False, nmpc=False)
    w = weight_matrices(cs.plant.states, cs.plant.inputs, d.interface.input_limits,
                        WeightSettings(drop_states=("x",)))
    with pytest.raises(SynthesisError, match=r"drop_states = \['x'\] cannot be dropped"):
        build_mpc(cs.plant, MPCSettings(horizon=5), w, interface=d.interface)


# ---------------------------------------------------------------------------- input allocation
def test_input_allocation_is_what_the_dynamics_apply():
    """Each column of Interface.input_allocation() is the body-frame force (torque) that a
    unit input adds in the nonlinear model, rotated by the attitude (an independent path:
    the model's own right-hand side)."""
    from scipy.spatial.transform import Rotation

    itf = load_design(next(p for p in DESIGNS if p.stem == "cubesat_docking")).interface
    F, T = itf.input_allocation()
    assert F.shape == T.shape == (3, itf.n_inputs)
    x = itf.field_cooled_state()
    x[6:10] = Rotation.from_rotvec([0.1, -0.2, 0.3]).as_quat()
    R = Rotation.from_quat(x[6:10]).as_matrix()
    base = itf.dynamics(x, np.zeros(itf.n_inputs))
    I = itf.body.inertia
    for i in range(itf.n_inputs):
        u = np.zeros(itf.n_inputs)
        u[i] = 1.0
        d = itf.dynamics(x, u) - base
        # linear in u at rest (no gyroscopic term at ω = 0): round-off of the sums only
        np.testing.assert_allclose(d[3:6], R @ F[:, i] / itf.body.mass, rtol=0, atol=1e-12)
        np.testing.assert_allclose(d[10:13], np.linalg.solve(I, T[:, i]), rtol=0, atol=1e-12)
    assert np.abs(F).sum() > 0 and np.abs(T).sum() > 0  # both kinds exercised
    F[0, 0] = 99.0  # a copy: the model's allocation cannot be changed from outside
    assert itf.input_allocation()[0][0, 0] != 99.0
