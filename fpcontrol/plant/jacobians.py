"""Closed-form Jacobians of the image model's force and torque, vectorized over pairs.

This is the numpy form of the paper's linearization (Zhu & Peck 2018): the two-dipole
force and torque Jacobians with respect to the offset and both moments (eqs. 11 and 13),
the frozen/mobile image substitution (eqs. 14–20, with ``δm_mobile = S δm`` from eq. 15)
and the sum over every magnet i, every source magnet j and every superconductor k with the
lever arms (eqs. 41–49). All ``M × K`` sources of all ``M`` targets are handled as one
batch of ``(P, 3, 3)`` arrays, so 16 magnets over 4 superconductors (2048 pairs) costs a
few einsums.

Attitude convention
-------------------
Perturbations are taken about an arbitrary pose ``(r_e, q_e)`` — not necessarily the
field-cooling pose, so frozen and mobile images need not coincide — with a *physically
consistent* rotation: a body vector ``v`` becomes ``R_e (1 + [δθ]ₓ) v``, i.e.
``q = q_e ⊗ exp(δθ/2)`` with ``δθ`` a small rotation vector in **body** axes. Internally
the chain rule runs in the inertial small rotation ``φ = R_e δθ`` and is mapped to body
axes at the end. The paper instead perturbs the moment vector directly
(``δm = |m| δq_v``); see :mod:`fpcontrol.plant.linearization` for that variant.
"""

from __future__ import annotations

import numpy as np

from .dipole import K_MU
from .interface import Interface
from .rotations import rotation_matrix

__all__ = [
    "skew",
    "pair_force_jacobians",
    "pair_field_jacobians",
    "wrench_jacobian",
    "magnet_geometry",
]


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix ``[v]ₓ`` with ``[v]ₓ w = v × w``.

    Parameters
    ----------
    v : (..., 3) array

    Returns
    -------
    (..., 3, 3) array
    """
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def _outer(a, b):
    return a[..., :, None] * b[..., None, :]


def pair_force_jacobians(a, b, rho):
    """Force on dipole ``a`` from dipole ``b`` and its Jacobians (paper eqs. 10–11).

    Parameters
    ----------
    a, b : (P, 3) arrays, A·m²
        Moments of the dipole acted on and of the source.
    rho : (P, 3) array, m
        Offset ``r_a − r_b``.

    Returns
    -------
    F : (P, 3) array, N
    dF_da, dF_db, dF_drho : (P, 3, 3) arrays, N/(A·m²), N/(A·m²), N/m

    Notes
    -----
    With ``k = 3μ0/4π`` and ``G = (a·ρ) b + (b·ρ) a + (a·b) ρ − 5 (a·ρ)(b·ρ) ρ/|ρ|²`` the
    force is ``F = k G / |ρ|⁵`` (eq. 10 with the cross products expanded); eq. (11) gives
    the same three blocks in cross-product-matrix notation.
    """
    r2 = np.einsum("pc,pc->p", rho, rho)
    inv_r2 = 1.0 / r2
    inv_r5 = inv_r2 * inv_r2 * np.sqrt(inv_r2)
    k = 3.0 * K_MU * inv_r5
    ar = np.einsum("pc,pc->p", a, rho)
    br = np.einsum("pc,pc->p", b, rho)
    ab = np.einsum("pc,pc->p", a, b)
    eye = np.eye(3)
    rr = _outer(rho, rho)
    s = ab - 5.0 * ar * br * inv_r2
    G = ar[:, None] * b + br[:, None] * a + s[:, None] * rho
    F = k[:, None] * G
    kk = k[:, None, None]
    dF_da = kk * (_outer(b, rho) + br[:, None, None] * eye + _outer(rho, b)
                  - 5.0 * (br * inv_r2)[:, None, None] * rr)
    dF_db = kk * (_outer(a, rho) + ar[:, None, None] * eye + _outer(rho, a)
                  - 5.0 * (ar * inv_r2)[:, None, None] * rr)
    dG = (
        _outer(b, a) + _outer(a, b) + s[:, None, None] * eye
        - 5.0 * inv_r2[:, None, None] * (_outer(rho, br[:, None] * a + ar[:, None] * b))
        + 10.0 * (ar * br * inv_r2 * inv_r2)[:, None, None] * rr
    )
    dF_drho = kk * dG - 5.0 * (k * inv_r2)[:, None, None] * _outer(G, rho)
    return F, dF_da, dF_db, dF_drho


def pair_field_jacobians(b, rho):
    """Field of dipole ``b`` at offset ``rho`` and its Jacobians (eq. 1; used in eq. 13).

    Parameters
    ----------
    b : (P, 3) array, A·m²
        Source moments.
    rho : (P, 3) array, m
        Offsets of the field points from the sources.

    Returns
    -------
    B : (P, 3) array, T
    dB_db : (P, 3, 3) array, T/(A·m²)
    dB_drho : (P, 3, 3) array, T/m

    Notes
    -----
    ``B = μ0/(4π|ρ|⁵) (3 (b·ρ) ρ − |ρ|² b)``. The torque ``τ = a × B`` then has
    ``∂τ/∂a = −[B]ₓ``, ``∂τ/∂b = [a]ₓ ∂B/∂b`` and ``∂τ/∂ρ = [a]ₓ ∂B/∂ρ`` (eq. 13).
    """
    r2 = np.einsum("pc,pc->p", rho, rho)
    inv_r2 = 1.0 / r2
    inv_r5 = inv_r2 * inv_r2 * np.sqrt(inv_r2)
    k = K_MU * inv_r5
    br = np.einsum("pc,pc->p", b, rho)
    eye = np.eye(3)
    H = 3.0 * br[:, None] * rho - r2[:, None] * b
    B = k[:, None] * H
    kk = k[:, None, None]
    dB_db = kk * (3.0 * _outer(rho, rho) - r2[:, None, None] * eye)
    dH = 3.0 * _outer(rho, b) + 3.0 * br[:, None, None] * eye - 2.0 * _outer(b, rho)
    dB_drho = kk * dH - 5.0 * (k * inv_r2)[:, None, None] * _outer(H, rho)
    return B, dB_db, dB_drho


def _bmm(A, B):
    return np.einsum("pij,pjk->pik", A, B)


def magnet_geometry(interface: Interface, position, quaternion, u=None):
    """Inertial magnet states at one pose and their moments' sensitivity to the inputs.

    Parameters
    ----------
    interface : Interface
        The image model.
    position : (3,) array, m
        Centre-of-mass position.
    quaternion : (4,) array
        Attitude, scalar last, body to inertial.
    u : (n_inputs,) array, optional
        Inputs; electromagnet current deviations (A) add to the moments. Zero when omitted.

    Returns
    -------
    R : (3, 3) array
        Rotation matrix, body to inertial.
    arm : (M, 3) array, m
        Lever arms ``R b_i`` of the magnets from the centre of mass, inertial.
    position : (M, 3) array, m
        Magnet positions, inertial.
    moment : (M, 3) array, A·m²
        Magnet moments, inertial.
    dmoment_du : (M, 3, n_inputs) array, A·m²/A
        Inertial moment change per unit input (non-zero for current inputs only).
    """
    R = rotation_matrix(quaternion)
    M = interface.n_magnets
    b_body = np.array([m.position for m in interface.magnets])
    mu_body = np.array([m.moment for m in interface.magnets])
    per_amp = np.zeros((M, interface.n_inputs, 3))
    for ia, act in enumerate(interface.actuators):
        if act.kind == "current":
            per_amp[act.magnet, ia] = interface.magnets[act.magnet].moment_per_ampere
    if u is not None:
        mu_body = mu_body + np.einsum("mic,i->mc", per_amp, np.asarray(u, dtype=float))
    arm = b_body @ R.T
    mom = mu_body @ R.T
    pos = np.asarray(position, dtype=float) + arm
    dmom_du = np.einsum("cd,mid->mci", R, per_amp)  # (M, 3, n_inputs), inertial
    return R, arm, pos, mom, dmom_du


def _coil_terms(interface: Interface, pos, mom, Jp, Ja, u):
    """Per-magnet force and field of the coils and their net images, and their Jacobians.

    A coil source (the coil, or its net image ``S_k (m(I) − m(I_fc))`` in superconductor
    k) is fixed; its moment depends on the inputs only: ``∂b/∂u`` is the moment per
    ampere (mirrored for an image) times the amperes per input unit.
    """
    M, nu = interface.n_magnets, interface.n_inputs
    nc = 6 + nu
    C, K = len(interface.coils), interface.n_superconductors
    Q = C * (1 + K)
    normals = np.array([s.normal for s in interface.superconductors]).reshape(K, 3)
    points = np.array([s.point for s in interface.superconductors]).reshape(K, 3)
    src_pos = np.zeros((Q, 3))
    src_mom = np.zeros((Q, 3))
    dsrc = np.zeros((Q, 3, nc))
    amps = np.zeros((C, nu))  # coil current deviation (A) per input unit
    for ia, act in enumerate(interface.actuators):
        if act.kind == "coil_current":
            amps[act.coil, ia] = 1.0
        elif act.kind == "coil_voltage":
            amps[act.coil, ia] = 1.0 / interface.coils[act.coil].resistance
    du = np.zeros(nu) if u is None else np.asarray(u, dtype=float).reshape(nu)
    for c, coil in enumerate(interface.coils):
        a = coil.moment_per_ampere
        current = float(amps[c] @ du)
        s0 = c * (1 + K)
        src_pos[s0] = coil.position
        src_mom[s0] = coil.field_cooling_moment + current * a
        dsrc[s0, :, 6:] = np.outer(a, amps[c])
        for k in range(K):
            nk = normals[k]
            S = np.eye(3) - 2.0 * np.outer(nk, nk)
            src_pos[s0 + 1 + k] = coil.position - 2.0 * float((coil.position - points[k]) @ nk) * nk
            src_mom[s0 + 1 + k] = current * (S @ a)
            dsrc[s0 + 1 + k, :, 6:] = np.outer(S @ a, amps[c])
    ti = np.repeat(np.arange(M), Q)
    si = np.tile(np.arange(Q), M)
    rho = pos[ti] - src_pos[si]
    F, dFa, dFb, dFr = pair_force_jacobians(mom[ti], src_mom[si], rho)
    B, dBb, dBr = pair_field_jacobians(src_mom[si], rho)
    dF = _bmm(dFa, Ja[ti]) + _bmm(dFb, dsrc[si]) + _bmm(dFr, Jp[ti])
    dB = _bmm(dBb, dsrc[si]) + _bmm(dBr, Jp[ti])

    def per_target(x):
        return x.reshape((M, Q) + x.shape[1:]).sum(axis=1)

    return per_target(F), per_target(B), per_target(dF), per_target(dB)


def wrench_jacobian(interface: Interface, position, quaternion, u=None):
    """Net image force and torque at a pose, and their closed-form Jacobians.

    Parameters
    ----------
    interface : Interface
        The image model.
    position : (3,) array, m
        Centre-of-mass position.
    quaternion : (4,) array
        Attitude, scalar last, body to inertial.
    u : (n_inputs,) array, optional
        Inputs; only electromagnet currents (A) change the wrench. Zero when omitted.

    Returns
    -------
    force : (3,) array, N
        Net image force, inertial frame.
    torque : (3,) array, N·m
        Net image torque about the centre of mass, inertial frame.
    jacobian : (6, 6 + n_inputs) array
        Rows ``[force, torque]``; columns ``[δr (m), δθ (rad, body axes), δu]``, the
        derivative of the inertial force and torque (paper eqs. 47–49 summed over all
        magnets i, sources j and superconductors k; the ``δu`` columns are zero except for
        electromagnet currents and coil inputs).

    Notes
    -----
    For magnet i at ``p_i = r + R b_i`` with moment ``m_i = R μ_i``: ``δp_i = δr − [R b_i]ₓ φ``
    and ``δm_i = −[m_i]ₓ φ`` with ``φ = R_e δθ``. The mobile image of magnet j in
    superconductor k moves as ``S_k δp_j`` with moment ``S_k δm_j`` (eqs. 4–6, 15); frozen
    images are fixed (eqs. 7–9). The torque about the centre of mass is
    ``Σ_i (R b_i) × F_i + m_i × B_i`` (eqs. 45–46).
    """
    M, K = interface.n_magnets, interface.n_superconductors
    nu = interface.n_inputs
    nc = 6 + nu
    R, arm, pos, mom, dmom_du = magnet_geometry(interface, position, quaternion, u)
    eye = np.eye(3)
    # generalized coordinates: [δr, φ (inertial), δu]
    Jp = np.zeros((M, 3, nc))
    Jp[:, :, 0:3] = eye
    Jp[:, :, 3:6] = -skew(arm)
    Ja = np.zeros((M, 3, nc))
    Ja[:, :, 3:6] = -skew(mom)
    Ja[:, :, 6:] = dmom_du
    normals = np.array([s.normal for s in interface.superconductors]).reshape(K, 3)
    points = np.array([s.point for s in interface.superconductors]).reshape(K, 3)
    S = np.eye(3) - 2.0 * normals[:, None, :] * normals[:, :, None]  # (K, 3, 3)
    # sources ordered (k, j): index k * M + j
    jj = np.tile(np.arange(M), K)
    kk = np.repeat(np.arange(K), M)
    fpos, fmom = interface.frozen_images
    d = np.einsum("sc,sc->s", pos[jj] - points[kk], normals[kk])
    mpos = pos[jj] - 2.0 * d[:, None] * normals[kk]
    mmom = np.einsum("sij,sj->si", S[kk], mom[jj])
    w_mob = interface.mobile_image_weights()  # 0 for a warm superconductor's images
    Jmp = np.einsum("sij,sjk->sik", S[kk], Jp[jj])  # (M*K, 3, nc)
    Jmm = np.einsum("sij,sjk->sik", S[kk], Ja[jj])
    mmom, Jmm = mmom * w_mob[:, None], Jmm * w_mob[:, None, None]
    # pairs: target i, source s (frozen then mobile)
    nS = M * K
    ti = np.repeat(np.arange(M), nS)
    si = np.tile(np.arange(nS), M)
    a = np.concatenate([mom[ti], mom[ti]])
    src_m = np.concatenate([fmom[si], mmom[si]])
    rho = np.concatenate([pos[ti] - fpos[si], pos[ti] - mpos[si]])
    J_a = np.concatenate([Ja[ti], Ja[ti]])
    J_b = np.concatenate([np.zeros((M * nS, 3, nc)), Jmm[si]])
    J_rho = np.concatenate([Jp[ti], Jp[ti] - Jmp[si]])
    F, dFa, dFb, dFr = pair_force_jacobians(a, src_m, rho)
    B, dBb, dBr = pair_field_jacobians(src_m, rho)
    dF = _bmm(dFa, J_a) + _bmm(dFb, J_b) + _bmm(dFr, J_rho)  # (P, 3, nc)
    dB = _bmm(dBb, J_b) + _bmm(dBr, J_rho)
    def per_target(x):  # pairs are target-major within the frozen and the mobile halves
        x = x.reshape((2, M, nS) + x.shape[1:])
        return x.sum(axis=(0, 2))

    Fi, Bi, dFi, dBi = per_target(F), per_target(B), per_target(dF), per_target(dB)
    if interface.coils:
        cF, cB, cdF, cdB = _coil_terms(interface, pos, mom, Jp, Ja, u)
        Fi, Bi, dFi, dBi = Fi + cF, Bi + cB, dFi + cdF, dBi + cdB
    force = Fi.sum(axis=0)
    torque = (np.cross(arm, Fi) + np.cross(mom, Bi)).sum(axis=0)
    dforce = dFi.sum(axis=0)
    # δ(arm × F) = [F]ₓ[arm]ₓ φ + [arm]ₓ δF ;  δ(m × B) = −[B]ₓ δm + [m]ₓ δB
    d_arm = np.zeros((M, 3, nc))
    d_arm[:, :, 3:6] = -skew(arm)
    dtorque = (
        -_bmm(skew(Fi), d_arm) + _bmm(skew(arm), dFi)
        - _bmm(skew(Bi), Ja) + _bmm(skew(mom), dBi)
    ).sum(axis=0)
    jac = np.vstack([dforce, dtorque])
    jac[:, 3:6] = jac[:, 3:6] @ R  # φ = R δθ: body-axis rotation columns
    return force, torque, jac
