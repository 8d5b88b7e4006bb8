"""Point magnetic dipoles: field, force, torque and interaction energy.

All functions are written once on component tuples (see :mod:`fpcontrol.plant.backends`), so
that the same definition is evaluated by numpy for simulation and by CasADi for automatic
differentiation and nonlinear MPC. The public ``*_vec`` wrappers take and return numpy
arrays with a trailing axis of length 3.

Conventions: ``rho = r_target - r_source`` (m); ``a`` is the moment of the dipole acted on
and ``b`` the moment of the source (A·m²). SI units throughout.

References
----------
Zhu & Peck, "Linearized Dynamics of General Flux-Pinned Interfaces", IEEE TASC 2018:
eq. (1) field, (2) permanent-magnet moment, (3) electromagnet moment, (10) force,
(12) torque. Yung, Landecker & Villani (1998) for the force between two dipoles.
"""

from __future__ import annotations

import math

import numpy as np

from .backends import NUMPY, Backend

__all__ = [
    "MU0",
    "K_MU",
    "dot3",
    "cross3",
    "dipole_field",
    "dipole_force",
    "dipole_force_and_field",
    "dipole_torque",
    "dipole_energy",
    "field_vec",
    "force_vec",
    "torque_vec",
    "energy_vec",
    "moment_from_surface_field",
    "moment_from_electromagnet",
]

#: Vacuum permeability, H/m. The exact pre-2019 value 4π·1e-7, so that μ0/4π = 1e-7
#: exactly as in the paper's closed forms; CODATA 2018 differs by 5.5e-10 relative.
MU0 = 4.0e-7 * math.pi
#: μ0 / 4π, H/m.
K_MU = 1.0e-7


def dot3(a, b):
    """Dot product of two component tuples.

    Parameters
    ----------
    a, b : 3-tuples
        Components: floats, numpy arrays (broadcasting) or CasADi expressions.
    """
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def cross3(a, b):
    """Cross product of two component tuples.

    Parameters
    ----------
    a, b : 3-tuples
        Components: floats, numpy arrays (broadcasting) or CasADi expressions.
    """
    return (
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    )


def _inverse_powers(rho, be: Backend):
    r2 = dot3(rho, rho)
    inv_r2 = 1.0 / r2
    inv_r = be.sqrt(inv_r2)
    inv_r3 = inv_r * inv_r2
    inv_r5 = inv_r3 * inv_r2
    return inv_r2, inv_r3, inv_r5


def dipole_field(b, rho, be: Backend = NUMPY):
    """Field of dipole ``b`` at offset ``rho`` from it (paper eq. 1), T.

    ``B = μ0/(4π) (3 (b·ρ) ρ / |ρ|⁵ − b / |ρ|³)``. The paper prints the last term with the
    unit vector m̂; the physical field uses the full moment, as here.

    Parameters
    ----------
    b : 3-tuple, A·m²
        Source moment components.
    rho : 3-tuple, m
        Offset of the field point from the source.
    be : Backend
        :data:`~fpcontrol.plant.backends.NUMPY` (default) or
        :data:`~fpcontrol.plant.backends.CASADI`.
    """
    _, inv_r3, inv_r5 = _inverse_powers(rho, be)
    s = 3.0 * dot3(b, rho) * inv_r5
    return tuple(K_MU * (s * rho[c] - b[c] * inv_r3) for c in range(3))


def dipole_force(a, b, rho, be: Backend = NUMPY):
    """Force on dipole ``a`` from dipole ``b``, ``rho = r_a − r_b`` (paper eq. 10), N.

    ``F = 3μ0/(4π|ρ|⁵) [(a·ρ) b + (b·ρ) a + (a·b) ρ − 5 (a·ρ)(b·ρ) ρ / |ρ|²]``, which is
    eq. (10) with the cross products expanded. It equals ``∇_ρ (a · B_b(ρ))``.

    Parameters
    ----------
    a, b : 3-tuples, A·m²
        Moment components of the dipole acted on and of the source.
    rho : 3-tuple, m
        ``r_a − r_b``.
    be : Backend
        :data:`~fpcontrol.plant.backends.NUMPY` (default) or
        :data:`~fpcontrol.plant.backends.CASADI`.
    """
    inv_r2, _, inv_r5 = _inverse_powers(rho, be)
    ar = dot3(a, rho)
    br = dot3(b, rho)
    ab = dot3(a, b)
    k = 3.0 * K_MU * inv_r5
    s = ab - 5.0 * ar * br * inv_r2
    return tuple(k * (ar * b[c] + br * a[c] + s * rho[c]) for c in range(3))


def dipole_force_and_field(a, b, rho, be: Backend = NUMPY):
    """:func:`dipole_force` and :func:`dipole_field` of the same pairs, sharing their terms.

    Parameters
    ----------
    a, b : 3-tuples, A·m²
        Moment components of the dipole acted on and of the source.
    rho : 3-tuple, m
        ``r_a − r_b``.
    be : Backend
        :data:`~fpcontrol.plant.backends.NUMPY` (default) or
        :data:`~fpcontrol.plant.backends.CASADI`.

    Returns
    -------
    force : 3-tuple, N
        On ``a`` from ``b`` (eq. 10).
    field : 3-tuple, T
        Of ``b`` at ``a`` (eq. 1).
    """
    inv_r2, inv_r3, inv_r5 = _inverse_powers(rho, be)
    ar = dot3(a, rho)
    br = dot3(b, rho)
    ab = dot3(a, b)
    k = 3.0 * K_MU * inv_r5
    s = ab - 5.0 * ar * br * inv_r2
    force = tuple(k * (ar * b[c] + br * a[c] + s * rho[c]) for c in range(3))
    sb = br * k
    field = tuple(sb * rho[c] - K_MU * b[c] * inv_r3 for c in range(3))
    return force, field


def dipole_torque(a, b, rho, be: Backend = NUMPY):
    """Torque on dipole ``a`` about its own centre from dipole ``b`` (eq. 12), N·m.

    ``τ = a × B_b(ρ)``. Eq. (12) of the paper is this expression with the roles of the two
    dipoles as printed; see :mod:`fpcontrol.plant.linearization` for the authors' swapped variant.

    Parameters
    ----------
    a, b : 3-tuples, A·m²
        Moment components of the dipole acted on and of the source.
    rho : 3-tuple, m
        ``r_a − r_b``.
    be : Backend
        :data:`~fpcontrol.plant.backends.NUMPY` (default) or
        :data:`~fpcontrol.plant.backends.CASADI`.
    """
    return cross3(a, dipole_field(b, rho, be))


def dipole_energy(a, b, rho, be: Backend = NUMPY):
    """Interaction energy of two dipoles, ``U = −a · B_b(ρ)``, J.

    Parameters
    ----------
    a, b : 3-tuples, A·m²
        Moment components of the two dipoles.
    rho : 3-tuple, m
        ``r_a − r_b``.
    be : Backend
        :data:`~fpcontrol.plant.backends.NUMPY` (default) or
        :data:`~fpcontrol.plant.backends.CASADI`.
    """
    return -dot3(a, dipole_field(b, rho, be))


def _split(v):
    v = np.asarray(v, dtype=float)
    return (v[..., 0], v[..., 1], v[..., 2])


def field_vec(b, rho):
    """numpy wrapper of :func:`dipole_field`.

    Parameters
    ----------
    b : (..., 3) array, A·m²
    rho : (..., 3) array, m
    """
    return NUMPY.stack(dipole_field(_split(b), _split(rho)))


def force_vec(a, b, rho):
    """numpy wrapper of :func:`dipole_force`.

    Parameters
    ----------
    a, b : (..., 3) arrays, A·m²
    rho : (..., 3) array, m
    """
    return NUMPY.stack(dipole_force(_split(a), _split(b), _split(rho)))


def torque_vec(a, b, rho):
    """numpy wrapper of :func:`dipole_torque`.

    Parameters
    ----------
    a, b : (..., 3) arrays, A·m²
    rho : (..., 3) array, m
    """
    return NUMPY.stack(dipole_torque(_split(a), _split(b), _split(rho)))


def energy_vec(a, b, rho):
    """numpy wrapper of :func:`dipole_energy`.

    Parameters
    ----------
    a, b : (..., 3) arrays, A·m²
    rho : (..., 3) array, m
    """
    return np.asarray(dipole_energy(_split(a), _split(b), _split(rho)))


def moment_from_surface_field(surface_field_T: float, center_to_surface_m: float) -> float:
    """Dipole moment magnitude of a permanent magnet (paper eq. 2), A·m².

    Parameters
    ----------
    surface_field_T : float
        Field at the magnet surface quoted by the manufacturer, T.
    center_to_surface_m : float
        Distance from the dipole centre to that surface, m.

    Returns
    -------
    float
        ``|m| = 2π B0 d³ / μ0``.
    """
    return 2.0 * math.pi * surface_field_T * center_to_surface_m**3 / MU0


def moment_from_electromagnet(
    voltage_V: float, loop_area_m2: float, turns: float, resistance_ohm: float
) -> float:
    """Dipole moment magnitude of an electromagnet (paper eq. 3), A·m².

    ``|m| = V A T / R``: the coil current ``V/R`` times turns times loop area.

    Parameters
    ----------
    voltage_V : float, V
    loop_area_m2 : float, m²
    turns : float
    resistance_ohm : float, Ω
    """
    return voltage_V * loop_area_m2 * turns / resistance_ohm
