"""Coils fixed in the superconductors' frame (on the target): paper eq. (3), the force per
ampere against the closed-form coaxial dipole force with and without the planes, the net
image ``S (m(I) − m(I_fc))``, energy gradients, and the coil-current columns of the plant."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import random_interface, six_inputs
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fpcontrol import Actuator, Interface, Magnet, RigidBody, Superconductor
from fpcontrol.errors import DesignError
from fpcontrol.plant.equilibrium import find_equilibrium
from fpcontrol.plant.interface import Coil
from fpcontrol.plant.linearization import state_matrices
from fpcontrol.plant.symbolic import wrench_function

MU0_4PI = 1e-7
seeds = st.integers(0, 2**32 - 1)


def _coaxial(m1, m2, d):
    """Axial force on dipole m1 from coaxial dipole m2 at distance d (m1 above), N: the
    Yung/Landecker/Villani force on the axis, F_z = 6 (mu0/4pi) m1 m2 / d^4 (repulsive for
    antiparallel moments, attractive for parallel ones)."""
    return -6.0 * MU0_4PI * m1 * m2 / d**4


def _one(magnet_z, coil_z, *, planes=True, i_fc=0.0, moment=0.5, kind="coil_current"):
    coil = Coil([0, 0, coil_z], [0, 0, 1], 100, 1e-3, 2.0, field_cooling_current=i_fc, name="c")
    scs = [Superconductor([0, 0, 0], [0, 0, 1], name="sc")] if planes else []
    return Interface(RigidBody(0.1, [1e-5] * 3), [Magnet.from_moment([0, 0, 0], [0, 0, 1], moment, name="m")],
                     scs, field_cooling_position=[0, 0, magnet_z], coils=[coil],
                     actuators=[Actuator("i_c", kind, 1.0, coil=0)])


def test_force_per_ampere_is_the_coaxial_dipole_force_without_planes():
    it = _one(0.03, 0.0, planes=False)
    a = 100 * 1e-3  # turns x loop area: A*m^2 per ampere (eq. 3)
    F1, _ = it.wrench([0, 0, 0.03], [0, 0, 0, 1], [1.0])
    F2, _ = it.wrench([0, 0, 0.03], [0, 0, 0, 1], [2.0])
    # the coil was off at cooling and there is no plane: the force is the coil's alone
    np.testing.assert_allclose(F1, [0, 0, _coaxial(0.5, a, 0.03)], rtol=1e-13, atol=1e-18)
    np.testing.assert_allclose(F2, 2 * F1, rtol=1e-14)  # linear in the current
    np.testing.assert_allclose(it.wrench([0, 0, 0.03], [0, 0, 0, 1], [0.0])[0], 0.0, atol=0)


def test_force_per_ampere_with_the_plane_adds_the_coils_net_image():
    h_m, h_c = 0.03, 0.005
    it = _one(h_m, h_c)
    a = 100 * 1e-3
    F0, _ = it.wrench([0, 0, h_m], [0, 0, 0, 1], [0.0])
    F1, _ = it.wrench([0, 0, h_m], [0, 0, 0, 1], [1.0])
    # the coil (moment a at h_c) and its net image S a = -a at -h_c (screened change of
    # field); the magnet's own images do not depend on the current and cancel in F1 - F0
    expected = _coaxial(0.5, a, h_m - h_c) + _coaxial(0.5, -a, h_m + h_c)
    np.testing.assert_allclose(F1 - F0, [0, 0, expected], rtol=1e-12, atol=1e-18)
    assert abs(expected) < abs(_coaxial(0.5, a, h_m - h_c))  # the plane screens part of it


def test_a_coil_on_at_field_cooling_has_no_net_image_there():
    h_m, h_c, i_fc = 0.03, 0.005, 0.3
    it = _one(h_m, h_c, i_fc=i_fc)
    a = 100 * 1e-3
    F, T = it.wrench([0, 0, h_m], [0, 0, 0, 1], [0.0])
    # at the field-cooling pose the magnet's images cancel and the coil's net image
    # S (m(I) - m(I_fc)) is zero: only the coil's own field acts
    np.testing.assert_allclose(F, [0, 0, _coaxial(0.5, i_fc * a, h_m - h_c)], rtol=1e-12, atol=1e-18)
    np.testing.assert_allclose(T, 0.0, atol=1e-18)
    F1, _ = it.wrench([0, 0, h_m], [0, 0, 0, 1], [1.0])
    expected = _coaxial(0.5, (i_fc + 1) * a, h_m - h_c) + _coaxial(0.5, -a, h_m + h_c)
    np.testing.assert_allclose(F1, [0, 0, expected], rtol=1e-12)


def test_a_voltage_input_drives_the_current_through_the_resistance():
    ic = _one(0.03, 0.005)
    iv = _one(0.03, 0.005, kind="coil_voltage")
    assert iv.actuators[0].unit == "V" and ic.actuators[0].unit == "A"
    # eq. (3): I = V / R with R = 2 ohm
    np.testing.assert_allclose(iv.wrench([0, 0, 0.03], [0, 0, 0, 1], [2.0])[0],
                               ic.wrench([0, 0, 0.03], [0, 0, 0, 1], [1.0])[0], rtol=1e-15)


def _random_with_coils(rng, n_coils=2, i_fc=0.05):
    base = random_interface(rng, n_magnets=int(rng.integers(1, 4)), n_sc=int(rng.integers(1, 3)))
    coils, acts = [], list(six_inputs())
    for c in range(n_coils):
        # 5 to 15 mm in front of the highest plane below a random point beside the magnets
        xy = rng.uniform(-0.02, 0.02, 2)
        height = max(s.point[2] - ((xy - s.point[:2]) @ s.normal[:2]) / s.normal[2]
                     for s in base.superconductors)
        pos = np.r_[xy, height + rng.uniform(0.005, 0.015) / min(s.normal[2] for s in base.superconductors)]
        coils.append(Coil(pos, rng.normal(size=3), rng.uniform(50, 200), 1e-3, rng.uniform(1, 5),
                          field_cooling_current=rng.normal(0, i_fc), name=f"c{c}"))
        kind = "coil_current" if c % 2 == 0 else "coil_voltage"
        acts.append(Actuator(f"u{c}", kind, 1.0, coil=c))
    return Interface(base.body, base.magnets, base.superconductors, field_cooling_position=base.fc_position,
                     coils=coils, actuators=acts)


@settings(max_examples=25, deadline=None)
@given(seed=seeds)
def test_force_and_torque_with_coils_are_minus_the_energy_gradient(seed):
    rng = np.random.default_rng(seed)
    it = _random_with_coils(rng)
    r = it.fc_position + rng.normal(0, 2e-3, 3)
    q = (Rotation.from_rotvec(rng.normal(0, 0.1, 3)) * Rotation.from_quat(it.fc_quaternion)).as_quat()
    u = np.r_[np.zeros(6), rng.normal(0, 0.5, 2)]
    F, T = it.wrench(r, q, u)

    def U(rr, qq):
        x = np.r_[rr, np.zeros(3), qq, np.zeros(3)]
        return float(it.energy(x, u))

    h, ha = 1e-7, 1e-6
    gF = np.array([(U(r + h * e, q) - U(r - h * e, q)) / (2 * h) for e in np.eye(3)])
    R0 = Rotation.from_quat(q)
    gT = np.array([(U(r, (Rotation.from_rotvec(ha * e) * R0).as_quat())
                    - U(r, (Rotation.from_rotvec(-ha * e) * R0).as_quat())) / (2 * ha) for e in np.eye(3)])
    # central differences: truncation ~(h/gap)^2, round-off ~eps*U/h
    np.testing.assert_allclose(F, -gF, rtol=1e-5, atol=1e-6 * (np.abs(F).max() + 1e-12))
    np.testing.assert_allclose(T, -gT, rtol=1e-5, atol=1e-6 * (np.abs(T).max() + 1e-12))
    # the CasADi twin of the same definition
    Fc, Tc = wrench_function(it)(r, q, u)
    np.testing.assert_allclose(Fc.full().ravel(), F, rtol=1e-11, atol=1e-14 * np.abs(F).max())


@settings(max_examples=10, deadline=None)
@given(seed=seeds)
def test_coil_columns_of_the_plant_match_ad_and_fd(seed):
    rng = np.random.default_rng(seed)
    it = _random_with_coils(rng, i_fc=0.0)  # off at cooling: the well is the magnets' own
    eq = find_equilibrium(it)
    A, B = state_matrices(it, eq)
    Aa, Ba = state_matrices(it, eq, method="casadi")
    Af, Bf = state_matrices(it, eq, method="finite_difference")
    for j in (6, 7):  # the coil inputs, each on its own scale
        assert np.abs(B[:, j]).max() > 0
        # closed form = AD to round-off; FD (step 1e-5 of the limit) to its truncation
        assert np.max(np.abs(B[:, j] - Ba[:, j])) < 1e-9 * np.abs(B[:, j]).max()
        assert np.max(np.abs(B[:, j] - Bf[:, j])) < 1e-8 * np.abs(B[:, j]).max()
    assert np.max(np.abs(A - Aa)) < 1e-9 * np.abs(A).max()


def test_coils_inside_a_superconductor_or_on_a_magnet_are_refused():
    with pytest.raises(DesignError, match="coil 'c' is -2 mm from superconductor 'sc'.*not inside it"):
        _one(0.03, -0.002)
    with pytest.raises(DesignError, match="coincides with magnet 'm' at the field-cooling pose"):
        _one(0.03, 0.03)
    with pytest.raises(DesignError, match="drives coil index 3"):
        Interface(RigidBody(0.1, [1e-5] * 3), [Magnet.from_moment([0, 0, 0], [0, 0, 1], 0.5)],
                  [], field_cooling_position=[0, 0, 0.03],
                  actuators=[Actuator("i", "coil_current", 1.0, coil=3)])
    with pytest.raises(DesignError, match="coil names"):
        Interface(RigidBody(0.1, [1e-5] * 3), [Magnet.from_moment([0, 0, 0], [0, 0, 1], 0.5, name="m")],
                  [], field_cooling_position=[0, 0, 0.03],
                  coils=[Coil([0, 0, 0], [0, 0, 1], 1, 1e-3, 1.0, name="m")])
    with pytest.raises(DesignError, match="turns = -1"):
        Coil([0, 0, 0], [0, 0, 1], -1, 1e-3, 1.0)


def test_no_superconductor_means_no_image_force():
    it = Interface(RigidBody(0.1, [1e-5] * 3), [Magnet.from_moment([0, 0, 0], [0, 0, 1], 0.5)], [],
                   field_cooling_position=[0, 0, 0.03])
    F, T = it.wrench(np.zeros((4, 3)) + [0, 0, 0.01], np.tile([0, 0, 0, 1.0], (4, 1)))
    assert F.shape == (4, 3) and np.all(F == 0) and np.all(T == 0)
    assert it.gaps([0, 0, 0.01], [0, 0, 0, 1]).shape == (1, 0)
    x = it.field_cooled_state()
    x[3:6] = [1.0, 2.0, 3.0]
    np.testing.assert_array_equal(it.dynamics(x)[3:6], 0.0)  # free flight
