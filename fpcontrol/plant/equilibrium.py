"""Equilibrium of a flux-pinned body: the pose where net force and torque vanish.

The loads are the image force and torque (:meth:`Interface.wrench`), uniform gravity and
the declared constant external force and torque. The root is found by Newton's method on
the six pose coordinates ``[δr, δθ]`` (``δθ`` a body-axis rotation vector, the same
convention as :mod:`fpcontrol.plant.linearization`) started at the field-cooled pose, with the
closed-form stiffness of :mod:`fpcontrol.plant.jacobians`. Zero-stiffness directions (rotation of
an axisymmetric magnet about its own axis) make that Jacobian singular: each Newton step is
the minimum-norm least-squares step, which leaves such a direction where it started.

References
----------
Zhu & Peck 2018, Section III-C (the equilibrium the linearization is taken about) and
Fig. 1 (the lab set-up, where the magnet sags under gravity below the field-cooling pose).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import EquilibriumError
from .interface import Interface
from .jacobians import wrench_jacobian
from .rotations import compose_rotation_vector, rotation_matrix

__all__ = ["Equilibrium", "find_equilibrium"]


@dataclass(frozen=True)
class Equilibrium:
    """A static equilibrium pose and how well it was achieved.

    Attributes
    ----------
    position : (3,) array, m
        Centre-of-mass position, inertial frame.
    quaternion : (4,) array
        Attitude, scalar last, body to inertial.
    inputs : (n_inputs,) array
        Inputs held constant at the equilibrium (N, N·m, A); zero unless given.
    force_residual_N : (3,) array, N
        Net inertial force left at the returned pose (image + gravity + loads + inputs).
    torque_residual_Nm : (3,) array, N·m
        Net inertial torque about the centre of mass left at the returned pose.
    iterations : int
        Newton iterations used.
    stiffness : (6, 6) array
        ``K = −∂[F; τ_B]/∂[δr; δθ]`` at the pose (force inertial, torque in body axes,
        ``δθ`` body axes): N/m, N/rad, N·m/m, N·m/rad. The Hessian of the potential, so
        symmetric at an equilibrium of the image model.
    zero_stiffness_directions : int
        Number of (near-)zero eigenvalues of the stiffness (1 for an axisymmetric magnet).
    field_cooling_position : (3,) array, m
        Where the search started.
    """

    position: np.ndarray
    quaternion: np.ndarray
    inputs: np.ndarray
    force_residual_N: np.ndarray
    torque_residual_Nm: np.ndarray
    iterations: int
    stiffness: np.ndarray
    zero_stiffness_directions: int
    field_cooling_position: np.ndarray

    @property
    def state(self) -> np.ndarray:
        """The 13-state vector at rest at this pose."""
        return np.concatenate([self.position, np.zeros(3), self.quaternion, np.zeros(3)])

    @property
    def displacement_m(self) -> np.ndarray:
        """Offset of the equilibrium from the field-cooling position (the sag), m."""
        return self.position - self.field_cooling_position

    @property
    def residual(self) -> float:
        """Largest residual component, N or N·m."""
        return float(max(np.max(np.abs(self.force_residual_N)),
                         np.max(np.abs(self.torque_residual_Nm))))

    def to_dict(self) -> dict:
        """JSON-ready summary (units in the keys)."""
        return {
            "position_m": self.position.tolist(),
            "quaternion_xyzw": self.quaternion.tolist(),
            "displacement_from_field_cooling_m": self.displacement_m.tolist(),
            "force_residual_N": self.force_residual_N.tolist(),
            "torque_residual_Nm": self.torque_residual_Nm.tolist(),
            "iterations": self.iterations,
            "zero_stiffness_directions": self.zero_stiffness_directions,
        }


def _net_wrench(interface: Interface, r, q, u):
    """Net inertial force and torque (image + gravity + constant loads + inputs) and K."""
    F, tau, J = wrench_jacobian(interface, r, q, u)
    R = rotation_matrix(q)
    mass = interface.body.mass
    F_per_u, T_per_u = interface.input_allocation()
    Fb = F_per_u @ u
    Tb = T_per_u @ u
    F = F + mass * interface.gravity + interface.external_force + R @ Fb
    tau = tau + interface.external_torque + R @ Tb
    K = -J[:, :6].copy()
    # body-fixed input forces and torques turn with the body: δ(R w) = −R [w]ₓ δθ
    from .jacobians import skew

    K[0:3, 3:6] += R @ skew(Fb)
    K[3:6, 3:6] += R @ skew(Tb)
    return F, tau, K


def find_equilibrium(
    interface: Interface,
    *,
    inputs=None,
    start=None,
    rtol: float = 1e-10,
    max_iterations: int = 60,
    require_stable: bool = True,
) -> Equilibrium:
    """Find the static equilibrium nearest the field-cooled pose.

    Parameters
    ----------
    interface : Interface
        The image model, with its gravity and constant external loads.
    inputs : (n_inputs,) array, optional
        Constant inputs held during the search (N, N·m, A). Zero by default.
    start : (position (3,), quaternion (4,)), optional
        Initial guess; the field-cooling pose by default.
    rtol : float
        Convergence: every force residual below ``rtol`` times the force scale
        ``|K_rr|·g0`` and every torque residual below ``rtol·|K_θθ|·1 rad``, where ``g0`` is
        the smallest field-cooling gap (m).
    max_iterations : int
        Newton iterations before giving up.
    require_stable : bool
        Raise when the root found is not a minimum of the potential (negative stiffness).

    Returns
    -------
    Equilibrium

    Raises
    ------
    EquilibriumError
        When no equilibrium exists inside the well (the load exceeds the largest pinning
        force the well can give, so the search leaves it, reaches a superconductor surface
        or does not converge), or when the root is unstable and ``require_stable``.

    Notes
    -----
    Newton on ``[F; τ](δr, δθ) = 0`` with ``K δ = [F; τ]`` solved in the least-squares,
    minimum-norm sense (``numpy.linalg.lstsq``) and a backtracking line search on the
    scaled residual. The attitude is updated multiplicatively, ``q ← q ⊗ exp(δθ/2)``.
    """
    nu = interface.n_inputs
    u = np.zeros(nu) if inputs is None else np.asarray(inputs, dtype=float).reshape(nu)
    if start is None:
        r = interface.fc_position.copy()
        q = interface.fc_quaternion.copy()
    else:
        r = np.asarray(start[0], dtype=float).copy()
        q = np.asarray(start[1], dtype=float)
        q = q / np.linalg.norm(q)
    r_fc = interface.fc_position
    gap0 = float(np.min(interface.gaps(r_fc, interface.fc_quaternion)))
    F, tau, K = _net_wrench(interface, r, q, u)
    K0 = -wrench_jacobian(interface, r_fc, interface.fc_quaternion)[2][:, :6]
    f_scale = max(float(np.linalg.norm(K0[0:3, 0:3], 2)) * gap0, 1e-300)
    t_scale = max(float(np.linalg.norm(K0[3:6, 3:6], 2)), float(np.linalg.norm(K0[3:6, 0:3], 2))
                  * gap0, 1e-300)
    scale = np.r_[np.full(3, f_scale), np.full(3, t_scale)]
    load = interface.body.mass * interface.gravity + interface.external_force

    def merit(F, tau):
        return float(np.linalg.norm(np.r_[F, tau] / scale))

    def fail(why: str):
        return EquilibriumError(
            f"no equilibrium inside the pinning well: {why} (constant load "
            f"{np.linalg.norm(load):.4g} N, field-cooling gap {gap0 * 1e3:.4g} mm); reduce "
            "the gravity/external load or field-cool closer to the superconductor"
        )

    it = 0
    m0 = merit(F, tau)
    while m0 > rtol and it < max_iterations:
        it += 1
        # scale columns so lstsq's rcond compares like with like (m versus rad)
        col = np.r_[np.full(3, gap0), np.ones(3)]
        Ks = (K / scale[:, None]) * col[None, :]
        step, *_ = np.linalg.lstsq(Ks, np.r_[F, tau] / scale, rcond=1e-9)
        step = step * col
        lam = 1.0
        while True:
            r_new = r + lam * step[:3]
            q_new = compose_rotation_vector(q, lam * step[3:])
            ok = bool(np.all(interface.gaps(r_new, q_new) > 0.0))
            if ok:
                F_new, tau_new, K_new = _net_wrench(interface, r_new, q_new, u)
                m_new = merit(F_new, tau_new)
                if m_new < m0 or lam < 1e-6:
                    break
            elif lam < 1e-6:
                raise fail("the search reached a superconductor surface")
            lam *= 0.5
        if m_new >= m0 and lam < 1e-6:
            raise fail(f"Newton stalled at residual {m0:.3g} (relative)")
        r, q, F, tau, K, m0 = r_new, q_new, F_new, tau_new, K_new, m_new
        if np.linalg.norm(r - r_fc) > 10.0 * gap0:
            raise fail(
                f"the search left the well ({np.linalg.norm(r - r_fc) * 1e3:.4g} mm from the "
                "field-cooling pose)"
            )
    if m0 > rtol:
        raise fail(f"no convergence in {max_iterations} iterations (relative residual {m0:.3g})")
    # Hessian of the potential: torque rows in body axes to match the body-axis δθ columns
    R = rotation_matrix(q)
    K_body = K.copy()
    K_body[3:6, :] = R.T @ K[3:6, :]
    Ksym = 0.5 * (K_body + K_body.T)
    D = np.diag(1.0 / np.sqrt(np.r_[np.full(3, f_scale / gap0), np.full(3, t_scale)]))
    ev = np.linalg.eigvalsh(D @ Ksym @ D)
    tol = 1e-8 * max(float(np.max(np.abs(ev))), 1e-300)
    n_zero = int(np.sum(np.abs(ev) <= tol))
    if require_stable and np.min(ev) < -tol:
        raise EquilibriumError(
            f"the equilibrium found at {np.round(r * 1e3, 6).tolist()} mm is unstable "
            f"(stiffness eigenvalue {np.min(ev):.3g} relative): the load drives the body to a "
            "saddle of the pinning potential, outside the well"
        )
    q = q / np.linalg.norm(q)
    return Equilibrium(
        position=r, quaternion=q, inputs=u, force_residual_N=F, torque_residual_Nm=tau,
        iterations=it, stiffness=K_body, zero_stiffness_directions=n_zero,
        field_cooling_position=r_fc.copy(),
    )
