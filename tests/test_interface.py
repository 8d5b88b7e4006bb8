"""Invariants of the nonlinear image model (paper eqs. 4-9, 41-46) and its dynamics."""

import numpy as np
import pytest
from helpers import TABLE1_INERTIA, TABLE1_MASS, random_interface, six_inputs, table1
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from fpcontrol import Actuator, Interface, Magnet, ModelError, RigidBody, Superconductor
from fpcontrol.plant.symbolic import dynamics_function, energy_function, wrench_function

seeds = st.integers(0, 2**32 - 1)


def _random_pose(rng, it, scale=3e-3, angle=0.2):
    r = it.fc_position + rng.normal(0, scale, 3)
    q = (Rotation.from_rotvec(rng.normal(0, angle, 3)) * Rotation.from_quat(it.fc_quaternion)).as_quat()
    return r, q


def test_zero_wrench_at_field_cooling(design_path):
    from fpcontrol.design import load_design

    it = load_design(design_path).interface
    F, T = it.wrench(it.fc_position, it.fc_quaternion)
    # frozen and mobile images coincide with opposite moments: exact cancellation
    assert np.all(F == 0.0) and np.all(T == 0.0)


@settings(max_examples=25, deadline=None)
@given(seed=seeds)
def test_zero_wrench_at_field_cooling_random_configurations(seed):
    rng = np.random.default_rng(seed)
    it = random_interface(rng, n_magnets=int(rng.integers(1, 5)), n_sc=int(rng.integers(1, 4)))
    F, T = it.wrench(it.fc_position, it.fc_quaternion)
    np.testing.assert_allclose(F, 0.0, atol=1e-9)  # cancellation up to round-off of ~1e3 N terms
    np.testing.assert_allclose(T, 0.0, atol=1e-11)


@settings(max_examples=30, deadline=None)
@given(seed=seeds)
def test_force_and_torque_are_minus_energy_gradient(seed):
    rng = np.random.default_rng(seed)
    it = random_interface(rng, n_magnets=int(rng.integers(1, 4)), n_sc=int(rng.integers(1, 3)))
    r, q = _random_pose(rng, it)
    F, T = it.wrench(r, q)
    h, ha = 1e-7, 1e-6
    gF = np.array([(it.potential_energy(r + h * e, q) - it.potential_energy(r - h * e, q)) / (2 * h)
                   for e in np.eye(3)])
    R0 = Rotation.from_quat(q)
    gT = np.array([
        (it.potential_energy(r, (Rotation.from_rotvec(ha * e) * R0).as_quat())
         - it.potential_energy(r, (Rotation.from_rotvec(-ha * e) * R0).as_quat())) / (2 * ha)
        for e in np.eye(3)])
    # central differences: truncation ~(h/gap)^2 ~ 1e-10 relative, round-off ~ eps*U/h
    np.testing.assert_allclose(F, -gF, rtol=1e-5, atol=1e-6 * (np.abs(F).max() + 1e-12))
    np.testing.assert_allclose(T, -gT, rtol=1e-5, atol=1e-6 * (np.abs(T).max() + 1e-12))


@settings(max_examples=25, deadline=None)
@given(seed=seeds)
def test_invariance_under_rigid_motion_of_everything(seed):
    rng = np.random.default_rng(seed)
    it = random_interface(rng, n_magnets=2, n_sc=2)
    r, q = _random_pose(rng, it)
    G = Rotation.from_rotvec(rng.normal(0, 1.0, 3))
    d = rng.normal(0, 0.5, 3)
    moved = Interface(
        it.body, it.magnets,
        [Superconductor(G.apply(s.point) + d, G.apply(s.normal), name=s.name) for s in it.superconductors],
        field_cooling_position=G.apply(it.fc_position) + d,
        field_cooling_quaternion=(G * Rotation.from_quat(it.fc_quaternion)).as_quat(),
    )
    F, T = it.wrench(r, q)
    F2, T2 = moved.wrench(G.apply(r) + d, (G * Rotation.from_quat(q)).as_quat())
    # same physics in another inertial frame: the wrench rotates with it (round-off only)
    np.testing.assert_allclose(F2, G.apply(F), rtol=1e-9, atol=1e-9 * np.abs(F).max())
    np.testing.assert_allclose(T2, G.apply(T), rtol=1e-9, atol=1e-9 * np.abs(T).max())
    np.testing.assert_allclose(moved.potential_energy(G.apply(r) + d, (G * Rotation.from_quat(q)).as_quat()),
                               it.potential_energy(r, q), rtol=1e-10)


def test_newtons_third_law_between_body_and_superconductors():
    # the force on the images (the superconductor's reaction) balances the force on the body:
    # computed by moving all superconductors instead of the body (translation invariance)
    rng = np.random.default_rng(3)
    it = random_interface(rng, n_magnets=3, n_sc=2)
    r, q = _random_pose(rng, it)
    F, _ = it.wrench(r, q)
    d = np.array([1e-7, -2e-7, 5e-8])
    shifted = Interface(it.body, it.magnets,
                        [Superconductor(s.point - d, s.normal, name=s.name) for s in it.superconductors],
                        field_cooling_position=it.fc_position - d, field_cooling_quaternion=it.fc_quaternion)
    dU_sc = shifted.potential_energy(r, q) - it.potential_energy(r, q)
    dU_body = it.potential_energy(r + d, q) - it.potential_energy(r, q)
    # moving the target by -d is the same as moving the chaser by +d (first order, O(d^2))
    np.testing.assert_allclose(dU_sc, dU_body, rtol=1e-6)
    np.testing.assert_allclose(dU_body, -F @ d, rtol=1e-4)


def test_batch_matches_single_and_casadi_matches_numpy():
    rng = np.random.default_rng(7)
    it = random_interface(rng, n_magnets=3, n_sc=2, actuators=six_inputs())
    poses = [_random_pose(rng, it) for _ in range(5)]
    R = np.array([p[0] for p in poses])
    Q = np.array([p[1] for p in poses])
    Fb, Tb = it.wrench(R, Q)
    fw = wrench_function(it)
    for i in range(5):
        F, T = it.wrench(R[i], Q[i])
        np.testing.assert_allclose(Fb[i], F, rtol=1e-13, atol=0)  # same arithmetic
        Fc, Tc = fw(R[i], Q[i], np.zeros(6))
        np.testing.assert_allclose(Fc.full().ravel(), F, rtol=1e-12, atol=1e-15)  # op order only
        np.testing.assert_allclose(Tc.full().ravel(), T, rtol=1e-12, atol=1e-17)
    x = np.concatenate([R, rng.normal(0, 0.01, (5, 3)), Q, rng.normal(0, 0.1, (5, 3))], axis=1)
    u = rng.normal(0, 0.01, (5, 6))
    fd, fe = dynamics_function(it), energy_function(it)
    xd = it.dynamics(x, u)
    for i in range(5):
        np.testing.assert_allclose(fd(x[i], u[i]).full().ravel(), xd[i], rtol=1e-11, atol=1e-14)
        np.testing.assert_allclose(float(fe(x[i], u[i])), it.energy(x[i], u[i]), rtol=1e-12)


def test_table1_axial_stiffness_matches_coaxial_closed_form():
    # at field cooling the frozen image (parallel, attracts) and the mobile image
    # (antiparallel, repels) both sit at rho = 2h below the magnet, with coaxial force
    # magnitude c / rho^4, c = 3 mu0 m^2 / (2 pi). Raising the magnet by dz lengthens the
    # frozen distance by dz and the mobile distance by 2 dz, so
    # dF/dz = +4c/rho^5 - 2 * 4c/rho^5 = -4c/rho^5.
    it = table1()
    h = 1e-7
    Fp = it.wrench(it.fc_position + [0, 0, h], it.fc_quaternion)[0][2]
    Fm = it.wrench(it.fc_position - [0, 0, h], it.fc_quaternion)[0][2]
    F = 0.5 * (Fp - Fm)
    rho, m = 0.02, 0.8815
    c = 3 * 4e-7 * m**2 / 2  # 3 mu0 m^2 / (2 pi) with mu0 = 4 pi 1e-7
    k_expected = 4 * c / rho**5
    np.testing.assert_allclose(-F / h, k_expected, rtol=1e-8)  # central FD, (h/rho)^2 ~ 3e-11 truncation
    # the paper's 146.4 rad/s z mode (Table II)
    np.testing.assert_allclose(np.sqrt(k_expected / TABLE1_MASS), 146.376, atol=0.01)


def test_undamped_energy_is_conserved_over_many_periods():
    it = table1(gravity=[0, 0, -9.80665])
    x0 = it.field_cooled_state()
    x0[:3] += [4e-4, -3e-4, 2e-4]
    x0[6:10] = Rotation.from_rotvec([0.05, -0.03, 0.2]).as_quat()
    x0[10:13] = [1.0, -0.5, 3.0]
    f = dynamics_function(it)
    E0 = it.energy(x0)
    # 0.5 s spans ~12 periods of the 146 rad/s mode and ~3 of the 37 rad/s tilt mode
    sol = solve_ivp(lambda t, x: f(x, []).full().ravel(), (0, 0.5), x0, method="DOP853", rtol=1e-12,
                    atol=1e-15, dense_output=False, t_eval=np.linspace(0, 0.5, 51))
    assert sol.success
    E = it.energy(sol.y.T)
    scale = abs(it.potential_energy(it.fc_position, it.fc_quaternion))
    # drift of a 1e-12 tolerance integration: ~1e-9 of the interaction-energy scale
    assert np.max(np.abs(E - E0)) < 1e-8 * scale
    # the motion is not trivial: kinetic energy exchanged is many orders above the drift
    assert np.ptp(0.5 * TABLE1_MASS * np.sum(sol.y.T[:, 3:6] ** 2, axis=1)) > 1e3 * np.max(np.abs(E - E0))


def test_damping_dissipates_energy():
    it = table1(translational_damping=0.5, rotational_damping=1e-5)
    x0 = it.field_cooled_state()
    x0[:3] += [3e-4, 0, 2e-4]
    x0[10:13] = [2.0, 0, 0]
    f = dynamics_function(it)
    sol = solve_ivp(lambda t, x: f(x, []).full().ravel(), (0, 0.2), x0, method="DOP853", rtol=1e-11,
                    atol=1e-14, t_eval=np.linspace(0, 0.2, 41))
    E = it.energy(sol.y.T)
    assert np.all(np.diff(E) < 1e-15)  # monotone non-increasing, round-off allowance
    assert E[-1] < E[0] - 0.5 * (E[0] - it.energy(it.field_cooled_state()))


def test_gyroscopic_term_and_inputs():
    # at field cooling the wrench vanishes, so omega_dot = I^-1 (tau_u - omega x I omega)
    J = np.diag([1e-5, 2e-5, 3e-5])
    it = Interface(RigidBody(0.1, J), [Magnet.from_moment([0, 0, 0], [0, 0, 1], 0.5)],
                   [Superconductor([0, 0, 0], [0, 0, 1])], field_cooling_position=[0, 0, 0.02],
                   actuators=six_inputs())
    x = it.field_cooled_state()
    w = np.array([1.0, 2.0, 3.0])
    x[10:13] = w
    u = np.array([0.01, 0.02, -0.03, 1e-5, 0, -2e-5])
    xd = it.dynamics(x, u)
    np.testing.assert_allclose(xd[3:6], u[:3] / 0.1, rtol=1e-14)  # body = inertial here
    np.testing.assert_allclose(xd[10:13], np.linalg.solve(J, u[3:] - np.cross(w, J @ w)), rtol=1e-12)
    # quaternion kinematics: q_dot = 1/2 q (x) [w, 0]
    np.testing.assert_allclose(xd[6:10], 0.5 * np.array([w[0], w[1], w[2], 0.0]), rtol=1e-15)


def test_body_force_input_is_rotated_to_inertial():
    it = table1(actuators=six_inputs())
    x = it.field_cooled_state()
    R = Rotation.from_rotvec([0, 0, np.pi / 2])
    x[6:10] = R.as_quat()
    xd = it.dynamics(x, [0.01, 0, 0, 0, 0, 0])
    F, _ = it.wrench(x[:3], x[6:10])
    np.testing.assert_allclose(xd[3:6] - F / TABLE1_MASS, R.apply([0.01, 0, 0]) / TABLE1_MASS, atol=1e-12)


def test_frame_invariance_of_inertia_value():
    # sanity of the helper constants against the authors' formula 2/5 M (0.01905 m)^2
    np.testing.assert_allclose(TABLE1_INERTIA, 0.4 * TABLE1_MASS * 0.01905**2, rtol=1e-3)


def test_bad_calls_raise_model_error():
    it = table1()
    with pytest.raises(ModelError, match="trailing dimension 3"):
        it.wrench([0, 0], [0, 0, 0, 1])
    with pytest.raises(ModelError, match="non-finite"):
        it.wrench([0, 0, np.nan], [0, 0, 0, 1])
    with pytest.raises(ModelError, match="non-zero"):
        it.wrench([0, 0, 0.01], [0, 0, 0, 0])
    with pytest.raises(ModelError, match="batch shape"):
        it.wrench(np.zeros((2, 3)), np.zeros((3, 4)) + [0, 0, 0, 1])
    with pytest.raises(ModelError, match="trailing dimension 13"):
        it.dynamics(np.zeros(12))


def test_mobile_images_mirror_the_magnets_and_cancel_frozen_at_field_cooling():
    rng = np.random.default_rng(11)
    it = random_interface(rng, n_magnets=3, n_sc=2)
    fpos, fmom = it.frozen_images
    mpos, mmom = it.mobile_images(it.fc_position, it.fc_quaternion)
    np.testing.assert_allclose(mpos, fpos, atol=1e-15)  # same mirror points, round-off only
    np.testing.assert_allclose(mmom, -fmom, atol=1e-15)  # opposite moments
    r, q = _random_pose(rng, it)
    p, m = it.magnet_states(r, q)
    mpos, mmom = it.mobile_images(r, q)
    for k, sc in enumerate(it.superconductors):
        S = sc.reflection
        for j in range(it.n_magnets):
            s_ = k * it.n_magnets + j
            np.testing.assert_allclose(mpos[s_], sc.point + S @ (p[j] - sc.point), atol=1e-15)
            np.testing.assert_allclose(mmom[s_], S @ m[j], atol=1e-15)


def test_component_tuple_api_is_the_array_api():
    """``rhs``, ``terms`` and ``mechanical_energy`` (numpy and CasADi) behind the array methods."""
    import casadi as ca

    from fpcontrol.plant.backends import CASADI, NUMPY

    rng = np.random.default_rng(21)
    base = random_interface(rng, n_magnets=2, n_sc=2)
    coil = Magnet.from_electromagnet([0.0, 0.01, 0.0], [0, 0, 1], 5.0, 1e-3, 200, 2.0, name="coil")
    it = Interface(base.body, [*base.magnets, coil], base.superconductors,
                   field_cooling_position=base.fc_position,
                   actuators=[*six_inputs(), Actuator("i_coil", "current", 1.0, magnet=2)])
    r, q = _random_pose(rng, it)
    u = rng.normal(0, 0.3, it.n_inputs)
    x = np.r_[r, rng.normal(0, 1e-2, 3), q, rng.normal(0, 0.1, 3)]
    F, T = it.wrench(r, q, u)
    Fc, Tc, Uc = it.terms(tuple(r), tuple(q), tuple(u), NUMPY)
    # the array methods call these: identical numbers
    np.testing.assert_array_equal(np.array(Fc), F)
    np.testing.assert_array_equal(np.array(Tc), T)
    np.testing.assert_array_equal(np.array(it.rhs(tuple(x), tuple(u), NUMPY)), it.dynamics(x, u))
    assert float(it.mechanical_energy(tuple(x), tuple(u), NUMPY)) == float(it.energy(x, u))
    # the coil current changes the wrench (the mapping of inputs to currents is inside terms)
    assert not np.allclose(np.array(it.terms(tuple(r), tuple(q), None, NUMPY)[0]), F, rtol=1e-6)
    # the same definition on CasADi symbols
    xs, us = ca.SX.sym("x", 13), ca.SX.sym("u", it.n_inputs)
    f = ca.Function("f", [xs, us], [ca.vertcat(*it.rhs(tuple(xs[i] for i in range(13)),
                                                       tuple(us[i] for i in range(it.n_inputs)), CASADI))])
    # CasADi reorders the arithmetic: round-off relative to the largest rate
    xd = it.dynamics(x, u)
    np.testing.assert_allclose(np.asarray(f(x, u)).ravel(), xd, rtol=0, atol=1e-12 * np.abs(xd).max())
