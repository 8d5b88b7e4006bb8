"""Free and open-loop response of the nonlinear image model.

The model is integrated by :func:`scipy.integrate.solve_ivp` (DOP853 by default) with the
tolerances stated on the result. Two terminal events stop a run and are reported as its
status, never as NaNs: a magnet touching a superconductor surface (``"contact"``) and the
body leaving the potential well (``"escaped"``: a magnet farther from its field-cooled
position than ``escape_distance``).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SimulationError
from .interface import Interface
from .states import STATE_NAMES, STATE_UNITS, column_name

__all__ = ["Trajectory", "simulate", "write_csv", "csv_header"]


@dataclass(frozen=True)
class Trajectory:
    """A simulated time history.

    Attributes
    ----------
    t : (n,) array, s
    x : (n, 13) array
        States ``[r (m), v (m/s), q (xyzw), omega (rad/s)]``.
    status : str
        ``"completed"``, ``"contact"`` (a magnet reached a superconductor surface) or
        ``"escaped"`` (the body left the potential well).
    message : str
        Human-readable account of how the run ended.
    rtol, atol : float
        Integrator tolerances used.
    """

    t: np.ndarray
    x: np.ndarray
    status: str
    message: str
    rtol: float
    atol: float

    @property
    def ok(self) -> bool:
        return self.status == "completed"


def simulate(
    interface: Interface,
    x0,
    duration: float,
    *,
    u=None,
    sample_time: float = 1e-3,
    rtol: float = 1e-10,
    atol: float = 1e-13,
    method: str = "DOP853",
    escape_distance: float | None = None,
) -> Trajectory:
    """Integrate the nonlinear model with a constant input.

    Parameters
    ----------
    interface : Interface
    x0 : (13,) array
        Initial state.
    duration : float, s
    u : (n_inputs,) array, optional
        Constant input (N, N·m, A); zero by default.
    sample_time : float, s
        Output sample spacing (the integrator chooses its own steps).
    rtol, atol : float
        Integrator tolerances (relative, absolute in SI units of each state).
    escape_distance : float, m, optional
        A magnet farther than this from its field-cooled position counts as having left the
        well. Default: five times the smallest field-cooling gap.

    Returns
    -------
    Trajectory
    """
    x0 = np.asarray(x0, dtype=float)
    if x0.shape != (13,) or not np.all(np.isfinite(x0)):
        raise SimulationError(f"x0 must be 13 finite numbers, got shape {x0.shape}")
    if not (np.isfinite(duration) and duration > 0):
        raise SimulationError(f"duration = {duration!r} s must be finite and > 0")
    if not (np.isfinite(sample_time) and 0 < sample_time <= duration):
        raise SimulationError(f"sample_time = {sample_time!r} s must be in (0, duration]")
    nu = interface.n_inputs
    uu = np.zeros(nu) if u is None else np.asarray(u, dtype=float).reshape(nu)
    fc_p, _ = interface.magnet_states(interface.fc_position, interface.fc_quaternion)
    if escape_distance is None:
        gap_fc = interface.gaps(interface.fc_position, interface.fc_quaternion).min()
        escape_distance = 5.0 * float(gap_fc)

    from .symbolic import dynamics_function

    f = dynamics_function(interface)

    def rhs(_t, x):
        return f(x, uu).full().ravel()

    def contact(_t, x):
        return float(interface.gaps(x[:3], x[6:10]).min())

    contact.terminal = True
    contact.direction = -1

    def escaped(_t, x):
        p, _ = interface.magnet_states(x[:3], x[6:10])
        return escape_distance - float(np.max(np.linalg.norm(p - fc_p, axis=-1)))

    escaped.terminal = True
    escaped.direction = -1

    from scipy.integrate import solve_ivp

    n = int(np.floor(duration / sample_time + 1e-9)) + 1
    t_eval = np.arange(n) * sample_time
    sol = solve_ivp(rhs, (0.0, t_eval[-1]), x0, method=method, t_eval=t_eval, rtol=rtol,
                    atol=atol, events=(contact, escaped))
    if sol.status == -1:
        raise SimulationError(f"integration failed at t = {sol.t[-1] if sol.t.size else 0:.6g} s: "
                              f"{sol.message}")
    t, x = sol.t, sol.y.T
    status, message = "completed", f"integrated {t_eval[-1]:.6g} s"
    if sol.status == 1:
        if sol.t_events[0].size:
            te = sol.t_events[0][0]
            status = "contact"
            message = f"a magnet reached a superconductor surface at t = {te:.6g} s"
        else:
            te = sol.t_events[1][0]
            status = "escaped"
            message = (f"the body left the potential well at t = {te:.6g} s (a magnet moved "
                       f"{escape_distance * 1e3:.3g} mm from its field-cooled position)")
    if not np.all(np.isfinite(x)):  # pragma: no cover - guarded by the events
        raise SimulationError("the simulation produced non-finite states")
    return Trajectory(t=t, x=x, status=status, message=message, rtol=rtol, atol=atol)


def csv_header() -> list[str]:
    """Column names with units: ``time_s, x_m, ..., qw, omega_z_rad_s``."""
    return ["time_s"] + [column_name(n, u) for n, u in zip(STATE_NAMES, STATE_UNITS, strict=True)]


def write_csv(traj: Trajectory, path) -> Path:
    """Write one row per sample: time and the 13 states, units in the header."""
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    with tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(csv_header())
        for ti, xi in zip(traj.t, traj.x, strict=True):
            w.writerow([f"{ti:.9g}"] + [f"{v:.17g}" for v in xi])
    tmp.replace(path)
    return path
