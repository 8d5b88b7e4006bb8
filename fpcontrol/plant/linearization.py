"""The linearized plant about an equilibrium, as a python-control ``StateSpace``.

Three ways to the same matrices, which the tests hold against each other:

* ``"closed_form"`` — the paper's Jacobians (Zhu & Peck 2018, eqs. 11, 13–20 and the
  state-matrix blocks 37–40 in the M-magnet / N-superconductor form 47–49), in numpy,
  vectorized over magnets and superconductors (:mod:`fpcontrol.plant.jacobians`);
* ``"casadi"`` — automatic differentiation of the one nonlinear image model
  (:meth:`Interface.rhs` on the CasADi back end);
* ``"finite_difference"`` — central differences of the same nonlinear model in numpy.

Linear state and attitude convention
------------------------------------
The 12 deviation states are ``[δr (m), δv (m/s), δθ (rad), δω (rad/s)]`` named
``x, y, z, vx, vy, vz, theta_x, theta_y, theta_z, omega_x, omega_y, omega_z``. ``δr`` and
``δv`` are inertial. ``δθ`` is a small rotation vector in **body** axes:
``q = q_e ⊗ exp(δθ/2)``, so a body vector ``v`` maps to ``R_e (1 + [δθ]ₓ) v`` and, at rest,
``δθ̇ = δω`` with ``δω`` the body rate. This is the physically consistent convention: the
moment perturbation is ``δm = R_e (δθ × μ)``, and the stiffness matrix is the (symmetric)
Hessian of the potential.

The authors' convention (``convention="zhu2018"``)
--------------------------------------------------
Table II of the paper is reproduced only under the authors' code convention (issue 3):
13 states ``[δr, δv, δq (xyzw), δω]``; force and torque differentiated with respect to the
moment vector and scaled by ``|m|`` (``δm = |m| δq_v``, scalar column zero, eqs. 38, 40,
51); ``δq̇ = −½ Ξ(q_e) δω`` with ``Ξ = [q4·1 − [q_v]ₓ; −q_vᵀ]`` about ``q_e = [m̂; 0]``; the
torque written as ``3(m·ρ)(m_img × ρ) + |ρ|²(m × m_img)`` over ``4π|ρ|⁵/μ0`` (eq. 12 with
its two dipoles swapped) and the torque rows of A negated. It is defined for one magnet at
the centre of mass (the paper's Section V case). Its effective stiffness is not symmetric;
see ``docs/linearization.md``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from .._display import Display, displayed
from ..errors import ModelError
from .backends import CASADI, NUMPY
from .equilibrium import Equilibrium, find_equilibrium
from .interface import Interface
from .jacobians import (
    magnet_geometry,
    pair_field_jacobians,
    pair_force_jacobians,
    skew,
    wrench_jacobian,
)
from .rotations import (
    quaternion_conjugate_components,
    quaternion_multiply_components,
    rotation_matrix,
    small_rotation_quaternion_components,
)
from .sensors import SensorSuite, linear_outputs
from .states import LINEAR_STATE_NAMES, LINEAR_STATE_UNITS, ZHU2018_STATE_NAMES, ZHU2018_STATE_UNITS

__all__ = [
    "CONVENTIONS",
    "METHODS",
    "LinearPlant",
    "linearize",
    "state_matrices",
    "zhu2018_matrices",
    "deviation_dynamics",
    "casadi_jacobian_function",
]

#: Attitude conventions: the physically consistent default and the paper authors' own.
CONVENTIONS = ("physical", "zhu2018")
#: Ways to compute the Jacobians.
METHODS = ("closed_form", "casadi", "finite_difference")


# ---------------------------------------------------------------------------- closed form
def _closed_form(interface: Interface, eq: Equilibrium):
    """A (12×12) and B (12×n_inputs) from the closed-form wrench Jacobian (eqs. 37–40, 47–49)."""
    u = eq.inputs
    nu = interface.n_inputs
    F, tau, J = wrench_jacobian(interface, eq.position, eq.quaternion, u)
    R = rotation_matrix(eq.quaternion)
    m = interface.body.mass
    Iinv = np.linalg.inv(interface.body.inertia)
    Fb, Tb = interface.input_allocation()
    A = np.zeros((12, 12))
    B = np.zeros((12, nu))
    eye = np.eye(3)
    A[0:3, 3:6] = eye
    A[3:6, 0:3] = J[0:3, 0:3] / m
    A[3:6, 3:6] = -interface.translational_damping / m * eye
    # body-fixed force inputs held at u_e turn with the body: δ(R f) = −R [f]ₓ δθ
    A[3:6, 6:9] = (J[0:3, 3:6] - R @ skew(Fb @ u)) / m
    A[6:9, 9:12] = eye
    # τ_body = Rᵀ (τ + τ_ext): δ(Rᵀ w) = Rᵀ δw + [Rᵀ w]ₓ δθ  (w ≈ 0 at an equilibrium)
    w = tau + interface.external_torque
    A[9:12, 0:3] = Iinv @ (R.T @ J[3:6, 0:3])
    A[9:12, 6:9] = Iinv @ (R.T @ J[3:6, 3:6] + skew(R.T @ w))
    A[9:12, 9:12] = -interface.rotational_damping * Iinv  # gyroscopic term vanishes, ω_e = 0
    B[3:6, :] = (R @ Fb + J[0:3, 6:]) / m
    B[9:12, :] = Iinv @ (Tb + R.T @ J[3:6, 6:])
    return A, B


# ---------------------------------------------------------------------------- nonlinear map
def _deviation_rhs(interface: Interface, eq: Equilibrium, dx, du, be):
    """12-state deviation dynamics ``d(δx)/dt`` on component tuples (numpy or CasADi).

    The nonlinear model :meth:`Interface.rhs` is evaluated at
    ``x = [r_e + δr, δv, q_e ⊗ [δθ/2; 1], δω]`` and the quaternion rate is mapped back as
    ``δθ̇ = 2 vec(q_e* ⊗ q̇)`` — exact to first order about a state at rest.
    """
    r = tuple(float(eq.position[c]) + dx[c] for c in range(3))
    v = tuple(dx[3:6])
    # python floats: a numpy scalar on the left of a CasADi symbol would route through numpy
    qe = tuple(float(c) for c in eq.quaternion)
    # the chart q_e ⊗ [δθ/2; 1] is q_e ⊗ exp(δθ/2) to first order, smooth at δθ = 0; the
    # model's rotation matrix normalizes q itself
    q = quaternion_multiply_components(qe, small_rotation_quaternion_components(tuple(dx[6:9])))
    w = tuple(dx[9:12])
    u = tuple(float(eq.inputs[i]) + du[i] for i in range(interface.n_inputs))
    xdot = interface.rhs(r + v + q + w, u, be)
    dq = quaternion_multiply_components(quaternion_conjugate_components(qe), tuple(xdot[6:10]))
    dth = tuple(2.0 * dq[c] for c in range(3))
    return tuple(xdot[0:6]) + dth + tuple(xdot[10:13])


def deviation_dynamics(interface: Interface, equilibrium: Equilibrium):
    """The nonlinear model in deviation coordinates, as a numpy function.

    Parameters
    ----------
    interface : Interface
        The image model.
    equilibrium : Equilibrium
        The pose the deviations are taken about.

    Returns
    -------
    callable
        ``f(dx, du) -> d(δx)/dt`` with ``dx`` of shape ``(..., 12)`` (the linear states'
        units) and ``du`` of shape ``(..., n_inputs)``; ``f(0, 0) ≈ 0`` at an equilibrium.
    """
    nu = interface.n_inputs

    def f(dx, du=None):
        dx = np.asarray(dx, dtype=float)
        du = np.zeros(dx.shape[:-1] + (nu,)) if du is None else np.asarray(du, dtype=float)
        out = _deviation_rhs(
            interface, equilibrium, tuple(dx[..., i] for i in range(12)),
            tuple(du[..., i] for i in range(nu)), NUMPY,
        )
        return np.stack(np.broadcast_arrays(*out), axis=-1)

    return f


def casadi_jacobian_function(interface: Interface, equilibrium: Equilibrium):
    """``casadi.Function('fpcontrol_linearization', [dx (12), du], [A, B])``.

    The Jacobians of the 12-state deviation dynamics about ``equilibrium`` by automatic
    differentiation of the one nonlinear model (:meth:`Interface.rhs`, CasADi back end);
    evaluate at ``dx = 0, du = 0`` for the linear plant.

    Parameters
    ----------
    interface : Interface
        The image model.
    equilibrium : Equilibrium
        The pose the deviations are taken about.
    """
    import casadi as ca

    nu = interface.n_inputs
    dx = ca.SX.sym("dx", 12)
    du = ca.SX.sym("du", nu)
    rhs = ca.vertcat(*_deviation_rhs(
        interface, equilibrium, tuple(dx[i] for i in range(12)),
        tuple(du[i] for i in range(nu)), CASADI,
    ))
    return ca.Function("fpcontrol_linearization", [dx, du],
                       [ca.jacobian(rhs, dx), ca.jacobian(rhs, du)], ["dx", "du"], ["A", "B"])


def _casadi(interface: Interface, eq: Equilibrium):
    nu = interface.n_inputs
    A, B = casadi_jacobian_function(interface, eq)(np.zeros(12), np.zeros(nu))
    return np.array(A, dtype=float), np.array(B, dtype=float).reshape(12, nu)


def _fd_scales(interface: Interface, eq: Equilibrium):
    gap = float(np.min(interface.gaps(eq.position, eq.quaternion)))
    lim = interface.input_limits
    us = np.where(np.isfinite(lim), lim, 1.0)
    return np.r_[np.full(3, gap), np.full(3, gap), np.ones(3), np.ones(3)], us


def _finite_difference(interface: Interface, eq: Equilibrium, step: float):
    """Central differences, all ``2 (12 + n_inputs)`` points in one batched model call.

    ``step`` is relative: positions and velocities move by ``step`` times the smallest gap
    (m, m/s), angles and rates by ``step`` rad (rad/s), inputs by ``step`` times their
    limit (or one unit when unlimited)."""
    nu = interface.n_inputs
    sx, su = _fd_scales(interface, eq)
    h = np.r_[sx, su] * step
    n = 12 + nu
    P = np.zeros((2 * n, n))
    P[:n] = np.diag(h)
    P[n:] = -np.diag(h)
    f = deviation_dynamics(interface, eq)
    out = f(P[:, :12], P[:, 12:])
    J = (out[:n] - out[n:]).T / (2.0 * h[None, :])
    return J[:, :12], J[:, 12:]


def state_matrices(
    interface: Interface,
    equilibrium: Equilibrium | None = None,
    *,
    method: str = "closed_form",
    fd_step: float = 1e-5,
) -> tuple[np.ndarray, np.ndarray]:
    """A (12×12) and B (12×n_inputs) of the physically consistent linear model.

    Parameters
    ----------
    interface : Interface
        The image model.
    equilibrium : Equilibrium, optional
        The pose to linearize about; :func:`find_equilibrium` by default.
    method : {"closed_form", "casadi", "finite_difference"}
        Closed-form Jacobians (eqs. 37–40, 47–49), CasADi automatic differentiation of the
        nonlinear model, or central finite differences of it.
    fd_step : float
        Relative step for ``"finite_difference"`` (see :func:`_finite_difference`).

    Returns
    -------
    A : (12, 12) array
    B : (12, n_inputs) array
    """
    if method not in METHODS:
        raise ModelError(f"method = {method!r} must be one of {', '.join(METHODS)}")
    eq = find_equilibrium(interface) if equilibrium is None else equilibrium
    if method == "closed_form":
        return _closed_form(interface, eq)
    if method == "casadi":
        return _casadi(interface, eq)
    if not (fd_step > 0.0):
        raise ModelError(f"fd_step = {fd_step!r} must be > 0")
    return _finite_difference(interface, eq, fd_step)


# ---------------------------------------------------------------------------- authors' way
def zhu2018_matrices(
    interface: Interface, equilibrium: Equilibrium | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """A (13×13) and B (13×n_inputs) under the paper authors' own convention (Table II).

    Parameters
    ----------
    interface : Interface
        One magnet at the centre of mass over any number of superconductors.
    equilibrium : Equilibrium, optional
        The pose; :func:`find_equilibrium` by default.

    Returns
    -------
    A : (13, 13) array
        States ``[δr, δv, δq (xyzw), δω]`` (:data:`ZHU2018_STATE_NAMES`).
    B : (13, n_inputs) array
        Body force inputs into the velocity rows, torque inputs into the rate rows (as in
        the physical model); the paper's plant has no inputs.

    Raises
    ------
    ModelError
        When the interface has more than one magnet or its magnet is off the centre of
        mass: ``δm = |m| δq_v`` describes a single dipole.

    Notes
    -----
    Eq. (51): ``δv̇ = M⁻¹ (∂F/∂r δr + |m| ∂F/∂m δq_v)``,
    ``δω̇ = −I⁻¹ (∂τ'/∂r δr + |m| ∂τ'/∂m δq_v)`` with ``τ'`` the swapped torque of eq. (12),
    and ``δq̇ = −½ Ξ(q_e) δω`` about ``q_e = [m̂; 0]`` (eq. 30). The mobile image moves with
    the magnet: ``ρ_m`` depends on ``r`` through ``1 − S`` and ``m_m = S m`` (eq. 15).
    """
    if interface.n_magnets != 1:
        raise ModelError(
            f"convention 'zhu2018' is defined for one magnet (the paper's Section V case); this "
            f"interface has {interface.n_magnets}: use convention 'physical'"
        )
    mag = interface.magnets[0]
    if np.linalg.norm(mag.position) > 0.0:
        raise ModelError(
            f"convention 'zhu2018' needs the magnet at the centre of mass; magnet {mag.name!r} "
            f"is at {mag.position.tolist()} m: use convention 'physical'"
        )
    if not interface.all_field_cooled:
        raise ModelError("convention 'zhu2018' is the paper's field-cooled model; this interface "
                         f"has thermal states {list(interface.thermal_states)}: use 'physical'")
    eq = find_equilibrium(interface) if equilibrium is None else equilibrium
    _, arm, pos, mom, _ = magnet_geometry(interface, eq.position, eq.quaternion, eq.inputs)
    arm, pos, mom = arm[0], pos[0], mom[0]
    K = interface.n_superconductors
    normals = np.array([s.normal for s in interface.superconductors])
    points = np.array([s.point for s in interface.superconductors])
    S = np.eye(3) - 2.0 * normals[:, None, :] * normals[:, :, None]
    fpos, fmom = interface.frozen_images  # (K, 3), one magnet
    d = np.einsum("kc,kc->k", pos[None, :] - points, normals)
    mpos = pos[None, :] - 2.0 * d[:, None] * normals
    mmom = np.einsum("kij,j->ki", S, mom)
    a = np.tile(mom, (2 * K, 1))
    b = np.concatenate([fmom, mmom])
    rho = np.concatenate([pos - fpos, pos - mpos])
    _, Fa, Fb, Fr = pair_force_jacobians(a, b, rho)
    Ba, dBa, dBr = pair_field_jacobians(a, rho)  # field of the magnet at its images
    eye = np.eye(3)
    ImS = eye[None] - S
    dFdr = Fr[:K].sum(0) + np.einsum("kij,kjl->il", Fr[K:], ImS)
    dFdm = Fa.sum(0) + np.einsum("kij,kjl->il", Fb[K:], S)
    sb = skew(b)
    # τ' = m_img × B_m(ρ): ∂/∂m = [m_img]ₓ ∂B/∂m ; ∂/∂m_img = −[B]ₓ ; ∂/∂ρ = [m_img]ₓ ∂B/∂ρ
    dTdr = np.einsum("pij,pjl->il", sb[:K], dBr[:K]) + np.einsum(
        "kij,kjl,klm->im", sb[K:], dBr[K:], ImS)
    dTdm = np.einsum("pij,pjl->il", sb, dBa) - np.einsum("kij,kjl->il", skew(Ba[K:]), S)
    mabs = float(np.linalg.norm(mom))
    mhat = mom / mabs
    m = interface.body.mass
    Iinv = np.linalg.inv(interface.body.inertia)
    A = np.zeros((13, 13))
    A[0:3, 3:6] = eye
    A[3:6, 0:3] = dFdr / m
    A[3:6, 6:9] = mabs * dFdm / m
    A[3:6, 3:6] = -interface.translational_damping / m * eye
    Xi = np.vstack([0.0 * eye - skew(mhat), -mhat[None, :]])  # q_e = [m̂; 0]
    A[6:10, 10:13] = -0.5 * Xi
    A[10:13, 0:3] = -Iinv @ dTdr
    A[10:13, 6:9] = -mabs * Iinv @ dTdm
    A[10:13, 10:13] = -interface.rotational_damping * Iinv
    R = rotation_matrix(eq.quaternion)
    nu = interface.n_inputs
    B = np.zeros((13, nu))
    F_per_u, T_per_u = interface.input_allocation()
    B[3:6, :] = R @ F_per_u / m
    B[10:13, :] = Iinv @ T_per_u
    return A, B


# ---------------------------------------------------------------------------- the plant
@displayed
@dataclass(frozen=True)
class LinearPlant:
    """A linearized flux-pinned plant and where it came from.

    Attributes
    ----------
    continuous : control.StateSpace
        ``ẋ = A x + B u, y = C x + D u`` with named states, inputs and outputs.
    discrete : control.StateSpace or None
        Zero-order-hold discretization at ``sample_time`` (s), same names.
    equilibrium : Equilibrium
        The pose linearized about, with its residual.
    convention : str
        ``"physical"`` (default) or ``"zhu2018"`` (the paper authors' Table II convention).
    method : str
        How the Jacobians were computed.
    state_units : tuple of str
        Unit of each state.
    output_units : tuple of str
        Unit of each output (the sensors' channels: m, rad, rad/s, m/s^2, T).
    frame : str
        ``"inertial"`` (one body over superconductors fixed in the inertial frame),
        ``"relative"`` (two free bodies: the chaser relative to the target, target frame;
        :mod:`fpcontrol.plant.relative_plant`) or ``"absolute"`` (both bodies' 24
        deviations).
    two_body_equilibrium : TwoBodyEquilibrium or None
        For two bodies: where both bodies rest (``equilibrium`` is then the relative pose
        of the chaser, target frame).
    """

    continuous: object
    discrete: object | None
    equilibrium: Equilibrium
    convention: str
    method: str
    state_units: tuple[str, ...] = field(default=())
    output_units: tuple[str, ...] = field(default=())
    frame: str = "inertial"
    two_body_equilibrium: object | None = None

    @property
    def A(self) -> np.ndarray:
        return np.asarray(self.continuous.A)

    @property
    def B(self) -> np.ndarray:
        return np.asarray(self.continuous.B)

    @property
    def C(self) -> np.ndarray:
        return np.asarray(self.continuous.C)

    @property
    def D(self) -> np.ndarray:
        return np.asarray(self.continuous.D)

    @property
    def states(self) -> tuple[str, ...]:
        return tuple(self.continuous.state_labels)

    @property
    def inputs(self) -> tuple[str, ...]:
        return tuple(self.continuous.input_labels)

    @property
    def outputs(self) -> tuple[str, ...]:
        return tuple(self.continuous.output_labels)

    @property
    def sample_time(self) -> float | None:
        return None if self.discrete is None else float(self.discrete.dt)

    @property
    def eigenvalues(self) -> np.ndarray:
        """Eigenvalues of A, 1/s."""
        return np.linalg.eigvals(self.A)

    def to_dict(self) -> dict:
        """JSON-ready form: the keys of ``fpcontrol linearize --json``."""
        ev = self.eigenvalues
        ev = ev[np.lexsort((ev.real, -np.abs(ev.imag)))]
        out = {
            "frame": self.frame,
            "convention": self.convention,
            "method": self.method,
            "states": list(self.states),
            "state_units": list(self.state_units),
            "inputs": list(self.inputs),
            "outputs": list(self.outputs),
            "A": self.A.tolist(),
            "B": self.B.tolist(),
            "C": self.C.tolist(),
            "D": self.D.tolist(),
            "equilibrium": self.equilibrium.to_dict(),
            "eigenvalues": [[float(z.real), float(z.imag)] for z in ev],
            "sample_time_s": self.sample_time,
        }
        if self.discrete is not None:
            out["Ad"] = np.asarray(self.discrete.A).tolist()
            out["Bd"] = np.asarray(self.discrete.B).tolist()
        if self.two_body_equilibrium is not None:
            out["two_body_equilibrium"] = self.two_body_equilibrium.to_dict()
        return out

    def _display(self):
        sys_ = self.continuous
        dt = None if self.discrete is None else float(self.discrete.dt)
        brief = [f"{sys_.nstates} states", f"{sys_.ninputs} inputs", f"{sys_.noutputs} outputs",
                 self.frame, f"{self.method} Jacobians"]
        if dt is not None:
            brief.append(f"Ts {dt:g} s")
        return Display("LinearPlant", brief, [
            ("states", ", ".join(sys_.state_labels)),
            ("inputs", ", ".join(sys_.input_labels) or "none"),
            ("outputs", ", ".join(sys_.output_labels)),
            ("frame", self.frame), ("convention", self.convention), ("Jacobians", self.method),
            ("sample time (s)", dt if dt is not None else "continuous only"),
            ("equilibrium residual", float(getattr(self.equilibrium, "residual", float("nan")))),
        ])


_UNSET = object()


def _check_finite(mass: str, matrices: dict, what: str) -> None:
    """The last line of defence: a matrix with inf or NaN is an error, never a result.

    The design loader bounds every physical input to ranges where the model's numbers are
    finite; this catches what the ranges cannot (an Interface built in code, a
    combination of extreme values). ``mass`` names the body masses for the message.
    """
    bad = [k for k, M in matrices.items() if not np.all(np.isfinite(np.asarray(M, dtype=complex)))]
    if bad:
        raise ModelError(
            f"{what} is not finite ({', '.join(bad)} hold inf or NaN): {mass}, inertia, moments or "
            "gaps are out of the range where the image model's numbers fit in double precision "
            "(see designs/README.md, Limits)")


def linearize(
    model,
    *,
    equilibrium: Equilibrium | None = None,
    method: str = "closed_form",
    convention: str = "physical",
    sensors=_UNSET,
    sample_time=_UNSET,
    prefix: str = "",
    fd_step: float = 1e-5,
    frame: str | None = None,
) -> LinearPlant:
    """Linearize a design or interface about its equilibrium.

    Parameters
    ----------
    model : Design, Interface or TwoBody
        A loaded design (its ``model``, ``sample_time`` and ``sensors`` are used), an
        interface or a two-body model (:class:`~fpcontrol.plant.twobody.TwoBody`).
    equilibrium : Equilibrium or TwoBodyEquilibrium, optional
        The pose; :func:`~fpcontrol.plant.equilibrium.find_equilibrium` (with gravity and loads)
        by default, :func:`~fpcontrol.plant.twobody.find_two_body_equilibrium` (the target
        at its initial pose) for two bodies.
    method : {"closed_form", "casadi", "finite_difference"}
        How to compute the Jacobians (they agree; see :func:`state_matrices`).
    convention : {"physical", "zhu2018"}
        ``"physical"``: 12 states, body-axis rotation vector (default). ``"zhu2018"``: the
        paper authors' 13-state convention that reproduces Table II (one magnet only;
        ``method`` is then always closed form).
    sensors : SensorSuite, sequence of str or None, optional
        The sensors (:mod:`fpcontrol.plant.sensors`: outputs ``<sensor>_<channel>`` with
        their measurement Jacobians as ``C``, ``D`` rows), or linear state names measured;
        outputs are all states when None. Defaults to the design's ``sensors``. Ignored
        under ``"zhu2018"`` (outputs are its 13 states).
    sample_time : float or None, optional
        ZOH sample time, s. Defaults to the design's ``sample_time``; no discrete model when
        None.
    prefix : str
        Prepended to state and output names (``"chaser_"``) for multi-body assemblies.
    fd_step : float
        Relative finite-difference step.
    frame : {None, "relative", "absolute"}
        Two bodies only: the 12-state plant of the chaser relative to the target (default)
        or the 24-state plant of both bodies. One body: None (``"inertial"``).

    Returns
    -------
    LinearPlant

    Raises
    ------
    ModelError
        Unknown method, convention, frame or sensor name; a bad sample time.
    EquilibriumError
        When no equilibrium exists inside the pinning well.
    """
    from .twobody import TwoBody

    base = getattr(model, "model", None) or model
    if isinstance(base, TwoBody):
        return _linearize_two_body(model, base, equilibrium=equilibrium, method=method,
                                   convention=convention, sensors=sensors, sample_time=sample_time,
                                   prefix=prefix, fd_step=fd_step, frame=frame or "relative")
    interface = getattr(model, "interface", model)
    if not isinstance(interface, Interface):
        raise ModelError(f"linearize needs a Design, an Interface or a TwoBody, not "
                         f"{type(model).__name__}")
    if frame not in (None, "inertial"):
        raise ModelError(f"frame = {frame!r}: a fixed target has only the 'inertial' plant; "
                         "'relative' and 'absolute' need a free target")
    if sensors is _UNSET:
        sensors = getattr(model, "sensors", None)
    if sample_time is _UNSET:
        sample_time = getattr(model, "sample_time", None)
    if convention not in CONVENTIONS:
        raise ModelError(f"convention = {convention!r} must be one of {', '.join(CONVENTIONS)}")
    eq = find_equilibrium(interface) if equilibrium is None else equilibrium
    if convention == "physical":
        A, B = state_matrices(interface, eq, method=method, fd_step=fd_step)
        names = LINEAR_STATE_NAMES
        units = LINEAR_STATE_UNITS
    else:
        A, B = zhu2018_matrices(interface, eq)
        method = "closed_form"
        names = ZHU2018_STATE_NAMES
        units = ZHU2018_STATE_UNITS
        sensors = None
    return _assemble(A, B, names, units, sensors, interface.input_names, sample_time, prefix,
                     mass=f"the mass {interface.body.mass:.3g} kg",
                     output_model=(interface, eq), equilibrium=eq, convention=convention,
                     method=method)


def _assemble(A, B, names, units, sensors, input_names, sample_time, prefix, output_model=None, *,
              mass: str, **fields):
    """The named StateSpace (and its ZOH twin) of A, B with outputs = the sensed states or
    the sensor suite's readings (their Jacobians on ``output_model`` = (interface,
    equilibrium)); a non-finite matrix is a :class:`ModelError` (``mass`` names the masses
    in its message)."""
    import control

    _check_finite(mass, {"A": A, "B": B}, "the linear model")
    n = len(names)
    suite = None
    if isinstance(sensors, SensorSuite):
        if sensors.legacy:
            sensors = sensors.state_selection
        else:
            suite, sensors = sensors, None
    D = None
    out_units = ()
    if suite is not None:
        if output_model is None:
            raise ModelError("sensor models need the image model of one interface; this plant "
                             f"({fields.get('frame', 'absolute')} frame) has none")
        interface, eq = output_model
        C, D, out_names, out_units = linear_outputs(suite, interface, eq)
        if D.shape[1] < len(input_names):  # a target's actuators: no direct reading
            D = np.hstack([D, np.zeros((D.shape[0], len(input_names) - D.shape[1]))])
    elif sensors is None:
        C = np.eye(n)
        out_names = names
        out_units = units
    else:
        sensors = tuple(sensors)
        bad = [s for s in sensors if s not in names]
        if bad:
            raise ModelError(f"sensors {bad} are not linear state names; allowed: {list(names)}")
        twice = sorted({s for s in sensors if sensors.count(s) > 1})
        if twice:
            raise ModelError(f"sensors {list(twice)} are listed more than once: each output at most once")
        C = np.eye(n)[[names.index(s) for s in sensors]]
        out_names = sensors
        out_units = tuple(units[names.index(s)] for s in sensors)
    if D is None:
        D = np.zeros((C.shape[0], len(input_names)))
    states = [prefix + s for s in names]
    outputs = [prefix + s for s in out_names]
    inputs = list(input_names)
    sys = control.ss(A, B, C, D, states=states, inputs=inputs, outputs=outputs,
                     name=f"{prefix}fpcontrol_plant")
    discrete = None
    if sample_time is not None:
        if isinstance(sample_time, bool) or not (
            isinstance(sample_time, int | float) and np.isfinite(sample_time) and sample_time > 0
        ):
            raise ModelError(f"sample_time = {sample_time!r} must be a positive number of seconds")
        with np.errstate(all="ignore"):  # judged just below, not warned about
            discrete = control.c2d(sys, float(sample_time), method="zoh",
                                   name=f"{prefix}fpcontrol_plant_zoh")
        _check_finite(mass, {"Ad": discrete.A, "Bd": discrete.B},
                      f"the discrete model at {float(sample_time):g} s")
    return LinearPlant(continuous=sys, discrete=discrete, state_units=tuple(units),
                       output_units=tuple(out_units), **fields)


def _linearize_two_body(source, model, *, equilibrium, method, convention, sensors, sample_time,
                        prefix, fd_step, frame):
    """:func:`linearize` of a chaser and a free target (:mod:`fpcontrol.plant.relative_plant`)."""
    from .relative_plant import FRAMES, two_body_state_matrices
    from .states import ABSOLUTE_LINEAR_STATE_NAMES, ABSOLUTE_LINEAR_STATE_UNITS
    from .twobody import TwoBodyEquilibrium, find_two_body_equilibrium

    if convention != "physical":
        raise ModelError(f"convention = {convention!r} is defined for one magnet over a fixed plane; a "
                         "free target has only the 'physical' convention")
    if frame not in FRAMES:
        raise ModelError(f"frame = {frame!r} must be one of {', '.join(FRAMES)} for a free target")
    if method not in METHODS:
        raise ModelError(f"method = {method!r} must be one of {', '.join(METHODS)}")
    if sensors is _UNSET:
        sensors = getattr(source, "sensors", None)
    if sample_time is _UNSET:
        sample_time = getattr(source, "sample_time", None)
    if equilibrium is None:
        # a design's target settings carry the target's initial pose (a TwoBody's .target is
        # its rigid body)
        target = getattr(source, "target", None) if source is not model else None
        pose = None if target is None else (target.initial_state[0:3], target.initial_state[6:10])
        equilibrium = find_two_body_equilibrium(model, target_pose=pose)
    if not isinstance(equilibrium, TwoBodyEquilibrium):
        raise ModelError("a free target is linearized about a TwoBodyEquilibrium "
                         "(find_two_body_equilibrium), not a one-body Equilibrium")
    A, B = two_body_state_matrices(model, equilibrium, frame=frame, method=method, fd_step=fd_step)
    output_model = None
    if frame == "relative":
        names, units = LINEAR_STATE_NAMES, LINEAR_STATE_UNITS
        # the sensors read the chaser relative to the target (target frame), the image model's
        # own frame; the interface's inputs come first
        rel = equilibrium.relative
        nu = model.interface.n_inputs
        output_model = (model.interface, dataclasses.replace(rel, inputs=np.asarray(rel.inputs)[:nu]))
    else:
        names, units, sensors = ABSOLUTE_LINEAR_STATE_NAMES, ABSOLUTE_LINEAR_STATE_UNITS, None
    return _assemble(A, B, names, units, sensors, model.input_names, sample_time, prefix,
                     mass=f"the masses {model.interface.body.mass:.3g} kg (chaser) and "
                          f"{model.target.mass:.3g} kg (target)",
                     output_model=output_model,
                     equilibrium=equilibrium.relative, convention=convention, method=method,
                     frame=frame, two_body_equilibrium=equilibrium)

