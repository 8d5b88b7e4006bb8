"""Thermal states of the superconductors and the cooling event.

A superconductor is ``"warm"`` (no image, no force), ``"zero_field_cooled"`` (the Meissner
limit: mobile images only, repulsive) or ``"field_cooled"`` (the paper's frozen and mobile
images); :class:`~fpcontrol.plant.interface.Interface` carries one state per superconductor.
The **cooling event** turns superconductors field-cooled with their frozen images set from
the chaser's pose relative to them *at the cooling instant*, not from a pose in the design
file: :func:`cool` builds that model from a state. :class:`CoolingGuard` says when the event
happens (at a time, or when the relative pose is within a tolerance of a cooling pose and
the relative speed is below a limit); :func:`simulate_cooling` integrates across it with the
instant located by the integrator's root finding (:class:`~fpcontrol.plant.simulation.
EventIntegrator`), each phase on its own conservative model.

References
----------
A. A. Kordyuk, "Magnetic levitation for hard superconductors", J. Appl. Phys. 83 (1998)
610: the zero-field-cooled image (levitation height ``(3μ0m²/(32πMg))^¼``, stiffness
``4Mg/z``) and the field-cooled frozen image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import DesignError, SimulationError
from .interface import MIN_GAP_M
from .simulation import EventIntegrator, image_interface, n_states, pose_in_superconductor_frame
from .twobody import TwoBody

__all__ = ["CoolingGuard", "cool", "simulate_cooling", "CoolingRun", "relative_speed",
           "kordyuk_zfc_height", "kordyuk_zfc_stiffness"]

MU0 = 4e-7 * np.pi  # the value the dipole kernel uses (fpcontrol.plant.dipole)


def kordyuk_zfc_height(moment_Am2: float, mass_kg: float, gravity_m_s2: float) -> float:
    """Zero-field-cooled levitation height of a vertical dipole over a plane, m.

    ``z0 = (3 μ0 m² / (32 π M g))^¼`` (Kordyuk 1998): the repulsion of the mirror image
    ``−m`` at ``2z`` balances the weight.

    Parameters
    ----------
    moment_Am2 : float, A·m²
        Dipole moment.
    mass_kg : float, kg
        Mass of the levitated body.
    gravity_m_s2 : float, m/s²
        Gravitational acceleration (magnitude).
    """
    return float((3.0 * MU0 * moment_Am2**2 / (32.0 * np.pi * mass_kg * gravity_m_s2)) ** 0.25)


def kordyuk_zfc_stiffness(mass_kg: float, gravity_m_s2: float, height_m: float) -> float:
    """Vertical stiffness of the zero-field-cooled levitation, ``k = 4 M g / z``, N/m.

    Parameters
    ----------
    mass_kg : float, kg
        Mass of the levitated body.
    gravity_m_s2 : float, m/s²
        Gravitational acceleration (magnitude).
    height_m : float, m
        Levitation height (:func:`kordyuk_zfc_height`).
    """
    return 4.0 * mass_kg * gravity_m_s2 / height_m


def relative_speed(model, x) -> float:
    """Speed of the chaser relative to the superconductors (their frame), m/s.

    Parameters
    ----------
    model : Interface or TwoBody
        The nonlinear model.
    x : (13,) or (26,) array
        State.
    """
    if isinstance(model, TwoBody):
        return float(np.linalg.norm(model.relative_states(x)[3:6]))
    return float(np.linalg.norm(np.asarray(x)[3:6]))


def _angle(q1, q2) -> float:
    """Rotation angle between two attitudes, rad."""
    d = abs(float(np.dot(q1, q2)) / (np.linalg.norm(q1) * np.linalg.norm(q2)))
    return 2.0 * float(np.arccos(min(1.0, d)))


@dataclass(frozen=True)
class CoolingGuard:
    """When the superconductors are cooled.

    Either at a ``time``, or when the chaser's pose relative to the superconductors is
    within ``position_tolerance`` (and ``attitude_tolerance``) of the cooling pose and its
    relative speed is below ``speed_limit`` (all that hold at once), whichever comes first.

    Attributes
    ----------
    time : float or None, s
        Cooling time; ``None``: the pose guard alone.
    position : (3,) array or None, m
        Cooling centre-of-mass position in the superconductors' frame; ``None``: time alone.
    quaternion : (4,) array
        Cooling attitude, scalar last (used with ``attitude_tolerance``).
    position_tolerance : float, m
        Largest distance from ``position`` at which the guard holds.
    attitude_tolerance : float, rad
        Largest rotation from ``quaternion`` (``inf``: attitude not checked).
    speed_limit : float, m/s
        Relative speed must be below this (``inf``: not checked).
    superconductors : tuple of int or None
        Indices cooled; all by default.
    where : str
        What to name in error messages (a design file and key).
    """

    time: float | None = None
    position: np.ndarray | None = None
    quaternion: np.ndarray = (0.0, 0.0, 0.0, 1.0)
    position_tolerance: float = 1e-3
    attitude_tolerance: float = np.inf
    speed_limit: float = np.inf
    superconductors: tuple | None = None
    where: str = "cooling guard"

    def __post_init__(self):
        w = self.where
        if self.time is None and self.position is None:
            raise DesignError(f"{w}: give a cooling time or a cooling position (or both)")
        if self.time is not None and not (np.isfinite(self.time) and self.time >= 0.0):
            raise DesignError(f"{w}: time = {self.time!r} s must be finite and >= 0")
        if self.position is not None:
            p = np.asarray(self.position, dtype=float)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise DesignError(f"{w}: position must be 3 finite numbers (m), got {self.position!r}")
            object.__setattr__(self, "position", p)
        q = np.asarray(self.quaternion, dtype=float)
        if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-12:
            raise DesignError(f"{w}: quaternion must be 4 finite numbers, not all zero")
        object.__setattr__(self, "quaternion", q / np.linalg.norm(q))
        if not self.position_tolerance > 0.0:
            raise DesignError(f"{w}: position tolerance = {self.position_tolerance!r} m must be > 0 "
                              "(a zero tolerance can never be met)")
        if not self.attitude_tolerance > 0.0:
            raise DesignError(f"{w}: attitude tolerance = {self.attitude_tolerance!r} rad must be > 0")
        if not self.speed_limit > 0.0:
            raise DesignError(f"{w}: speed limit = {self.speed_limit!r} m/s must be > 0 (a guard "
                              "that needs a negative speed can never fire)")

    def check_against(self, model) -> None:
        """Raise if the cooling pose is inside (or on) a superconductor of ``model``.

        Parameters
        ----------
        model : Interface or TwoBody
            The model the guard will cool.

        Raises
        ------
        DesignError
            A magnet within 1 µm of, or behind, a superconductor surface at the cooling pose;
            a model without superconductors; a bad superconductor index.
        """
        itf = image_interface(model)
        if not itf.n_superconductors:
            raise DesignError(f"{self.where}: the design has no superconductor to cool")
        for k in self.superconductors or ():
            if not 0 <= int(k) < itf.n_superconductors:
                raise DesignError(f"{self.where}: superconductor index {k} out of range "
                                  f"0..{itf.n_superconductors - 1}")
        if self.position is not None:
            gaps = itf.gaps(self.position, self.quaternion)
            if gaps.min() <= MIN_GAP_M:
                i, k = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
                raise DesignError(
                    f"{self.where}: at the cooling pose {self.position.tolist()} m magnet "
                    f"{itf.magnets[i].name!r} is {gaps[i, k] * 1e3:.4g} mm from superconductor "
                    f"{itf.superconductors[k].name!r}: the pose is inside the superconductor and "
                    "the guard can never fire")

    def function(self, model):
        """The guard as ``g(t, x)``, falling through zero at the cooling instant.

        Parameters
        ----------
        model : Interface or TwoBody
            The model integrated (its relative pose and speed are what the guard reads).
        """
        t_cool = self.time
        p, qc = self.position, self.quaternion
        tol_p, tol_a, vmax = self.position_tolerance, self.attitude_tolerance, self.speed_limit

        def pose_guard(t, x):
            r, q = pose_in_superconductor_frame(model, x)
            parts = [np.linalg.norm(r - p) / tol_p - 1.0]
            if np.isfinite(tol_a):
                parts.append(_angle(q, qc) / tol_a - 1.0)
            if np.isfinite(vmax):
                parts.append(relative_speed(model, x) / vmax - 1.0)
            return max(parts)

        if p is None:
            return lambda t, x: t_cool - t
        if t_cool is None:
            return pose_guard
        return lambda t, x: min(t_cool - t, pose_guard(t, x))

    def holds(self, model, t: float, x) -> bool:
        """Whether the guard holds at ``(t, x)`` (the cooling condition is met).

        Parameters
        ----------
        model : Interface or TwoBody
            The model.
        t : float, s
            Time.
        x : (13,) or (26,) array
            State.
        """
        return self.function(model)(t, np.asarray(x, dtype=float)) <= 0.0


def cool(model, x, superconductors=None):
    """The cooling event: the model whose frozen images are set from the pose of ``x``.

    Parameters
    ----------
    model : Interface or TwoBody
        The model before the event.
    x : (13,) or (26,) array
        State at the cooling instant (for two bodies the relative pose is used).
    superconductors : sequence of int, optional
        The superconductors cooled; all by default.

    Returns
    -------
    Interface or TwoBody
        The model after the event (the same bodies and actuators).
    """
    r, q = pose_in_superconductor_frame(model, np.asarray(x, dtype=float))
    itf = image_interface(model).field_cooled_at(r, q, superconductors)
    return model.with_interface(itf) if isinstance(model, TwoBody) else itf


@dataclass(frozen=True)
class CoolingRun:
    """A run across a cooling event (:func:`simulate_cooling`).

    Attributes
    ----------
    t : (n,) array, s
        Output times; the cooling instant appears twice (end of the first phase, start of
        the second).
    x : (n, 13) or (n, 26) array
        States.
    phase : (n,) int array
        0 before the cooling event, 1 after.
    energy : (n,) array, J
        Mechanical energy of each sample on its own phase's model (constant within a phase
        without damping or inputs).
    t_cool : float or None, s
        The cooling instant, ``None`` if the guard never fired.
    models : tuple
        The model of each phase.
    status : str
        ``"completed"``, ``"contact"`` or ``"escaped"``.
    """

    t: np.ndarray
    x: np.ndarray
    phase: np.ndarray
    energy: np.ndarray
    t_cool: float | None
    models: tuple
    status: str


def simulate_cooling(model, x0, duration: float, guard: CoolingGuard, *, u=None,
                     sample_time: float = 1e-3, rtol: float = 1e-10, atol: float = 1e-13,
                     escape_distance: float | None = None) -> CoolingRun:
    """Integrate the nonlinear model across a cooling event located by root finding.

    Parameters
    ----------
    model : Interface or TwoBody
        The model before cooling (its superconductors warm or zero-field-cooled).
    x0 : (13,) or (26,) array
        Initial state.
    duration : float, s
        Simulated time.
    guard : CoolingGuard
        When to cool.
    u : (n_inputs,) array, optional
        Constant input (both phases).
    sample_time : float, s
        Output spacing, and the largest step before cooling (so that a guard holding for
        longer than a sample is seen).
    rtol, atol : float
        DOP853 tolerances.
    escape_distance : float, m, optional
        Escape threshold after cooling (default of :class:`EventIntegrator`).

    Returns
    -------
    CoolingRun

    Raises
    ------
    SimulationError
        A malformed state or duration, or an integration failure.
    DesignError
        A guard that can never fire on this model.
    """
    x0 = np.asarray(x0, dtype=float)
    n = n_states(model)
    if x0.shape != (n,) or not np.all(np.isfinite(x0)):
        raise SimulationError(f"x0 must be {n} finite numbers, got shape {x0.shape}")
    if not (np.isfinite(duration) and duration > 0):
        raise SimulationError(f"duration = {duration!r} s must be finite and > 0")
    guard.check_against(model)
    t_eval = np.arange(int(np.floor(duration / sample_time + 1e-9)) + 1) * sample_time
    first = EventIntegrator(model, rtol=rtol, atol=atol).integrate(
        x0, (0.0, t_eval[-1]), u, t_eval=t_eval, guards=(guard.function(model),),
        max_step=sample_time)
    if first.status == "failed":
        raise SimulationError(f"integration failed before cooling: {first.message}")
    ts, xs, ph, es, models = [first.t], [first.x], [np.zeros(first.t.size, int)], [], [model]
    es.append(np.atleast_1d(model.energy(first.x, u)))
    status, t_cool = first.status, None
    if first.status == "guard":
        t_cool = float(first.t_event)
        after = cool(model, first.x_final, guard.superconductors)
        models.append(after)
        rest = t_eval[t_eval > t_cool]
        if rest.size:
            second = EventIntegrator(after, rtol=rtol, atol=atol, escape_distance=escape_distance
                                     ).integrate(first.x_final, (t_cool, rest[-1]), u,
                                                 t_eval=np.concatenate([[t_cool], rest]))
            if second.status == "failed":
                raise SimulationError(f"integration failed after cooling: {second.message}")
            ts.append(second.t)
            xs.append(second.x)
            ph.append(np.ones(second.t.size, int))
            es.append(np.atleast_1d(after.energy(second.x, u)))
            status = second.status
        else:
            status = "completed"
    return CoolingRun(t=np.concatenate(ts), x=np.vstack(xs), phase=np.concatenate(ph),
                      energy=np.concatenate(es), t_cool=t_cool, models=tuple(models),
                      status=status)
