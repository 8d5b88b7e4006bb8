"""Build every controller a design declares: ``synthesize(design) -> ControllerSet``.

Always LQR, continuous and discrete; LQI (both) when ``[control.lqi]`` is present; the
linear MPC (:func:`fpcontrol.controllers.mpc.build_mpc`) when ``[control.mpc]`` is present
and the NMPC (:func:`fpcontrol.controllers.nmpc.build_nmpc`) when ``[control.nmpc]`` is. A
declared controller skipped on request (``mpc=False``, ``nmpc=False``) leaves a note in
:attr:`ControllerSet.notes`.

Checks made here because they need the plant (one-line :class:`SynthesisError`, a
:class:`~fpcontrol.errors.DesignError`, naming file and key):

* ``[control] sample_time_s`` must be finite, positive and at most
  ``2π / (SAMPLES_PER_PERIOD · ω_max)`` — at least :data:`SAMPLES_PER_PERIOD` samples per
  period of the fastest plant mode (the Nyquist bound ``π / ω_max`` is the absolute limit;
  this is five times stricter, what a ZOH design with a tenth-period delay tolerates);
* R positive definite, Q positive semidefinite;
* (A, B) stabilizable, (A, Q^½) without unweighted boundary modes, and (A, C) detectable
  when the design declares the legacy ``[sensors] outputs``;
* with ``[[sensors]]``: the estimator's error-state model and, when every boundary mode is
  observable, its steady-state Kalman filter (:mod:`fpcontrol.controllers.estimators`);
  with ``[requirements] feedback = "output"`` an unobservable mode is an error naming it.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .._display import Display, displayed
from ..design.control import ReferenceSettings
from .base import SynthesisError
from .checks import check_detectable
from .lqr import LQRController, LQRSettings, lqi, lqr
from .weights import Weights, weight_matrices

__all__ = [
    "ControllerSet",
    "synthesize",
    "check_sample_time",
    "reference_state",
    "design_label",
    "SAMPLES_PER_PERIOD",
]

#: Fewest samples per period of the fastest plant mode accepted for ``sample_time_s``.
SAMPLES_PER_PERIOD = 10


@displayed
@dataclass
class ControllerSet:
    """The controllers synthesized for one design, on one plant.

    Parameters
    ----------
    design : Design
        The design they were synthesized for.
    plant : LinearPlant
        The plant the controllers were designed on (with its discrete model).
    weights : Weights
        Q, R and the scales used.
    controllers : dict of str to controller
        ``"lqr"``, ``"dlqr"``, and when declared ``"lqi"``, ``"dlqi"``, ``"mpc"``, ``"nmpc"``;
        each has ``reset()`` and ``step(x, reference) -> StepResult``.
    reference : (n,) array
        The commanded state deviation from ``[control.reference]`` (m, rad; zero rates).
    notes : list of str
        What was skipped and why.
    estimator : EstimatorModel or None
        The error-state model of the design's ``[[sensors]]`` and ``[estimator]``
        (:mod:`fpcontrol.controllers.estimators`); None without sensor models.
    kalman : SteadyStateKF or None
        Its steady-state filter (the LQG loop's estimator); None when unobservable.
    unobservable : tuple of Mode
        The boundary modes the sensors do not see (PBH); a design with
        ``[requirements] feedback = "output"`` is refused when there is any.
    """

    design: object
    plant: object
    weights: Weights
    controllers: dict = field(default_factory=dict)
    reference: np.ndarray = field(default_factory=lambda: np.zeros(12))
    notes: list = field(default_factory=list)
    estimator: object | None = None
    kalman: object | None = None
    unobservable: tuple = ()

    def __getitem__(self, name: str):
        try:
            return self.controllers[name]
        except KeyError:
            raise KeyError(f"no controller {name!r}; this set has {', '.join(self.controllers)}") from None

    def __contains__(self, name: str) -> bool:
        return name in self.controllers

    def __iter__(self):
        return iter(self.controllers)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.controllers)

    @property
    def lqr(self) -> LQRController:
        return self.controllers["lqr"]

    @property
    def dlqr(self) -> LQRController:
        return self.controllers["dlqr"]

    @property
    def lqi(self) -> LQRController | None:
        return self.controllers.get("lqi")

    @property
    def dlqi(self) -> LQRController | None:
        return self.controllers.get("dlqi")

    @property
    def mpc(self):
        return self.controllers.get("mpc")

    @property
    def nmpc(self):
        return self.controllers.get("nmpc")

    def _display(self):
        name = getattr(self.design, "name", "?")
        return Display("ControllerSet", [f"design {name!r}", ", ".join(self.controllers) or "empty"],
                       [("design", name)] + [(k, repr(c)) for k, c in self.controllers.items()]
                       + [("note", n) for n in self.notes])


def design_label(design) -> str:
    """The prefix of error messages: the design file, or the in-code design's name.

    Parameters
    ----------
    design : Design
        A loaded design (``source`` set) or one built in code (``name``).
    """
    src = getattr(design, "source", None)
    return str(src) if src is not None else f"design {getattr(design, 'name', 'design')!r}"


def check_sample_time(sample_time, plant, *, where: str = "design") -> float:
    """Validate ``[control] sample_time_s`` against the plant's fastest mode.

    Parameters
    ----------
    sample_time : float or None
        s.
    plant : LinearPlant
    where : str
        Error prefix.

    Returns
    -------
    float
        The sample time, s.

    Raises
    ------
    SynthesisError
        Missing, not finite, not positive, or longer than
        ``2π / (SAMPLES_PER_PERIOD · ω_max)``.
    """
    key = f"{where}: [control] sample_time_s"
    if sample_time is None:
        raise SynthesisError(f"{key} is required: the discrete controllers need a sample time (s)")
    if isinstance(sample_time, bool) or not isinstance(sample_time, int | float | np.floating):
        raise SynthesisError(f"{key} = {sample_time!r} must be a number of seconds")
    dt = float(sample_time)
    if not math.isfinite(dt) or dt <= 0.0:
        raise SynthesisError(f"{key} = {dt!r} must be finite and > 0")
    wmax = float(np.max(np.abs(plant.eigenvalues))) if plant.A.size else 0.0
    if wmax > 0.0:
        limit = 2.0 * math.pi / (SAMPLES_PER_PERIOD * wmax)
        if dt > limit:
            raise SynthesisError(
                f"{key} = {dt:g} is too long for the fastest plant mode ({wmax:.4g} rad/s, period "
                f"{2 * math.pi / wmax:.4g} s): it must be <= {limit:.4g} s ({SAMPLES_PER_PERIOD} "
                f"samples per period; the Nyquist limit pi/omega_max is {math.pi / wmax:.4g} s)"
            )
    return dt


def reference_state(states, reference: ReferenceSettings | None) -> np.ndarray:
    """Commanded state deviation from ``[control.reference]``.

    Parameters
    ----------
    states : sequence of str
        Plant state names.
    reference : ReferenceSettings or None
        Offset (m) and rotation vector (rad) from the equilibrium.

    Returns
    -------
    (n,) array
        Positions and angles set, rates zero.
    """
    states = list(states)
    r = np.zeros(len(states))
    if reference is None:
        return r
    for name, value in zip(("x", "y", "z"), reference.offset, strict=True):
        if name in states:
            r[states.index(name)] = value
    for name, value in zip(("theta_x", "theta_y", "theta_z"), reference.rotation, strict=True):
        if name in states:
            r[states.index(name)] = value
    return r


def synthesize(design, plant=None, *, method: str | None = None, mpc: bool = True,
               nmpc: bool = True) -> ControllerSet:
    """Build every controller the design declares.

    Parameters
    ----------
    design : Design
        A loaded design (or one built with :meth:`Design.from_interface`).
    plant : LinearPlant, optional
        The plant to design on; :func:`~fpcontrol.plant.linearization.linearize` of the design (about
        its equilibrium, gravity included) by default. A plant without a discrete model is
        discretized at the design's sample time.
    method : {None, "slycot", "scipy"}, keyword-only
        Riccati solver (see :func:`~fpcontrol.controllers.lqr.lqr`).
    mpc, nmpc : bool, keyword-only
        Build the MPC / NMPC when declared (False skips them, with a note).

    Returns
    -------
    ControllerSet

    Raises
    ------
    SynthesisError
        One line naming file and key: a bad sample time, no actuators, R not positive
        definite, uncontrollable / undetectable modes (with the ``drop_states`` fix), a
        failed Riccati solve or an unstable closed loop.
    """
    import control

    from ..plant.linearization import linearize

    where = design_label(design)
    settings = design.control
    interface = design.interface
    sample_time = design.sample_time if design.sample_time is not None else settings.sample_time
    if plant is None:
        plant = linearize(design, sample_time=None)
    dt = check_sample_time(sample_time, plant, where=where)
    if plant.discrete is None or not np.isclose(float(plant.discrete.dt), dt, rtol=1e-12, atol=0.0):
        discrete = control.c2d(plant.continuous, dt, method="zoh", name=f"{plant.continuous.name}_zoh")
        plant = dataclasses.replace(plant, discrete=discrete)
    if plant.convention != "physical":
        raise SynthesisError(f"{where}: controllers are designed on the 'physical' linear plant, not "
                             f"{plant.convention!r}")
    if not plant.inputs:
        raise SynthesisError(f"{where}: [actuators] the design declares no actuators: controllers need "
                             "force_limit_N, torque_limit_N_m or an electromagnet current_limit_A")
    # every input of the model flown: the chaser's, the target's coils and thrusters
    limits = np.asarray(getattr(design, "model", interface).input_limits, dtype=float)
    for name, value in settings.weights.input.items():
        if not (math.isfinite(value) and value > 0.0):
            raise SynthesisError(
                f"{where}: [control.weights] input.{name} = {value!r} must be finite and > 0 "
                "(R must be positive definite)"
            )
    weights = weight_matrices(plant.states, plant.inputs, limits, settings.weights,
                              where=f"{where}: [control.weights]")
    keep = np.array([s not in weights.dropped for s in plant.states])
    legacy = design.sensors.state_selection if design.sensors is not None else None
    if legacy is not None:
        C = plant.C[:, keep]
        A = plant.A[np.ix_(keep, keep)]
        kept = [s for s, k in zip(plant.states, keep, strict=True) if k]
        if C.size:
            C = C[np.abs(C).sum(axis=1) > 0]
        check_detectable(
            A, C, kept, state_scale=weights.state_scale, where=where,
            seen_by=f"[sensors] outputs {list(legacy)}",
            fix="measure one of them, or drop a decoupled mode with [control.weights] drop_states",
        )
    estimator = kalman = None
    unobservable: tuple = ()
    if design.sensors is not None and not design.sensors.legacy:
        from .estimators import check_observable, estimator_model, steady_state_kf, unobservable_of

        estimator = estimator_model(plant, design.sensors, design.estimator, interface, sample_time=dt)
        unobservable = tuple(unobservable_of(estimator))
        if getattr(design, "feedback", "state") == "output":
            check_observable(estimator, where=where)
        if not unobservable:
            kalman = steady_state_kf(estimator, where=where)
    emulated = LQRSettings(discrete=False, method=method, sample_time=dt, input_limits=limits)
    sampled = LQRSettings(discrete=True, method=method, input_limits=limits)
    out = ControllerSet(design=design, plant=plant, weights=weights,
                        reference=reference_state(plant.states, settings.reference),
                        estimator=estimator, kalman=kalman, unobservable=unobservable)
    out.controllers["lqr"] = lqr(plant, emulated, weights, where=where)
    out.controllers["dlqr"] = lqr(plant, sampled, weights, where=where)
    if settings.lqi is not None:
        out.controllers["lqi"] = lqi(plant, settings.lqi, weights, lqr_settings=emulated, where=where)
        out.controllers["dlqi"] = lqi(plant, settings.lqi, weights, lqr_settings=sampled, where=where)
    if settings.mpc is not None:
        if not mpc:
            out.notes.append("linear MPC skipped on request")
        else:
            from .mpc import build_mpc

            # the fallback gain on the kept states (dropped columns are zero)
            k_kept = out.controllers["dlqr"].K[:, keep]
            out.controllers["mpc"] = build_mpc(plant, settings.mpc, weights, interface=interface,
                                               fallback_gain=k_kept, input_limits=limits)
    if settings.nmpc is not None:
        if not nmpc:
            out.notes.append("nonlinear MPC skipped on request")
        else:
            from .nmpc import build_nmpc

            out.controllers["nmpc"] = build_nmpc(design, settings.nmpc, weights,
                                                 terminal_weight=out.controllers["dlqr"].P,
                                                 mpc_settings=settings.mpc)
    return out
