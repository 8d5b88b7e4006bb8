"""Validity envelope of the linear model: linear versus nonlinear force and torque.

For each translation axis (x, y, z, inertial) and each rotation axis (theta_x, theta_y,
theta_z, body), the pose is moved from the equilibrium by a perturbation of growing size,
both signs, and the change of the nonlinear image force and torque is compared with the
linear prediction ``J δ`` from the closed-form Jacobian. The relative error is
``|ΔW_nonlinear − J δ| / |ΔW_nonlinear|``, separately for force and torque; it grows from
zero like ``|δ|``. The perturbation where the error first reaches 1 % and 5 % bounds the
region where the linear plant is trustworthy — the data of the paper's Figs. 5–9 (Zhu & Peck
2018, Section V-D: "to retain below 5 % error in force, displacements in the z direction
must be bound to 10⁻⁴ m"). :meth:`Envelope.state_bounds` turns the crossings into state
bounds for linear MPC.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._display import Display, displayed
from .._json import json_number
from ..errors import ModelError
from .equilibrium import Equilibrium, find_equilibrium
from .interface import Interface
from .jacobians import wrench_jacobian
from .rotations import compose_rotation_vector

__all__ = ["AxisEnvelope", "Envelope", "validity_envelope", "ENVELOPE_AXES"]

#: Axes of the envelope and the linear state each bounds.
ENVELOPE_AXES = ("x", "y", "z", "theta_x", "theta_y", "theta_z")
_STATE_INDEX = {"x": 0, "y": 1, "z": 2, "theta_x": 6, "theta_y": 7, "theta_z": 8}


@dataclass(frozen=True)
class AxisEnvelope:
    """Linear-model error along one axis.

    Attributes
    ----------
    axis : str
        ``x``, ``y``, ``z`` (m) or ``theta_x``, ``theta_y``, ``theta_z`` (rad, body axes).
    unit : str
        ``"m"`` or ``"rad"``.
    perturbations : (n,) array
        Perturbation magnitudes sampled, in ``unit``.
    force_error_plus, force_error_minus : (n,) arrays
        Relative force error for ``+δ`` and ``−δ`` (NaN where the force does not change).
    torque_error_plus, torque_error_minus : (n,) arrays
        Relative torque error likewise.
    primary : str
        ``"force"`` for translations, ``"torque"`` for rotations: the quantity the
        crossings refer to.
    crossings : dict
        ``{level: (minus, plus)}``: the perturbation (``unit``, both ≥ 0) where the
        primary error first reaches ``level`` on each side; ``inf`` if never within the
        sampled range (or if the axis has no restoring wrench at all).
    """

    axis: str
    unit: str
    perturbations: np.ndarray
    force_error_plus: np.ndarray
    force_error_minus: np.ndarray
    torque_error_plus: np.ndarray
    torque_error_minus: np.ndarray
    primary: str
    crossings: dict

    def bound(self, level: float = 0.05) -> float:
        """Symmetric bound: the smaller of the two one-sided crossings at ``level``."""
        lo, hi = self.crossings[level]
        return float(min(lo, hi))


@displayed
@dataclass(frozen=True)
class Envelope:
    """Validity envelope on all six axes (paper Figs. 5–9).

    Attributes
    ----------
    axes : dict of str to AxisEnvelope
    levels : tuple of float
        Error levels with crossings (fractions, 0.01 = 1 %).
    equilibrium : Equilibrium
    """

    axes: dict
    levels: tuple[float, ...]
    equilibrium: Equilibrium

    def state_bounds(self, level: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bounds on the 12 linear states for MPC, deviation units.

        Position and angle states get the signed crossings at ``level``; velocity and rate
        states are unbounded (``±inf``).

        Raises
        ------
        ModelError
            When ``level`` was not computed.
        """
        if level not in self.levels:
            raise ModelError(f"level = {level!r} was not computed; available: {list(self.levels)}")
        lo = np.full(12, -np.inf)
        hi = np.full(12, np.inf)
        for name, ax in self.axes.items():
            minus, plus = ax.crossings[level]
            lo[_STATE_INDEX[name]] = -minus
            hi[_STATE_INDEX[name]] = plus
        return lo, hi

    def to_dict(self) -> dict:
        def clean(a):
            return [json_number(v) for v in np.asarray(a)]

        return {
            "levels": list(self.levels),
            "axes": {
                name: {
                    "unit": ax.unit,
                    "primary": ax.primary,
                    "perturbations": clean(ax.perturbations),
                    "force_error_plus": clean(ax.force_error_plus),
                    "force_error_minus": clean(ax.force_error_minus),
                    "torque_error_plus": clean(ax.torque_error_plus),
                    "torque_error_minus": clean(ax.torque_error_minus),
                    "crossings": {str(k): clean(v) for k, v in ax.crossings.items()},
                }
                for name, ax in self.axes.items()
            },
        }

    def _display(self):
        level = 0.05 if 0.05 in self.levels else (self.levels[0] if self.levels else None)
        rows = []
        for name, ax in self.axes.items():
            if level is None or level not in ax.crossings:
                continue
            minus, plus = ax.crossings[level]
            rows.append((f"{name} bound at {level:.0%} ({ax.unit})", f"-{minus:.4g} / +{plus:.4g}"))
        return Display("Envelope", [f"{len(self.axes)} axes",
                                    "levels " + ", ".join(f"{v:.0%}" for v in self.levels)], rows)


def _first_crossing(d, err, level):
    """Smallest ``d`` where ``err`` reaches ``level``, log-log interpolated; inf if none."""
    ok = np.isfinite(err)
    idx = np.nonzero(ok & (err >= level))[0]
    if idx.size == 0:
        return np.inf
    i = int(idx[0])
    if i == 0 or not ok[i - 1] or err[i - 1] <= 0.0:
        return float(d[i])
    x0, x1 = np.log(d[i - 1]), np.log(d[i])
    y0, y1 = np.log(err[i - 1]), np.log(err[i])
    t = (np.log(level) - y0) / (y1 - y0)
    return float(np.exp(x0 + t * (x1 - x0)))


def validity_envelope(
    interface: Interface,
    equilibrium: Equilibrium | None = None,
    *,
    levels=(0.01, 0.05),
    n: int = 121,
    max_translation_m: float | None = None,
    max_rotation_rad: float = 1.0,
) -> Envelope:
    """Relative error of the linear force and torque versus perturbation on each axis.

    Parameters
    ----------
    interface : Interface
        The image model.
    equilibrium : Equilibrium, optional
        About which to linearize; :func:`find_equilibrium` by default.
    levels : sequence of float
        Error levels (fractions) whose crossings are reported.
    n : int
        Samples per axis and sign, logarithmically spaced.
    max_translation_m : float, optional
        Largest translation sampled, m; 90 % of the smallest equilibrium gap by default
        (the model is undefined at the surface).
    max_rotation_rad : float
        Largest rotation sampled, rad.

    Returns
    -------
    Envelope

    Notes
    -----
    Zhu & Peck 2018, Section V-D and Figs. 5–9. The linear prediction uses the closed-form
    wrench Jacobian of :func:`fpcontrol.plant.jacobians.wrench_jacobian`; rotations are applied
    exactly, ``q = q_e ⊗ exp(δθ/2)``.
    """
    eq = find_equilibrium(interface) if equilibrium is None else equilibrium
    levels = tuple(float(v) for v in levels)
    for v in levels:
        if not (0.0 < v < 1.0):
            raise ModelError(f"levels entry {v!r} must be a fraction in (0, 1)")
    gap = float(np.min(interface.gaps(eq.position, eq.quaternion)))
    tmax = 0.9 * gap if max_translation_m is None else float(max_translation_m)
    if not (0.0 < tmax < gap):
        raise ModelError(
            f"max_translation_m = {tmax!r} must be in (0, {gap:.6g}) m (the smallest gap)"
        )
    F0, T0, J = wrench_jacobian(interface, eq.position, eq.quaternion, eq.inputs)
    J = J[:, :6]
    axes = {}
    for a, name in enumerate(ENVELOPE_AXES):
        rot = a >= 3
        top = max_rotation_rad if rot else tmax
        d = np.logspace(np.log10(top) - 6.0, np.log10(top), n)
        res = {}
        for sign in (1.0, -1.0):
            delta = np.zeros((n, 6))
            delta[:, a] = sign * d
            if rot:
                pos = np.tile(eq.position, (n, 1))
                quat = compose_rotation_vector(eq.quaternion, delta[:, 3:])
            else:
                pos = eq.position + delta[:, :3]
                quat = np.tile(eq.quaternion, (n, 1))
            F, T = interface.wrench(pos, quat, np.tile(eq.inputs, (n, 1)) if eq.inputs.size
                                    else None)
            lin = delta @ J.T
            res[sign] = tuple(_rel(nl, li) for nl, li in ((F - F0, lin[:, :3]),
                                                           (T - T0, lin[:, 3:])))
        primary = "torque" if rot else "force"
        k = 1 if rot else 0
        crossings = {
            lv: (_first_crossing(d, res[-1.0][k], lv), _first_crossing(d, res[1.0][k], lv))
            for lv in levels
        }
        axes[name] = AxisEnvelope(
            axis=name, unit="rad" if rot else "m", perturbations=d,
            force_error_plus=res[1.0][0], force_error_minus=res[-1.0][0],
            torque_error_plus=res[1.0][1], torque_error_minus=res[-1.0][1],
            primary=primary, crossings=crossings,
        )
    return Envelope(axes=axes, levels=levels, equilibrium=eq)


def _rel(nonlinear, linear):
    """``|nl − lin| / |nl|`` per row; NaN where the nonlinear change is at round-off."""
    num = np.linalg.norm(nonlinear - linear, axis=1)
    den = np.linalg.norm(nonlinear, axis=1)
    floor = 1e-9 * max(float(np.max(den)), 1e-300)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(den > floor, num / den, np.nan)
    return out
