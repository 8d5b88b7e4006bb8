"""Rotations of scalar-last unit quaternions: one copy of the maths, numpy and CasADi twins.

Conventions (the whole package's): a quaternion is ``[x, y, z, w]``, scalar last, as in
:class:`scipy.spatial.transform.Rotation`, and maps body vectors to inertial ones. A small
rotation vector ``δθ`` (rad) is taken in **body** axes about a reference attitude:
``q = q_ref ⊗ exp(δθ/2)``, the convention of the linear plant
(:mod:`fpcontrol.plant.linearization`).

Two families live side by side:

**numpy** functions take arrays with the components on the last axis and broadcast over
leading (batch) axes. Where :class:`scipy.spatial.transform.Rotation` is exact and cheap it
does the work (:func:`rotation_matrix`, :func:`rotvec_to_quaternion`). The Hamilton product,
the logarithm (:func:`quaternion_to_rotvec`, :func:`small_rotation`) and the attitude error
are closed forms here, checked against scipy in the tests: they run at every sample of
every closed-loop run, on batches of hundreds of runs, where scipy 1.17's ``Rotation``
(compose, then ``as_rotvec`` or ``magnitude``) took 2.5–4 times as long as these in the same
process (batch of 500, this project's 2-core machine; about the same for one quaternion),
and its product normalizes its operands, which is not the bare product. The logarithm uses
``2·atan2(|v|, w)`` and the error the half-angle chord ``4·atan2(|q − q_ref|, |q + q_ref|)``:
both exact at every angle, where the textbook ``2·arccos(|q · q_ref|)`` reads 0 below about
1e-8 rad.

**Components** functions (``*_components``) take and return tuples of components — python
floats, numpy arrays of any batch shape, or CasADi ``SX``/``MX`` expressions — built from
plain arithmetic only, so one definition serves the image model's numpy path, its CasADi
functions (automatic differentiation, nonlinear MPC) and batches (see
:mod:`fpcontrol.plant.backends`). Constants mixed with CasADi symbols must be python
floats, not numpy scalars (a numpy scalar on the left would route the arithmetic through
numpy). The numpy product is this same definition evaluated on arrays (directly, or as the
4×4 matrix it gives when one operand is a single quaternion).
"""

from __future__ import annotations

import numpy as np

from ..errors import ModelError
from .backends import Backend

__all__ = [
    # numpy
    "quaternion_multiply",
    "quaternion_conjugate",
    "rotation_matrix",
    "rotvec_to_quaternion",
    "quaternion_to_rotvec",
    "compose_rotation_vector",
    "small_rotation",
    "attitude_error",
    # component tuples (numpy or CasADi)
    "quaternion_multiply_components",
    "quaternion_conjugate_components",
    "rotation_matrix_components",
    "small_rotation_quaternion_components",
    "small_rotation_components",
    "quaternion_rate_components",
]


# ---------------------------------------------------------------------------- components
def quaternion_multiply_components(p, q):
    """Hamilton product ``p ⊗ q`` of scalar-last quaternions given as 4 components.

    Parameters
    ----------
    p, q : 4-tuples
        Components ``(x, y, z, w)``: floats, numpy arrays (broadcasting) or CasADi
        expressions.

    Returns
    -------
    4-tuple
        The components of ``p ⊗ q``; ``|p ⊗ q| = |p| |q|`` (no normalization).
    """
    px, py, pz, pw = p
    qx, qy, qz, qw = q
    return (
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
        pw * qw - px * qx - py * qy - pz * qz,
    )


def quaternion_conjugate_components(q):
    """Conjugate ``q* = [−x, −y, −z, w]`` (the inverse rotation of a unit quaternion).

    Parameters
    ----------
    q : 4-tuple
        Components ``(x, y, z, w)``.

    Returns
    -------
    4-tuple
    """
    x, y, z, w = q
    return (-x, -y, -z, w)


def rotation_matrix_components(q):
    """Rotation matrix of a scalar-last quaternion as nested 3-tuples, rows first.

    ``R[i][j]`` maps body to inertial. The matrix is that of ``q / |q|``: the quaternion
    need not be normalized (the image model integrates ``q`` without renormalizing), but
    it must be non-zero.

    Parameters
    ----------
    q : 4-tuple
        Components ``(x, y, z, w)``: floats, numpy arrays or CasADi expressions.

    Returns
    -------
    3-tuple of 3-tuples
    """
    x, y, z, w = q
    s = 2.0 / (x * x + y * y + z * z + w * w)
    return (
        (1.0 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)),
        (s * (x * y + z * w), 1.0 - s * (x * x + z * z), s * (y * z - x * w)),
        (s * (x * z - y * w), s * (y * z + x * w), 1.0 - s * (x * x + y * y)),
    )


def quaternion_rate_components(q, w):
    """Quaternion kinematics ``q̇ = ½ q ⊗ [ω, 0]`` with ``ω`` the body-axis rate (rad/s).

    Parameters
    ----------
    q : 4-tuple
        Attitude components ``(x, y, z, w)``, scalar last (need not be unit).
    w : 3-tuple, rad/s
        Body-axis angular rate components.

    Returns
    -------
    4-tuple, 1/s
    """
    qx, qy, qz, qw = q
    wx, wy, wz = w
    return (
        0.5 * (qw * wx + qy * wz - qz * wy),
        0.5 * (qw * wy + qz * wx - qx * wz),
        0.5 * (qw * wz + qx * wy - qy * wx),
        -0.5 * (qx * wx + qy * wy + qz * wz),
    )


def small_rotation_quaternion_components(theta):
    """The first-order quaternion ``[δθ/2, 1]`` of a small body-axis rotation vector (rad).

    Unnormalized on purpose: it equals ``exp(δθ/2)`` to first order, needs no square root
    (which would not be differentiable at ``δθ = 0``), and the model's rotation matrix
    normalizes it. ``q_ref ⊗ [δθ/2, 1]`` is the chart the linearization differentiates.

    Parameters
    ----------
    theta : 3-tuple
        Rotation-vector components, rad.

    Returns
    -------
    4-tuple
    """
    tx, ty, tz = theta
    return (0.5 * tx, 0.5 * ty, 0.5 * tz, 1.0)


def small_rotation_components(q, q_ref, backend: Backend):
    """``2 vec(q_ref* ⊗ q) / (|q| |q_ref|)``: the body-axis rotation vector to first order.

    Exact in direction and ``2 sin(|δθ|/2)`` in size for ``q = q_ref ⊗ exp(δθ/2)``; smooth
    everywhere (the symbolic twin of :func:`small_rotation`, used where a cost or a
    constraint must be differentiable). It assumes ``q`` and ``q_ref`` in the same
    hemisphere (``q · q_ref ≥ 0``).

    Parameters
    ----------
    q, q_ref : 4-tuples
        Components of the attitude and the reference attitude.
    backend : Backend
        Supplies the square root (:data:`~fpcontrol.plant.backends.NUMPY` or
        :data:`~fpcontrol.plant.backends.CASADI`).

    Returns
    -------
    3-tuple, rad
    """
    e = quaternion_multiply_components(quaternion_conjugate_components(q_ref), q)
    norm = backend.sqrt((q[0] ** 2 + q[1] ** 2 + q[2] ** 2 + q[3] ** 2)
                        * (q_ref[0] ** 2 + q_ref[1] ** 2 + q_ref[2] ** 2 + q_ref[3] ** 2))
    return tuple(2.0 * e[c] / norm for c in range(3))


# ---------------------------------------------------------------------------- numpy
def _array(a, n: int, what: str) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as e:
        raise ModelError(f"{what} must be numeric, got {a!r}") from e
    if arr.ndim == 0 or arr.shape[-1] != n:
        raise ModelError(f"{what} must have trailing dimension {n}, got shape {arr.shape}")
    return arr


def _unit(q, what: str) -> np.ndarray:
    q = _array(q, 4, what)
    norm = np.sqrt(np.sum(q * q, axis=-1, keepdims=True))
    good = (norm > 0.0) & (norm < np.inf)  # NaN fails both
    if not np.all(good):
        bad = q.reshape(-1, 4)[~good.reshape(-1)][0]
        raise ModelError(f"{what} must be finite and non-zero, got {bad.tolist()}")
    return q / norm


def quaternion_multiply(p, q) -> np.ndarray:
    """Hamilton product ``p ⊗ q`` of scalar-last quaternions, broadcasting.

    Parameters
    ----------
    p, q : (..., 4) arrays
        Quaternions ``[x, y, z, w]``; not normalized (``|p ⊗ q| = |p| |q|``).

    Returns
    -------
    (..., 4) array
        With unit operands, the attitude of rotating by ``q`` in the body axes of ``p``
        (``Rotation.from_quat(p) * Rotation.from_quat(q)``).
    """
    return _product(_array(p, 4, "quaternion p"), _array(q, 4, "quaternion q"))


_BASIS = tuple(tuple(float(i == j) for i in range(4)) for j in range(4))


def _product(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``p ⊗ q`` of arrays, from :func:`quaternion_multiply_components`.

    With one operand a single quaternion the product is linear in the other, so it is one
    matrix product with the 4×4 matrix whose columns are the components-function products
    with the basis quaternions (a few µs however large the batch).
    """
    if p.ndim == 1:
        a = tuple(float(c) for c in p)
        L = np.array([quaternion_multiply_components(a, e) for e in _BASIS])  # row j: p ⊗ e_j
        return q @ L
    if q.ndim == 1:
        b = tuple(float(c) for c in q)
        R = np.array([quaternion_multiply_components(e, b) for e in _BASIS])  # row j: e_j ⊗ q
        return p @ R
    out = quaternion_multiply_components(tuple(p[..., i] for i in range(4)),
                                         tuple(q[..., i] for i in range(4)))
    return np.stack(np.broadcast_arrays(*out), axis=-1)


def quaternion_conjugate(q) -> np.ndarray:
    """Conjugate ``[−x, −y, −z, w]``: the inverse of a unit quaternion.

    Parameters
    ----------
    q : (..., 4) array
        Quaternions, scalar last.

    Returns
    -------
    (..., 4) array
    """
    q = _array(q, 4, "quaternion")
    return q * _CONJ


_CONJ = np.array([-1.0, -1.0, -1.0, 1.0])


def rotation_matrix(q) -> np.ndarray:
    """Rotation matrix, body to inertial, of scalar-last quaternions (normalized first).

    Parameters
    ----------
    q : (..., 4) array
        Quaternions; non-zero, need not be unit.

    Returns
    -------
    (..., 3, 3) array

    Raises
    ------
    ModelError
        A zero or non-finite quaternion.
    """
    from scipy.spatial.transform import Rotation

    q = _unit(q, "quaternion")
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))


def rotvec_to_quaternion(theta) -> np.ndarray:
    """Unit quaternion ``exp(θ/2)`` (scalar last) of rotation vectors ``θ`` (rad).

    Exact at every angle, small ones included (``Rotation.from_rotvec``); ``w ≥ 0`` for
    ``|θ| ≤ π``.

    Parameters
    ----------
    theta : (..., 3) array, rad
        Rotation vectors.

    Returns
    -------
    (..., 4) array
    """
    from scipy.spatial.transform import Rotation

    theta = _array(theta, 3, "rotation vector")
    if not np.all(np.isfinite(theta)):
        bad = theta.reshape(-1, 3)[~np.all(np.isfinite(theta.reshape(-1, 3)), axis=1)][0]
        raise ModelError(f"rotation vector must be finite, got {bad.tolist()}")
    return Rotation.from_rotvec(theta.reshape(-1, 3)).as_quat().reshape(theta.shape[:-1] + (4,))


def quaternion_to_rotvec(q) -> np.ndarray:
    """Rotation vector (rad) of scalar-last quaternions, the short way round (``|θ| ≤ π``).

    ``θ = 2·atan2(|v|, |w|) v/|v|`` for ``q / |q| = [v, w]`` with the sign of ``q`` chosen so
    that ``w ≥ 0``: exact at every angle (no ``arccos``, no series cut-off).

    Parameters
    ----------
    q : (..., 4) array
        Non-zero quaternions; need not be unit.

    Returns
    -------
    (..., 3) array, rad
    """
    q = _unit(q, "quaternion")
    q = np.where(q[..., 3:4] < 0.0, -q, q)
    v = q[..., 0:3]
    s = np.sqrt(np.sum(v * v, axis=-1, keepdims=True))
    angle = 2.0 * np.arctan2(s, q[..., 3:4])
    positive = s > 0.0
    # angle / s -> 2 / w = 2 as s -> 0 (w = 1 there); atan2 is exact for tiny s, so only
    # s = 0 exactly needs the limit
    scale = np.where(positive, angle / np.where(positive, s, 1.0), 2.0)
    return v * scale


def compose_rotation_vector(q_ref, theta) -> np.ndarray:
    """``q_ref ⊗ exp(θ/2)``: the attitude a body-axis rotation vector away from ``q_ref``.

    The inverse of :func:`small_rotation` (for ``|θ| < π``).

    Parameters
    ----------
    q_ref : (..., 4) array
        Reference attitudes, scalar last.
    theta : (..., 3) array, rad
        Rotation vectors in the body axes of ``q_ref``.

    Returns
    -------
    (..., 4) array
        Unit when ``q_ref`` is.
    """
    return quaternion_multiply(q_ref, rotvec_to_quaternion(theta))


def small_rotation(q, q_ref) -> np.ndarray:
    """Body-axis rotation vector ``δθ`` with ``q = q_ref ⊗ exp(δθ/2)``, the short way round.

    The linear plant's attitude states of nonlinear attitudes. Both quaternions are
    normalized first; ``q`` and ``−q`` give the same ``δθ``.

    Parameters
    ----------
    q : (..., 4) array
        Attitudes, scalar last.
    q_ref : (..., 4) array
        Reference attitudes (broadcast against ``q``).

    Returns
    -------
    (..., 3) array, rad
        Exact at every angle up to the round-off of the product (about 1e-16 rad
        absolute).
    """
    conj = _unit(q_ref, "q_ref") * _CONJ
    return quaternion_to_rotvec(_product(conj, _unit(q, "quaternion")))


def attitude_error(q, q_ref) -> np.ndarray:
    """Rotation angle between attitudes, rad, in ``[0, π]``.

    ``4·atan2(|q − q_ref|, |q + q_ref|)`` with both normalized and ``q`` taken in the
    hemisphere of ``q_ref`` (the chord and the sum of two unit quaternions ``θ/2`` apart are
    ``2 sin(θ/4)`` and ``2 cos(θ/4)``): exact at every angle, so an error of 1e-10 rad
    reads 1e-10 rad (to the round-off of the inputs, about 1e-16 rad absolute) where
    ``2·arccos(|q · q_ref|)`` reads 0. It equals the norm of :func:`small_rotation`.

    Parameters
    ----------
    q, q_ref : (..., 4) arrays
        Attitudes, scalar last (broadcasting).

    Returns
    -------
    (...) array, rad
    """
    q, r = _unit(q, "quaternion"), _unit(q_ref, "q_ref")
    sign = np.where(np.sum(q * r, axis=-1, keepdims=True) < 0.0, -1.0, 1.0)
    d = sign * q - r
    chord2 = np.sum(d * d, axis=-1)
    # |q + r|² = 4 − |q − r|² for unit q and r: no second difference to round
    return 4.0 * np.arctan2(np.sqrt(chord2), np.sqrt(np.maximum(4.0 - chord2, 0.0)))
