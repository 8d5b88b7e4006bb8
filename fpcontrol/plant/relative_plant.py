"""Linear plants of two free bodies: the 12-state relative plant and the 24-state absolute one.

Three ways to the same matrices, as for one body (:mod:`fpcontrol.plant.linearization`):

* ``"closed_form"`` — the closed-form wrench Jacobian of the interface in the target frame
  (:func:`~fpcontrol.plant.jacobians.wrench_jacobian`, paper eqs. 37–40, 47–49) carried to
  both bodies by the kinematics of the relative pose, the reaction on the target and the
  Hill terms;
* ``"casadi"`` — automatic differentiation of the one nonlinear two-body model
  (:meth:`TwoBody.rhs` on the CasADi back end);
* ``"finite_difference"`` — central differences of the same model in numpy.

States
------
Absolute (24): ``[δr, δv, δθ, δω]`` of the chaser then of the target, each ``δθ`` a small
rotation vector in that body's own axes (``q = q_e ⊗ exp(δθ/2)``), positions and
velocities inertial (LVLH with an orbit). Names ``chaser_x ... target_omega_z``.

Relative (12): ``[δρ, δρ̇, δθ_rel, δω_rel]`` — the chaser's position and its rate relative
to the target in the target frame, its attitude relative to the target (chaser axes) and
its rate relative to the target (chaser axes) — with the one-body names ``x ... omega_z``.
With the target at rest at the origin and infinitely heavy these are the fixed-target
states. The relative plant is the relative motion with the target's own state held at its
equilibrium: ``A_rel = H A_abs G`` with ``G`` the absolute deviation of a relative one
(target deviation zero) and ``H`` the relative deviation of an absolute one. In free space
the relative motion does not depend on the target's absolute state at all, so this is
exact; with an orbit the Hill terms (not invariant under rotations) couple the target's
attitude and rate into the relative translation at ``O(n |ρ|)`` — the absolute plant keeps
those terms.
"""

from __future__ import annotations

import numpy as np

from ..errors import ModelError
from .backends import CASADI, NUMPY
from .jacobians import skew, wrench_jacobian
from .rotations import (
    quaternion_conjugate_components,
    quaternion_multiply_components,
    rotation_matrix,
    small_rotation_quaternion_components,
)
from .twobody import TwoBody, TwoBodyEquilibrium, hill_matrices

__all__ = [
    "FRAMES",
    "two_body_state_matrices",
    "relative_maps",
    "relative_deviation_dynamics",
    "absolute_deviation_dynamics",
    "two_body_casadi_jacobian_function",
]

#: Frames of a two-body linear plant.
FRAMES = ("relative", "absolute")


# ---------------------------------------------------------------------------- closed form
def _closed_form_absolute(model: TwoBody, eq: TwoBodyEquilibrium):
    """A (24×24), B (24×n_inputs) of the absolute deviations, closed form."""
    itf = model.interface
    nu, ni = model.n_inputs, itf.n_inputs
    u = np.asarray(eq.inputs, dtype=float)
    rel = eq.relative
    F_T, tau_T, J = wrench_jacobian(itf, rel.position, rel.quaternion, u[:ni])
    x = eq.state
    Rc, Rt = rotation_matrix(x[6:10]), rotation_matrix(x[19:23])
    Rrel = rotation_matrix(rel.quaternion)
    rho = np.asarray(rel.position, dtype=float)
    d = Rt @ rho
    eye, Z = np.eye(3), np.zeros((3, 3))
    # generalized pose perturbation z = [δr_c, δθ_c, δr_t, δθ_t]:
    # δρ = R_tᵀ (δr_c − δr_t) + [ρ]ₓ δθ_t ;  δθ_rel = δθ_c − R_relᵀ δθ_t
    P_rho = np.hstack([Rt.T, Z, -Rt.T, skew(rho)])
    P_th = np.hstack([Z, eye, Z, -Rrel.T])
    dFT = J[0:3, 0:3] @ P_rho + J[0:3, 3:6] @ P_th
    dtT = J[3:6, 0:3] @ P_rho + J[3:6, 3:6] @ P_th
    # inertial F = R_t F_T: δF = R_t (δF_T − [F_T]ₓ δθ_t)
    dF = Rt @ dFT
    dF[:, 9:12] -= Rt @ skew(F_T)
    dtau = Rt @ dtT
    dtau[:, 9:12] -= Rt @ skew(tau_T)
    F, tau = Rt @ F_T, Rt @ tau_T
    dF_u = np.zeros((3, nu))
    dtau_u = np.zeros((3, nu))
    dF_u[:, :ni] = Rt @ J[0:3, 6:]
    dtau_u[:, :ni] = Rt @ J[3:6, 6:]
    Fbc, Tbc, Fbt, Tbt = model.input_allocation()
    mc, mt = float(model.chaser.mass), float(model.target.mass)
    Icinv = np.linalg.inv(model.chaser.inertia)
    Itinv = np.linalg.inv(model.target.inertia)
    zc = np.r_[0:3, 6:9, 12:15, 18:21]  # state columns of z
    A = np.zeros((24, 24))
    B = np.zeros((24, nu))
    for o in (0, 12):
        A[o:o + 3, o + 3:o + 6] = eye
        A[o + 6:o + 9, o + 9:o + 12] = eye
    # chaser: v̇ = (F + R_c f)/m_c ; ω̇ = I_c⁻¹ (R_cᵀ τ + t); body forces turn with the body
    fc = Fbc @ u
    A[3:6, zc] = dF / mc
    A[3:6, 6:9] -= Rc @ skew(fc) / mc
    B[3:6] = (Rc @ Fbc + dF_u) / mc
    tb = Rc.T @ dtau
    tb[:, 3:6] += skew(Rc.T @ tau)
    A[9:12, zc] = Icinv @ tb
    B[9:12] = Icinv @ (Tbc + Rc.T @ dtau_u)
    # target: v̇ = (R_t f − F)/m_t ; τ_t = −τ − d × F, d = r_c − r_t
    ft = Fbt @ u
    A[15:18, zc] = -dF / mt
    A[15:18, 18:21] -= Rt @ skew(ft) / mt
    B[15:18] = (Rt @ Fbt - dF_u) / mt
    dtt = -dtau - skew(d) @ dF
    dtt[:, 0:3] += skew(F)
    dtt[:, 6:9] -= skew(F)
    tt = -tau - np.cross(d, F)
    tbt = Rt.T @ dtt
    tbt[:, 9:12] += skew(Rt.T @ tt)
    A[21:24, zc] = Itinv @ tbt
    B[21:24] = Itinv @ (Tbt + Rt.T @ (-dtau_u - skew(d) @ dF_u))
    # body torque inputs enter through B only: in body axes they do not turn with the body
    if model.mean_motion != 0.0:
        C_r, C_v = hill_matrices(model.mean_motion)
        for o in (0, 12):
            A[o + 3:o + 6, o:o + 3] += C_r
            A[o + 3:o + 6, o + 3:o + 6] += C_v
    return A, B


def relative_maps(model: TwoBody, eq: TwoBodyEquilibrium) -> tuple[np.ndarray, np.ndarray]:
    """The linear maps between absolute (24) and relative (12) deviations at ``eq``.

    Parameters
    ----------
    model : TwoBody
        The chaser and the free target.
    eq : TwoBodyEquilibrium
        Both bodies at rest.

    Returns
    -------
    H : (12, 24) array
        Relative deviation of an absolute one: ``δρ = R_tᵀ (δr_c − δr_t) + [ρ]ₓ δθ_t``,
        ``δρ̇ = R_tᵀ (δv_c − δv_t) + [ρ]ₓ δω_t``, ``δθ_rel = δθ_c − R_relᵀ δθ_t``,
        ``δω_rel = δω_c − R_relᵀ δω_t``.
    G : (24, 12) array
        Absolute deviation of a relative one with the target at its equilibrium
        (``H G = I``).
    """
    x = eq.state
    Rt = rotation_matrix(x[19:23])
    Rrel = rotation_matrix(eq.relative.quaternion)
    S = skew(np.asarray(eq.relative.position, dtype=float))
    eye = np.eye(3)
    H = np.zeros((12, 24))
    G = np.zeros((24, 12))
    for k in (0, 3):  # position and velocity rows
        H[k:k + 3, k:k + 3] = Rt.T
        H[k:k + 3, 12 + k:12 + k + 3] = -Rt.T
        H[k:k + 3, 18 + k:18 + k + 3] = S
        G[k:k + 3, k:k + 3] = Rt
    for k in (6, 9):  # rotation and rate rows
        H[k:k + 3, k:k + 3] = eye
        H[k:k + 3, 12 + k:12 + k + 3] = -Rrel.T
        G[k:k + 3, k:k + 3] = eye
    return H, G


# ---------------------------------------------------------------------------- nonlinear maps
def _chart(qe, theta):
    return quaternion_multiply_components(qe, small_rotation_quaternion_components(tuple(theta)))


def _unchart(qe, qdot):
    dq = quaternion_multiply_components(quaternion_conjugate_components(qe), tuple(qdot))
    return tuple(2.0 * dq[c] for c in range(3))


def _relative_deviation_rhs(model: TwoBody, eq: TwoBodyEquilibrium, dx, du, be):
    """12-state relative deviation dynamics on components (numpy or CasADi), the target's
    own state held at its equilibrium."""
    rel = eq.relative
    qe = tuple(float(c) for c in rel.quaternion)
    x_rel = (tuple(float(rel.position[c]) + dx[c] for c in range(3)) + tuple(dx[3:6])
             + _chart(qe, dx[6:9]) + tuple(dx[9:12]))
    x = model.absolute_state(x_rel, tuple(float(c) for c in eq.target_state))
    u = tuple(float(eq.inputs[i]) + du[i] for i in range(model.n_inputs))
    xdot = model.rhs(x, u, be)
    rr = model.relative_rate(x, xdot)
    return tuple(rr[0:6]) + _unchart(qe, rr[6:10]) + tuple(rr[10:13])


def _absolute_deviation_rhs(model: TwoBody, eq: TwoBodyEquilibrium, dx, du, be):
    """24-state absolute deviation dynamics on components (numpy or CasADi)."""
    xe = [float(c) for c in eq.state]
    x = ()
    qes = []
    for o, do in ((0, 0), (13, 12)):
        qe = tuple(xe[o + 6:o + 10])
        qes.append(qe)
        x += (tuple(xe[o + c] + dx[do + c] for c in range(3)) + tuple(xe[o + 3 + c] + dx[do + 3 + c]
              for c in range(3)) + _chart(qe, dx[do + 6:do + 9])
              + tuple(xe[o + 10 + c] + dx[do + 9 + c] for c in range(3)))
    u = tuple(float(eq.inputs[i]) + du[i] for i in range(model.n_inputs))
    xdot = model.rhs(x, u, be)
    out = ()
    for (o, _), qe in zip(((0, 0), (13, 12)), qes, strict=True):
        out += tuple(xdot[o:o + 6]) + _unchart(qe, xdot[o + 6:o + 10]) + tuple(xdot[o + 10:o + 13])
    return out


def _numpy_map(model, eq, fun, n):
    nu = model.n_inputs

    def f(dx, du=None):
        dx = np.asarray(dx, dtype=float)
        du = np.zeros(dx.shape[:-1] + (nu,)) if du is None else np.asarray(du, dtype=float)
        out = fun(model, eq, tuple(dx[..., i] for i in range(n)),
                  tuple(du[..., i] for i in range(nu)), NUMPY)
        return np.stack(np.broadcast_arrays(*out), axis=-1)

    return f


def relative_deviation_dynamics(model: TwoBody, equilibrium: TwoBodyEquilibrium):
    """The nonlinear relative deviation dynamics ``f(dx (…, 12), du) -> d(δx)/dt``, numpy.

    Parameters
    ----------
    model : TwoBody
        The chaser and the free target.
    equilibrium : TwoBodyEquilibrium
        The target's state is held there; ``f(0, 0) ≈ 0``.
    """
    return _numpy_map(model, equilibrium, _relative_deviation_rhs, 12)


def absolute_deviation_dynamics(model: TwoBody, equilibrium: TwoBodyEquilibrium):
    """The nonlinear absolute deviation dynamics ``f(dx (…, 24), du) -> d(δx)/dt``, numpy.

    Parameters
    ----------
    model : TwoBody
        The chaser and the free target.
    equilibrium : TwoBodyEquilibrium
        Both bodies at rest; ``f(0, 0) ≈ 0``.
    """
    return _numpy_map(model, equilibrium, _absolute_deviation_rhs, 24)


def two_body_casadi_jacobian_function(model: TwoBody, equilibrium: TwoBodyEquilibrium, *,
                                      frame: str = "relative"):
    """``casadi.Function('fpcontrol_two_body_linearization', [dx, du], [A, B])``.

    Automatic differentiation of the relative (12) or absolute (24) deviation dynamics of
    the one nonlinear two-body model; evaluate at ``dx = 0, du = 0`` for the plant.

    Parameters
    ----------
    model : TwoBody
        The chaser and the free target.
    equilibrium : TwoBodyEquilibrium
        Both bodies at rest.
    frame : {"relative", "absolute"}
        The 12 relative or the 24 absolute deviations.
    """
    import casadi as ca

    n, fun = _frame(frame)
    nu = model.n_inputs
    dx = ca.SX.sym("dx", n)
    du = ca.SX.sym("du", nu)
    rhs = ca.vertcat(*fun(model, equilibrium, tuple(dx[i] for i in range(n)),
                          tuple(du[i] for i in range(nu)), CASADI))
    return ca.Function("fpcontrol_two_body_linearization", [dx, du],
                       [ca.jacobian(rhs, dx), ca.jacobian(rhs, du)], ["dx", "du"], ["A", "B"])


def _frame(frame):
    if frame == "relative":
        return 12, _relative_deviation_rhs
    if frame == "absolute":
        return 24, _absolute_deviation_rhs
    raise ModelError(f"frame = {frame!r} must be one of {', '.join(FRAMES)}")


def two_body_state_matrices(model: TwoBody, equilibrium: TwoBodyEquilibrium, *,
                            frame: str = "relative", method: str = "closed_form",
                            fd_step: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """A and B of the relative (12-state) or absolute (24-state) two-body plant.

    Parameters
    ----------
    model : TwoBody
        The chaser and the free target.
    equilibrium : TwoBodyEquilibrium
        Both bodies at rest.
    frame : {"relative", "absolute"}
        The 12 relative or the 24 absolute deviations.
    method : {"closed_form", "casadi", "finite_difference"}
        How the Jacobians are computed (they agree).
    fd_step : float
        Relative central-difference step: positions and velocities by ``fd_step`` times
        the smallest gap (m, m/s), angles and rates by ``fd_step`` rad (rad/s), inputs by
        ``fd_step`` times their limit (one unit when unlimited).

    Returns
    -------
    A : (n, n) array
    B : (n, n_inputs) array
    """
    n, fun = _frame(frame)
    nu = model.n_inputs
    if method == "closed_form":
        A, B = _closed_form_absolute(model, equilibrium)
        if frame == "absolute":
            return A, B
        H, G = relative_maps(model, equilibrium)
        return H @ A @ G, H @ B
    if method == "casadi":
        A, B = two_body_casadi_jacobian_function(model, equilibrium, frame=frame)(
            np.zeros(n), np.zeros(nu))
        return np.array(A, dtype=float), np.array(B, dtype=float).reshape(n, nu)
    if method == "finite_difference":
        if not (fd_step > 0.0):
            raise ModelError(f"fd_step = {fd_step!r} must be > 0")
        itf = model.interface
        rel = equilibrium.relative
        gap = float(np.min(itf.gaps(rel.position, rel.quaternion)))
        lim = model.input_limits
        su = np.where(np.isfinite(lim), lim, 1.0)
        sx = np.tile(np.r_[np.full(6, gap), np.ones(6)], n // 12)
        h = np.r_[sx, su] * fd_step
        k = n + nu
        P = np.zeros((2 * k, k))
        P[:k] = np.diag(h)
        P[k:] = -np.diag(h)
        out = _numpy_map(model, equilibrium, fun, n)(P[:, :n], P[:, n:])
        Jm = (out[:k] - out[k:]).T / (2.0 * h[None, :])
        return Jm[:, :n], Jm[:, n:]
    raise ModelError(f"method = {method!r} must be one of closed_form, casadi, finite_difference")
