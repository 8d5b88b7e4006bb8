"""Two free bodies (plant/twobody.py): reactions, conservation laws, invariance, the fixed
target as the infinite-mass limit, the reduced mass, Clohessy–Wiltshire, the relative and
absolute plants (closed form = CasADi AD = finite differences)."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import random_interface, six_inputs
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from fpcontrol import Actuator, Interface, Magnet, RigidBody, Superconductor
from fpcontrol.errors import DesignError, EquilibriumError, ModelError
from fpcontrol.plant.equilibrium import find_equilibrium
from fpcontrol.plant.interface import Coil
from fpcontrol.plant.linearization import linearize, state_matrices
from fpcontrol.plant.relative_plant import (
    relative_deviation_dynamics,
    relative_maps,
    two_body_state_matrices,
)
from fpcontrol.plant.simulation import EventIntegrator, simulate
from fpcontrol.plant.symbolic import dynamics_function
from fpcontrol.plant.twobody import TwoBody, find_two_body_equilibrium, hill_matrices

seeds = st.integers(0, 2**32 - 1)
EYE = np.eye(3)


def _target_actuators():
    return ([Actuator(f"target_f{a}", "force", 0.2, EYE[i]) for i, a in enumerate("xyz")]
            + [Actuator(f"target_t{a}", "torque", 1e-3, EYE[i]) for i, a in enumerate("xyz")])


def _with_coil(base: Interface, **kw) -> Interface:
    """The random interface with one coil beside the magnets, 1 to 2 cm in front of every
    plane, as an input."""
    xy = np.array([0.02, -0.01])
    height = max(s.point[2] - ((xy - s.point[:2]) @ s.normal[:2]) / s.normal[2]
                 for s in base.superconductors)
    coil = Coil(np.r_[xy, height + 0.015], [0.2, 0.1, 1.0], 100, 1e-3, 2.0, name="c1", **kw)
    return Interface(base.body, base.magnets, base.superconductors,
                     field_cooling_position=base.fc_position, coils=[coil],
                     actuators=[*base.actuators, Actuator("i_c1", "coil_current", 1.0, coil=0)])


def _random_model(rng, *, coil=False, target_mass=None, **kw) -> TwoBody:
    base = random_interface(rng, n_magnets=int(rng.integers(1, 4)), n_sc=int(rng.integers(1, 3)),
                            actuators=six_inputs())
    itf = _with_coil(base) if coil else base
    m = float(rng.uniform(0.1, 2.0)) if target_mass is None else target_mass
    inertia = np.diag(rng.uniform(1e-4, 1e-3, 3)) * m
    return TwoBody(itf, RigidBody(m, inertia), target_actuators=_target_actuators(), **kw)


def _random_state(rng, model: TwoBody, *, offset=1e-3, rate=0.3, speed=1e-2) -> np.ndarray:
    itf = model.interface
    rel = np.r_[itf.fc_position + rng.normal(0, offset, 3), rng.normal(0, speed, 3),
                (Rotation.from_rotvec(rng.normal(0, 0.05, 3))
                 * Rotation.from_quat(itf.fc_quaternion)).as_quat(),
                rng.normal(0, rate, 3)]
    tgt = np.r_[rng.normal(0, 0.2, 3), rng.normal(0, speed, 3),
                Rotation.from_rotvec(rng.normal(0, 1.0, 3)).as_quat(), rng.normal(0, rate, 3)]
    return model.absolute_states(rel, tgt)


def _rel(X, Y):
    return np.max(np.abs(X - Y)) / np.max(np.abs(Y))


# ---------------------------------------------------------------------------- reactions
@settings(max_examples=25, deadline=None)
@given(seed=seeds)
def test_the_target_takes_the_exact_reaction(seed):
    """Force and torque on the target are minus the energy gradient in the target's own pose."""
    rng = np.random.default_rng(seed)
    model = _random_model(rng, coil=bool(rng.integers(0, 2)))
    x = _random_state(rng, model)
    u = np.zeros(model.n_inputs)
    u[6:model.interface.n_inputs] = rng.normal(0, 0.5, model.interface.n_inputs - 6)  # currents
    F, tau_c, tau_t = model.wrench(x, u)
    h, ha = 1e-7, 1e-6

    E0 = float(model.mechanical_energy(tuple(x), tuple(u)))

    def U(xx):
        return float(model.mechanical_energy(tuple(xx), tuple(u))) - E0

    def moved(dr=None, rot=None, body=13):
        xx = x.copy()
        if dr is not None:
            xx[body:body + 3] += dr
        if rot is not None:  # rotate the body about its own centre of mass, inertial axes
            q0 = Rotation.from_quat(x[body + 6:body + 10])
            xx[body + 6:body + 10] = (Rotation.from_rotvec(rot) * q0).as_quat()
        return xx

    # kinetic energy does not change with the pose: differences of the energy are of U alone
    gF_t = np.array([(U(moved(h * e)) - U(moved(-h * e))) / (2 * h) for e in EYE])
    gT_t = np.array([(U(moved(rot=ha * e)) - U(moved(rot=-ha * e))) / (2 * ha) for e in EYE])
    gF_c = np.array([(U(moved(h * e, body=0)) - U(moved(-h * e, body=0))) / (2 * h) for e in EYE])
    # central differences of the energy: truncation ~(h/gap)^2, round-off ~eps*U/h
    tol_F = 1e-6 * np.abs(F).max() + 1e-12
    np.testing.assert_allclose(-gF_c, F, rtol=1e-5, atol=tol_F)
    np.testing.assert_allclose(-gF_t, -F, rtol=1e-5, atol=tol_F)  # Newton's third law
    np.testing.assert_allclose(-gT_t, tau_t, rtol=1e-5, atol=1e-6 * np.abs(tau_t).max() + 1e-14)
    # and the reaction torque is the closed form -tau_c - (r_c - r_t) x F
    np.testing.assert_allclose(tau_t, -tau_c - np.cross(x[0:3] - x[13:16], F), rtol=1e-13,
                               atol=1e-13 * np.abs(tau_t).max())


@settings(max_examples=8, deadline=None)
@given(seed=seeds)
def test_momentum_and_energy_are_conserved_over_a_free_run(seed):
    rng = np.random.default_rng(seed)
    model = _random_model(rng, coil=bool(rng.integers(0, 2)))
    x0 = _random_state(rng, model)
    u = np.zeros(model.n_inputs)
    u[6:model.interface.n_inputs] = rng.normal(0, 0.5, model.interface.n_inputs - 6)  # constant currents
    f = dynamics_function(model)
    sol = solve_ivp(lambda t, x: f(x, u).full().ravel(), (0.0, 0.3), x0, method="DOP853",
                    rtol=1e-12, atol=1e-15, t_eval=np.linspace(0.0, 0.3, 31))
    assert sol.success
    X = sol.y.T
    P, L = model.momentum(X)
    mc, mt = model.chaser.mass, model.target.mass
    # momentum scales: the sum of the magnitudes of each body's contributions
    p_scale = mc * np.linalg.norm(x0[3:6]) + mt * np.linalg.norm(x0[16:19])
    l_scale = (mc * np.linalg.norm(np.cross(x0[0:3], x0[3:6]))
               + mt * np.linalg.norm(np.cross(x0[13:16], x0[16:19]))
               + np.linalg.norm(model.chaser.inertia @ x0[10:13])
               + np.linalg.norm(model.target.inertia @ x0[23:26]))
    # issue 12: linear and angular momentum to 1e-10 relative (DOP853 at rtol 1e-12)
    assert np.max(np.abs(P - P[0])) < 1e-10 * p_scale
    assert np.max(np.abs(L - L[0])) < 1e-10 * l_scale
    itf = model.interface
    scale = abs(itf.potential_energy(itf.fc_position, itf.fc_quaternion))
    E = model.energy(X, u)
    # issue 12: total energy to 1e-8 of the interaction-energy scale
    assert np.max(np.abs(E - E[0])) < 1e-8 * scale
    # the motion is not trivial: the bodies exchange far more momentum than the drift
    assert np.ptp(mc * X[:, 3:6], axis=0).max() > 1e4 * np.max(np.abs(P - P[0]))


@settings(max_examples=20, deadline=None)
@given(seed=seeds)
def test_invariance_under_a_rigid_motion_of_the_whole_system(seed):
    rng = np.random.default_rng(seed)
    model = _random_model(rng, coil=True)
    x = _random_state(rng, model)
    u = rng.normal(0, 0.05, model.n_inputs)
    G = Rotation.from_rotvec(rng.normal(0, 1.0, 3))
    d = rng.normal(0, 0.5, 3)
    y = x.copy()
    for o in (0, 13):
        y[o:o + 3] = G.apply(x[o:o + 3]) + d
        y[o + 3:o + 6] = G.apply(x[o + 3:o + 6])
        y[o + 6:o + 10] = (G * Rotation.from_quat(x[o + 6:o + 10])).as_quat()
    # the relative states do not see the motion (round-off of the rotations)
    np.testing.assert_allclose(model.relative_states(y), model.relative_states(x), rtol=0, atol=1e-12)
    xd, yd = model.dynamics(x, u), model.dynamics(y, u)
    for o in (0, 13):
        # accelerations rotate with the frame; body rates and their derivatives do not
        np.testing.assert_allclose(yd[o + 3:o + 6], G.apply(xd[o + 3:o + 6]), rtol=1e-9,
                                   atol=1e-10 * np.abs(xd[o + 3:o + 6]).max())
        np.testing.assert_allclose(yd[o + 10:o + 13], xd[o + 10:o + 13], rtol=1e-9,
                                   atol=1e-10 * np.abs(xd[o + 10:o + 13]).max())
    np.testing.assert_allclose(model.energy(y, u), model.energy(x, u), rtol=1e-11)


# ---------------------------------------------------------------------------- the fixed limit
def _heavy(itf: Interface, factor=1e9) -> TwoBody:
    mc = itf.body.mass
    return TwoBody(itf, RigidBody(factor * mc, factor * itf.body.inertia))


@settings(max_examples=10, deadline=None)
@given(seed=seeds)
def test_a_very_heavy_target_is_the_fixed_plane(seed):
    rng = np.random.default_rng(seed)
    base = random_interface(rng, n_magnets=int(rng.integers(1, 4)), n_sc=int(rng.integers(1, 3)),
                            actuators=six_inputs())
    itf = _with_coil(base) if rng.integers(0, 2) else base
    model = _heavy(itf)
    # wrench: with the target at rest at the origin it is the fixed-plane wrench
    r = itf.fc_position + rng.normal(0, 1e-3, 3)
    q = (Rotation.from_rotvec(rng.normal(0, 0.05, 3))).as_quat()
    x = model.absolute_states(np.r_[r, np.zeros(3), q, np.zeros(3)], np.r_[np.zeros(9), 1.0, np.zeros(3)])
    F, tau, _ = model.wrench(x)
    F1, tau1 = itf.wrench(r, q)
    np.testing.assert_allclose(F, F1, rtol=1e-12, atol=1e-12 * np.abs(F1).max())  # same arithmetic
    np.testing.assert_allclose(tau, tau1, rtol=1e-12, atol=1e-12 * np.abs(tau1).max())
    # equilibrium and linear plant: a 1e9 heavier target moves 1e-9 as much
    eq = find_two_body_equilibrium(model)
    eq1 = find_equilibrium(itf)
    np.testing.assert_allclose(eq.state[0:3], eq1.position, rtol=1e-8, atol=1e-12)
    A, B = two_body_state_matrices(model, eq)
    A1, B1 = state_matrices(itf, eq1)
    # issue 12: to 1e-8 relative (the reduced mass differs from the chaser's by 1e-9)
    big = np.abs(A1) > 1e-6 * np.abs(A1).max()
    assert np.max(np.abs(A - A1)[big] / np.abs(A1)[big]) < 1e-8
    assert np.max(np.abs(A - A1)[~big]) < 1e-8 * np.abs(A1).max()
    assert _rel(B, B1) < 1e-8


def test_a_very_heavy_target_flies_the_fixed_plane_trajectory():
    rng = np.random.default_rng(4)
    itf = random_interface(rng, n_magnets=2, n_sc=2)
    model = _heavy(itf)
    x1 = itf.field_cooled_state()
    x1[:3] += [4e-4, -2e-4, 3e-4]
    x1[10:13] = [0.5, -0.2, 0.1]
    x2 = model.absolute_states(x1, np.r_[np.zeros(9), 1.0, np.zeros(3)])
    t1 = simulate(itf, x1, 0.1, sample_time=1e-3)
    t2 = simulate(model, x2, 0.1, sample_time=1e-3)
    rel = model.relative_states(t2.x)
    # the target recoils 1e-9 as far as the chaser moves; integrator tolerance 1e-10
    np.testing.assert_allclose(rel[:, 0:3], t1.x[:, 0:3], rtol=0, atol=1e-8 * np.ptp(t1.x[:, 0:3]))
    np.testing.assert_allclose(rel[:, 10:13], t1.x[:, 10:13], rtol=0, atol=1e-7 * np.ptp(t1.x[:, 10:13]))


def test_equal_masses_raise_the_axial_frequency_by_root_two():
    # one magnet at the centre of mass over one plane: the axial mode is decoupled, and the
    # relative translation has the reduced mass m/2
    m, J = 0.0272, 3.948e-6
    itf = Interface(RigidBody(m, [J] * 3), [Magnet.from_moment([0, 0, 0], [0, 0, 1], 0.8815, name="m1")],
                    [Superconductor([0, 0, 0], [0, 0, 1], name="sc1")], field_cooling_position=[0, 0, 0.01])
    model = TwoBody(itf, RigidBody(m, np.diag([J] * 3)))
    fixed = linearize(itf)
    free = linearize(model)

    def axial(plant):
        i = plant.states.index("z")
        return np.sqrt(-plant.A[plant.states.index("vz"), i])

    w_fixed, w_free = axial(fixed), axial(free)
    assert w_fixed == pytest.approx(146.376, abs=0.01)  # the paper's Table II z mode
    # issue 12: sqrt(2) to 1e-9 (round-off of the stiffness only)
    assert abs(w_free / w_fixed - np.sqrt(2.0)) < 1e-9
    # the axial eigenvalue of the whole relative plant, not only its diagonal entry
    ev = np.abs(np.linalg.eigvals(free.A).imag)
    assert np.min(np.abs(ev - np.sqrt(2.0) * w_fixed)) < 1e-9 * w_fixed


# ---------------------------------------------------------------------------- orbit
def _cw(x0, v0, n, t):
    """Closed-form Clohessy–Wiltshire solution (x radial, y along-track, z orbit normal)."""
    c, s = np.cos(n * t), np.sin(n * t)
    x = (4 - 3 * c) * x0[0] + s / n * v0[0] + 2 / n * (1 - c) * v0[1]
    y = 6 * (s - n * t) * x0[0] + x0[1] - 2 / n * (1 - c) * v0[0] + (4 * s - 3 * n * t) / n * v0[1]
    z = c * x0[2] + s / n * v0[2]
    return np.stack([x, y, z], axis=-1)


def test_free_relative_motion_is_clohessy_wiltshire_over_one_orbit():
    # no superconductor: the magnets have nothing to pin to, no force acts
    n = 0.0011
    itf = Interface(RigidBody(4.0, [0.03, 0.03, 0.007]),
                    [Magnet.from_moment([0, 0, -0.15], [0, 0, 1], 3.0, name="m1")], [],
                    field_cooling_position=[0, 0, 0.3])
    model = TwoBody(itf, RigidBody(12.0, np.diag([0.13, 0.13, 0.08])), mean_motion=n)
    r0, v0 = np.array([5.0, -20.0, 3.0]), np.array([1e-3, -2e-3, 5e-4])
    x0 = model.absolute_states(np.r_[r0, v0, 0, 0, 0, 1, 0.01, -0.02, 0.005],
                               np.r_[np.zeros(9), 1.0, np.zeros(3)])
    T = 2 * np.pi / n
    t = np.linspace(0, T, 41)
    f = dynamics_function(model)
    sol = solve_ivp(lambda _t, x: f(x, []).full().ravel(), (0, T), x0, method="DOP853", rtol=1e-13,
                    atol=1e-14, t_eval=t)
    assert sol.success
    rel = model.relative_states(sol.y.T)
    ref = _cw(r0, v0, n, t)
    # issue 12: 1e-9 of the motion's size over one orbit
    assert np.max(np.abs(rel[:, 0:3] - ref)) < 1e-9 * np.max(np.abs(ref))
    # the target at rest at the origin of its LVLH frame stays there
    assert np.max(np.abs(sol.y.T[:, 13:16])) == 0.0
    # and with n = 0 nothing changes: straight-line motion
    still = TwoBody(itf, model.target)
    xd = still.dynamics(x0)
    np.testing.assert_array_equal(xd[3:6], 0.0)


def test_hill_terms_in_the_linear_plant_and_the_v_bar_equilibrium():
    from conftest import ROOT

    from fpcontrol.design import load_design

    d = load_design(ROOT / "designs" / "cubesat_free_target.toml")
    model = d.model
    assert model.mean_motion == pytest.approx(0.0011)
    pose = (d.target.initial_state[0:3], d.target.initial_state[6:10])
    eq = find_two_body_equilibrium(model, target_pose=pose)
    # V-bar: the docking axis is along-track, where the Hill terms load nothing: both at rest
    assert eq.residual_acceleration < 1e-15
    np.testing.assert_allclose(eq.state[0:3] - eq.state[13:16], [0, 0.33, 0], atol=1e-12)
    for frame in ("relative", "absolute"):
        A, B = two_body_state_matrices(model, eq, frame=frame)
        Aa, Ba = two_body_state_matrices(model, eq, frame=frame, method="casadi")
        Af, Bf = two_body_state_matrices(model, eq, frame=frame, method="finite_difference")
        # issue 12: closed form = AD = central differences to 1e-9 relative
        assert _rel(A, Aa) < 1e-9 and _rel(B, Ba) < 1e-9
        assert _rel(A, Af) < 1e-9 and _rel(B, Bf) < 1e-9
    A, _ = two_body_state_matrices(model, eq, frame="absolute")
    C_r, C_v = hill_matrices(0.0011)
    # the Hill terms sit in both bodies' velocity rows, beside the pinning stiffness
    A0, _ = two_body_state_matrices(TwoBody(model.interface, model.target,
                                            target_actuators=model.target_actuators), eq, frame="absolute")
    np.testing.assert_allclose(A[3:6, 3:6] - A0[3:6, 3:6], C_v, atol=1e-18)
    np.testing.assert_allclose(A[15:18, 12:15] - A0[15:18, 12:15], C_r, atol=1e-15)


def test_an_off_axis_dock_in_orbit_has_no_rest_state():
    # docking axis between radial and orbit normal: the tidal force across it torques the pair
    itf = Interface(RigidBody(4.0, [0.03, 0.03, 0.007]),
                    [Magnet.from_moment([0, 0, 0], [0, 0, 1], 3.0, name="m1")],
                    [Superconductor([0, 0, 0], [0, 0, 1])], field_cooling_position=[0, 0, 0.03])
    model = TwoBody(itf, RigidBody(12.0, np.diag([0.13, 0.13, 0.08])), mean_motion=0.0011)
    tilt = Rotation.from_rotvec([0, np.pi / 4, 0]).as_quat()
    with pytest.raises(EquilibriumError, match="no rest state of the pair"):
        find_two_body_equilibrium(model, target_pose=(np.zeros(3), tilt))
    # radial (R-bar): the pin takes the tidal tension and the pair rests, centre of mass on orbit
    rbar = Rotation.from_rotvec([0, np.pi / 2, 0]).as_quat()  # target z -> LVLH x
    eq = find_two_body_equilibrium(model, target_pose=(np.zeros(3), rbar))
    mu = model.reduced_mass
    F, _, _ = model.wrench(eq.state)
    d = eq.state[0:3] - eq.state[13:16]
    K = eq.relative.stiffness[2, 2]
    # the Newton tolerance of the equilibrium: 1e-10 of the force of one gap of stiffness
    np.testing.assert_allclose(F, -mu * hill_matrices(0.0011)[0] @ d, rtol=0, atol=1e-10 * K * 0.03)
    assert abs(F[0]) > 1e3 * 1e-10 * K * 0.03  # the tidal tension is resolved
    np.testing.assert_allclose(4.0 * eq.state[0:3] + 12.0 * eq.state[13:16], 0.0, atol=1e-15)


# ---------------------------------------------------------------------------- linear plants
@settings(max_examples=6, deadline=None)
@given(seed=seeds)
def test_relative_and_absolute_plants_closed_form_ad_and_fd(seed):
    rng = np.random.default_rng(seed)
    model = _random_model(rng, coil=True)
    pose = (rng.normal(0, 0.2, 3), Rotation.from_rotvec(rng.normal(0, 1, 3)).as_quat())
    eq = find_two_body_equilibrium(model, target_pose=pose)
    for frame in ("relative", "absolute"):
        A, B = two_body_state_matrices(model, eq, frame=frame)
        Aa, Ba = two_body_state_matrices(model, eq, frame=frame, method="casadi")
        Af, Bf = two_body_state_matrices(model, eq, frame=frame, method="finite_difference")
        # issue 12: <= 1e-9 relative, two bodies as for one (FD truncation ~1e-10 here)
        assert _rel(A, Aa) < 1e-9 and _rel(B, Ba) < 1e-9
        assert _rel(A, Af) < 1e-9 and _rel(B, Bf) < 1e-9
    # the coil current column, on its own scale: AD and FD again
    j = model.input_names.index("i_c1")
    A, B = two_body_state_matrices(model, eq)
    _, Ba = two_body_state_matrices(model, eq, method="casadi")
    _, Bf = two_body_state_matrices(model, eq, method="finite_difference")
    assert np.abs(B[:, j]).max() > 0
    assert _rel(B[:, j], Ba[:, j]) < 1e-9 and _rel(B[:, j], Bf[:, j]) < 1e-8  # FD step 1e-5 A


def test_relative_plant_is_the_projection_of_the_absolute_one_in_free_space():
    rng = np.random.default_rng(8)
    model = _random_model(rng, coil=True)
    eq = find_two_body_equilibrium(model, target_pose=(np.array([0.1, 0.2, -0.3]),
                                                       Rotation.from_rotvec([0.3, -1.0, 0.2]).as_quat()))
    A, B = two_body_state_matrices(model, eq, frame="absolute")
    H, G = relative_maps(model, eq)
    np.testing.assert_allclose(H @ G, np.eye(12), atol=1e-15)
    # free space: the relative subspace is closed, H A = A_rel H for every absolute deviation
    A_rel, _ = two_body_state_matrices(model, eq)
    np.testing.assert_allclose(H @ A, A_rel @ H, rtol=0, atol=1e-10 * np.abs(A_rel).max())
    # and the nonlinear relative deviation dynamics vanish at the equilibrium
    f = relative_deviation_dynamics(model, eq)
    assert np.max(np.abs(f(np.zeros(12)))) < 1e-12 * np.abs(A_rel).max()


def test_linearize_two_body_names_inputs_and_frames():
    rng = np.random.default_rng(9)
    model = _random_model(rng, coil=True)
    rel = linearize(model, sample_time=1e-3)
    assert rel.frame == "relative" and rel.states[0] == "x" and len(rel.states) == 12
    assert rel.inputs == model.input_names
    assert rel.inputs[-6:] == ("target_fx", "target_fy", "target_fz", "target_tx", "target_ty", "target_tz")
    assert rel.discrete is not None
    ab = linearize(model, frame="absolute")
    assert ab.frame == "absolute" and len(ab.states) == 24
    assert ab.states[0] == "chaser_x" and ab.states[-1] == "target_omega_z"
    d = rel.to_dict()
    assert d["frame"] == "relative" and "two_body_equilibrium" in d
    with pytest.raises(ModelError, match="frame"):
        linearize(model, frame="inertial")
    with pytest.raises(ModelError, match="free target"):
        linearize(model.interface, frame="relative")
    with pytest.raises(ModelError, match="physical"):
        linearize(model, convention="zhu2018")
    # a target thruster pushes the pair apart: relative acceleration -f/m_t
    j = rel.inputs.index("target_fz")
    np.testing.assert_allclose(rel.B[3:6, j], -np.array([0, 0, 1.0]) / model.target.mass, atol=1e-15)


def test_two_body_equilibrium_holds_currents_only():
    rng = np.random.default_rng(10)
    model = _random_model(rng)
    u = np.zeros(model.n_inputs)
    u[0] = 0.01
    with pytest.raises(ModelError, match="accelerate the pair"):
        find_two_body_equilibrium(model, inputs=u)


def test_two_body_model_refuses_fixed_plane_loads_and_name_clashes():
    itf = random_interface(np.random.default_rng(1), gravity=[0, 0, -9.81])
    with pytest.raises(DesignError, match="gravity.*fixed in the lab"):
        TwoBody(itf, RigidBody(1.0, np.eye(3)))
    itf = random_interface(np.random.default_rng(1), actuators=six_inputs())
    with pytest.raises(DesignError, match="unique"):
        TwoBody(itf, RigidBody(1.0, np.eye(3)), target_actuators=[Actuator("fx", "force", 1.0, EYE[0])])
    with pytest.raises(DesignError, match="force or torque"):
        TwoBody(itf, RigidBody(1.0, np.eye(3)), target_actuators=[Actuator("i", "current", 1.0, magnet=0)])
    with pytest.raises(ModelError, match="trailing dimension 26"):
        TwoBody(itf, RigidBody(1.0, np.eye(3))).dynamics(np.zeros(13))


def test_simulate_two_bodies_stops_at_contact_relative_to_the_target():
    # a weak magnet 1 cm above a plane, thrown at it at 1 m/s relative to the target
    itf = Interface(RigidBody(0.1, [1e-5] * 3), [Magnet.from_moment([0, 0, 0], [0, 0, 1], 0.01)],
                    [Superconductor([0, 0, 0], [0, 0, 1])], field_cooling_position=[0, 0, 0.01])
    model = TwoBody(itf, RigidBody(0.5, np.diag([1e-3] * 3)))
    x0 = model.absolute_states(np.r_[itf.fc_position, 0, 0, -1.0, itf.fc_quaternion, 0, 0, 0],
                               np.r_[0.3, 0.1, 0, 0, 0, 0.2, 0, 0, 0, 1, 0, 0, 0])
    seg = EventIntegrator(model, contact_gap=5e-3).integrate(x0, (0.0, 0.5))
    assert seg.x.shape[1] == 26
    assert seg.status == "contact"
    # the contact is with the moving target's plane: the relative gap is 5 mm at the event
    # (root finding to round-off)
    assert model.gaps(seg.x_final).min() == pytest.approx(5e-3, abs=1e-12)
    # the inertial height alone says nothing: the target moved up meanwhile
    assert seg.x_final[15] > 0.0
    # without the contact gap the mobile image throws the magnet back (its energy grows as
    # 1/gap^3): the run ends when it leaves the well, five field-cooling gaps away
    tr = simulate(model, x0, 0.5, sample_time=1e-3)
    assert tr.status == "escaped" and tr.x.shape[1] == 26
    assert model.relative_states(tr.x[-1])[5] > 0.0


def test_the_jacobi_integral_is_conserved_in_orbit():
    # pinned pair in LEO, released off its rest state: the Hill terms are conservative in
    # the LVLH frame (the Coriolis terms do no work), so kinetic + interaction + Hill
    # potential is conserved; linear momentum is not (gravity is an external force)
    from conftest import ROOT

    from fpcontrol.design import load_design

    d = load_design(ROOT / "designs" / "cubesat_free_target.toml")
    model = d.model
    x0 = d.initial_state.copy()
    x0[0:3] += [3e-4, -2e-4, 4e-4]
    x0[16:19] = [1e-3, 2e-3, -1e-3]
    f = dynamics_function(model)
    u = np.zeros(model.n_inputs)
    sol = solve_ivp(lambda t, x: f(x, u).full().ravel(), (0.0, 2.0), x0, method="DOP853",
                    rtol=1e-12, atol=1e-15, t_eval=np.linspace(0.0, 2.0, 21))
    assert sol.success
    E = model.energy(sol.y.T)
    itf = model.interface
    scale = abs(itf.potential_energy(itf.fc_position, itf.fc_quaternion))
    # 1e-8 of the interaction-energy scale (DOP853 at rtol 1e-12)
    assert np.max(np.abs(E - E[0])) < 1e-8 * scale
    # the Hill potential is in it: without it the energy drifts by more than the tolerance
    hill = -0.5 * 4.0 * 0.0011**2 * (3 * sol.y[0] ** 2 - sol.y[2] ** 2) \
        - 0.5 * 12.0 * 0.0011**2 * (3 * sol.y[13] ** 2 - sol.y[15] ** 2)
    assert np.ptp(E - hill) > 10 * np.max(np.abs(E - E[0]))
    P, _ = model.momentum(sol.y.T)
    assert np.max(np.abs(P - P[0])) > 1e-9  # the tidal and Coriolis terms change it
