"""How a free target moved during a closed-loop run: recoil, attitude, and the pair's drift.

A free target (:mod:`fpcontrol.plant.twobody`) takes the reaction of every pinning force
and torque, so it recoils and turns while the controller holds the chaser relative to it;
the chaser's thrusters, acting on one body only, move the pair's centre of mass. These are
the numbers the report's target table shows, from a run's 26-state history.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import SimulationError
from ..plant.rotations import attitude_error

__all__ = ["TargetMotion", "target_motion"]


@dataclass(frozen=True)
class TargetMotion:
    """Peak and final motion of the target (and of the pair) over a run, SI units.

    Attributes
    ----------
    peak_displacement : (3,) array, m
        Largest excursion of the target's centre of mass from its start, per inertial axis.
    peak_displacement_norm : float, m
        Largest distance of the target's centre of mass from its start.
    final_velocity : (3,) array, m/s
        Target velocity at the end, inertial.
    peak_rotation : float, rad
        Largest rotation of the target from its starting attitude.
    final_rotation : float, rad
        Rotation from the starting attitude at the end.
    final_rate : (3,) array, rad/s
        Target body rate at the end.
    peak_centre_of_mass_drift : float, m
        Largest distance of the pair's centre of mass from its start: the impulse of the
        chaser's (and target's) own actuators and of any disturbance; the pinning forces
        are internal and do not move it.
    duration : float, s
        Time spanned.
    """

    peak_displacement: np.ndarray
    peak_displacement_norm: float
    final_velocity: np.ndarray
    peak_rotation: float
    final_rotation: float
    final_rate: np.ndarray
    peak_centre_of_mass_drift: float
    duration: float

    def to_dict(self) -> dict:
        """JSON-ready form, units in the keys."""
        return {
            "peak_displacement_m": self.peak_displacement.tolist(),
            "peak_displacement_norm_m": self.peak_displacement_norm,
            "final_velocity_m_s": self.final_velocity.tolist(),
            "peak_rotation_rad": self.peak_rotation,
            "final_rotation_rad": self.final_rotation,
            "final_rate_rad_s": self.final_rate.tolist(),
            "peak_centre_of_mass_drift_m": self.peak_centre_of_mass_drift,
            "duration_s": self.duration,
        }


def target_motion(t, x, chaser_mass: float, target_mass: float) -> TargetMotion:
    """The target's recoil and attitude over a two-body history.

    Parameters
    ----------
    t : (N,) array, s
        Sample times.
    x : (N, 26) array
        Chaser then target states ``[r, v, q, ω]`` (:mod:`fpcontrol.plant.twobody`).
    chaser_mass, target_mass : float, kg
        For the pair's centre of mass.

    Returns
    -------
    TargetMotion

    Raises
    ------
    SimulationError
        A history that is not of two bodies, or empty.
    """
    t = np.asarray(t, dtype=float).reshape(-1)
    x = np.asarray(x, dtype=float)
    if x.ndim != 2 or x.shape[1] != 26 or x.shape[0] == 0 or t.size != x.shape[0]:
        raise SimulationError(f"target_motion needs (N, 26) states of a free target and N times, got "
                              f"{x.shape} and {t.shape}")
    rt = x[:, 13:16]
    d = rt - rt[0]
    rot = attitude_error(x[:, 19:23], x[0, 19:23])
    mc, mt = float(chaser_mass), float(target_mass)
    cm = (mc * x[:, 0:3] + mt * rt) / (mc + mt)
    return TargetMotion(
        peak_displacement=np.max(np.abs(d), axis=0),
        peak_displacement_norm=float(np.max(np.linalg.norm(d, axis=1))),
        final_velocity=x[-1, 16:19].copy(),
        peak_rotation=float(np.max(rot)),
        final_rotation=float(rot[-1]),
        final_rate=x[-1, 23:26].copy(),
        peak_centre_of_mass_drift=float(np.max(np.linalg.norm(cm - cm[0], axis=1))),
        duration=float(t[-1] - t[0]),
    )
