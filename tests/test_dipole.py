"""Point-dipole field, force, torque and energy (paper eqs. 1, 2, 3, 10, 12)."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from fpcontrol.plant.dipole import (
    MU0,
    energy_vec,
    field_vec,
    force_vec,
    moment_from_electromagnet,
    moment_from_surface_field,
    torque_vec,
)

# moments and offsets of order one; tiny (subnormal) vectors are excluded because the
# tolerances below scale with |a||b|/|rho|^4 and would underflow
vec = (st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).map(np.array)
       .filter(lambda v: np.linalg.norm(v) > 0.1))


def _offset(v):
    v = np.asarray(v, float) + np.array([0.0, 0.0, 0.03])
    return v if np.linalg.norm(v) > 0.01 else v + 0.02


@settings(max_examples=60, deadline=None)
@given(a=vec, b=vec, rho=vec)
def test_newtons_third_law(a, b, rho):
    rho = 0.05 * _offset(rho)
    f_ab = force_vec(a, b, rho)
    f_ba = force_vec(b, a, -rho)
    scale = np.linalg.norm(a) * np.linalg.norm(b) * 3e-7 / np.linalg.norm(rho) ** 4 + 1e-300
    # round-off only: the two forces are the same expression with permuted terms
    np.testing.assert_allclose(f_ab, -f_ba, rtol=0, atol=1e-12 * scale)


@settings(max_examples=60, deadline=None)
@given(a=vec, b=vec, rho=vec)
def test_force_is_minus_energy_gradient(a, b, rho):
    rho = 0.05 * _offset(rho)
    h = 1e-6 * np.linalg.norm(rho)
    grad = np.array([(energy_vec(a, b, rho + h * e) - energy_vec(a, b, rho - h * e)) / (2 * h)
                     for e in np.eye(3)])
    f = force_vec(a, b, rho)
    scale = np.linalg.norm(a) * np.linalg.norm(b) * 3e-7 / np.linalg.norm(rho) ** 4 + 1e-300
    # central difference truncation O(h^2) ~ 1e-12 relative plus cancellation ~1e-10 relative
    np.testing.assert_allclose(f, -grad, rtol=0, atol=1e-7 * scale)


@settings(max_examples=40, deadline=None)
@given(b=vec, rho=vec)
def test_field_is_divergence_and_curl_free(b, rho):
    rho = 0.05 * _offset(rho)
    h = 1e-5 * np.linalg.norm(rho)
    J = np.column_stack([(field_vec(b, rho + h * e) - field_vec(b, rho - h * e)) / (2 * h)
                         for e in np.eye(3)])
    scale = np.linalg.norm(b) * 1e-7 / np.linalg.norm(rho) ** 4 + 1e-300
    # outside the source, div B = 0 and curl B = 0 (J symmetric); FD error O(h^2) relative
    assert abs(np.trace(J)) < 1e-6 * scale
    np.testing.assert_allclose(J, J.T, rtol=0, atol=1e-6 * scale)


def test_coaxial_dipoles_closed_form():
    # two coaxial parallel dipoles attract with F = 3 mu0 m1 m2 / (2 pi d^4) (textbook result)
    m1, m2, d = 0.8815, 0.8815, 0.02
    f = force_vec([0, 0, m1], [0, 0, m2], [0, 0, d])
    expected = -3 * MU0 * m1 * m2 / (2 * math.pi * d**4)
    np.testing.assert_allclose(f, [0, 0, expected], rtol=1e-14)  # round-off only
    # antiparallel repel with the same magnitude
    f2 = force_vec([0, 0, m1], [0, 0, -m2], [0, 0, d])
    np.testing.assert_allclose(f2, [0, 0, -expected], rtol=1e-14)


def test_torque_aligns_dipole_with_field():
    # a dipole along x in the field of a z dipole below it: field at the axis is along +z,
    # so the torque m x B = x_hat x z_hat = -y_hat turns m toward +z
    t = torque_vec([1.0, 0, 0], [0, 0, 1.0], [0, 0, 0.02])
    B = field_vec([0, 0, 1.0], [0, 0, 0.02])
    np.testing.assert_allclose(B, [0, 0, 2e-7 / 0.02**3], rtol=1e-14)  # on-axis 2k m/d^3
    np.testing.assert_allclose(t, np.cross([1.0, 0, 0], B), rtol=1e-14)
    assert t[1] < 0


def test_moment_formulas():
    # eq. (2): |m| = 2 pi B0 d^3 / mu0; a 1 T surface field at 1 cm gives 5 A*m^2 exactly
    np.testing.assert_allclose(moment_from_surface_field(1.0, 0.01), 2 * math.pi * 1e-6 / MU0, rtol=1e-15)
    np.testing.assert_allclose(moment_from_surface_field(1.0, 0.01), 5.0, rtol=1e-12)
    # eq. (3): V A T / R
    assert moment_from_electromagnet(12.0, 0.01, 200, 6.0) == 12.0 * 0.01 * 200 / 6.0
