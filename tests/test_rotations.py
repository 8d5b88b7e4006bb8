"""plant/rotations.py: the numpy functions against scipy, the CasADi twins against numpy."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from fpcontrol.errors import ModelError
from fpcontrol.plant.backends import CASADI, NUMPY
from fpcontrol.plant.rotations import (
    attitude_error,
    compose_rotation_vector,
    quaternion_conjugate,
    quaternion_multiply,
    quaternion_multiply_components,
    quaternion_to_rotvec,
    rotation_matrix,
    rotation_matrix_components,
    rotvec_to_quaternion,
    small_rotation,
    small_rotation_components,
)

coord = st.floats(-1.0, 1.0, allow_nan=False)
quat = st.tuples(coord, coord, coord, coord).map(np.array).filter(lambda q: np.linalg.norm(q) > 1e-3)
scale = st.floats(0.1, 10.0)


def _unit(q):
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _casadi(fn, n_in):
    """A CasADi Function of a component-tuple function of ``n_in`` 4-vectors."""
    syms = [ca.SX.sym(f"q{i}", 4) for i in range(n_in)]
    out = fn(*[tuple(s[j] for j in range(4)) for s in syms])
    flat = [c for row in out for c in row] if isinstance(out[0], tuple) else list(out)
    return ca.Function("f", syms, [ca.vertcat(*flat)])


# ---------------------------------------------------------------------------- twins
@settings(max_examples=60, deadline=None)
@given(p=quat, q=quat)
def test_product_casadi_twin_equals_numpy(p, q):
    f = _casadi(quaternion_multiply_components, 2)
    got = np.asarray(f(p, q)).ravel()
    # one definition evaluated by numpy and by CasADi: round-off only
    np.testing.assert_allclose(got, quaternion_multiply(p, q), rtol=0, atol=1e-15)


@settings(max_examples=60, deadline=None)
@given(q=quat, k=scale)
def test_rotation_matrix_casadi_twin_equals_scipy(q, k):
    f = _casadi(rotation_matrix_components, 1)
    got = np.asarray(f(k * q)).reshape(3, 3)  # not normalized: the twin normalizes
    # two formulas (scipy's and ours), both exact: round-off of order-one entries
    np.testing.assert_allclose(got, Rotation.from_quat(q).as_matrix(), rtol=0, atol=1e-14)
    np.testing.assert_allclose(rotation_matrix(k * q), Rotation.from_quat(q).as_matrix(), rtol=0,
                               atol=1e-15)  # scipy itself after our normalization


@settings(max_examples=60, deadline=None)
@given(q_ref=quat, axis=quat, angle=st.floats(0.0, 3.0), k=scale)
def test_small_rotation_casadi_twin_is_the_first_order_chart(q_ref, axis, angle, k):
    # the smooth symbolic twin is exact in direction and 2 sin(|θ|/2) in size
    theta = _unit(axis[:3] + 1e-9) * angle
    q = compose_rotation_vector(_unit(q_ref), theta)
    f = _casadi(lambda a, b: small_rotation_components(a, b, CASADI), 2)
    got = np.asarray(f(k * q, q_ref)).ravel()
    # both sides exact closed forms of unit-size quantities: round-off only
    np.testing.assert_allclose(got, 2.0 * np.sin(0.5 * angle) * _unit(axis[:3] + 1e-9), rtol=0,
                               atol=1e-14)
    num = np.array(small_rotation_components(tuple(k * q), tuple(q_ref), NUMPY))
    np.testing.assert_allclose(num, got, rtol=0, atol=1e-15)  # same arithmetic, numpy and CasADi


# ---------------------------------------------------------------------------- against scipy
@settings(max_examples=100, deadline=None)
@given(p=quat, q=quat)
def test_product_is_scipy_composition(p, q):
    p, q = _unit(p), _unit(q)
    ref = (Rotation.from_quat(p) * Rotation.from_quat(q)).as_quat()
    got = quaternion_multiply(p, q)
    # q and −q are one rotation; scipy may return either sign
    sign = np.sign(np.dot(ref, got))
    np.testing.assert_allclose(got, sign * ref, rtol=0, atol=1e-15)  # round-off of unit entries


def test_product_is_not_normalized_and_broadcasts():
    rng = np.random.default_rng(3)
    P, q = rng.normal(size=(5, 4)), rng.normal(size=4)
    out = quaternion_multiply(P, q)
    assert out.shape == (5, 4)
    # |p ⊗ q| = |p||q| exactly in exact arithmetic; round-off here
    np.testing.assert_allclose(np.linalg.norm(out, axis=1),
                               np.linalg.norm(P, axis=1) * np.linalg.norm(q), rtol=1e-14)
    # p ⊗ p* = |p|² [0, 0, 0, 1]
    np.testing.assert_allclose(quaternion_multiply(P, quaternion_conjugate(P)),
                               np.c_[np.zeros((5, 3)), np.sum(P * P, axis=1)], atol=1e-14)


@settings(max_examples=100, deadline=None)
@given(q=quat, k=scale)
def test_rotvec_of_a_quaternion_is_scipys(q, k):
    got = quaternion_to_rotvec(k * q)
    assert np.linalg.norm(got) <= np.pi + 1e-15  # the short way round
    # the same rotation (a half turn has two rotation vectors, ±π about the axis)
    np.testing.assert_allclose(Rotation.from_rotvec(got).as_matrix(), Rotation.from_quat(q).as_matrix(),
                               rtol=0, atol=1e-14)  # round-off of unit entries
    if abs(q[3]) > 1e-6 * np.linalg.norm(q):  # away from a half turn the vector is unique
        ref = Rotation.from_quat(q).as_rotvec()
        # exact closed form versus scipy's, rotation vectors up to π: round-off
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-14)
        np.testing.assert_allclose(quaternion_to_rotvec(-q), ref, rtol=0, atol=1e-14)  # either sign


@settings(max_examples=100, deadline=None)
@given(axis=quat, angle=st.floats(0.0, 3.1))
def test_rotvec_round_trip(axis, angle):
    theta = _unit(axis[:3] + 1e-9) * angle
    q = rotvec_to_quaternion(theta)
    assert q[3] >= 0.0
    np.testing.assert_allclose(np.linalg.norm(q), 1.0, rtol=1e-15)  # unit to round-off
    np.testing.assert_allclose(quaternion_to_rotvec(q), theta, rtol=0, atol=1e-14)


@settings(max_examples=100, deadline=None)
@given(q=quat, q_ref=quat)
def test_small_rotation_and_error_are_scipys(q, q_ref):
    rel = Rotation.from_quat(q_ref).inv() * Rotation.from_quat(q)
    # exact closed forms versus scipy's, angles up to π: round-off
    np.testing.assert_allclose(small_rotation(q, q_ref), rel.as_rotvec(), rtol=0, atol=1e-14)
    np.testing.assert_allclose(attitude_error(q, q_ref), rel.magnitude(), rtol=0, atol=1e-14)
    np.testing.assert_allclose(attitude_error(-q, q_ref), rel.magnitude(), rtol=0, atol=1e-14)


@settings(max_examples=60, deadline=None)
@given(q_ref=quat, axis=quat, angle=st.floats(0.0, 3.0))
def test_compose_and_small_rotation_are_inverse(q_ref, axis, angle):
    theta = _unit(axis[:3] + 1e-9) * angle
    q = compose_rotation_vector(_unit(q_ref), theta)
    # body axes: q = q_ref ⊗ exp(θ/2), scipy's Rotation(q_ref) * Rotation.from_rotvec(θ)
    ref = (Rotation.from_quat(q_ref) * Rotation.from_rotvec(theta)).as_matrix()
    np.testing.assert_allclose(rotation_matrix(q), ref, atol=1e-14)  # round-off
    np.testing.assert_allclose(small_rotation(q, q_ref), theta, rtol=0, atol=1e-14)  # round-off


# ---------------------------------------------------------------------------- small angles
@pytest.mark.parametrize("angle", [1e-8, 1e-10, 1e-12])
def test_attitude_error_is_exact_below_1e_8_rad(angle):
    rng = np.random.default_rng(11)
    q_ref = _unit(rng.normal(size=(20, 4)))
    axis = _unit(rng.normal(size=(20, 3)))
    q = compose_rotation_vector(q_ref, angle * axis)
    err = attitude_error(q, q_ref)
    # reference: the angle between these two double quaternions, in 80-bit arithmetic
    ql, rl = q.astype(np.longdouble), q_ref.astype(np.longdouble)
    ql /= np.sqrt(np.sum(ql * ql, axis=1, keepdims=True))
    rl /= np.sqrt(np.sum(rl * rl, axis=1, keepdims=True))
    e = quaternion_multiply_components(tuple(-rl[:, i] for i in range(3)) + (rl[:, 3],),
                                       tuple(ql[:, i] for i in range(4)))
    exact = 2.0 * np.arctan2(np.sqrt(e[0] ** 2 + e[1] ** 2 + e[2] ** 2), np.abs(e[3]))
    # one double-precision product of unit quaternions: a few 1e-17 absolute, i.e. 1e-6
    # relative at 1e-10 rad
    np.testing.assert_allclose(err, exact.astype(float), rtol=0, atol=3e-16)
    # against the rotation asked for: building q by a product adds the same again
    np.testing.assert_allclose(err, angle, rtol=0, atol=5e-16)
    np.testing.assert_allclose(small_rotation(q, q_ref), angle * axis, rtol=0, atol=5e-16)
    # about the identity the product is exact: so is the angle, to the last bits
    q0 = rotvec_to_quaternion(angle * axis)
    np.testing.assert_allclose(attitude_error(q0, [0.0, 0.0, 0.0, 1.0]), angle, rtol=1e-15)
    np.testing.assert_allclose(small_rotation(q0, [0.0, 0.0, 0.0, 1.0]), angle * axis, rtol=1e-15)
    # the arccos form this replaces reads 0 (or a multiple of its 2e-8 rad resolution) here
    arccos = 2.0 * np.arccos(np.clip(np.abs(np.sum(q0 * [0.0, 0.0, 0.0, 1.0], axis=-1)), 0, 1))
    assert np.all(np.abs(arccos - angle) > 0.4 * angle)


# ---------------------------------------------------------------------------- bad input
@pytest.mark.parametrize("fn", [rotation_matrix, quaternion_to_rotvec,
                                lambda q: small_rotation(q, [0, 0, 0, 1]),
                                lambda q: attitude_error([0, 0, 0, 1], q)])
def test_zero_or_nonfinite_quaternion_is_one_clear_error(fn):
    with pytest.raises(ModelError, match="must be finite and non-zero, got \\[0.0, 0.0, 0.0, 0.0\\]"):
        fn(np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]]))
    with pytest.raises(ModelError, match="non-zero"):
        fn([np.nan, 0.0, 0.0, 1.0])


def test_wrong_shape_is_one_clear_error():
    with pytest.raises(ModelError, match="trailing dimension 4, got shape \\(3,\\)"):
        quaternion_multiply([1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0])
    with pytest.raises(ModelError, match="trailing dimension 3"):
        rotvec_to_quaternion([0.0, 0.0, 0.0, 1.0])
    with pytest.raises(ModelError, match="rotation vector must be finite"):
        compose_rotation_vector([0.0, 0.0, 0.0, 1.0], [np.inf, 0.0, 0.0])


def test_broadcast_shapes():
    rng = np.random.default_rng(5)
    Q = _unit(rng.normal(size=(2, 3, 4)))
    assert rotation_matrix(Q).shape == (2, 3, 3, 3)
    assert rotvec_to_quaternion(rng.normal(size=(2, 3, 3))).shape == (2, 3, 4)
    assert small_rotation(Q, Q[0, 0]).shape == (2, 3, 3)
    assert attitude_error(Q, Q[0, 0]).shape == (2, 3)
