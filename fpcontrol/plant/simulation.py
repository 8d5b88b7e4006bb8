"""Free and open-loop response of the nonlinear image model.

The model is integrated by :func:`scipy.integrate.solve_ivp` (DOP853 by default) with the
tolerances stated on the result. Two terminal events stop a run and are reported as its
status, never as NaNs: a magnet touching a superconductor surface (``"contact"``) and the
body leaving the potential well (``"escaped"``: a magnet farther from its field-cooled
position than ``escape_distance``). :class:`EventIntegrator` is that integration, built once
per model and used both here and by the closed loop's ``"dop853"`` integrator
(:mod:`fpcontrol.verify.closedloop`).

A model is an :class:`~fpcontrol.plant.interface.Interface` (13 states) or a
:class:`~fpcontrol.plant.twobody.TwoBody` (26 states, chaser and free target); for two
bodies the gaps and the excursions are measured relative to the target, in its frame.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SimulationError
from .interface import Interface
from .states import STATE_NAMES, STATE_UNITS, TWO_BODY_STATE_NAMES, TWO_BODY_STATE_UNITS, column_name
from .twobody import TwoBody

__all__ = ["Trajectory", "simulate", "EventIntegrator", "Segment", "write_csv", "csv_header",
           "n_states", "image_interface", "pose_in_superconductor_frame"]


@dataclass(frozen=True)
class Trajectory:
    """A simulated time history.

    Attributes
    ----------
    t : (n,) array, s
    x : (n, 13) or (n, 26) array
        States ``[r (m), v (m/s), q (xyzw), omega (rad/s)]`` (the chaser's then the
        target's for two bodies).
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


@dataclass(frozen=True)
class Segment:
    """One event-aware integration of the nonlinear model (:meth:`EventIntegrator.integrate`).

    Attributes
    ----------
    t : (n,) array, s
        Output times: ``t_eval`` up to the end or the event, else the integrator's steps.
    x : (n, 13) or (n, 26) array
        States at ``t``.
    status : str
        ``"completed"`` (reached the end of the span), ``"contact"`` (a magnet came within
        ``contact_gap`` of a superconductor surface), ``"escaped"`` (a magnet moved
        ``escape_distance`` from its field-cooled position) or ``"failed"`` (the integrator
        gave up; see ``message``).
    t_event : float or None, s
        When the contact, escape or guard happened.
    message : str
        The integrator's own account.
    guard : int or None
        Status ``"guard"``: the index of the guard (:meth:`EventIntegrator.integrate`) that
        fired, located by the integrator's root finding; the segment ends there.
    """

    t: np.ndarray
    x: np.ndarray
    status: str
    t_event: float | None
    message: str
    guard: int | None = None

    @property
    def x_final(self) -> np.ndarray:
        """State at the end of the segment (at the last output time), (13,) or (26,)."""
        return self.x[-1]


class EventIntegrator:
    """DOP853 (or another :func:`scipy.integrate.solve_ivp` method) on the image model, with
    terminal contact and escape events: the one event-aware integrator of the package.

    Built once per model; :meth:`integrate` then integrates one span with a constant input.
    The right-hand side is the CasADi Function of the model
    (:func:`fpcontrol.plant.symbolic.dynamics_function`); the events are the smallest
    magnet-to-surface gap falling to ``contact_gap`` and the largest magnet excursion from
    the field-cooled position rising to ``escape_distance``. The open-loop simulator
    (:func:`simulate`) and the closed loop's ``"dop853"`` integrator use it.

    Parameters
    ----------
    interface : Interface or TwoBody
        The nonlinear model.
    rtol, atol : float
        Integrator tolerances (relative; absolute in SI units of each state).
    method : str
        A :func:`scipy.integrate.solve_ivp` method; ``"DOP853"`` by default.
    contact_gap : float, m
        Gap at which the contact event fires; 0: at the surface.
    escape_distance : float, m, optional
        Magnet excursion at which the escape event fires. Default: five times the
        smallest field-cooling gap (no escape without a field-cooled superconductor: a warm
        or zero-field-cooled one holds no well to leave).
    extra_rate : (13,) or (26,) array, optional
        Constant term added to the state derivative, e.g. a disturbance force over the
        mass in entries 3:6 and ``I⁻¹`` times a body torque in entries 10:13.

    Raises
    ------
    SimulationError
        A negative ``contact_gap``, a non-positive ``escape_distance`` or a malformed
        ``extra_rate``.
    """

    def __init__(
        self,
        interface: Interface,
        *,
        rtol: float = 1e-10,
        atol: float = 1e-13,
        method: str = "DOP853",
        contact_gap: float = 0.0,
        escape_distance: float | None = None,
        extra_rate=None,
    ):
        from .symbolic import dynamics_function

        self.interface = interface
        self.n_states = n_states(interface)
        itf = image_interface(interface)
        self.rtol, self.atol, self.method = rtol, atol, method
        if not (np.isfinite(contact_gap) and contact_gap >= 0.0):
            raise SimulationError(f"contact_gap = {contact_gap!r} m must be finite and >= 0")
        self.contact_gap = float(contact_gap)
        if escape_distance is None:
            if itf.n_field_cooled:
                gap_fc = itf.gaps(itf.fc_position, itf.fc_quaternion).min()
                escape_distance = 5.0 * float(gap_fc)
            else:
                escape_distance = np.inf  # no superconductor: no well to leave
        if not (escape_distance > 0.0
                and (np.isfinite(escape_distance) or not itf.n_field_cooled)):
            raise SimulationError(f"escape_distance = {escape_distance!r} m must be finite and > 0")
        self.escape_distance = float(escape_distance)
        if extra_rate is None:
            self.extra_rate = None
        else:
            rate = np.asarray(extra_rate, dtype=float)
            if rate.shape != (self.n_states,) or not np.all(np.isfinite(rate)):
                raise SimulationError(f"extra_rate must be {self.n_states} finite numbers, got shape "
                                      f"{rate.shape}")
            self.extra_rate = rate if np.any(rate) else None
        self._f = dynamics_function(interface)
        self._fc_positions, _ = itf.magnet_states(itf.fc_position, itf.fc_quaternion)

    def integrate(self, x0, t_span, u=None, *, t_eval=None, guards=(), max_step=np.inf) -> Segment:
        """Integrate one span with a constant input; stop at contact, escape or a guard.

        Parameters
        ----------
        x0 : (13,) or (26,) array
            Initial state.
        t_span : (t0, t1), s
            Start and end times.
        u : (n_inputs,) array, optional
            Constant input (N, N·m, A); zero by default.
        t_eval : array, s, optional
            Output times inside ``t_span``; by default the integrator's own steps.
        guards : sequence of callables, optional
            ``g(t, x) -> float``; a guard fires where it falls through zero (located by
            the integrator's root finding, not at an output time) and ends the segment
            with status ``"guard"`` (e.g. the cooling event of :mod:`fpcontrol.plant.thermal`).
            The segment's last state is then the state at that instant. Events are seen
            where they change sign between two steps: bound ``max_step`` when a guard can
            hold only briefly (the integrator's steps in free flight are long).
        max_step : float, s
            Largest integrator step.

        Returns
        -------
        Segment
        """
        from scipy.integrate import solve_ivp

        model = self.interface
        itf = image_interface(model)
        nu = model.n_inputs
        uu = np.zeros(nu) if u is None else np.asarray(u, dtype=float).reshape(nu)
        f, extra = self._f, self.extra_rate
        contact_gap, escape, fc_p = self.contact_gap, self.escape_distance, self._fc_positions
        pose = pose_in_superconductor_frame

        if extra is None:
            def rhs(_t, x):
                return f(x, uu).full().ravel()
        else:
            def rhs(_t, x):
                return f(x, uu).full().ravel() + extra

        def contact(_t, x):
            r, q = pose(model, x)
            return float(itf.gaps(r, q).min()) - contact_gap

        def escaped(_t, x):
            p, _ = itf.magnet_states(*pose(model, x))
            return escape - float(np.max(np.linalg.norm(p - fc_p, axis=-1)))

        contact.terminal = escaped.terminal = True
        contact.direction = escaped.direction = -1
        events = [contact] if itf.n_superconductors else []
        kinds = ["contact"] if itf.n_superconductors else []
        if itf.n_superconductors and np.isfinite(escape):
            events.append(escaped)
            kinds.append("escaped")
        for ig, g in enumerate(guards):
            def event(t, x, g=g):
                return float(g(t, x))
            event.terminal, event.direction = True, -1
            events.append(event)
            kinds.append(ig)
        sol = solve_ivp(rhs, tuple(t_span), np.asarray(x0, dtype=float), method=self.method,
                        t_eval=t_eval, rtol=self.rtol, atol=self.atol, events=events or None,
                        max_step=max_step)
        status, t_event, guard = "completed", None, None
        t_out, x_out = sol.t, sol.y.T
        if sol.status == -1:
            status = "failed"
        elif sol.status == 1:
            which = min((float(te[0]), i) for i, te in enumerate(sol.t_events) if te.size)[1]
            t_event = float(sol.t_events[which][0])
            if isinstance(kinds[which], int):
                status, guard = "guard", kinds[which]
                # end the segment exactly at the guard's root
                xe = sol.y_events[which][0]
                keep = t_out < t_event
                t_out = np.append(t_out[keep], t_event)
                x_out = np.vstack([x_out[keep], xe])
            else:
                status = kinds[which]
        return Segment(t=t_out, x=x_out, status=status, t_event=t_event, message=sol.message,
                       guard=guard)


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
    interface : Interface or TwoBody
        The nonlinear model.
    x0 : (13,) or (26,) array
        Initial state ``[r (m), v (m/s), q (xyzw), omega (rad/s, body)]``; for two bodies
        the chaser's then the target's (inertial).
    duration : float, s
        Simulated time.
    u : (n_inputs,) array, optional
        Constant input (N, N·m, A); zero by default.
    sample_time : float, s
        Output sample spacing (the integrator chooses its own steps).
    rtol, atol : float
        Integrator tolerances (relative, absolute in SI units of each state).
    method : str
        The :func:`scipy.integrate.solve_ivp` method; ``"DOP853"`` by default.
    escape_distance : float, m, optional
        A magnet farther than this from its field-cooled position counts as having left the
        well. Default: five times the smallest field-cooling gap.

    Returns
    -------
    Trajectory

    Raises
    ------
    SimulationError
        A malformed ``x0``, ``duration`` or ``sample_time``, or an integration failure.
    """
    x0 = np.asarray(x0, dtype=float)
    n = n_states(interface)
    if x0.shape != (n,) or not np.all(np.isfinite(x0)):
        raise SimulationError(f"x0 must be {n} finite numbers, got shape {x0.shape}")
    if not (np.isfinite(duration) and duration > 0):
        raise SimulationError(f"duration = {duration!r} s must be finite and > 0")
    if not (np.isfinite(sample_time) and 0 < sample_time <= duration):
        raise SimulationError(f"sample_time = {sample_time!r} s must be in (0, duration]")
    nu = interface.n_inputs
    uu = np.zeros(nu) if u is None else np.asarray(u, dtype=float).reshape(nu)
    integrator = EventIntegrator(interface, rtol=rtol, atol=atol, method=method,
                                 escape_distance=escape_distance)
    n = int(np.floor(duration / sample_time + 1e-9)) + 1
    t_eval = np.arange(n) * sample_time
    seg = integrator.integrate(x0, (0.0, t_eval[-1]), uu, t_eval=t_eval)
    if seg.status == "failed":
        raise SimulationError(f"integration failed at t = {seg.t[-1] if seg.t.size else 0:.6g} s: "
                              f"{seg.message}")
    t, x = seg.t, seg.x
    status, message = seg.status, f"integrated {t_eval[-1]:.6g} s"
    if status == "contact":
        message = f"a magnet reached a superconductor surface at t = {seg.t_event:.6g} s"
    elif status == "escaped":
        message = (f"the body left the potential well at t = {seg.t_event:.6g} s (a magnet moved "
                   f"{integrator.escape_distance * 1e3:.3g} mm from its field-cooled position)")
    if not np.all(np.isfinite(x)):  # pragma: no cover - guarded by the events
        raise SimulationError("the simulation produced non-finite states")
    return Trajectory(t=t, x=x, status=status, message=message, rtol=rtol, atol=atol)


def n_states(model) -> int:
    """Number of nonlinear states of a model: 13 (one body) or 26 (two bodies).

    Parameters
    ----------
    model : Interface or TwoBody
        The nonlinear model.
    """
    return 26 if isinstance(model, TwoBody) else 13


def image_interface(model) -> Interface:
    """The image model of a model: the interface itself, or a two-body model's.

    Parameters
    ----------
    model : Interface or TwoBody
        The nonlinear model.
    """
    return model.interface if isinstance(model, TwoBody) else model


def pose_in_superconductor_frame(model, x):
    """The chaser's position (m) and attitude in the superconductors' frame, numpy.

    Parameters
    ----------
    model : Interface or TwoBody
        The nonlinear model.
    x : (..., 13) or (..., 26) array
        States; for two bodies the pose is the one relative to the target.

    Returns
    -------
    position : (..., 3) array, m
    quaternion : (..., 4) array
    """
    if isinstance(model, TwoBody):
        from .twobody import relative_pose

        x = np.asarray(x, dtype=float)
        rho, q = relative_pose(tuple(x[..., i] for i in range(26)))  # the pose only: no rates
        return np.stack(rho, axis=-1), np.stack(q, axis=-1)
    return x[..., :3], x[..., 6:10]


def csv_header(n_states: int = 13) -> list[str]:
    """Column names with units: ``time_s, x_m, ..., qw, omega_z_rad_s``.

    Parameters
    ----------
    n_states : int
        13 (one body) or 26 (``chaser_x_m ... target_omega_z_rad_s``).
    """
    names, units = ((TWO_BODY_STATE_NAMES, TWO_BODY_STATE_UNITS) if n_states == 26
                    else (STATE_NAMES, STATE_UNITS))
    return ["time_s"] + [column_name(n, u) for n, u in zip(names, units, strict=True)]


def write_csv(traj: Trajectory, path) -> Path:
    """Write one row per sample: time and the states, units in the header.

    Parameters
    ----------
    traj : Trajectory
        What :func:`simulate` returned (13 or 26 states).
    path : str or Path
        CSV file to write (written to a ``.part`` file first, then renamed).

    Returns
    -------
    Path
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    with tmp.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(csv_header(traj.x.shape[1]))
        for ti, xi in zip(traj.t, traj.x, strict=True):
            w.writerow([f"{ti:.9g}"] + [f"{v:.17g}" for v in xi])
    tmp.replace(path)
    return path
