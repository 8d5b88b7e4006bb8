"""The nonlinear flux-pinned image model: magnets on a rigid body over superconducting planes.

One definition serves numpy (simulation, batches of poses) and CasADi (automatic
differentiation, nonlinear MPC): :meth:`Interface.rhs`, :meth:`Interface.terms` and
:meth:`Interface.mechanical_energy` are written on component tuples and a
:class:`~fpcontrol.plant.backends.Backend` (:data:`~fpcontrol.plant.backends.NUMPY` or
:data:`~fpcontrol.plant.backends.CASADI`). The array methods (:meth:`Interface.dynamics`,
:meth:`Interface.wrench`, :meth:`Interface.energy`, ...) check their input and call them on
numpy; :mod:`fpcontrol.plant.symbolic` calls them on CasADi symbols;
:func:`fpcontrol.plant.batch.stack_interfaces` evaluates them for a batch of perturbed
interfaces.

Frames and conventions
----------------------
* Inertial frame N is fixed to the superconductors; the body frame B sits at the centre of
  mass of the flux-pinned body.
* Attitude is a unit quaternion, scalar last ``[x, y, z, w]`` as in
  :class:`scipy.spatial.transform.Rotation`, mapping body vectors to inertial ones.
* The 13-element state is ``[r (3, N, m), v (3, N, m/s), q (4), omega (3, B, rad/s)]``.
* Inputs are the declared actuators: body-frame forces (N), body-frame torques (N·m),
  electromagnet current deviations (A) and the current (A) or voltage (V) deviations of
  coils fixed in the superconductors' frame (:class:`Coil`, on the target).

Physics (Zhu & Peck 2018, Kordyuk 1998)
---------------------------------------
Every magnet j leaves in every superconductor k a *frozen image* at the mirror of its
field-cooled position with moment ``−S m_j,FC`` (eqs. 7–9) and a *mobile image* at the
mirror of its current position with moment ``S m_j`` (eqs. 4–6), ``S = I − 2 n nᵀ``. Magnet
i feels every image of every magnet j in every superconductor k (eqs. 41–46). Forces sum at
the centre of mass; the torque about the centre of mass adds the lever arms.

The interaction energy is ``U = −Σ_i m_i · (B_frozen(r_i) + ½ B_mobile(r_i))``. The ½ on the
mobile term is the energy of an induced (linear-response) field. Because the mirror kernel
is reciprocal (``m_i · B_mob,j(r_i) = m_j · B_mob,i(r_j)``), the forces and torques obtained
by holding the images fixed as sources are exactly ``−∇U``; the tests check this.

Coils fixed in the superconductors' frame (:class:`Coil`) act on every magnet with their own
field and with the superconductors' response to them. An ideal pinned superconductor
screens every change of the applied field after cooling, so a coil at ``P`` whose moment
was ``m(I_fc)`` at field cooling leaves a frozen image ``−S m(I_fc)`` and has a mobile image
``S m(I)`` at the same mirror point ``P'`` (it does not move): the net image is
``S (m(I) − m(I_fc))`` at ``P'``. Each magnet feels the coil and its net images with full
weight in the energy (``U_coil = −Σ_i m_i · (B_coil + B_coil image)``; the coil's own ½
mobile term and the magnets' ½ terms against the coil's mobile image add up by
reciprocity). Forces between a coil, its own images and the superconductors are internal
to the target. ``docs/free_target.md`` has the derivation and its checks.

With no superconductor at all (a body in free flight) the image terms vanish; coils still
act directly.

Thermal states (``thermal_states``, one per superconductor): ``"field_cooled"`` is the model
above; ``"zero_field_cooled"`` is the Meissner limit of a superconductor cooled far from any
magnet (Kordyuk 1998): mobile images only, no frozen image, so the force is repulsive;
``"warm"`` is a normal-state plate: no image, no force, but still a surface a magnet can
touch. :meth:`Interface.field_cooled_at` is the cooling event: a new interface whose frozen
images are set from the pose at the cooling instant (``docs/capture.md``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .. import _checks
from .._display import Display, displayed
from .._limits import RANGES
from ..errors import DesignError, ModelError
from .backends import NUMPY, Backend
from .dipole import (
    cross3,
    dipole_field,
    dipole_force,
    dipole_force_and_field,
    dot3,
    moment_from_electromagnet,
    moment_from_surface_field,
)
from .rotations import quaternion_rate_components, rotation_matrix_components

__all__ = [
    "Magnet",
    "Superconductor",
    "RigidBody",
    "Actuator",
    "Coil",
    "Interface",
    "MIN_GAP_M",
    "THERMAL_STATES",
]

#: Thermal states of a superconductor: no image at all; mobile images only (Meissner limit);
#: frozen and mobile images (the field-cooled image model).
THERMAL_STATES = ("warm", "zero_field_cooled", "field_cooled")

_MIN_SEPARATION_M = 1e-9
#: Kinds of :class:`Actuator`.
ACTUATOR_KINDS = ("force", "torque", "current", "coil_current", "coil_voltage")
#: Smallest magnet-to-surface gap accepted at field cooling and at the initial pose, m.
#: A point dipole closer than a micrometre to the surface is outside the model.
MIN_GAP_M = 1e-6


@dataclass(frozen=True)
class Magnet:
    """A point dipole fixed on the body.

    Parameters
    ----------
    position : (3,) array, m
        Position of the dipole in the body frame, relative to the centre of mass.
    moment : (3,) array, A·m²
        Dipole moment in the body frame (at zero current deviation for an electromagnet).
    name : str
        Label used in messages, reports and input names.
    moment_per_ampere : (3,) array, A·m²/A, optional
        For an electromagnet: moment added per ampere of current deviation (turns × loop
        area along the coil axis). Zero for a permanent magnet.
    radius : float, m, optional
        Size of the magnet body around the dipole (the centre-to-surface distance of eq. 2,
        or the coil radius): a field sensor must sit outside it. Zero when unknown.
    """

    position: np.ndarray
    moment: np.ndarray
    name: str = "magnet"
    moment_per_ampere: np.ndarray = field(default_factory=lambda: np.zeros(3))
    radius: float = 0.0

    def __post_init__(self):
        what = f"Magnet {self.name!r}"
        object.__setattr__(self, "position", _checks.vector(self.position, 3, f"{what} position"))
        moment = _checks.vector(self.moment, 3, f"{what} moment")
        if np.linalg.norm(moment) <= 0.0:
            raise DesignError(f"{what} moment = {moment.tolist()} must be non-zero")
        object.__setattr__(self, "moment", moment)
        object.__setattr__(
            self,
            "moment_per_ampere",
            _checks.vector(self.moment_per_ampere, 3, f"{what} moment_per_ampere"),
        )
        object.__setattr__(self, "radius", _checks.nonnegative(self.radius, f"{what} radius"))

    @property
    def is_electromagnet(self) -> bool:
        """Whether a current deviation changes the moment (``moment_per_ampere ≠ 0``)."""
        return bool(np.any(self.moment_per_ampere != 0.0))

    @classmethod
    def from_moment(cls, position, direction, moment_Am2: float, *, name: str = "magnet"):
        """A permanent magnet with moment magnitude ``moment_Am2`` along ``direction``.

        Parameters
        ----------
        position : (3,) array, m
            Body-frame position relative to the centre of mass.
        direction : (3,) array
            Body-frame direction of the moment; normalized.
        moment_Am2 : float, A·m²
            Moment magnitude, > 0.
        name : str
            Label used in messages, reports and input names.
        """
        d = _checks.unit_vector(direction, f"Magnet {name!r} direction")
        mag = _checks.positive(moment_Am2, f"Magnet {name!r} moment_Am2")
        return cls(position=position, moment=mag * d, name=name)

    @classmethod
    def from_surface_field(
        cls, position, direction, surface_field_T: float, center_to_surface_m: float, *,
        name: str = "magnet",
    ):
        """A permanent magnet from its surface field and centre-to-surface distance (eq. 2).

        Parameters
        ----------
        position : (3,) array, m
            Body-frame position relative to the centre of mass.
        direction : (3,) array
            Body-frame direction of the moment; normalized.
        surface_field_T : float, T
            Field ``B0`` at the magnet surface, > 0.
        center_to_surface_m : float, m
            Distance ``d`` from the dipole centre to that surface, > 0.
        name : str
            Label used in messages, reports and input names.
        """
        b0 = _checks.positive(surface_field_T, f"Magnet {name!r} surface_field_T")
        d = _checks.positive(center_to_surface_m, f"Magnet {name!r} center_to_surface_m")
        mag = cls.from_moment(position, direction, moment_from_surface_field(b0, d), name=name)
        object.__setattr__(mag, "radius", float(d))
        return mag

    @classmethod
    def from_electromagnet(
        cls, position, direction, voltage_V: float, loop_area_m2: float, turns: float,
        resistance_ohm: float, *, name: str = "coil",
    ):
        """An electromagnet driven at voltage V through resistance R (paper eq. 3).

        Its nominal moment is ``V A T / R``; a current deviation of one ampere adds ``A T``.

        Parameters
        ----------
        position : (3,) array, m
            Body-frame position relative to the centre of mass.
        direction : (3,) array
            Body-frame coil axis; normalized.
        voltage_V : float, V
            Drive voltage at field cooling (non-zero).
        loop_area_m2 : float, m²
            Area of one turn, > 0.
        turns : float
            Number of turns, > 0.
        resistance_ohm : float, Ω
            Coil resistance, > 0.
        name : str
            Label used in messages, reports and input names.
        """
        d = _checks.unit_vector(direction, f"Magnet {name!r} direction")
        v = _checks.finite_scalar(voltage_V, f"Magnet {name!r} voltage_V")
        area = _checks.positive(loop_area_m2, f"Magnet {name!r} loop_area_m2")
        n = _checks.positive(turns, f"Magnet {name!r} turns")
        res = _checks.positive(resistance_ohm, f"Magnet {name!r} resistance_ohm")
        moment = moment_from_electromagnet(v, area, n, res)
        if moment == 0.0:
            raise DesignError(f"Magnet {name!r} voltage_V = 0 gives no moment at field cooling")
        return cls(position=position, moment=moment * d, name=name,
                   moment_per_ampere=area * n * d, radius=float(np.sqrt(area / np.pi)))


@dataclass(frozen=True)
class Superconductor:
    """A superconductor modelled as a plane.

    Parameters
    ----------
    point : (3,) array, m
        A point on the surface, inertial frame.
    normal : (3,) array
        Surface normal pointing toward the magnets; normalized on construction.
    name : str
        Label used in messages and reports.
    """

    point: np.ndarray
    normal: np.ndarray
    name: str = "superconductor"

    def __post_init__(self):
        what = f"Superconductor {self.name!r}"
        object.__setattr__(self, "point", _checks.vector(self.point, 3, f"{what} point"))
        object.__setattr__(self, "normal", _checks.unit_vector(self.normal, f"{what} normal"))

    @property
    def reflection(self) -> np.ndarray:
        """``S = I − 2 n nᵀ``."""
        return np.eye(3) - 2.0 * np.outer(self.normal, self.normal)


@dataclass(frozen=True)
class Coil:
    """An electromagnet fixed in the superconductors' frame (on the target), paper eq. (3).

    Its moment is ``I · turns · loop_area`` along ``axis``; its current (or voltage, through
    ``I = V / R``) deviation from the field-cooling value is a control input.

    Parameters
    ----------
    position : (3,) array, m
        Centre of the coil in the superconductors' frame (the target's body frame).
    axis : (3,) array
        Direction of the coil's moment for a positive current; normalized.
    turns : float
        Number of turns, > 0.
    loop_area : float, m²
        Area of one turn, > 0.
    resistance : float, Ω
        Coil resistance, > 0 (turns a voltage input into a current, eq. 3).
    field_cooling_current : float, A
        Current while the superconductors were field-cooled (0: the coil was off).
    name : str
        Label used in messages, reports and input names.
    """

    position: np.ndarray
    axis: np.ndarray
    turns: float
    loop_area: float
    resistance: float
    field_cooling_current: float = 0.0
    name: str = "coil"

    def __post_init__(self):
        what = f"Coil {self.name!r}"
        object.__setattr__(self, "position", _checks.vector(self.position, 3, f"{what} position"))
        object.__setattr__(self, "axis", _checks.unit_vector(self.axis, f"{what} axis"))
        object.__setattr__(self, "turns", _checks.positive(self.turns, f"{what} turns"))
        object.__setattr__(self, "loop_area", _checks.positive(self.loop_area, f"{what} loop_area"))
        object.__setattr__(self, "resistance",
                           _checks.positive(self.resistance, f"{what} resistance"))
        object.__setattr__(self, "field_cooling_current", _checks.finite_scalar(
            self.field_cooling_current, f"{what} field_cooling_current"))

    @property
    def moment_per_ampere(self) -> np.ndarray:
        """Moment per ampere of coil current, ``turns · loop_area · axis``, A·m²/A."""
        return self.turns * self.loop_area * self.axis

    @property
    def field_cooling_moment(self) -> np.ndarray:
        """Moment at field cooling, A·m² (paper eq. 3 with ``V/R = I_fc``)."""
        return self.field_cooling_current * self.moment_per_ampere


@dataclass(frozen=True)
class RigidBody:
    """Mass and inertia of the flux-pinned body.

    Parameters
    ----------
    mass : float, kg
        Positive.
    inertia : (3, 3) array, kg·m²
        Symmetric positive-definite inertia about the centre of mass, body axes.
    """

    mass: float
    inertia: np.ndarray

    def __post_init__(self):
        mass = _checks.positive(self.mass, "RigidBody.mass")
        _checks.in_range(mass, *RANGES["mass_kg"][:2], "RigidBody.mass", "kg")
        inertia = _checks.spd_matrix(self.inertia, "RigidBody.inertia")
        lo, hi, _ = RANGES["inertia_kg_m2"]
        eig = np.linalg.eigvalsh(inertia)
        if eig.min() < lo or eig.max() > hi:
            raise DesignError(f"RigidBody.inertia principal moments {eig.min():.3g}..{eig.max():.3g} must be "
                              f"in [{lo:g}, {hi:g}] kg*m^2")
        object.__setattr__(self, "mass", mass)
        object.__setattr__(self, "inertia", inertia)


@dataclass(frozen=True)
class Actuator:
    """One control input.

    Parameters
    ----------
    name : str
        Input name (``fx``, ``tz``, ``i_coil``...).
    kind : {"force", "torque", "current", "coil_current", "coil_voltage"}
        Body-frame force (N), body-frame torque (N·m), electromagnet current deviation (A),
        or the current (A) or voltage (V) deviation of a :class:`Coil` from its
        field-cooling value.
    limit : float
        Symmetric saturation limit in the input's unit; ``inf`` for none.
    axis : (3,) array
        Body-frame direction for force and torque inputs.
    magnet : int
        Index of the driven electromagnet for current inputs.
    coil : int
        Index of the driven coil for coil inputs.
    """

    name: str
    kind: str
    limit: float = np.inf
    axis: np.ndarray = field(default_factory=lambda: np.zeros(3))
    magnet: int = -1
    coil: int = -1

    def __post_init__(self):
        if self.kind not in ACTUATOR_KINDS:
            raise DesignError(
                f"Actuator {self.name!r} kind = {self.kind!r} must be one of "
                + ", ".join(repr(k) for k in ACTUATOR_KINDS)
            )
        if not (self.limit > 0.0):
            raise DesignError(f"Actuator {self.name!r} limit = {self.limit!r} must be > 0")
        if self.kind in ("force", "torque"):
            object.__setattr__(
                self, "axis", _checks.unit_vector(self.axis, f"Actuator {self.name!r} axis")
            )

    @property
    def unit(self) -> str:
        """Unit of the input: ``"N"``, ``"N*m"``, ``"A"`` or ``"V"``."""
        return {"force": "N", "torque": "N*m", "current": "A", "coil_current": "A",
                "coil_voltage": "V"}[self.kind]


def _rotate(R, v, be: Backend, *, lift: bool):
    """``R v`` with R per pose and v per magnet (``lift``) or per pose."""
    L = be.lift if lift else (lambda a: a)
    return tuple(L(R[c][0]) * v[0] + L(R[c][1]) * v[1] + L(R[c][2]) * v[2] for c in range(3))


def _rotate_T(R, v):
    return tuple(R[0][c] * v[0] + R[1][c] * v[1] + R[2][c] * v[2] for c in range(3))


def _allocated(terms, u, offset: int = 0):
    """Body-frame force or torque components of an input allocation given entry by entry,
    ``terms = ((input index, component, gain), ...)``; input ``ia`` is ``u[offset + ia]``."""
    out = [0.0, 0.0, 0.0]
    for ia, c, gain in terms:
        out[c] = out[c] + gain * u[offset + ia]
    return tuple(out)


def _euler_rate(I, Iinv, w, torque):
    """Euler's equations ``ω̇ = I⁻¹ (τ − ω × I ω)``, body axes, on components (``I`` and
    ``I⁻¹`` nested 3-tuples of floats or per-run arrays)."""
    wx, wy, wz = w
    Iw = tuple(I[c][0] * wx + I[c][1] * wy + I[c][2] * wz for c in range(3))
    gyro = cross3(w, Iw)
    net = tuple(torque[c] - gyro[c] for c in range(3))
    return tuple(Iinv[c][0] * net[0] + Iinv[c][1] * net[1] + Iinv[c][2] * net[2]
                 for c in range(3))


@displayed
class Interface:
    """A rigid body carrying magnets, flux-pinned to superconducting planes.

    Parameters
    ----------
    body : RigidBody
        Mass and inertia of the flux-pinned body.
    magnets : sequence of Magnet
        Magnets fixed on the body (body-frame positions relative to the centre of mass).
    superconductors : sequence of Superconductor
        Superconducting planes fixed in the inertial frame (the target's frame for a free
        target). May be empty: then no image acts (a body in free flight, or every
        superconductor warm).
    field_cooling_position : (3,) array, m
        Centre-of-mass position at field cooling.
    field_cooling_quaternion : (4,) array, optional
        Attitude at field cooling, scalar last. Identity by default.
    gravity : (3,) array, m/s², optional
        Uniform gravitational acceleration, inertial frame. Zero by default.
    translational_damping : float, N·s/m, optional
        Viscous damping force ``−c v``.
    rotational_damping : float, N·m·s/rad, optional
        Viscous damping torque ``−c ω`` (body frame).
    actuators : sequence of Actuator, optional
        Control inputs, in input order.
    external_force : (3,) array, N, optional
        Constant load on the centre of mass, inertial frame.
    external_torque : (3,) array, N·m, optional
        Constant torque about the centre of mass, inertial frame.
    coils : sequence of Coil, optional
        Electromagnets fixed in the superconductors' frame; their current or voltage
        inputs are ``"coil_current"`` / ``"coil_voltage"`` actuators.
    thermal_states : sequence of str, optional
        One of :data:`THERMAL_STATES` per superconductor; all ``"field_cooled"`` by default.
        Only field-cooled superconductors hold frozen images (set at the field-cooling
        pose); warm ones act on nothing but still bound the gaps.

    Raises
    ------
    DesignError
        When a magnet is on or behind a superconductor surface at field cooling, when two
        dipoles coincide, when a coil is on or behind a superconductor surface or at a
        magnet's field-cooled position, or when an argument is malformed.
    """

    def __init__(
        self,
        body: RigidBody,
        magnets: Sequence[Magnet],
        superconductors: Sequence[Superconductor],
        *,
        field_cooling_position,
        field_cooling_quaternion=(0.0, 0.0, 0.0, 1.0),
        gravity=(0.0, 0.0, 0.0),
        translational_damping: float = 0.0,
        rotational_damping: float = 0.0,
        actuators: Sequence[Actuator] = (),
        external_force=(0.0, 0.0, 0.0),
        external_torque=(0.0, 0.0, 0.0),
        coils: Sequence[Coil] = (),
        thermal_states: Sequence[str] | None = None,
    ):
        self._init_kwargs = dict(
            body=body, magnets=tuple(magnets), superconductors=tuple(superconductors),
            field_cooling_position=field_cooling_position,
            field_cooling_quaternion=field_cooling_quaternion, gravity=gravity,
            translational_damping=translational_damping, rotational_damping=rotational_damping,
            actuators=tuple(actuators), external_force=external_force,
            external_torque=external_torque, coils=tuple(coils))
        if not isinstance(body, RigidBody):
            raise DesignError(f"Interface body must be a RigidBody, not {type(body).__name__}")
        self.body = body
        self.magnets = tuple(magnets)
        self.superconductors = tuple(superconductors)
        self.coils = tuple(coils)
        if not self.magnets:
            raise DesignError("Interface needs at least one magnet")
        for c in self.coils:
            if not isinstance(c, Coil):
                raise DesignError(f"Interface coils must be Coil objects, not {type(c).__name__}")
        for m in self.magnets:
            if not isinstance(m, Magnet):
                raise DesignError(f"Interface magnets must be Magnet objects, not {type(m).__name__}")
        for s in self.superconductors:
            if not isinstance(s, Superconductor):
                raise DesignError(
                    f"Interface superconductors must be Superconductor objects, not {type(s).__name__}"
                )
        self.fc_position = _checks.vector(field_cooling_position, 3, "field_cooling_position")
        qfc = _checks.vector(field_cooling_quaternion, 4, "field_cooling_quaternion")
        if np.linalg.norm(qfc) < 1e-12:
            raise DesignError("field_cooling_quaternion must be non-zero")
        self.fc_quaternion = qfc / np.linalg.norm(qfc)
        self.gravity = _checks.vector(gravity, 3, "gravity")
        self.translational_damping = _checks.nonnegative(
            translational_damping, "translational_damping"
        )
        self.rotational_damping = _checks.nonnegative(rotational_damping, "rotational_damping")
        self.external_force = _checks.vector(external_force, 3, "external_force")
        self.external_torque = _checks.vector(external_torque, 3, "external_torque")
        self.actuators = tuple(actuators)
        names = [a.name for a in self.actuators]
        if len(set(names)) != len(names):
            raise DesignError(f"actuator names {names} must be unique")
        for a in self.actuators:
            if a.kind == "current" and not (
                0 <= a.magnet < len(self.magnets) and self.magnets[a.magnet].is_electromagnet
            ):
                raise DesignError(
                    f"Actuator {a.name!r} drives magnet index {a.magnet}, which is not an electromagnet"
                )
            if a.kind in ("coil_current", "coil_voltage") and not 0 <= a.coil < len(self.coils):
                raise DesignError(
                    f"Actuator {a.name!r} drives coil index {a.coil}; the interface has "
                    f"{len(self.coils)} coil(s)"
                )
        mnames = [m.name for m in self.magnets]
        if len(set(mnames)) != len(mnames):
            raise DesignError(f"magnet names {mnames} must be unique")
        cnames = [c.name for c in self.coils]
        if len(set(cnames)) != len(cnames) or set(cnames) & set(mnames):
            raise DesignError(f"coil names {cnames} must be unique and differ from the magnet "
                              f"names {mnames}")
        if thermal_states is None:
            thermal_states = ("field_cooled",) * len(self.superconductors)
        elif isinstance(thermal_states, str):
            raise DesignError(f"thermal_states must be a sequence of {THERMAL_STATES}, one per "
                              f"superconductor, not the string {thermal_states!r}")
        states = tuple(thermal_states)
        if len(states) != len(self.superconductors):
            raise DesignError(f"thermal_states has {len(states)} entries; the interface has "
                              f"{len(self.superconductors)} superconductor(s)")
        for s, st in zip(self.superconductors, states, strict=True):
            if st not in THERMAL_STATES:
                raise DesignError(f"thermal state {st!r} of superconductor {s.name!r} must be one "
                                  f"of {', '.join(THERMAL_STATES)}")
        self.thermal_states = states
        self._build_tables()
        self._check_geometry()

    # ------------------------------------------------------------------ thermal states
    @property
    def all_field_cooled(self) -> bool:
        """Every superconductor field-cooled (the paper's model)."""
        return all(st == "field_cooled" for st in self.thermal_states)

    @property
    def n_field_cooled(self) -> int:
        """Number of field-cooled superconductors (those holding frozen images)."""
        return sum(st == "field_cooled" for st in self.thermal_states)

    def with_thermal_states(self, thermal_states: Sequence[str], *, field_cooling_position=None,
                            field_cooling_quaternion=None) -> Interface:
        """The same interface with other thermal states (and optionally a new cooling pose).

        Parameters
        ----------
        thermal_states : sequence of str
            One of :data:`THERMAL_STATES` per superconductor.
        field_cooling_position : (3,) array, m, optional
            New centre-of-mass position at field cooling; the current one by default.
        field_cooling_quaternion : (4,) array, optional
            New attitude at field cooling, scalar last; the current one by default.

        Returns
        -------
        Interface
        """
        kw = dict(self._init_kwargs)
        if field_cooling_position is not None:
            kw["field_cooling_position"] = field_cooling_position
        if field_cooling_quaternion is not None:
            kw["field_cooling_quaternion"] = field_cooling_quaternion
        return Interface(**kw, thermal_states=tuple(thermal_states))

    def field_cooled_at(self, position, quaternion, superconductors=None) -> Interface:
        """The cooling event: superconductors become field-cooled at the pose given.

        The frozen images of the returned interface are set from ``position`` and
        ``quaternion`` (the pose at the cooling instant); superconductors already
        field-cooled keep that state but take the new pose too (one cooling pose per
        interface).

        Parameters
        ----------
        position : (3,) array, m
            Centre-of-mass position at the cooling instant.
        quaternion : (4,) array
            Attitude at the cooling instant, scalar last.
        superconductors : sequence of int, optional
            Indices of the superconductors cooled; all by default.

        Returns
        -------
        Interface

        Raises
        ------
        DesignError
            A magnet on or behind a superconductor surface at that pose, or a bad index.
        """
        which = range(self.n_superconductors) if superconductors is None else superconductors
        states = list(self.thermal_states)
        for k in which:
            if not 0 <= int(k) < len(states):
                raise DesignError(f"superconductor index {k} out of range 0..{len(states) - 1}")
            states[int(k)] = "field_cooled"
        return self.with_thermal_states(states, field_cooling_position=position,
                                        field_cooling_quaternion=quaternion)

    # ------------------------------------------------------------------ set-up
    def _build_tables(self):
        M, K = len(self.magnets), len(self.superconductors)
        self._M, self._K = M, K
        b = np.array([m.position for m in self.magnets])  # (M, 3)
        mu = np.array([m.moment for m in self.magnets])
        self._b = tuple(b[:, c].copy() for c in range(3))
        self._mu = tuple(mu[:, c].copy() for c in range(3))
        self._body_positions = b
        self._body_moments = mu
        # electromagnet current inputs: (actuator index, magnet index, moment per ampere)
        self._current_inputs = [
            (ia, a.magnet, self.magnets[a.magnet].moment_per_ampere)
            for ia, a in enumerate(self.actuators)
            if a.kind == "current"
        ]
        n = np.array([s.normal for s in self.superconductors]).reshape(K, 3)
        O = np.array([s.point for s in self.superconductors]).reshape(K, 3)
        # sources ordered (k, j): index k * M + j
        jj = np.tile(np.arange(M), K)
        kk = np.repeat(np.arange(K), M)
        self._src_magnet = jj
        self._src_n = tuple(n[kk, c].copy() for c in range(3))
        self._src_O = tuple(O[kk, c].copy() for c in range(3))
        S = M * K
        # pairs ordered target-major: pair p = i * S + s
        self._pair_target = np.repeat(np.arange(M), S)
        self._pair_source = np.tile(np.arange(S), M)
        # frozen images, fixed at field cooling
        R = np.array(rotation_matrix_components(tuple(float(v) for v in self.fc_quaternion)))
        p_fc = self.fc_position + b @ R.T  # (M, 3)
        m_fc = mu @ R.T
        pj, mj = p_fc[jj], m_fc[jj]
        nn = n[kk]
        d = np.sum((pj - O[kk]) * nn, axis=1, keepdims=True)
        fpos = pj - 2.0 * d * nn
        fmom = -(mj - 2.0 * np.sum(mj * nn, axis=1, keepdims=True) * nn)
        states = np.array(self.thermal_states, dtype=object).reshape(K)
        fmom = fmom * (states[kk] == "field_cooled").astype(float)[:, None]  # no frozen image
        mobile = (states[kk] != "warm").astype(float)
        # per source: 1 where the superconductor has mobile images (None: all have)
        self._src_mobile = None if np.all(mobile == 1.0) else (mobile.copy(),)
        self._frozen_positions = fpos  # (S, 3)
        self._frozen_moments = fmom
        self._frozen_src_pos = tuple(fpos[:, c].copy() for c in range(3))  # field sources
        self._frozen_src_mom = tuple(fmom[:, c].copy() for c in range(3))
        g = self._pair_source
        self._frozen_pair_pos = tuple(fpos[g, c].copy() for c in range(3))
        self._frozen_pair_mom = tuple(fmom[g, c].copy() for c in range(3))
        self._build_coil_tables(n, O)
        # actuator allocation (body frame)
        nu = len(self.actuators)
        self._B_force = np.zeros((3, nu))
        self._B_torque = np.zeros((3, nu))
        for ia, a in enumerate(self.actuators):
            if a.kind == "force":
                self._B_force[:, ia] = a.axis
            elif a.kind == "torque":
                self._B_torque[:, ia] = a.axis
        # the same allocation as (input, component, gain) terms for the component-tuple rhs
        # (python floats; zero entries left out so CasADi expressions stay sparse)
        self._force_terms = tuple((ia, c, float(self._B_force[c, ia]))
                                  for ia in range(nu) for c in range(3) if self._B_force[c, ia] != 0.0)
        self._torque_terms = tuple((ia, c, float(self._B_torque[c, ia]))
                                   for ia in range(nu) for c in range(3) if self._B_torque[c, ia] != 0.0)
        I = self.body.inertia
        # python floats, not numpy scalars: numpy scalars on the left of a CasADi symbol
        # would route the arithmetic through numpy
        self._g = tuple(float(v) for v in self.gravity)
        self._Fe = tuple(float(v) for v in self.external_force)
        self._Te = tuple(float(v) for v in self.external_torque)
        self._I = tuple(tuple(float(v) for v in row) for row in I)
        self._Iinv = tuple(tuple(float(v) for v in row) for row in np.linalg.inv(I))

    def _build_coil_tables(self, n, O):
        """Coil sources: each coil, then its net image in every superconductor (order
        ``(c, [direct, k = 0..K-1])``), paired with every magnet target-major."""
        M, K, C = self._M, self._K, len(self.coils)
        self._n_coil_sources = Q = C * (1 + K)
        # coil inputs: (actuator index, coil index, amperes per input unit)
        self._coil_inputs = [
            (ia, a.coil, 1.0 if a.kind == "coil_current" else 1.0 / self.coils[a.coil].resistance)
            for ia, a in enumerate(self.actuators) if a.kind in ("coil_current", "coil_voltage")
        ]
        if not Q:
            return
        pos = np.zeros((Q, 3))
        base = np.zeros((Q, 3))
        per = np.zeros((C, Q, 3))  # moment per ampere of coil c's current, per source
        for c, coil in enumerate(self.coils):
            s0 = c * (1 + K)
            a = coil.moment_per_ampere
            pos[s0] = coil.position
            base[s0] = coil.field_cooling_moment
            per[c, s0] = a
            for k in range(K):
                nk = n[k]
                S = np.eye(3) - 2.0 * np.outer(nk, nk)
                pos[s0 + 1 + k] = coil.position - 2.0 * float((coil.position - O[k]) @ nk) * nk
                per[c, s0 + 1 + k] = S @ a  # net image S (m(I) - m(I_fc)): zero at u = 0
        self._coil_source_positions = pos
        g = np.tile(np.arange(Q), M)  # pairs target-major: magnet i, source s -> i * Q + s
        self._coil_pair_target = np.repeat(np.arange(M), Q)
        self._coil_pair_pos = tuple(pos[g, c].copy() for c in range(3))
        self._coil_pair_base = tuple(base[g, c].copy() for c in range(3))
        # per pair: the coil whose current drives its source, and the moment per ampere
        src_coil = np.repeat(np.arange(C), 1 + K)
        self._coil_pair_coil = src_coil[g]
        unit = per.sum(axis=0)  # each source belongs to one coil
        self._coil_pair_unit = tuple(unit[g, c].copy() for c in range(3))

    def _check_geometry(self):
        gaps = self.gaps(self.fc_position, self.fc_quaternion)  # (M, K)
        for i, m in enumerate(self.magnets):
            for k, s in enumerate(self.superconductors):
                if gaps[i, k] <= MIN_GAP_M and self.thermal_states[k] == "field_cooled":
                    raise DesignError(
                        f"magnet {m.name!r} is {gaps[i, k] * 1e3:.3g} mm from superconductor "
                        f"{s.name!r} at the field-cooling pose: it must be in front of the surface "
                        f"(on the side the normal points to, by more than {MIN_GAP_M * 1e3:g} mm)"
                    )
        if self.coils:
            p_fc, _ = self.magnet_states(self.fc_position, self.fc_quaternion)
            for coil in self.coils:
                for s in self.superconductors:
                    gap = float((coil.position - s.point) @ s.normal)
                    if gap <= MIN_GAP_M:
                        raise DesignError(
                            f"coil {coil.name!r} is {gap * 1e3:.3g} mm from superconductor "
                            f"{s.name!r}: it must be in front of the surface (on the side the "
                            f"normal points to, by more than {MIN_GAP_M * 1e3:g} mm), not inside it"
                        )
                for i, m in enumerate(self.magnets):
                    dist = float(np.linalg.norm(p_fc[i] - coil.position))
                    if dist <= MIN_GAP_M:
                        raise DesignError(
                            f"coil {coil.name!r} at {coil.position.tolist()} m coincides with "
                            f"magnet {m.name!r} at the field-cooling pose ({dist * 1e3:.3g} mm "
                            f"apart): two dipoles must be more than {MIN_GAP_M * 1e3:g} mm apart"
                        )
        p = self._body_positions
        for i in range(self._M):
            for j in range(i + 1, self._M):
                if np.linalg.norm(p[i] - p[j]) < _MIN_SEPARATION_M:
                    raise DesignError(
                        f"magnets {self.magnets[i].name!r} and {self.magnets[j].name!r} are at the "
                        f"same point {p[i].tolist()} m: two dipoles cannot coincide"
                    )

    # ------------------------------------------------------------------ sizes and names
    @property
    def n_magnets(self) -> int:
        return self._M

    @property
    def n_superconductors(self) -> int:
        return self._K

    @property
    def n_inputs(self) -> int:
        return len(self.actuators)

    @property
    def input_names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.actuators)

    @property
    def input_limits(self) -> np.ndarray:
        """Saturation limit of each input in its own unit (``inf`` where none)."""
        return np.array([a.limit for a in self.actuators], dtype=float)

    def input_allocation(self) -> tuple[np.ndarray, np.ndarray]:
        """Body-frame force and torque per unit of each input, the one input allocation.

        Returns
        -------
        force : (3, n_inputs) array
            N per input unit: the axis of each ``"force"`` actuator, zero columns otherwise.
        torque : (3, n_inputs) array
            N·m per input unit: the axis of each ``"torque"`` actuator, zero columns
            otherwise (electromagnet inputs act through the image model instead).
        """
        return self._B_force.copy(), self._B_torque.copy()

    @property
    def frozen_images(self) -> tuple[np.ndarray, np.ndarray]:
        """Frozen-image positions (m) and moments (A·m²), shape ``(K*M, 3)``, order (k, j)."""
        return self._frozen_positions.copy(), self._frozen_moments.copy()

    def mobile_image_weights(self) -> np.ndarray:
        """1 for each mobile image that acts, 0 for a warm superconductor's, ``(K*M,)``,
        order (k, j)."""
        if self._src_mobile is None:
            return np.ones(self._M * self._K)
        return np.asarray(self._src_mobile[0], dtype=float).copy()

    def field_cooled_state(self) -> np.ndarray:
        """The 13-state vector at rest at the field-cooling pose."""
        return np.concatenate([self.fc_position, np.zeros(3), self.fc_quaternion, np.zeros(3)])

    # ------------------------------------------------------------------ one definition
    def terms(self, r, q, u=None, backend: Backend = NUMPY):
        """Image force, torque and interaction energy on component tuples (numpy or CasADi).

        The one definition behind :meth:`wrench`, :meth:`potential_energy` and
        :func:`fpcontrol.plant.symbolic.wrench_function`. No input checks: the array
        methods make them.

        Parameters
        ----------
        r : 3-tuple, m
            Centre-of-mass position components (numpy arrays of one batch shape, or CasADi
            expressions).
        q : 4-tuple
            Attitude components, scalar last; need not be normalized, must be non-zero.
        u : tuple of ``n_inputs`` components, optional
            Inputs in their units; only electromagnet current deviations (A) change the
            wrench. ``None`` or ``()``: zero.
        backend : Backend
            :data:`~fpcontrol.plant.backends.NUMPY` or
            :data:`~fpcontrol.plant.backends.CASADI`.

        Returns
        -------
        force : 3-tuple, N
            Net image force, inertial frame.
        torque : 3-tuple, N·m
            Net image torque about the centre of mass, inertial frame.
        energy : component, J
            Interaction energy ``−Σ m_i·(B_frozen + ½ B_mobile)``.
        """
        return self._terms(r, q, self._currents(u) if u is not None and len(u) else None, backend,
                           self._coil_currents(u) if u is not None and len(u) else None)

    def _terms(self, r, q, currents, be: Backend, coil_currents=None):
        """:meth:`terms` with ``currents`` = ``[(magnet, current component (A), moment per
        ampere (3,)), ...]`` or None, and ``coil_currents`` = ``[(coil, current deviation
        component (A)), ...]`` or None."""
        M, S = self._M, self._M * self._K
        R = rotation_matrix_components(q)
        C = be.const
        arm = _rotate(R, tuple(C(c) for c in self._b), be, lift=True)  # (..., M)
        mu = [C(c) for c in self._mu]
        if currents:
            for j, cur, per_amp in currents:
                e = np.zeros(M)
                e[j] = 1.0
                for c in range(3):
                    mu[c] = mu[c] + be.lift(cur) * C(e * per_amp[c])
        m = _rotate(R, tuple(mu), be, lift=True)
        p = tuple(be.lift(r[c]) + arm[c] for c in range(3))
        if not S:
            # no superconductor: no image acts
            zero = tuple(0.0 * arm[c] for c in range(3))
            return self._with_coils(p, m, arm, zero, zero, zero, be, coil_currents)
        mob_pos, mob_mom = self._mobile(p, m, be)
        # pairs, target-major
        tgt, sel = self._pair_target, self._pair_source
        pa = tuple(be.gather(p[c], tgt) for c in range(3))
        a = tuple(be.gather(m[c], tgt) for c in range(3))
        fpos = tuple(C(c) for c in self._frozen_pair_pos)
        fmom = tuple(C(c) for c in self._frozen_pair_mom)
        rho_f = tuple(pa[c] - fpos[c] for c in range(3))
        mpos = tuple(be.gather(mob_pos[c], sel) for c in range(3))
        mmom = tuple(be.gather(mob_mom[c], sel) for c in range(3))
        rho_m = tuple(pa[c] - mpos[c] for c in range(3))
        F_f = dipole_force(a, fmom, rho_f, be)
        F_m = dipole_force(a, mmom, rho_m, be)
        B_f = dipole_field(fmom, rho_f, be)
        B_m = dipole_field(mmom, rho_m, be)
        Fi = tuple(be.block_sum(F_f[c] + F_m[c], M, S) for c in range(3))
        Bf = tuple(be.block_sum(B_f[c], M, S) for c in range(3))
        Bm = tuple(be.block_sum(B_m[c], M, S) for c in range(3))
        if self._n_coil_sources:
            return self._with_coils(p, m, arm, Fi, Bf, Bm, be, coil_currents)
        Bi = tuple(Bf[c] + Bm[c] for c in range(3))
        tau_i = tuple(
            x + y for x, y in zip(cross3(arm, Fi), cross3(m, Bi), strict=True)
        )
        F = tuple(be.total(Fi[c]) for c in range(3))
        tau = tuple(be.total(tau_i[c]) for c in range(3))
        U = -be.total(dot3(m, tuple(Bf[c] + 0.5 * Bm[c] for c in range(3))))
        return F, tau, U

    def _with_coils(self, p, m, arm, Fi, Bf, Bm, be: Backend, coil_currents):
        """Add the coils and their net images (full weight) to the per-magnet image force
        ``Fi`` and fields ``Bf`` (frozen) and ``Bm`` (mobile), then sum at the centre of
        mass."""
        M, Q = self._M, self._n_coil_sources
        Bc = tuple(0.0 * Bf[c] for c in range(3))
        if Q:
            C = be.const
            tgt = self._coil_pair_target
            pa = tuple(be.gather(p[c], tgt) for c in range(3))
            a = tuple(be.gather(m[c], tgt) for c in range(3))
            rho = tuple(pa[c] - C(self._coil_pair_pos[c]) for c in range(3))
            b = tuple(C(self._coil_pair_base[c]) for c in range(3))
            if coil_currents:
                cur = [0.0] * len(self.coils)
                for coil, value in coil_currents:
                    cur[coil] = cur[coil] + value
                # the current of each pair's coil (A), per pose
                cp = be.select(cur, self._coil_pair_coil)
                b = tuple(b[c] + cp * C(self._coil_pair_unit[c]) for c in range(3))
            F_c, B_c = dipole_force_and_field(a, b, rho, be)
            Fi = tuple(Fi[c] + be.block_product_sum(F_c[c], M, Q) for c in range(3))
            Bc = tuple(be.block_product_sum(B_c[c], M, Q) for c in range(3))
        Bi = tuple(Bf[c] + Bm[c] + Bc[c] for c in range(3))
        tau_i = tuple(x + y for x, y in zip(cross3(arm, Fi), cross3(m, Bi), strict=True))
        F = tuple(be.total(Fi[c]) for c in range(3))
        tau = tuple(be.total(tau_i[c]) for c in range(3))
        U = -be.total(dot3(m, tuple(Bf[c] + 0.5 * Bm[c] + Bc[c] for c in range(3))))
        return F, tau, U

    def _mobile(self, p, m, be: Backend):
        """Mobile images (eqs. 4-6) of magnets at ``p`` with moments ``m``: the mirror of each
        magnet j in each superconductor k, sources ordered ``(k, j)``."""
        C = be.const
        src = self._src_magnet
        pj = tuple(be.gather(p[c], src) for c in range(3))
        mj = tuple(be.gather(m[c], src) for c in range(3))
        nk = tuple(C(c) for c in self._src_n)
        Ok = tuple(C(c) for c in self._src_O)
        d = dot3(tuple(pj[c] - Ok[c] for c in range(3)), nk)
        mn = dot3(mj, nk)
        mob_pos = tuple(pj[c] - 2.0 * d * nk[c] for c in range(3))
        mob_mom = tuple(mj[c] - 2.0 * mn * nk[c] for c in range(3))
        if self._src_mobile is not None:  # warm superconductors: no mobile image
            w = C(self._src_mobile[0])
            mob_mom = tuple(w * mob_mom[c] for c in range(3))
        return mob_pos, mob_mom

    def _currents(self, u):
        return [(j, u[ia], per_amp) for ia, j, per_amp in self._current_inputs]

    def _coil_currents(self, u):
        if not self._coil_inputs:
            return None
        return [(c, u[ia] if scale == 1.0 else scale * u[ia]) for ia, c, scale in self._coil_inputs]

    def field_sources(self, r, q, u=None, backend: Backend = NUMPY):
        """Every dipole whose field fills the space in front of the superconductors.

        The field a magnetometer or Hall probe reads (in front of every surface) is that of
        the magnets, their frozen images, their mobile images (eqs. 4–9) and, with coils,
        the coils and their net images: the same sources the interaction of :meth:`terms`
        sums, on component tuples.

        Parameters
        ----------
        r : 3-tuple, m
            Centre-of-mass position components.
        q : 4-tuple
            Attitude components, scalar last.
        u : tuple of ``n_inputs`` components, optional
            Inputs; electromagnet currents (A) change the magnets' moments, coil currents
            or voltages the coils'.
        backend : Backend
            :data:`~fpcontrol.plant.backends.NUMPY` or
            :data:`~fpcontrol.plant.backends.CASADI`.

        Returns
        -------
        list of (positions, moments, count)
            Groups of 3-tuples, inertial frame (m, A·m²), and their source count: the ``M``
            magnets (per pose), the ``K·M`` frozen images (constants), the ``K·M`` mobile
            images (per pose), images ordered ``(k, j)``; with coils, a fourth group of the
            ``C·(1 + K)`` coil sources (each coil, then its net image in every
            superconductor).
        """
        be = backend
        R = rotation_matrix_components(q)
        C = be.const
        arm = _rotate(R, tuple(C(c) for c in self._b), be, lift=True)
        mu = [C(c) for c in self._mu]
        currents = self._currents(u) if u is not None and len(u) else None
        if currents:
            for j, cur, per_amp in currents:
                e = np.zeros(self._M)
                e[j] = 1.0
                for c in range(3):
                    mu[c] = mu[c] + be.lift(cur) * C(e * per_amp[c])
        m = _rotate(R, tuple(mu), be, lift=True)
        p = tuple(be.lift(r[c]) + arm[c] for c in range(3))
        mob_pos, mob_mom = self._mobile(p, m, be)
        fpos = tuple(C(c) for c in self._frozen_src_pos)
        fmom = tuple(C(c) for c in self._frozen_src_mom)
        S = self._M * self._K
        groups = [(p, m, self._M), (fpos, fmom, S), (mob_pos, mob_mom, S)]
        Q = self._n_coil_sources
        if Q:
            # per source: the first Q pairs are those of magnet 0 (pairs target-major)
            cpos = tuple(C(np.asarray(self._coil_pair_pos[c])[..., :Q]) for c in range(3))
            cmom = tuple(C(np.asarray(self._coil_pair_base[c])[..., :Q]) for c in range(3))
            coil_currents = self._coil_currents(u) if u is not None and len(u) else None
            if coil_currents:
                cur = [0.0] * len(self.coils)
                for coil, value in coil_currents:
                    cur[coil] = cur[coil] + value
                cp = be.select(cur, self._coil_pair_coil[:Q])
                cmom = tuple(cmom[c] + cp * C(np.asarray(self._coil_pair_unit[c])[..., :Q])
                             for c in range(3))
            groups.append((cpos, cmom, Q))
        return groups

    def rhs(self, x, u=(), backend: Backend = NUMPY):
        """Time derivative of the 13 states on component tuples (numpy or CasADi).

        The one definition of the dynamics (Newton, Euler with the gyroscopic term,
        quaternion kinematics) behind :meth:`dynamics`,
        :func:`fpcontrol.plant.symbolic.dynamics_function`, the linearization and the
        batched closed loop. No input checks and no renormalization of ``q``.

        Parameters
        ----------
        x : 13-tuple
            State components ``[r (m), v (m/s), q (scalar last), omega (rad/s, body)]``:
            numpy arrays of one batch shape (``(n_runs,)`` for a model of
            :func:`~fpcontrol.plant.batch.stack_interfaces`), or CasADi expressions.
        u : tuple of ``n_inputs`` components
            Inputs in their units (N, N·m, A); ``()`` only for a design without inputs.
        backend : Backend
            :data:`~fpcontrol.plant.backends.NUMPY` or
            :data:`~fpcontrol.plant.backends.CASADI`.

        Returns
        -------
        13-tuple
            The state derivative's components.
        """
        be = backend
        r, v, q, w = x[0:3], x[3:6], x[6:10], x[10:13]
        F, tau, _ = self._terms(r, q, self._currents(u) if u else None, be,
                                self._coil_currents(u) if u else None)
        R = rotation_matrix_components(q)
        mass = self.body.mass
        Fb = _allocated(self._force_terms, u)  # input_allocation(), entry by entry
        Tb = _allocated(self._torque_terms, u)
        Fn = _rotate(R, Fb, be, lift=False)
        ct, cr = self.translational_damping, self.rotational_damping
        g, Fe, Te = self._g, self._Fe, self._Te
        acc = tuple(
            (F[c] + Fn[c] + Fe[c] - ct * v[c]) / mass + g[c] for c in range(3)
        )
        qdot = quaternion_rate_components(q, w)
        tau_b = _rotate_T(R, tuple(tau[c] + Te[c] for c in range(3)))
        wdot = _euler_rate(self._I, self._Iinv, w,
                           tuple(tau_b[c] + Tb[c] - cr * w[c] for c in range(3)))
        return tuple(v) + acc + qdot + wdot

    def mechanical_energy(self, x, u=(), backend: Backend = NUMPY):
        """Total mechanical energy on component tuples (numpy or CasADi), J.

        Kinetic + magnetic interaction + gravity and constant-load potential: the one
        definition behind :meth:`energy` and :func:`fpcontrol.plant.symbolic.energy_function`.

        Parameters
        ----------
        x : 13-tuple
            State components, as for :meth:`rhs`.
        u : tuple of ``n_inputs`` components
            Inputs; only electromagnet currents (A) change the energy.
        backend : Backend
            :data:`~fpcontrol.plant.backends.NUMPY` or
            :data:`~fpcontrol.plant.backends.CASADI`.

        Returns
        -------
        component, J
        """
        be = backend
        r, v, q, w = x[0:3], x[3:6], x[6:10], x[10:13]
        _, _, U = self._terms(r, q, self._currents(u) if u else None, be,
                              self._coil_currents(u) if u else None)
        mass = self.body.mass
        I = self._I
        Iw = tuple(I[c][0] * w[0] + I[c][1] * w[1] + I[c][2] * w[2] for c in range(3))
        kinetic = 0.5 * mass * dot3(v, v) + 0.5 * dot3(w, Iw)
        g, Fe = self._g, self._Fe
        work = tuple(mass * g[c] + Fe[c] for c in range(3))
        return kinetic + U - dot3(work, r)

    # ------------------------------------------------------------------ numpy API
    def wrench(self, position, quaternion, currents=None):
        """Net image force and torque about the centre of mass, inertial frame.

        Parameters
        ----------
        position : (3,) or (n, 3) array, m
            Centre-of-mass position.
        quaternion : (4,) or (n, 4) array
            Attitude, scalar last. Need not be normalized.
        currents : (n_inputs,) or (n, n_inputs) array, optional
            Input vector; only electromagnet current inputs (A) affect the wrench.

        Returns
        -------
        force : (3,) or (n, 3) array, N
        torque : (3,) or (n, 3) array, N·m
        """
        r, q = self._pose(position, quaternion)
        cur = coil = None
        if currents is not None and (self._current_inputs or self._coil_inputs):
            u = _as_array(currents, "currents", self.n_inputs)
            uc = tuple(u[..., i] for i in range(self.n_inputs))
            cur = self._currents(uc) if self._current_inputs else None
            coil = self._coil_currents(uc)
        F, tau, _ = self._terms(r, q, cur, NUMPY, coil)
        return NUMPY.stack(F), NUMPY.stack(tau)

    def potential_energy(self, position, quaternion) -> np.ndarray:
        """Magnetic interaction energy ``−Σ m_i·(B_frozen + ½ B_mobile)``, J (no gravity).

        Parameters
        ----------
        position : (3,) or (n, 3) array, m
            Centre-of-mass position.
        quaternion : (4,) or (n, 4) array
            Attitude, scalar last; need not be normalized.

        Returns
        -------
        () or (n,) array, J
        """
        r, q = self._pose(position, quaternion)
        return np.asarray(self._terms(r, q, None, NUMPY)[2])

    def dynamics(self, x, u=None) -> np.ndarray:
        """Time derivative of the 13-state vector.

        Parameters
        ----------
        x : (13,) or (n, 13) array
            ``[r (m), v (m/s), q (scalar last), omega (rad/s, body)]``.
        u : (n_inputs,) or (n, n_inputs) array, optional
            Actuator inputs in their units (N, N·m, A). Zero when omitted.

        Returns
        -------
        (13,) or (n, 13) array
        """
        x = _as_array(x, "x", 13)
        uc = self._input_components(u, x.shape[:-1])
        return NUMPY.stack(self.rhs(tuple(x[..., i] for i in range(13)), uc, NUMPY))

    def to_nlsys(self, name: str | None = None):
        """The image model as a continuous ``control.nlsys`` with named states and inputs.

        Parameters
        ----------
        name : str, optional
            System name.

        Returns
        -------
        control.NonlinearIOSystem
            See :func:`fpcontrol.plant.iosys.interface_nlsys`.
        """
        from .iosys import interface_nlsys

        return interface_nlsys(self, name=name)

    def energy(self, x, u=None) -> np.ndarray:
        """Total mechanical energy: kinetic + magnetic interaction + gravity/load potential, J.

        Conserved by :meth:`dynamics` without damping, inputs and external torque.

        Parameters
        ----------
        x : (13,) or (n, 13) array
            States, as for :meth:`dynamics`.
        u : (n_inputs,) or (n, n_inputs) array, optional
            Inputs; only electromagnet currents (A) change the energy. Zero when omitted.

        Returns
        -------
        () or (n,) array, J
        """
        x = _as_array(x, "x", 13)
        uc = self._input_components(u, x.shape[:-1])
        return np.asarray(self.mechanical_energy(tuple(x[..., i] for i in range(13)), uc, NUMPY))

    def gaps(self, position, quaternion) -> np.ndarray:
        """Signed distance of every magnet to every superconductor plane, ``(..., M, K)``, m.

        Positive in front of the surface (the side the normal points to).

        Parameters
        ----------
        position : (3,) or (n, 3) array, m
            Centre-of-mass position.
        quaternion : (4,) or (n, 4) array
            Attitude, scalar last; need not be normalized.

        Returns
        -------
        (M, K) or (n, M, K) array, m
        """
        r, q = self._pose(position, quaternion)
        R = rotation_matrix_components(q)
        arm = _rotate(R, tuple(NUMPY.const(c) for c in self._b), NUMPY, lift=True)
        p = np.stack([NUMPY.lift(r[c]) + arm[c] for c in range(3)], axis=-1)  # (..., M, 3)
        n = np.array([s.normal for s in self.superconductors]).reshape(-1, 3)
        O = np.array([s.point for s in self.superconductors]).reshape(-1, 3)
        return np.einsum("...mc,kc->...mk", p, n) - np.sum(O * n, axis=1)

    def magnet_states(self, position, quaternion):
        """Inertial positions (m) and moments (A·m²) of the magnets, ``(..., M, 3)`` each.

        Parameters
        ----------
        position : (3,) or (n, 3) array, m
            Centre-of-mass position.
        quaternion : (4,) or (n, 4) array
            Attitude, scalar last; need not be normalized.

        Returns
        -------
        positions : (M, 3) or (n, M, 3) array, m
        moments : (M, 3) or (n, M, 3) array, A·m²
        """
        r, q = self._pose(position, quaternion)
        R = rotation_matrix_components(q)
        arm = _rotate(R, tuple(NUMPY.const(c) for c in self._b), NUMPY, lift=True)
        m = _rotate(R, tuple(NUMPY.const(c) for c in self._mu), NUMPY, lift=True)
        p = np.stack([NUMPY.lift(r[c]) + arm[c] for c in range(3)], axis=-1)
        return p, np.stack(m, axis=-1)

    def mobile_images(self, position, quaternion):
        """Mobile-image positions (m) and moments (A·m²) at a pose, ``(..., K*M, 3)`` each.

        Order ``(k, j)`` as :attr:`frozen_images`: the mirror of magnet j in
        superconductor k. At the field-cooling pose they coincide with the frozen images,
        with opposite moments.

        Parameters
        ----------
        position : (3,) or (n, 3) array, m
            Centre-of-mass position.
        quaternion : (4,) or (n, 4) array
            Attitude, scalar last; need not be normalized.

        Returns
        -------
        positions : (K*M, 3) or (n, K*M, 3) array, m
        moments : (K*M, 3) or (n, K*M, 3) array, A·m²
        """
        p, m = self.magnet_states(position, quaternion)
        pc = tuple(p[..., c] for c in range(3))
        mc = tuple(m[..., c] for c in range(3))
        pos, mom = self._mobile(pc, mc, NUMPY)
        return NUMPY.stack(pos), NUMPY.stack(mom)

    # ------------------------------------------------------------------ helpers
    def _pose(self, position, quaternion):
        r = _as_array(position, "position", 3)
        q = _as_array(quaternion, "quaternion", 4)
        if r.shape[:-1] != q.shape[:-1]:
            raise ModelError(
                f"position batch shape {r.shape[:-1]} and quaternion batch shape "
                f"{q.shape[:-1]} must agree"
            )
        if np.any(np.sum(q * q, axis=-1) < 1e-24):
            raise ModelError("quaternion must be non-zero")
        return tuple(r[..., c] for c in range(3)), tuple(q[..., c] for c in range(4))

    def _input_components(self, u, batch):
        nu = self.n_inputs
        if u is None or nu == 0:
            if u is not None and np.size(u) != 0:
                raise ModelError(f"u has {np.shape(u)[-1]} entries but the design has no inputs")
            return tuple(np.zeros(batch) for _ in range(nu))
        u = _as_array(u, "u", nu)
        return tuple(u[..., i] for i in range(nu))

    def _display(self):
        states = [] if self.all_field_cooled else [f"thermal states {list(self.thermal_states)}"]
        return Display("Interface", [f"{self._M} magnet(s)", f"{self._K} superconductor(s)", *states,
                                     f"mass {self.body.mass:g} kg", f"{self.n_inputs} input(s)"], [
            ("magnets", self._M), ("superconductors", self._K),
            *([] if self.all_field_cooled else [("thermal states", ", ".join(self.thermal_states))]),
            ("mass (kg)", float(self.body.mass)),
            ("inputs", ", ".join(self.input_names) or "none"),
        ])


def _as_array(a, what: str, n: int) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError) as e:
        raise ModelError(f"{what} must be numeric, got {a!r}") from e
    if arr.ndim == 0 or arr.shape[-1] != n:
        raise ModelError(f"{what} must have trailing dimension {n}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ModelError(f"{what} contains non-finite values")
    return arr
