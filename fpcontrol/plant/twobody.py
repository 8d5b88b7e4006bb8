"""Two free rigid bodies across a flux-pinned interface: the chaser and the target.

The superconductors (and the target's coils) belong to the target; the chaser carries the
magnets. The image model is the one of :class:`~fpcontrol.plant.interface.Interface`
written in the **target's body frame**: its superconductor planes, frozen images and coils
are fixed there, and it is evaluated at the chaser's pose *relative to the target*. The
interaction energy depends only on that relative configuration, so the target takes the
exact reaction: force ``−F`` and, about its own centre of mass, torque
``−τ_c − (r_c − r_t) × F`` (``τ_c`` the chaser's torque about its own centre of mass, all
inertial). Total linear and angular momentum are conserved; ``docs/free_target.md`` has the
derivation and the measured checks.

State (26 entries, inertial frame N)::

    [r_c (3, m), v_c (3, m/s), q_c (4, xyzw), ω_c (3, rad/s, chaser body),
     r_t (3, m), v_t (3, m/s), q_t (4, xyzw), ω_t (3, rad/s, target body)]

Relative state (13 entries, target frame T), what the controllers see::

    ρ = R_tᵀ (r_c − r_t)                 chaser position relative to the target (m)
    ρ̇ = R_tᵀ (v_c − v_t) − ω_t × ρ       its rate of change seen in the target frame (m/s)
    q_rel = q_t* ⊗ q_c                   chaser attitude relative to the target
    ω_rel = ω_c − R_relᵀ ω_t             chaser rate relative to the target, chaser axes

With the target at rest at the origin these are the chaser's own states, so the fixed
target of :class:`Interface` is the limit of an infinitely heavy target.

Inputs: the interface's (chaser forces and torques in the chaser frame, chaser
electromagnet currents, target coil currents or voltages), then the target's own force and
torque actuators (target body frame, names ``target_fx``...).

Orbit (optional): with a mean motion ``n`` the frame N is the local-vertical-local-
horizontal (Hill) frame of a circular reference orbit — x radial (away from the Earth),
y along-track, z along the orbit normal — and both bodies' translational equations carry
the Hill terms ``(3n²x + 2nẏ, −2nẋ, −n²z)``, so their relative motion obeys the
Clohessy–Wiltshire equations exactly. Attitudes are taken relative to the same frame; the
frame's rotation and the gravity-gradient torque are left out of the attitude equations
(``docs/free_target.md`` gives their size). ``n = 0`` adds nothing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .._display import Display, displayed
from ..errors import DesignError, EquilibriumError, ModelError
from .backends import NUMPY, Backend
from .dipole import cross3, dot3
from .equilibrium import Equilibrium, find_equilibrium
from .interface import (
    Actuator,
    Interface,
    RigidBody,
    _allocated,
    _as_array,
    _euler_rate,
    _rotate,
    _rotate_T,
)
from .rotations import (
    quaternion_conjugate_components,
    quaternion_multiply_components,
    quaternion_rate_components,
    rotation_matrix,
    rotation_matrix_components,
)

__all__ = ["TwoBody", "TwoBodyEquilibrium", "find_two_body_equilibrium", "hill_matrices",
           "relative_pose", "relative_state", "absolute_state", "relative_rate",
           "relative_states", "absolute_states"]


def hill_matrices(mean_motion: float) -> tuple[np.ndarray, np.ndarray]:
    """The Hill (Clohessy–Wiltshire) accelerations ``a = C_r r + C_v v`` in the LVLH frame.

    Parameters
    ----------
    mean_motion : float, rad/s
        Mean motion ``n`` of the circular reference orbit.

    Returns
    -------
    C_r : (3, 3) array, 1/s²
        ``diag(3n², 0, −n²)``: x radial, y along-track, z orbit normal.
    C_v : (3, 3) array, 1/s
        Coriolis terms ``ẍ += 2nẏ``, ``ÿ += −2nẋ``.
    """
    n = float(mean_motion)
    C_r = np.diag([3.0 * n * n, 0.0, -n * n])
    C_v = np.array([[0.0, 2.0 * n, 0.0], [-2.0 * n, 0.0, 0.0], [0.0, 0.0, 0.0]])
    return C_r, C_v


@displayed
class TwoBody:
    """A chaser flux-pinned to a free target: two rigid bodies, one image model.

    Parameters
    ----------
    interface : Interface
        The chaser (body, magnets, chaser actuators) over the target's superconductors and
        coils, all in the **target's body frame**; its field-cooling pose is the chaser's
        pose relative to the target at cooling. It must carry no gravity, damping or
        constant loads (those belong to a superconductor fixed in the lab).
    target : RigidBody
        Mass (kg) and inertia about the target's centre of mass (kg·m², target axes).
    target_actuators : sequence of Actuator, optional
        The target's force and torque inputs (target body frame), after the interface's.
    mean_motion : float, rad/s, optional
        Mean motion of the circular reference orbit (Hill terms); 0: free space.

    Raises
    ------
    DesignError
        A malformed argument, an interface with fixed-plane loads, a target actuator that is
        not a force or torque, or input names that collide.
    """

    n_states = 26

    def __init__(self, interface: Interface, target: RigidBody, *,
                 target_actuators: Sequence[Actuator] = (), mean_motion: float = 0.0):
        if not isinstance(interface, Interface):
            raise DesignError(f"TwoBody interface must be an Interface, not {type(interface).__name__}")
        if not isinstance(target, RigidBody):
            raise DesignError(f"TwoBody target must be a RigidBody, not {type(target).__name__}")
        loads = {
            "gravity": np.any(interface.gravity != 0.0),
            "translational_damping": interface.translational_damping != 0.0,
            "rotational_damping": interface.rotational_damping != 0.0,
            "external_force": np.any(interface.external_force != 0.0),
            "external_torque": np.any(interface.external_torque != 0.0),
        }
        bad = [k for k, v in loads.items() if v]
        if bad:
            raise DesignError(
                f"TwoBody: the interface has {', '.join(bad)}, which only make sense for "
                "superconductors fixed in the lab; a free target takes none"
            )
        self.interface = interface
        self.target = target
        self.target_actuators = tuple(target_actuators)
        for a in self.target_actuators:
            if not isinstance(a, Actuator) or a.kind not in ("force", "torque"):
                raise DesignError(f"TwoBody target actuator {getattr(a, 'name', a)!r} must be a "
                                  "force or torque Actuator")
        names = [*interface.input_names, *(a.name for a in self.target_actuators)]
        if len(set(names)) != len(names):
            raise DesignError(f"TwoBody input names {names} must be unique")
        from .. import _checks

        self.mean_motion = _checks.nonnegative(mean_motion, "TwoBody mean_motion")
        self._n_itf = interface.n_inputs
        # the target's input allocation entry by entry (as Interface._force_terms)
        acts = list(enumerate(self.target_actuators))
        self._target_force_terms = tuple((i, c, float(a.axis[c])) for i, a in acts
                                         if a.kind == "force" for c in range(3) if a.axis[c] != 0.0)
        self._target_torque_terms = tuple((i, c, float(a.axis[c])) for i, a in acts
                                          if a.kind == "torque" for c in range(3) if a.axis[c] != 0.0)
        It = target.inertia
        self._It = tuple(tuple(float(v) for v in row) for row in It)
        self._Itinv = tuple(tuple(float(v) for v in row) for row in np.linalg.inv(It))

    def with_interface(self, interface: Interface) -> TwoBody:
        """The same two bodies over another image model (e.g. after a cooling event).

        Parameters
        ----------
        interface : Interface
            The new image model, in the target's frame.
        """
        return TwoBody(interface, self.target, target_actuators=self.target_actuators,
                       mean_motion=self.mean_motion)

    # ------------------------------------------------------------------ sizes and names
    @property
    def chaser(self) -> RigidBody:
        """The chaser's mass and inertia (the interface's body)."""
        return self.interface.body

    @property
    def actuators(self) -> tuple[Actuator, ...]:
        """Every input in order: the interface's, then the target's."""
        return self.interface.actuators + self.target_actuators

    @property
    def n_inputs(self) -> int:
        return self._n_itf + len(self.target_actuators)

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.actuators)

    @property
    def input_limits(self) -> np.ndarray:
        """Saturation limit of each input in its own unit (``inf`` where none)."""
        return np.array([a.limit for a in self.actuators], dtype=float)

    def input_allocation(self):
        """Body-frame force and torque per unit of each input, for each body.

        Returns
        -------
        chaser_force, chaser_torque : (3, n_inputs) arrays
            N and N·m per input unit in the chaser's body frame (the interface's
            :meth:`~fpcontrol.plant.interface.Interface.input_allocation`, padded).
        target_force, target_torque : (3, n_inputs) arrays
            The same for the target's actuators, target body frame.
        """
        nu, ni = self.n_inputs, self._n_itf
        Fc, Tc = (np.zeros((3, nu)) for _ in range(2))
        Ft, Tt = (np.zeros((3, nu)) for _ in range(2))
        Fi, Ti = self.interface.input_allocation()
        Fc[:, :ni], Tc[:, :ni] = Fi, Ti
        for terms, out in ((self._target_force_terms, Ft), (self._target_torque_terms, Tt)):
            for i, c, gain in terms:
                out[c, ni + i] = gain
        return Fc, Tc, Ft, Tt

    @property
    def total_mass(self) -> float:
        """Chaser plus target mass, kg."""
        return float(self.chaser.mass + self.target.mass)

    @property
    def reduced_mass(self) -> float:
        """``m_c m_t / (m_c + m_t)``, kg: the mass of the relative translation."""
        mc, mt = float(self.chaser.mass), float(self.target.mass)
        return mc * mt / (mc + mt)

    # ------------------------------------------------------------------ one definition
    def relative_pose(self, x):
        """Chaser position and attitude relative to the target (:func:`relative_pose`).

        Parameters
        ----------
        x : 26-tuple
            State components (numpy or CasADi).
        """
        return relative_pose(x)

    def relative_state(self, x):
        """The 13 relative states of a 26-state on components (:func:`relative_state`).

        Parameters
        ----------
        x : 26-tuple
            State components (numpy or CasADi).
        """
        return relative_state(x)

    def absolute_state(self, x_rel, x_target):
        """The 26-state of relative states and a target state (:func:`absolute_state`).

        Parameters
        ----------
        x_rel : 13-tuple
            Relative states.
        x_target : 13-tuple
            Target state.
        """
        return absolute_state(x_rel, x_target)

    def relative_rate(self, x, xdot):
        """Time derivative of the relative states along ``xdot`` (:func:`relative_rate`).

        Parameters
        ----------
        x : 26-tuple
            State components.
        xdot : 26-tuple
            Their derivatives.
        """
        return relative_rate(x, xdot)

    def interaction(self, x, u=(), backend: Backend = NUMPY):
        """Image wrench on the chaser and its reaction on the target, inertial frame.

        Parameters
        ----------
        x : 26-tuple
            State components (numpy or CasADi).
        u : tuple of ``n_inputs`` components
            Inputs; only the interface's current and coil inputs change the wrench.
        backend : Backend
            :data:`~fpcontrol.plant.backends.NUMPY` or
            :data:`~fpcontrol.plant.backends.CASADI`.

        Returns
        -------
        force : 3-tuple, N
            On the chaser; the target takes ``−force``.
        torque_chaser : 3-tuple, N·m
            About the chaser's centre of mass.
        torque_target : 3-tuple, N·m
            About the target's centre of mass: ``−τ_c − (r_c − r_t) × F``.
        energy : component, J
            Interaction energy (relative configuration only).
        """
        itf = self.interface
        Rt = rotation_matrix_components(x[19:23])
        rho, q_rel = self.relative_pose(x)
        ui = tuple(u[: self._n_itf])
        F_T, tau_T, U = itf._terms(rho, q_rel, itf._currents(ui) if ui else None, backend,
                                    itf._coil_currents(ui) if ui else None)
        F = _rotate(Rt, F_T, backend, lift=False)
        tau = _rotate(Rt, tau_T, backend, lift=False)
        d = tuple(x[c] - x[13 + c] for c in range(3))
        dxF = cross3(d, F)
        tau_t = tuple(-tau[c] - dxF[c] for c in range(3))
        return F, tau, tau_t, U

    def rhs(self, x, u=(), backend: Backend = NUMPY):
        """Time derivative of the 26 states on component tuples (numpy or CasADi).

        The one definition of the two-body dynamics: Newton and Euler (with the
        gyroscopic term) for each body, quaternion kinematics, the interaction of
        :meth:`interaction` and each body's actuators, plus the Hill terms with an orbit.

        Parameters
        ----------
        x : 26-tuple
            State components: numpy arrays of one batch shape, or CasADi expressions.
        u : tuple of ``n_inputs`` components
            Inputs in their units; ``()`` only for a model without inputs.
        backend : Backend
            :data:`~fpcontrol.plant.backends.NUMPY` or
            :data:`~fpcontrol.plant.backends.CASADI`.

        Returns
        -------
        26-tuple
        """
        be = backend
        itf = self.interface
        vc, qc, wc = x[3:6], x[6:10], x[10:13]
        vt, qt, wt = x[16:19], x[19:23], x[23:26]
        F, tau, tau_t, _ = self.interaction(x, u, be)
        Rc = rotation_matrix_components(qc)
        Rt = rotation_matrix_components(qt)
        Fbc, Tbc = _allocated(itf._force_terms, u), _allocated(itf._torque_terms, u)
        Fbt = _allocated(self._target_force_terms, u, self._n_itf)
        Tbt = _allocated(self._target_torque_terms, u, self._n_itf)
        Fc = _rotate(Rc, Fbc, be, lift=False)
        Ft = _rotate(Rt, Fbt, be, lift=False)
        mc, mt = itf.body.mass, self.target.mass
        acc_c = tuple((F[c] + Fc[c]) / mc for c in range(3))
        acc_t = tuple((Ft[c] - F[c]) / mt for c in range(3))
        n = self.mean_motion
        if n != 0.0:
            acc_c = _hill(acc_c, x[0:3], vc, n)
            acc_t = _hill(acc_t, x[13:16], vt, n)
        tb_c = _rotate_T(Rc, tau)
        tb_t = _rotate_T(Rt, tau_t)
        wdot_c = _euler_rate(itf._I, itf._Iinv, wc, tuple(tb_c[c] + Tbc[c] for c in range(3)))
        wdot_t = _euler_rate(self._It, self._Itinv, wt, tuple(tb_t[c] + Tbt[c] for c in range(3)))
        return (tuple(vc) + acc_c + quaternion_rate_components(qc, wc) + wdot_c
                + tuple(vt) + acc_t + quaternion_rate_components(qt, wt) + wdot_t)

    def mechanical_energy(self, x, u=(), backend: Backend = NUMPY):
        """Kinetic energy of both bodies plus the interaction energy (plus, with an orbit,
        the Hill potential: the Jacobi integral of the LVLH frame), J.

        Conserved by :meth:`rhs` without inputs (coil and electromagnet currents held
        constant).

        Parameters
        ----------
        x : 26-tuple
            State components.
        u : tuple of ``n_inputs`` components
            Inputs; only currents change the energy.
        backend : Backend
            :data:`~fpcontrol.plant.backends.NUMPY` or
            :data:`~fpcontrol.plant.backends.CASADI`.

        Returns
        -------
        component, J
        """
        _, _, _, U = self.interaction(x, u, backend)
        itf = self.interface
        mc, mt = itf.body.mass, self.target.mass
        out = U
        for m, I, v, w, r in ((mc, itf._I, x[3:6], x[10:13], x[0:3]),
                              (mt, self._It, x[16:19], x[23:26], x[13:16])):
            Iw = tuple(I[c][0] * w[0] + I[c][1] * w[1] + I[c][2] * w[2] for c in range(3))
            out = out + 0.5 * m * dot3(v, v) + 0.5 * dot3(w, Iw)
            n = self.mean_motion
            if n != 0.0:
                out = out - 0.5 * m * n * n * (3.0 * r[0] * r[0] - r[2] * r[2])
        return out

    # ------------------------------------------------------------------ numpy API
    def _split(self, x, what="x"):
        x = _as_array(x, what, 26)
        return x, tuple(x[..., i] for i in range(26))

    def _inputs(self, u, batch):
        nu = self.n_inputs
        if u is None or nu == 0:
            if u is not None and np.size(u) != 0:
                raise ModelError(f"u has {np.shape(u)[-1]} entries but the model has no inputs")
            return tuple(np.zeros(batch) for _ in range(nu))
        u = _as_array(u, "u", nu)
        return tuple(u[..., i] for i in range(nu))

    def dynamics(self, x, u=None) -> np.ndarray:
        """Time derivative of the 26-state vector.

        Parameters
        ----------
        x : (26,) or (n, 26) array
            Chaser then target ``[r, v, q, ω]`` (m, m/s, xyzw, rad/s body).
        u : (n_inputs,) or (n, n_inputs) array, optional
            Inputs in their units; zero when omitted.

        Returns
        -------
        (26,) or (n, 26) array
        """
        x, xc = self._split(x)
        return NUMPY.stack(self.rhs(xc, self._inputs(u, x.shape[:-1]), NUMPY))

    def energy(self, x, u=None) -> np.ndarray:
        """Total mechanical energy of :meth:`mechanical_energy`, J.

        Parameters
        ----------
        x : (26,) or (n, 26) array
            States.
        u : (n_inputs,) or (n, n_inputs) array, optional
            Inputs; zero when omitted.

        Returns
        -------
        () or (n,) array, J
        """
        x, xc = self._split(x)
        return np.asarray(self.mechanical_energy(xc, self._inputs(u, x.shape[:-1]), NUMPY))

    def momentum(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Total linear momentum (kg·m/s) and angular momentum about the origin (kg·m²/s).

        Parameters
        ----------
        x : (26,) or (n, 26) array
            States.

        Returns
        -------
        linear : (3,) or (n, 3) array, kg·m/s
        angular : (3,) or (n, 3) array, kg·m²/s
            ``Σ m r × v + R I ω`` over both bodies, inertial frame.
        """
        x, _ = self._split(x)
        mc, mt = float(self.chaser.mass), float(self.target.mass)
        P = mc * x[..., 3:6] + mt * x[..., 16:19]
        L = np.zeros(x.shape[:-1] + (3,))
        for m, I, o in ((mc, self.chaser.inertia, 0), (mt, self.target.inertia, 13)):
            R = rotation_matrix(x[..., o + 6:o + 10])
            L = L + m * np.cross(x[..., o:o + 3], x[..., o + 3:o + 6]) + np.einsum(
                "...ij,jk,...k->...i", R, I, x[..., o + 10:o + 13])
        return P, L

    def relative_states(self, x) -> np.ndarray:
        """numpy form of :func:`relative_state` (:func:`relative_states`).

        Parameters
        ----------
        x : (26,) or (n, 26) array
            States.
        """
        return relative_states(x)

    def absolute_states(self, x_rel, x_target) -> np.ndarray:
        """numpy form of :func:`absolute_state` (:func:`absolute_states`).

        Parameters
        ----------
        x_rel : (13,) or (n, 13) array
            Relative states.
        x_target : (13,) or (n, 13) array
            Target states.
        """
        return absolute_states(x_rel, x_target)

    def wrench(self, x, u=None):
        """Interaction force and torques of :meth:`interaction`, numpy.

        Parameters
        ----------
        x : (26,) or (n, 26) array
            States.
        u : (n_inputs,) or (n, n_inputs) array, optional
            Inputs; zero when omitted.

        Returns
        -------
        force : (3,) or (n, 3) array, N
            On the chaser (the target takes its negative), inertial.
        torque_chaser : (3,) or (n, 3) array, N·m
            About the chaser's centre of mass, inertial.
        torque_target : (3,) or (n, 3) array, N·m
            About the target's centre of mass, inertial.
        """
        x, xc = self._split(x)
        F, tc, tt, _ = self.interaction(xc, self._inputs(u, x.shape[:-1]), NUMPY)
        return NUMPY.stack(F), NUMPY.stack(tc), NUMPY.stack(tt)

    def gaps(self, x) -> np.ndarray:
        """Signed magnet-to-superconductor gaps at states ``x``, ``(..., M, K)``, m.

        Parameters
        ----------
        x : (26,) or (n, 26) array
            States.

        Returns
        -------
        (M, K) or (n, M, K) array, m
        """
        rel = self.relative_states(x)
        return self.interface.gaps(rel[..., 0:3], rel[..., 6:10])

    def _display(self):
        return Display("TwoBody", [f"chaser {self.chaser.mass:g} kg", f"target {self.target.mass:g} kg",
                                   f"{self.interface.n_magnets} magnet(s)",
                                   f"{len(self.interface.coils)} coil(s)",
                                   f"n = {self.mean_motion:g} rad/s"], [
            ("chaser mass (kg)", float(self.chaser.mass)), ("target mass (kg)", float(self.target.mass)),
            ("magnets", self.interface.n_magnets), ("superconductors", self.interface.n_superconductors),
            ("coils", len(self.interface.coils)), ("inputs", self.n_inputs),
            ("mean motion (rad/s)", float(self.mean_motion)),
        ])


# ---------------------------------------------------------------------------- kinematics
def relative_pose(x):
    """Chaser position (m) and attitude relative to the target, target frame.

    Parameters
    ----------
    x : 26-tuple
        State components (numpy or CasADi).

    Returns
    -------
    rho : 3-tuple, m
    q_rel : 4-tuple
        ``q_t* ⊗ q_c`` (norm ``|q_t| |q_c|``).
    """
    Rt = rotation_matrix_components(x[19:23])
    rho = _rotate_T(Rt, tuple(x[c] - x[13 + c] for c in range(3)))
    q_rel = quaternion_multiply_components(quaternion_conjugate_components(x[19:23]), x[6:10])
    return rho, q_rel

def relative_state(x):
    """The 13 relative states ``[ρ, ρ̇, q_rel, ω_rel]`` of a 26-state (components).

    Parameters
    ----------
    x : 26-tuple
        State components (numpy or CasADi).

    Returns
    -------
    13-tuple
        ``ρ`` (m) and ``ρ̇`` (m/s) in the target frame, ``q_rel = q_t* ⊗ q_c``,
        ``ω_rel = ω_c − R_relᵀ ω_t`` (rad/s, chaser axes).
    """
    Rt = rotation_matrix_components(x[19:23])
    wt = x[23:26]
    rho = _rotate_T(Rt, tuple(x[c] - x[13 + c] for c in range(3)))
    dv = _rotate_T(Rt, tuple(x[3 + c] - x[16 + c] for c in range(3)))
    wxr = cross3(wt, rho)
    rho_dot = tuple(dv[c] - wxr[c] for c in range(3))
    q_rel = quaternion_multiply_components(quaternion_conjugate_components(x[19:23]), x[6:10])
    Rrel = rotation_matrix_components(q_rel)
    wt_c = _rotate_T(Rrel, wt)
    w_rel = tuple(x[10 + c] - wt_c[c] for c in range(3))
    return tuple(rho) + rho_dot + tuple(q_rel) + w_rel

def absolute_state(x_rel, x_target):
    """The 26-state of relative states ``x_rel`` and a target state (components).

    Parameters
    ----------
    x_rel : 13-tuple
        ``[ρ (m), ρ̇ (m/s), q_rel, ω_rel (rad/s)]`` as :func:`relative_state`.
    x_target : 13-tuple
        ``[r_t, v_t, q_t, ω_t]``.

    Returns
    -------
    26-tuple
    """
    rt, vt, qt, wt = x_target[0:3], x_target[3:6], x_target[6:10], x_target[10:13]
    Rt = rotation_matrix_components(qt)
    rho, rho_dot, q_rel, w_rel = x_rel[0:3], x_rel[3:6], x_rel[6:10], x_rel[10:13]
    d = _rotate(Rt, tuple(rho), NUMPY, lift=False)
    wxr = cross3(wt, rho)
    dv = _rotate(Rt, tuple(rho_dot[c] + wxr[c] for c in range(3)), NUMPY, lift=False)
    qc = quaternion_multiply_components(tuple(qt), tuple(q_rel))
    Rrel = rotation_matrix_components(q_rel)
    wt_c = _rotate_T(Rrel, wt)
    wc = tuple(w_rel[c] + wt_c[c] for c in range(3))
    xc = (tuple(rt[c] + d[c] for c in range(3)) + tuple(vt[c] + dv[c] for c in range(3))
          + qc + wc)
    return xc + tuple(x_target)

def relative_rate(x, xdot):
    """Time derivative of :func:`relative_state` along ``xdot`` (components).

    Parameters
    ----------
    x : 26-tuple
        State components.
    xdot : 26-tuple
        Their time derivatives (:meth:`TwoBody.rhs`).

    Returns
    -------
    13-tuple
        ``d/dt [ρ, ρ̇, q_rel, ω_rel]``: ``ρ̈ = R_tᵀ Δa − ω_t × R_tᵀ Δv − ω̇_t × ρ −
        ω_t × ρ̇``, ``q̇_rel = q̇_t* ⊗ q_c + q_t* ⊗ q̇_c``, ``ω̇_rel = ω̇_c +
        ω_rel × R_relᵀ ω_t − R_relᵀ ω̇_t``.
    """
    rel = relative_state(x)
    rho, rho_dot, q_rel, w_rel = rel[0:3], rel[3:6], rel[6:10], rel[10:13]
    Rt = rotation_matrix_components(x[19:23])
    wt, wtd = x[23:26], xdot[23:26]
    da = _rotate_T(Rt, tuple(xdot[3 + c] - xdot[16 + c] for c in range(3)))
    dv = _rotate_T(Rt, tuple(x[3 + c] - x[16 + c] for c in range(3)))
    a1, a2, a3 = cross3(wt, dv), cross3(wtd, rho), cross3(wt, rho_dot)
    rho_dd = tuple(da[c] - a1[c] - a2[c] - a3[c] for c in range(3))
    qt_conj = quaternion_conjugate_components(x[19:23])
    p1 = quaternion_multiply_components(quaternion_conjugate_components(xdot[19:23]), x[6:10])
    p2 = quaternion_multiply_components(qt_conj, xdot[6:10])
    q_rel_dot = tuple(p1[c] + p2[c] for c in range(4))
    Rrel = rotation_matrix_components(q_rel)
    wt_c = _rotate_T(Rrel, wt)
    wtd_c = _rotate_T(Rrel, wtd)
    g = cross3(w_rel, wt_c)
    w_rel_dot = tuple(xdot[10 + c] + g[c] - wtd_c[c] for c in range(3))
    return tuple(rho_dot) + rho_dd + q_rel_dot + w_rel_dot


def relative_states(x) -> np.ndarray:
    """numpy form of :func:`relative_state`.

    Parameters
    ----------
    x : (26,) or (n, 26) array
        States.

    Returns
    -------
    (13,) or (n, 13) array
        ``[ρ (m), ρ̇ (m/s), q_rel, ω_rel (rad/s)]``, target frame / chaser axes.
    """
    x = _as_array(x, "x", 26)
    return NUMPY.stack(relative_state(tuple(x[..., i] for i in range(26))))


def absolute_states(x_rel, x_target) -> np.ndarray:
    """numpy form of :func:`absolute_state`.

    Parameters
    ----------
    x_rel : (13,) or (n, 13) array
        Relative states.
    x_target : (13,) or (n, 13) array
        Target states ``[r_t, v_t, q_t, ω_t]``.

    Returns
    -------
    (26,) or (n, 26) array
    """
    xr = _as_array(x_rel, "x_rel", 13)
    xt = _as_array(x_target, "x_target", 13)
    return NUMPY.stack(absolute_state(tuple(xr[..., i] for i in range(13)),
                                      tuple(xt[..., i] for i in range(13))))


def _hill(acc, r, v, n: float):
    """Add the Hill terms ``(3n²x + 2nẏ, −2nẋ, −n²z)`` to an acceleration (components)."""
    nn = n * n
    return (acc[0] + 3.0 * nn * r[0] + 2.0 * n * v[1],
            acc[1] - 2.0 * n * v[0],
            acc[2] - nn * r[2])


# ---------------------------------------------------------------------------- equilibrium
@dataclass(frozen=True)
class TwoBodyEquilibrium:
    """Both bodies at rest: the relative equilibrium and where it puts the two bodies.

    Attributes
    ----------
    relative : Equilibrium
        The chaser's pose relative to the target (target frame), with its residual and
        stiffness; its ``inputs`` are the whole model's (``n_inputs``).
    target_state : (13,) array
        The target at rest ``[r_t (m), 0, q_t, 0]``.
    state : (26,) array
        Both bodies at rest.
    residual_acceleration : float
        Largest linear (m/s²) or angular (rad/s²) acceleration of either body left at
        ``state``.
    """

    relative: Equilibrium
    target_state: np.ndarray
    state: np.ndarray
    residual_acceleration: float

    @property
    def inputs(self) -> np.ndarray:
        return self.relative.inputs

    @property
    def chaser_state(self) -> np.ndarray:
        """The chaser at rest, inertial ``[r_c, 0, q_c, 0]``."""
        return self.state[:13]

    def to_dict(self) -> dict:
        """JSON-ready summary (units in the keys)."""
        return {
            "relative": self.relative.to_dict(),
            "chaser_position_m": self.state[0:3].tolist(),
            "chaser_quaternion_xyzw": self.state[6:10].tolist(),
            "target_position_m": self.state[13:16].tolist(),
            "target_quaternion_xyzw": self.state[19:23].tolist(),
            "residual_acceleration": self.residual_acceleration,
        }


def _with_external_force(itf: Interface, force) -> Interface:
    return Interface(
        itf.body, itf.magnets, itf.superconductors, field_cooling_position=itf.fc_position,
        field_cooling_quaternion=itf.fc_quaternion, actuators=itf.actuators, coils=itf.coils,
        external_force=force,
    )


def find_two_body_equilibrium(model: TwoBody, *, target_pose=None, inputs=None,
                              rtol: float = 1e-10) -> TwoBodyEquilibrium:
    """Both bodies at rest with no net force or torque on either.

    The relative pose is :func:`~fpcontrol.plant.equilibrium.find_equilibrium` of the
    interface in the target frame (the interaction depends on nothing else). With an orbit,
    the Hill terms load the pin: the pair's centre of mass sits at the target's given
    position and the pinning force balances ``μ C_r (r_c − r_t)`` (``μ`` the reduced mass),
    found by a fixed-point iteration (the tidal stiffness is some 1e-8 of the pinning one).

    Parameters
    ----------
    model : TwoBody
        The chaser and the free target.
    target_pose : (position (3,), quaternion (4,)), optional
        The target's pose (m, xyzw); the origin and identity by default. With an orbit,
        the pair's centre of mass goes there.
    inputs : (n_inputs,) array, optional
        Inputs held: only currents (internal to the pair); force and torque inputs would
        accelerate the pair and must be zero.
    rtol : float
        Relative tolerance of the relative equilibrium (as :func:`find_equilibrium`).

    Returns
    -------
    TwoBodyEquilibrium

    Raises
    ------
    EquilibriumError
        No equilibrium in the well, or (with an orbit) no rest state of the pair: the tidal
        force across a docking axis that is not radial, along-track or orbit-normal
        torques the pair.
    ModelError
        Non-zero force or torque inputs.
    """
    itf = model.interface
    nu = model.n_inputs
    u = np.zeros(nu) if inputs is None else np.asarray(inputs, dtype=float).reshape(nu)
    for i, a in enumerate(model.actuators):
        if a.kind in ("force", "torque") and u[i] != 0.0:
            raise ModelError(f"a two-body equilibrium holds only currents: input {a.name!r} = "
                             f"{u[i]:g} would accelerate the pair")
    if target_pose is None:
        r0, qt = np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0])
    else:
        r0 = np.asarray(target_pose[0], dtype=float).reshape(3)
        qt = np.asarray(target_pose[1], dtype=float).reshape(4)
        qt = qt / np.linalg.norm(qt)
    u_itf = u[: itf.n_inputs]
    n = model.mean_motion
    mu = model.reduced_mass
    Rt = rotation_matrix(qt)
    rel = find_equilibrium(itf, inputs=u_itf, rtol=rtol)
    if n != 0.0:
        C_r, _ = hill_matrices(n)
        K_t = mu * Rt.T @ C_r @ Rt  # tidal load per metre of relative position, target frame
        for _ in range(20):
            load = K_t @ rel.position
            if not np.any(load):
                break
            new = find_equilibrium(_with_external_force(itf, load), inputs=u_itf, rtol=rtol,
                                   start=(rel.position, rel.quaternion))
            step = float(np.max(np.abs(new.position - rel.position)))
            rel = new
            if step <= 1e-15 * max(1.0, float(np.max(np.abs(rel.position)))):
                break
    rel = Equilibrium(
        position=rel.position, quaternion=rel.quaternion, inputs=u,
        force_residual_N=rel.force_residual_N, torque_residual_Nm=rel.torque_residual_Nm,
        iterations=rel.iterations, stiffness=rel.stiffness,
        zero_stiffness_directions=rel.zero_stiffness_directions,
        field_cooling_position=rel.field_cooling_position,
    )
    d = Rt @ rel.position
    rt = r0 - (float(model.chaser.mass) / model.total_mass) * d if n != 0.0 else r0
    x_t = np.r_[rt, np.zeros(3), qt, np.zeros(3)]
    x_rel = np.r_[rel.position, np.zeros(3), rel.quaternion, np.zeros(3)]
    x = model.absolute_states(x_rel, x_t)
    x[6:10] /= np.linalg.norm(x[6:10])
    xd = model.dynamics(x, u)
    acc = np.r_[xd[3:6], xd[16:19]]
    ang = np.r_[xd[10:13], xd[23:26]]
    # scales: the pinning acceleration of one gap and its angular twin
    K = rel.stiffness
    gap = float(np.min(itf.gaps(itf.fc_position, itf.fc_quaternion)))
    a_scale = float(np.linalg.norm(K[0:3, 0:3], 2)) * gap / float(model.chaser.mass)
    w_scale = float(np.linalg.norm(K[3:6, 3:6], 2)) / float(np.max(np.linalg.eigvalsh(model.chaser.inertia)))
    resid = max(float(np.max(np.abs(acc))) / a_scale, float(np.max(np.abs(ang))) / w_scale)
    if resid > 1e-8:
        raise EquilibriumError(
            f"no rest state of the pair in this orbit: at the relative equilibrium the bodies "
            f"still accelerate ({np.max(np.abs(acc)):.3g} m/s^2, {np.max(np.abs(ang)):.3g} "
            "rad/s^2): the tidal force across a docking axis that is not radial, along-track "
            "or orbit-normal torques the pair, or the pair's centre of mass is off the "
            "reference orbit; align the docking axis with an LVLH axis"
        )
    return TwoBodyEquilibrium(relative=rel, target_state=x_t, state=x,
                              residual_acceleration=float(max(np.max(np.abs(acc)),
                                                              np.max(np.abs(ang)))))
