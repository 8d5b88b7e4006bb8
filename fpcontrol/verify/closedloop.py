"""Sampled-data closed loop: a controller flown against the nonlinear image model.

The loop, per sample ``k`` (period ``T``, the controller's sample time):

1. the sensor reads the 12-state deviation from the equilibrium of the *true* state, plus
   white Gaussian noise;
2. the controller (LQR, LQI, linear MPC or NMPC, through :func:`as_policy`) returns an
   input deviation; a computation delay of ``d`` samples applies it from sample ``k + d``
   (zero input before);
3. the actuators saturate it at their limits and hold it (zero-order hold) over
   ``[kT, (k+1)T)`` while the **nonlinear** image model is integrated, with constant
   disturbance force (inertial, N) and torque (body, N·m) added;
4. the run stops when the body loses pinning — a magnet closer to a superconductor than
   ``contact_gap`` (``"contact"``), farther than ``escape_distance`` from its field-cooled
   position (``"escaped"``), or a non-finite state — and keeps what came before. Lost
   pinning is a status, never a NaN.

Integrators
-----------
``"dop853"`` (single runs): :func:`scipy.integrate.solve_ivp` DOP853 per ZOH interval on the
CasADi Function of the model (:class:`fpcontrol.plant.simulation.EventIntegrator`, as the
open-loop simulator), ``rtol=1e-10``, ``atol=1e-13`` by default, terminal events for contact
and escape.

``"rk4"`` (batches, Monte Carlo): classical fixed-step RK4 with ``substeps`` steps per
sample, vectorized over runs with per-run parameters (:func:`fpcontrol.plant.batch.stack_interfaces`).
On the Table I design at T = 1 ms (fastest mode 146 rad/s, ``ωT = 0.15``) one substep
agrees with DOP853 (rtol 1e-10) to 3e-6 of the largest position deviation over a 2 s LQR
run (0.15 nm on a 0.05 mm step; 2e-9 rad in attitude); ``tests/test_closedloop.py`` bounds
it at 1e-5 and checks the fourth-order convergence with two substeps.

The linear model's prediction (same controller, delay and saturation, ZOH-discretized
plant, no noise) comes with every single run for comparison.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum

import numpy as np

from .._display import Display, displayed
from ..controllers.status import SolveStatus
from ..errors import SimulationError, SolverStatusError
from ..plant.batch import BatchGeometry, stack_interfaces
from ..plant.interface import Interface
from ..plant.rotations import compose_rotation_vector, small_rotation
from ..plant.simulation import EventIntegrator, image_interface, n_states
from ..plant.twobody import TwoBody, TwoBodyEquilibrium, absolute_states, relative_states
from .metrics import MetricAccumulator, Metrics

__all__ = [
    "RunStatus",
    "Scenario",
    "ClosedLoopResult",
    "Policy",
    "as_policy",
    "simulate_closed_loop",
    "simulate_batch",
    "BatchResult",
    "deviation_from_state",
    "state_from_deviation",
    "loss_thresholds",
    "loop_equilibrium",
    "rk4_substeps",
    "INTEGRATORS",
]

#: Integrators of the nonlinear model.
INTEGRATORS = ("dop853", "rk4")
#: Largest ``|λ|max h`` of an RK4 step chosen by :func:`rk4_substeps` (``|λ|max`` the
#: fastest eigenvalue modulus of the open-loop plant, ``h`` the step). Measured against
#: DOP853 at rtol 1e-12 over the nominal 2 s LQR runs (``benchmarks/bench_nominal.py``,
#: ``tests/test_closedloop.py``): at ``|λ|h`` = 0.073 (Table I, 2 steps per 1 ms sample) the
#: largest position error is 1.8e-7 of the largest position deviation, at 0.085 (lab, 2
#: steps) 3.4e-7; one step (0.146 / 0.169) gives 2.9e-6 / 5.5e-6; RK4's error falls as
#: ``(|λ|h)^4``. At this bound the error stays below 1e-6 of the motion.
RK4_MAX_STEP_EIGENVALUE = 0.09


class RunStatus(str, Enum):  # noqa: UP042 - str mixin: JSON-friendly values
    """How a closed-loop run ended."""

    COMPLETED = "completed"
    LOST_PINNING = "lost_pinning"


@dataclass(frozen=True)
class Scenario:
    """What one closed-loop run does.

    Attributes
    ----------
    duration : float, s
    x0 : (13,) or (26,) array
        Initial nonlinear state ``[r (m), v (m/s), q (xyzw), ω (rad/s, body)]`` (for a
        free target the chaser's then the target's, :mod:`fpcontrol.plant.twobody`).
    reference : (12,) array
        Commanded deviation from the equilibrium (m, m/s, rad, rad/s).
    delay_samples : int
        Computation delay in samples.
    noise_std : (12,) array
        Sensor-noise standard deviation per deviation state (SI); zero: no noise.
    disturbance_force : (3,) array, N
        Constant force on the (chaser's) centre of mass, inertial frame.
    disturbance_torque : (3,) array, N·m
        Constant torque on the chaser, body frame.
    saturate : bool
        Clip the applied inputs at the actuator limits.
    seed : int
        Seed of the sensor noise.
    """

    duration: float
    x0: np.ndarray
    reference: np.ndarray = field(default_factory=lambda: np.zeros(12))
    delay_samples: int = 0
    noise_std: np.ndarray = field(default_factory=lambda: np.zeros(12))
    disturbance_force: np.ndarray = field(default_factory=lambda: np.zeros(3))
    disturbance_torque: np.ndarray = field(default_factory=lambda: np.zeros(3))
    saturate: bool = True
    seed: int = 0

    def __post_init__(self):
        if not (np.isfinite(self.duration) and self.duration > 0):
            raise SimulationError(f"Scenario duration = {self.duration!r} s must be finite and > 0")
        x0_size = 26 if np.size(self.x0) == 26 else 13
        for name, n in (("x0", x0_size), ("reference", 12), ("noise_std", 12),
                        ("disturbance_force", 3), ("disturbance_torque", 3)):
            v = np.asarray(getattr(self, name), dtype=float).reshape(-1)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                what = "13 (or 26 for a free target)" if name == "x0" else n
                raise SimulationError(f"Scenario {name} must be {what} finite numbers, got {v.tolist()}")
            object.__setattr__(self, name, v)
        if np.any(self.noise_std < 0):
            raise SimulationError("Scenario noise_std must be >= 0")
        if isinstance(self.delay_samples, bool) or int(self.delay_samples) != self.delay_samples \
                or self.delay_samples < 0:
            raise SimulationError(f"Scenario delay_samples = {self.delay_samples!r} must be an integer >= 0")


# ---------------------------------------------------------------------------- state maps
def deviation_from_state(x, equilibrium) -> np.ndarray:
    """12-state deviation ``[δr, δv, δθ, δω]`` of nonlinear states ``x (..., 13)``.

    ``δθ`` is the body-axis rotation vector with ``q = q_e ⊗ exp(δθ/2)`` (the convention of
    :mod:`fpcontrol.plant.linearization`), taken on the short way round.

    Parameters
    ----------
    x : (..., 13) or (..., 26) array
        Nonlinear states ``[r (m), v (m/s), q (xyzw), omega (rad/s)]``; states of two
        bodies give the deviation of the chaser relative to the target from the relative
        equilibrium (:func:`fpcontrol.plant.twobody.relative_states`).
    equilibrium : Equilibrium or TwoBodyEquilibrium
        The pose the deviation is taken from (for two bodies its relative pose).
    """
    x = np.asarray(x, dtype=float)
    if x.shape[-1] == 26:
        x = relative_states(x)
    equilibrium = getattr(equilibrium, "relative", equilibrium)
    dth = small_rotation(x[..., 6:10], equilibrium.quaternion)
    return np.concatenate([x[..., 0:3] - equilibrium.position, x[..., 3:6], dth, x[..., 10:13]],
                          axis=-1)


def state_from_deviation(dx, equilibrium) -> np.ndarray:
    """Nonlinear 13-state of a deviation ``dx (12,)`` (inverse of :func:`deviation_from_state`).

    Parameters
    ----------
    dx : (12,) array
        Deviation ``[δr (m), δv (m/s), δθ (rad), δω (rad/s)]``.
    equilibrium : Equilibrium or TwoBodyEquilibrium
        The pose the deviation is taken from. About a
        :class:`~fpcontrol.plant.twobody.TwoBodyEquilibrium` the deviation is the chaser's
        relative to the target, and the result is the 26-state with the target at rest at
        its equilibrium.
    """
    dx = np.asarray(dx, dtype=float).reshape(12)
    rel = getattr(equilibrium, "relative", equilibrium)
    q = compose_rotation_vector(rel.quaternion, dx[6:9])
    x = np.concatenate([rel.position + dx[0:3], dx[3:6], q, dx[9:12]])
    if isinstance(equilibrium, TwoBodyEquilibrium):
        return absolute_states(x, equilibrium.target_state)
    return x


def loop_equilibrium(plant):
    """What the loop measures deviations from: the plant's equilibrium, or for a free target
    its :class:`~fpcontrol.plant.twobody.TwoBodyEquilibrium` (relative pose and target).

    Parameters
    ----------
    plant : LinearPlant
        The controller's linear plant.
    """
    return getattr(plant, "two_body_equilibrium", None) or plant.equilibrium


def _chaser_relative(X):
    """The states the metrics read: the chaser's own (13), or relative to the target."""
    return relative_states(X) if X.shape[-1] == 26 else X


# ---------------------------------------------------------------------------- policies
class Policy:
    """A controller seen by the loop: ``reset(n)``, then ``step(dx, x, ref)`` each sample.

    ``dx`` is the measured deviation ``(n, 12)``, ``x`` the matching measured nonlinear
    state ``(n, 13)``; ``step`` returns ``(u (n, m), fallback (n,), failed (n,))``.
    ``batched`` policies accept any ``n``; the others only ``n = 1``.
    """

    name = "policy"
    batched = False
    sample_time: float | None = None

    def reset(self, n: int = 1) -> None:  # pragma: no cover - interface
        raise NotImplementedError

    def step(self, dx, x, reference):  # pragma: no cover - interface
        raise NotImplementedError


class _GainPolicy(Policy):
    """``u = N_u r − K (x − r) − K_I z`` for a batch, with the integrators of
    :class:`~fpcontrol.controllers.lqr.LQRController` (held while any input saturates)."""

    batched = True

    def __init__(self, K, *, K_i=None, integrated_index=(), feedforward=None, limits=None,
                 saturate=False, sample_time=None, name="gain"):
        self.K = np.asarray(K, dtype=float)
        m, n = self.K.shape
        self.K_i = np.zeros((m, 0)) if K_i is None else np.asarray(K_i, dtype=float).reshape(m, -1)
        self.idx = np.asarray(integrated_index, dtype=int)
        self.Nu = np.zeros((m, n)) if feedforward is None else np.asarray(feedforward, dtype=float)
        self.limits = np.full(m, np.inf) if limits is None else np.asarray(limits, dtype=float)
        self.saturate = bool(saturate)
        self.sample_time = sample_time
        self.name = name
        self.z = np.zeros((1, self.idx.size))
        self.unclipped = None  # the last step's law before clipping (effort is judged on it)

    def reset(self, n: int = 1) -> None:
        self.z = np.zeros((n, self.idx.size))
        self.unclipped = None

    def step(self, dx, x, reference):
        r = np.broadcast_to(reference, dx.shape)
        u = r @ self.Nu.T - (dx - r) @ self.K.T - self.z @ self.K_i.T
        self.unclipped = u
        sat = np.zeros(dx.shape[0], dtype=bool)
        if self.saturate:
            uc = np.clip(u, -self.limits, self.limits)
            sat = np.any(uc != u, axis=1)
            u = uc
        if self.idx.size:
            self.z = self.z + np.where(sat[:, None], 0.0,
                                       float(self.sample_time) * (dx[:, self.idx] - r[:, self.idx]))
        none = np.zeros(dx.shape[0], dtype=bool)
        return u, none, none


class _StepPolicy(Policy):
    """Any object with ``reset()`` and ``step(x, reference) -> StepResult`` (one run).

    A step is a fallback when the result says so, and a solver failure when its status is
    not ok without a fallback (the controller applied an input its solver did not
    produce). A result whose ``status`` is not a
    :class:`~fpcontrol.controllers.status.SolveStatus` stops the run with
    :class:`~fpcontrol.errors.SolverStatusError`: an unmapped status is never counted as a
    success or a failure by guesswork.
    """

    def __init__(self, controller, *, full_state: bool):
        self.c = controller
        self.full_state = full_state
        self.name = getattr(controller, "name", type(controller).__name__)
        self.sample_time = getattr(controller, "sample_time", None)
        self.statuses: list[SolveStatus] = []
        self.unclipped = None  # the controller's law before saturation, where it reports one

    def reset(self, n: int = 1) -> None:
        if n != 1:
            raise SimulationError(f"controller {self.name!r} steps one run at a time, not {n}")
        if hasattr(self.c, "reset"):
            self.c.reset()
        self.statuses = []
        self.unclipped = None

    def step(self, dx, x, reference):
        res = self.c.step(x[0] if self.full_state else dx[0], reference)
        status = getattr(res, "status", None)
        if not isinstance(status, SolveStatus):
            raise SolverStatusError(
                f"controller {self.name!r} returned step status {status!r}, not a SolveStatus: "
                "its step must return a StepResult whose status went through the solver's table "
                "in fpcontrol.controllers.status")
        u = np.asarray(res.u, dtype=float).reshape(1, -1)
        if not np.all(np.isfinite(u)):
            raise SimulationError(
                f"controller {self.name!r} returned a non-finite input {u.ravel().tolist()}")
        self.statuses.append(status)
        law = getattr(self.c, "unclipped", None)  # e.g. a C LQR library's law before saturation
        self.unclipped = None if law is None else np.asarray(law, dtype=float).reshape(1, -1)
        fb = bool(res.fallback)
        failed = not fb and not status.ok
        return u, np.array([fb]), np.array([failed])


def as_policy(controller, *, full_state: bool | None = None, batched: bool | None = None) -> Policy:
    """Wrap a controller for the loop.

    Parameters
    ----------
    controller : Policy, LQRController, MPC, NMPC, object with ``step``, or (m, 12) array
        A gain matrix means ``u = −K dx``. An LQR/LQI controller (``K``, ``K_i``,
        ``feedforward``, ``integrated``) becomes a batched gain law with the same
        integrator and saturation logic as its own ``step``; anything else with a
        ``step(x, reference)`` method is called one run at a time.
    full_state : bool, optional
        Give ``step`` the 13-element nonlinear state instead of the 12-state deviation.
        Default: True for controllers that declare ``accepts_full_state`` or are the
        nonlinear MPC, False otherwise.
    batched : bool, optional
        Force the one-run-at-a-time path (``False``) for an LQR controller.

    Returns
    -------
    Policy
    """
    if isinstance(controller, Policy):
        return controller
    if isinstance(controller, np.ndarray) or isinstance(controller, list | tuple):
        K = np.asarray(controller, dtype=float)
        if K.ndim != 2 or K.shape[1] != 12:
            raise SimulationError(f"a gain matrix must have shape (m, 12), got {K.shape}")
        return _GainPolicy(K)
    is_lqr = all(hasattr(controller, a) for a in ("K", "K_i", "feedforward", "integrated", "states"))
    if is_lqr and batched is not False:
        states = list(controller.states)
        return _GainPolicy(
            controller.K, K_i=controller.K_i,
            integrated_index=[states.index(s) for s in controller.integrated],
            feedforward=controller.feedforward, limits=controller.input_limits,
            saturate=getattr(controller, "saturate", False), sample_time=controller.sample_time,
            name=controller.name,
        )
    if not hasattr(controller, "step"):
        raise SimulationError(f"{type(controller).__name__} is not a controller: it needs step(x, reference)")
    if full_state is None:
        full_state = bool(getattr(controller, "accepts_full_state", False)) or \
            type(controller).__name__ == "NonlinearMPC"
    return _StepPolicy(controller, full_state=full_state)


# ---------------------------------------------------------------------------- loss of pinning
def loss_thresholds(interface: Interface, *, contact_gap=None, escape_distance=None):
    """Default ``(contact_gap, escape_distance)``, m: 5 % and 5× the smallest field-cooling gap.

    Parameters
    ----------
    interface : Interface
        The image model (its field-cooling gaps set the defaults).
    contact_gap : float, m, optional
        Override of the gap below which the run counts as contact.
    escape_distance : float, m, optional
        Override of the excursion beyond which the run counts as escaped.

    The escape distance is that of :func:`fpcontrol.plant.simulation.simulate`.
    """
    interface = image_interface(interface)
    g0 = float(interface.gaps(interface.fc_position, interface.fc_quaternion).min())
    return (0.05 * g0 if contact_gap is None else float(contact_gap),
            5.0 * g0 if escape_distance is None else float(escape_distance))


# ---------------------------------------------------------------------------- results
@displayed
@dataclass(frozen=True)
class ClosedLoopResult:
    """One closed-loop run on the nonlinear model, with the linear prediction.

    Attributes
    ----------
    t : (N+1,) array, s
        Sample times reached (fewer than planned when pinning was lost).
    x : (N+1, 13) array
        True nonlinear state at the samples.
    dx : (N+1, 12) array
        True deviation from the equilibrium (m, m/s, rad, rad/s).
    u : (N, m) array
        Applied (delayed, saturated) inputs held over each interval, input units.
    u_command : (N, m) array
        Controller outputs at each sample.
    gap : (N+1,) array, m
        Smallest magnet-to-superconductor gap.
    status : RunStatus
    lost_reason : str
        ``""``, ``"contact"``, ``"escaped"`` or ``"non-finite"``.
    message : str
    metrics : Metrics
    linear_t, linear_dx, linear_u : arrays
        The linear model's prediction over the full duration (same controller and delay).
    controller_statuses : list of SolveStatus
        Status of every controller step of a one-run-at-a-time controller (MPC, NMPC);
        empty for a batched gain law.
    integrator : str
        What integrated the model and with which tolerance or step.
    estimation : EstimationHistory or None
        With output feedback: the estimation errors, their 1-sigma bounds, NEES and NIS
        over time (:class:`~fpcontrol.verify.estimation.EstimationHistory`).
    reference : (12,) array
        The commanded deviation of the run.
    wall_time_s : float
        Wall time of the run, s.
    """

    t: np.ndarray
    x: np.ndarray
    dx: np.ndarray
    u: np.ndarray
    u_command: np.ndarray
    gap: np.ndarray
    status: RunStatus
    lost_reason: str
    message: str
    metrics: Metrics
    linear_t: np.ndarray
    linear_dx: np.ndarray
    linear_u: np.ndarray
    controller_statuses: list
    integrator: str
    reference: np.ndarray
    wall_time_s: float = 0.0
    estimation: object | None = None

    @property
    def lost_pinning(self) -> bool:
        return self.status is RunStatus.LOST_PINNING

    def linear_error(self) -> float:
        """Largest position difference nonlinear − linear over the common samples, m."""
        n = min(len(self.t), len(self.linear_t))
        return float(np.max(np.abs(self.dx[:n, 0:3] - self.linear_dx[:n, 0:3])))

    def _display(self):
        m = self.metrics
        end = self.status.value + (f" ({self.lost_reason})" if self.lost_reason else "")
        return Display("ClosedLoopResult", [f"{len(self.t)} samples", f"{self.t[-1]:g} s", end,
                                            f"overshoot {m.overshoot_pct:.3g} %",
                                            f"min gap {m.min_gap_mm:.4g} mm"], [
            ("samples", len(self.t)), ("duration (s)", float(self.t[-1])), ("status", end),
            ("settling time (s)", float(m.settling_time_s)), ("overshoot (%)", float(m.overshoot_pct)),
            ("peak error (mm)", float(m.peak_error_mm)), ("min gap (mm)", float(m.min_gap_mm)),
            ("max effort (%)", float(m.max_effort_pct)), ("saturated samples (%)", float(m.saturated_pct)),
            ("integrator", self.integrator), ("wall time (s)", float(self.wall_time_s)),
        ])


@dataclass(frozen=True)
class BatchResult:
    """Metrics of a batch of runs (no histories).

    Attributes
    ----------
    metrics : list of Metrics
    final_state : (n, 13) or (n, 26) array
        State at the end of each run (at the loss for lost runs).
    integrator : str
    wall_time_s : float
    trace : dict or None
        With ``trace_every``: ``"t"`` (K,) sample times (s), ``"dx"`` (n, K, 12) deviations
        from the equilibrium (SI) and ``"gap"`` (n, K) smallest gaps (m) every
        ``trace_every`` samples; NaN after a run lost pinning.
    kernel : str
        ``"compiled"`` (the fused numba kernel) or ``"numpy"`` (the reference loop).
    nees : (n, N) array or None
        With an estimator and ``keep_nees``: the NEES of every run at every sample.
    """

    metrics: list
    final_state: np.ndarray
    integrator: str
    wall_time_s: float
    trace: dict | None = None
    kernel: str = "numpy"
    nees: np.ndarray | None = None


# ---------------------------------------------------------------------------- steppers
class _RK4:
    """Fixed-step RK4 over one ZOH interval, vectorized over runs (disturbances act on the
    chaser: the one body, or the first of two)."""

    def __init__(self, stacked: Interface, masses, inertias, dist_force, dist_torque, h, substeps):
        self.itf = stacked
        self.h = h / substeps
        self.substeps = substeps
        n = masses.shape[0]
        self.acc = np.zeros((n, n_states(stacked)))
        # unit scalar parts of the quaternions: a lost run's state is replaced by rest
        self.qw = [9, 22] if isinstance(stacked, TwoBody) else [9]
        self.acc[:, 3:6] = dist_force / masses[:, None]
        self.acc[:, 10:13] = np.einsum("nij,nj->ni", np.linalg.inv(inertias), dist_torque)
        self.any_dist = bool(np.any(self.acc))

    def f(self, X, Uc):
        d = np.stack(self.itf.rhs(tuple(X.T), Uc), axis=1)
        return d + self.acc if self.any_dist else d

    def advance(self, X, U):
        Uc = tuple(U.T)
        h = self.h
        bad = np.zeros(X.shape[0], dtype=bool)
        with np.errstate(all="ignore"):
            for _ in range(self.substeps):
                k1 = self.f(X, Uc)
                k2 = self.f(X + 0.5 * h * k1, Uc)
                k3 = self.f(X + 0.5 * h * k2, Uc)
                k4 = self.f(X + h * k3, Uc)
                X = X + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
                bad |= ~np.all(np.isfinite(X), axis=1)
                X = np.where(bad[:, None], 0.0, X)
                for j in self.qw:
                    X[bad, j] = 1.0
        return X, bad


class _DOP853:
    """DOP853 per ZOH interval (one run), terminal contact and escape events."""

    def __init__(self, interface, dist_force, dist_torque, h, rtol, atol, contact_gap, escape):
        acc = np.zeros(n_states(interface))
        body = image_interface(interface).body
        acc[3:6] = np.asarray(dist_force) / body.mass
        acc[10:13] = np.linalg.solve(body.inertia, np.asarray(dist_torque))
        self.integrator = EventIntegrator(interface, rtol=rtol, atol=atol, method="DOP853",
                                          contact_gap=contact_gap, escape_distance=escape,
                                          extra_rate=acc)
        self.h = h
        self.event = ""
        self.t_event = None

    def advance(self, X, U, t0):
        seg = self.integrator.integrate(X[0], (t0, t0 + self.h), U[0])
        if seg.status in ("contact", "escaped"):
            self.event = seg.status
            self.t_event = seg.t_event
            return X, np.array([True])
        if seg.status != "completed" or not np.all(np.isfinite(seg.x_final)):
            self.event = "non-finite"
            self.t_event = t0
            return X, np.array([True])
        return seg.x_final[None, :], np.array([False])


# ---------------------------------------------------------------------------- the loop
@dataclass(frozen=True)
class _Stepper:
    """Advances the runs over one ZOH interval: ``advance(X, U, t0) -> (X_next, bad)``;
    ``loss(i) -> (reason, t)`` says why and when the integrator lost run ``i`` (None: it
    only detects non-finite states, at the end of the sample)."""

    advance: Callable
    loss: Callable | None = None


@dataclass(frozen=True)
class _LoopSetup:
    """Everything a closed loop flies that does not change during it (one run or a group)."""

    policy: Policy
    stepper: _Stepper
    geometry: BatchGeometry
    equilibrium: object
    reference: np.ndarray  # (12,) commanded deviation
    n_steps: int
    dt: float  # s
    delay: int  # samples
    limits: np.ndarray  # (m,) input limits, input units
    saturate: bool
    noise_std: np.ndarray  # (12,) SI
    contact_gap: float  # m
    escape: float  # m
    observer: object | None = None  # sensors + estimator (output feedback), or None


def _loop(setup: _LoopSetup, X0, noise_rngs, acc: MetricAccumulator, *, history: bool,
          progress=None, trace=None):
    policy, stepper, geometry, equilibrium = setup.policy, setup.stepper, setup.geometry, setup.equilibrium
    reference, n_steps, dt, delay = setup.reference, setup.n_steps, setup.dt, setup.delay
    limits, saturate, noise_std = setup.limits, setup.saturate, setup.noise_std
    contact_gap, escape = setup.contact_gap, setup.escape
    n, m = X0.shape[0], limits.size
    X = X0.copy()
    lost = np.zeros(n, dtype=bool)
    reason = np.array([""] * n, dtype=object)
    messages = np.array([""] * n, dtype=object)
    buf = np.zeros((delay + 1, n, m))
    hist = None
    if history:
        hist = {"x": [X.copy()], "u": [], "uc": [], "gap": []}
    observer = setup.observer
    noise_on = bool(np.any(noise_std > 0)) and observer is None
    chunk = 200
    noise = None
    policy.reset(n)
    if observer is not None:
        observer.reset(n)
    u_prev = np.zeros((n, m))
    final = X.copy()

    def check_state(Xk, active):
        gmin, dist = geometry.measure(Xk)
        bad = active & ((gmin <= contact_gap) | (dist >= escape))
        return gmin, dist, bad

    gmin, _, _ = check_state(X, ~lost)
    if history:
        hist["gap"].append(gmin.copy())
    acc.state(0, _chaser_relative(X), gmin, ~lost)
    if trace is not None:
        trace(0, X, gmin, ~lost)
    for k in range(n_steps):
        active = ~lost
        if observer is not None:
            dX, Xm = observer.estimate(k, X, u_prev, active)
        else:
            dX = deviation_from_state(X, equilibrium)
        if observer is not None:
            pass
        elif noise_on:
            if k % chunk == 0:
                rows = min(chunk, n_steps - k)
                noise = np.stack([g.standard_normal((rows, 12)) for g in noise_rngs], axis=1) * noise_std
            dX = dX + noise[k % chunk]
            Xm = np.array([state_from_deviation(d, equilibrium) for d in dX]) if not policy.batched \
                else X
        else:
            Xm = X
        u_cmd, fb, failed = policy.step(dX, Xm, reference)
        u_cmd = np.asarray(u_cmd, dtype=float).reshape(n, m)
        unclipped = getattr(policy, "unclipped", None)
        if observer is not None:
            # acquisition: a run's loop closes once every sensor has delivered and its filter
            # holds a navigation solution; until then its actuators hold the equilibrium inputs
            hold = ~observer.closed(k)
            if hold.any():
                u_cmd = np.where(hold[:, None], 0.0, u_cmd)
                if unclipped is not None:
                    unclipped = np.where(hold[:, None], 0.0,
                                         np.asarray(unclipped, dtype=float).reshape(n, m))
        buf = np.roll(buf, 1, axis=0)
        buf[0] = u_cmd
        u_app = buf[delay]
        if saturate:
            u_app = np.clip(u_app, -limits, limits)
        acc.inputs(u_cmd, u_app, active, fb, failed, u_unclipped=unclipped)
        if observer is not None:
            observer.predict(u_app)
            u_prev = u_app.copy()
        Xn, bad = stepper.advance(X, u_app + equilibrium.inputs, k * dt)
        Xn = np.where(active[:, None], Xn, X)
        # renormalize the quaternion (the model tolerates |q| != 1; this keeps it tidy)
        Xn[:, 6:10] /= np.linalg.norm(Xn[:, 6:10], axis=1, keepdims=True)
        if Xn.shape[1] == 26:  # and the target's
            Xn[:, 19:23] /= np.linalg.norm(Xn[:, 19:23], axis=1, keepdims=True)
        gmin, dist, geo_bad = check_state(Xn, active & ~bad)
        newly = active & (bad | geo_bad)
        for i in np.flatnonzero(newly):
            if bad[i]:
                r, t_ev = stepper.loss(i) if stepper.loss is not None else ("non-finite", (k + 1) * dt)
            else:
                r = "contact" if gmin[i] <= contact_gap else "escaped"
                t_ev = (k + 1) * dt
            reason[i] = r
            what = {"contact": f"a magnet came within {contact_gap * 1e3:.3g} mm of a superconductor",
                    "escaped": f"a magnet moved {escape * 1e3:.3g} mm from its field-cooled position",
                    "non-finite": "the state became non-finite"}[r]
            messages[i] = f"lost pinning at t = {t_ev:.4g} s: {what}"
            final[i] = X[i]
        lost |= newly
        keep = ~lost
        X = np.where(keep[:, None], Xn, X)
        if history:
            if lost[0]:
                break
            hist["x"].append(X.copy())
            hist["u"].append(u_app.copy())
            hist["uc"].append(u_cmd.copy())
            hist["gap"].append(gmin.copy())
        acc.state(k + 1, _chaser_relative(X), gmin, keep)
        if trace is not None:
            trace(k + 1, X, gmin, keep)
        if progress is not None:
            progress(k + 1)
        if not np.any(keep):
            break
    final[~lost] = X[~lost]
    return final, reason, messages, hist


def _limits_of(interface: Interface) -> np.ndarray:
    return np.asarray(interface.input_limits, dtype=float)


def _reference_pose(equilibrium, reference):
    equilibrium = getattr(equilibrium, "relative", equilibrium)
    r_ref = equilibrium.position + reference[0:3]
    q_ref = compose_rotation_vector(equilibrium.quaternion, reference[6:9])
    return r_ref, q_ref


def simulate_closed_loop(
    interface: Interface,
    plant,
    controller,
    scenario: Scenario,
    *,
    integrator: str = "dop853",
    rtol: float = 1e-10,
    atol: float = 1e-13,
    substeps: int = 1,
    sample_time: float | None = None,
    contact_gap: float | None = None,
    escape_distance: float | None = None,
    settling_band_pct: float = 5.0,
    settling_band: float = 2e-6,
    min_gap_required: float | None = None,
    linear_prediction: bool = True,
    estimator=None,
    jacobians: str = "estimate",
    progress=None,
    kernel: str = "auto",
) -> ClosedLoopResult:
    """Fly a controller against the nonlinear image model (one run, histories kept).

    Parameters
    ----------
    interface : Interface or TwoBody
        The nonlinear model flown (may differ from the one the controller was designed on);
        a :class:`~fpcontrol.plant.twobody.TwoBody` flies the chaser and the free target,
        and the loop measures the chaser relative to the target.
    plant : LinearPlant
        The linear plant of the controller: its equilibrium defines the deviation states,
        its discrete model the linear prediction.
    controller : controller, gain matrix or Policy
        See :func:`as_policy`.
    scenario : Scenario
    integrator : {"dop853", "rk4"}
    rtol, atol : float
        DOP853 tolerances (relative; absolute in SI units of each state).
    substeps : int
        RK4 steps per sample.
    sample_time : float, s, optional
        Defaults to the controller's, then the plant's discrete model's.
    contact_gap, escape_distance : float, m, optional
        Loss-of-pinning thresholds (:func:`loss_thresholds`).
    settling_band_pct, settling_band, min_gap_required
        Metric settings (see :mod:`fpcontrol.verify.metrics`).
    linear_prediction : bool
        Also run the linear model with the same controller (state feedback).
    estimator : EstimatorModel, optional
        Output feedback: fly its sensors (noise from ``SeedSequence([seed, 1])``, biases
        zero) and a multiplicative EKF, and hand the controller the estimate
        (:class:`~fpcontrol.verify.estimation.Observer`); the scenario's ``noise_std`` is
        not used then. The loop closes once every sensor has delivered (acquisition, the
        longest latency); until then the actuators hold the equilibrium inputs.
    jacobians : {"estimate", "equilibrium"}
        The EKF's linearization.
    progress : callable, optional
        ``progress(done_fraction)`` after every sample (e.g. a
        :class:`fpcontrol._progress.Steps`); its ``close()``, if any, is called at the end.
    kernel : {"auto", "compiled", "numpy"}
        With ``integrator="rk4"``: the RK4 stages evaluate the compiled image model
        (:mod:`fpcontrol.plant.compiled`, equal to ``Interface.rhs`` to round-off) where it
        serves the model (``"auto"``: one body without coils, numba present; ``"compiled"``
        insists), or the numpy model (``"numpy"``, the reference).

    Returns
    -------
    ClosedLoopResult

    Raises
    ------
    SimulationError
        A bad scenario, no sample time, an unknown integrator, a controller returning
        non-finite inputs.
    """
    t_start = time.perf_counter()
    if integrator not in INTEGRATORS:
        raise SimulationError(f"integrator = {integrator!r} must be one of {', '.join(INTEGRATORS)}")
    policy = as_policy(controller)
    dt = _sample_time(sample_time, policy, plant)
    eq = loop_equilibrium(plant)
    n_steps = _step_count(scenario.duration, dt)
    if n_steps < 1:
        raise SimulationError(f"duration {scenario.duration:g} s is shorter than the sample time {dt:g} s")
    if scenario.x0.size != n_states(interface):
        raise SimulationError(f"Scenario x0 has {scenario.x0.size} states; the model flown has "
                              f"{n_states(interface)}")
    cg, esc = loss_thresholds(interface, contact_gap=contact_gap, escape_distance=escape_distance)
    limits = _limits_of(interface)
    X0 = scenario.x0[None, :]
    geometry = BatchGeometry([interface])
    chaser = image_interface(interface).body
    if integrator == "rk4":
        rk = _RK4(stack_interfaces([interface]), np.array([chaser.mass]),
                  chaser.inertia[None], scenario.disturbance_force[None],
                  scenario.disturbance_torque[None], dt, int(substeps))

        if kernel not in KERNELS:
            raise SimulationError(f"kernel = {kernel!r} must be one of {', '.join(KERNELS)}")
        fast = kernel != "numpy" and _compiled_truth(rk, [interface])
        if kernel == "compiled" and not fast:
            raise SimulationError("kernel = 'compiled' cannot run: the compiled image model does not serve "
                                  f"this {type(interface).__name__} (or numba is missing)")
        stepper = _Stepper(lambda X, U, _t0: rk.advance(X, U))
        how = (f"fixed-step RK4, {int(substeps)} step(s) of {dt / substeps:g} s per sample"
               + (", compiled image model" if fast else ""))
    else:
        dop = _DOP853(interface, scenario.disturbance_force, scenario.disturbance_torque, dt, rtol,
                      atol, cg, esc)
        stepper = _Stepper(dop.advance, lambda _i: (dop.event, dop.t_event))
        how = f"DOP853 per ZOH interval, rtol {rtol:g}, atol {atol:g}"
    r_ref, q_ref = _reference_pose(eq, scenario.reference)
    r0 = _chaser_relative(scenario.x0[None, :])[:, 0:3]
    rel = getattr(eq, "relative", eq)
    acc = MetricAccumulator(r_ref[None], q_ref[None], r0 - r_ref, n_steps + 1, dt,
                            limits, settling_band_pct, settling_band, min_gap_required,
                            equilibrium=(rel.position, rel.quaternion))
    rng = [np.random.default_rng(scenario.seed)]
    observer = None
    if estimator is not None:
        from .estimation import Observer

        _one_body_only(interface)

        observer = Observer(estimator, interface,
                            [np.random.default_rng(np.random.SeedSequence([scenario.seed, 1]))],
                            jacobians=jacobians, history=True)
    setup = _LoopSetup(policy=policy, stepper=stepper, geometry=geometry, equilibrium=eq,
                       reference=scenario.reference, n_steps=n_steps, dt=dt,
                       delay=int(scenario.delay_samples), limits=limits, saturate=scenario.saturate,
                       noise_std=scenario.noise_std, contact_gap=cg, escape=esc, observer=observer)
    tick = None if progress is None else (lambda k: progress(k / n_steps))
    try:
        final, reason, messages, hist = _loop(setup, X0, rng, acc, history=True, progress=tick)
    finally:
        if hasattr(progress, "close"):
            progress.close()
    status = RunStatus.LOST_PINNING if reason[0] else RunStatus.COMPLETED
    message = messages[0] or f"completed {n_steps * dt:.6g} s"
    metrics = acc.finish(reason, [message])[0]
    if observer is not None:
        metrics = _with_estimation(metrics, observer.metrics(dt)[0])
    x = np.array([h[0] for h in hist["x"]])
    t = np.arange(x.shape[0]) * dt
    statuses = list(getattr(policy, "statuses", []))
    if linear_prediction:
        lt, ldx, lu = _linear_run(plant, policy, scenario, dt, n_steps, limits, interface)
    else:
        lt, ldx, lu = np.zeros(0), np.zeros((0, 12)), np.zeros((0, limits.size))
    return ClosedLoopResult(
        t=t, x=x, dx=deviation_from_state(x, eq),
        u=np.array([h[0] for h in hist["u"]]).reshape(-1, limits.size),
        u_command=np.array([h[0] for h in hist["uc"]]).reshape(-1, limits.size),
        gap=np.array([h[0] for h in hist["gap"]]), status=status, lost_reason=str(reason[0]),
        message=message, metrics=metrics, linear_t=lt, linear_dx=ldx, linear_u=lu,
        controller_statuses=statuses, integrator=how, reference=scenario.reference.copy(),
        wall_time_s=time.perf_counter() - t_start,
        estimation=None if observer is None else observer.history(dt),
    )


def _with_estimation(metrics, est):
    import dataclasses

    return dataclasses.replace(metrics, estimation_error_mm=est.max_error_mm,
                               estimation_error_deg=est.max_error_deg, estimation_ready_s=est.ready_s,
                               mean_nees=est.mean_nees)


def rk4_substeps(plant, sample_time: float, max_step_eigenvalue: float = RK4_MAX_STEP_EIGENVALUE) -> int:
    """RK4 steps per sample for a run of ``plant`` at ``sample_time``: the fewest that keep
    ``|λ|max h`` at or below ``max_step_eigenvalue`` (:data:`RK4_MAX_STEP_EIGENVALUE`).

    Parameters
    ----------
    plant : LinearPlant
        Its continuous ``A`` (the open-loop dynamics each zero-order-hold interval integrates).
    sample_time : float, s
    max_step_eigenvalue : float

    Returns
    -------
    int
        At least 1.
    """
    A = np.asarray(plant.A, dtype=float)
    lam = float(np.max(np.abs(np.linalg.eigvals(A)))) if A.size else 0.0
    if not np.isfinite(lam):
        raise SimulationError("the plant's A has non-finite eigenvalues: no RK4 step can be chosen")
    return max(1, int(math.ceil(lam * float(sample_time) / float(max_step_eigenvalue) - 1e-12)))


def _sample_time(sample_time, policy, plant) -> float:
    dt = sample_time or getattr(policy, "sample_time", None) or getattr(plant, "sample_time", None)
    if dt is None or not (np.isfinite(dt) and dt > 0):
        raise SimulationError("no sample time: give sample_time, or a controller/plant with one")
    return float(dt)


def _step_count(duration, dt: float) -> int:
    """Controller samples of a run, refused up front above the stated maximum."""
    from .._limits import MAX_RUN_SAMPLES

    if not (np.isfinite(duration) and duration > 0):
        raise SimulationError(f"duration = {duration!r} must be finite and > 0 s")
    n = duration / dt
    if n > MAX_RUN_SAMPLES:
        raise SimulationError(f"duration {duration:g} s at sample time {dt:g} s is {n:.3g} samples: at most "
                              f"{MAX_RUN_SAMPLES} per run (designs/README.md, Limits)")
    return int(round(n))


def _linear_run(plant, policy, scenario: Scenario, dt, n_steps, limits, interface):
    """The linear model's prediction: ZOH plant at ``dt`` with the disturbances as inputs."""
    from scipy.linalg import expm

    A, B = plant.A, plant.B
    eq = loop_equilibrium(plant)
    n, m = A.shape[0], B.shape[1]
    # disturbances as the nonlinear loop applies them: inertial force / m, I⁻¹ body torque
    # (on the chaser; for a free target the force seen in the target's frame at rest)
    body = image_interface(interface).body
    Bw = np.zeros((n, 6))
    Bw[3:6, 0:3] = np.eye(3) / body.mass
    if isinstance(eq, TwoBodyEquilibrium):
        from ..plant.rotations import rotation_matrix

        Bw[3:6, 0:3] = rotation_matrix(eq.target_state[6:10]).T / body.mass
    Bw[9:12, 3:6] = np.linalg.inv(body.inertia)
    M = np.zeros((n + m + 6, n + m + 6))
    M[:n, :n] = A * dt
    M[:n, n:n + m] = B * dt
    M[:n, n + m:] = Bw * dt
    E = expm(M)
    Ad, Bd, Wd = E[:n, :n], E[:n, n:n + m], E[:n, n + m:]
    w = np.r_[scenario.disturbance_force, scenario.disturbance_torque]
    dx = deviation_from_state(scenario.x0, eq)
    out_x = [dx.copy()]
    out_u = []
    d = int(scenario.delay_samples)
    buf = np.zeros((d + 1, m))
    policy.reset(1)
    for _ in range(n_steps):
        u, _, _ = policy.step(dx[None], state_from_deviation(dx, eq)[None], scenario.reference)
        buf = np.roll(buf, 1, axis=0)
        buf[0] = np.asarray(u).reshape(m)
        ua = np.clip(buf[d], -limits, limits) if scenario.saturate else buf[d]
        dx = Ad @ dx + Bd @ ua + Wd @ w
        out_x.append(dx.copy())
        out_u.append(ua.copy())
    return np.arange(n_steps + 1) * dt, np.array(out_x), np.array(out_u).reshape(-1, m)


def simulate_batch(
    interfaces,
    plant,
    controller,
    x0,
    *,
    duration: float,
    reference=None,
    delay_samples: int = 0,
    noise_std=None,
    noise_seeds=None,
    disturbance_force=None,
    disturbance_torque=None,
    saturate: bool = True,
    substeps: int = 1,
    sample_time: float | None = None,
    contact_gap: float | None = None,
    escape_distance: float | None = None,
    settling_band_pct: float = 5.0,
    settling_band: float = 2e-6,
    min_gap_required: float | None = None,
    progress=None,
    trace_every: int = 0,
    kernel: str = "auto",
    estimator=None,
    jacobians: str = "equilibrium",
    process_noise=None,
    keep_nees: bool = False,
    sensors=None,
) -> BatchResult:
    """Many closed-loop runs at once: RK4 vectorized over runs with per-run parameters.

    Parameters
    ----------
    interfaces : sequence of Interface or of TwoBody
        One (perturbed) model per run, all of the same structure.
    plant : LinearPlant
        Nominal plant of the controller (equilibrium, sample time).
    controller
        A batched policy (LQR/LQI, gain matrix) runs all at once; any other controller runs
        the batch one run at a time through the same loop.
    x0 : (n, 13) or (n, 26) array
        Initial states.
    duration : float, s
    reference : (12,) array, optional
    delay_samples : int
    noise_std : (12,) array, optional
        Sensor noise standard deviations (SI).
    noise_seeds : sequence of numpy SeedSequence or int, optional
        One per run, for its noise stream (reproducible whatever the batch).
    disturbance_force, disturbance_torque : (n, 3) arrays, optional
        Constant per run: inertial force (N) and body torque (N·m).
    saturate, substeps, sample_time, contact_gap, escape_distance
        As :func:`simulate_closed_loop`; the loss thresholds default from ``interfaces[0]``.
    settling_band_pct, settling_band, min_gap_required
        Metric settings.
    progress : callable, optional
        ``progress(done_fraction)`` now and then.
    trace_every : int
        Keep the deviations and gaps of every run every ``trace_every`` samples
        (:attr:`BatchResult.trace`); 0 keeps none.
    kernel : {"auto", "compiled", "numpy"}
        ``"numpy"``: the reference loop (vectorized numpy over runs). ``"compiled"``: the
        fused compiled kernel (:mod:`fpcontrol.verify._fused`: law, delay, saturation, RK4
        on the compiled image model, metrics, one run per thread), equal to the reference
        to round-off; an error where it cannot run. ``"auto"`` (default): compiled for a
        batched gain law (LQR/LQI, gain matrix) on a one-body model where numba imports,
        numpy otherwise; :attr:`BatchResult.integrator` says which ran, and why not the
        compiled one.
    estimator : EstimatorModel, optional
        Output feedback: every run flies the sensors (its noise stream from its
        ``noise_seeds`` entry, turn-on biases drawn from it) and a multiplicative EKF on the
        nominal model; the controller is handed the estimates.
    jacobians : {"equilibrium", "estimate"}
        The EKF's linearization (the equilibrium's by default in a batch).
    process_noise : (2,) array, optional
        White random force (N) and body torque (N·m), 1-sigma per axis, held over each
        sample (the truth of an estimator-consistency test).
    keep_nees : bool
        Keep every run's NEES at every sample (:attr:`BatchResult.nees`).
    sensors : SensorSuite, optional
        The sensors flown when they differ from the estimator's own (a mismatched filter).

    Returns
    -------
    BatchResult

    Notes
    -----
    One process, one batch: spreading runs over processes or machines is the campaign
    engine's job (:mod:`fpcontrol.verify.campaign`), which calls this on chunks of runs.
    The compiled kernel uses the process's threads (numba's, one per core by default).
    """
    t_start = time.perf_counter()
    items = list(interfaces)
    n = len(items)
    ns = n_states(items[0]) if items else 13
    X0 = np.asarray(x0, dtype=float).reshape(n, ns)
    policy = as_policy(controller)
    dt = _sample_time(sample_time, policy, plant)
    n_steps = _step_count(duration, dt)
    if n_steps < 1:
        raise SimulationError(f"duration {duration:g} s is shorter than the sample time {dt:g} s")
    ref = np.zeros(12) if reference is None else np.asarray(reference, dtype=float).reshape(12)
    cg, esc = loss_thresholds(items[0], contact_gap=contact_gap, escape_distance=escape_distance)
    nstd = np.zeros(12) if noise_std is None else np.asarray(noise_std, dtype=float).reshape(12)
    seeds = list(range(n)) if noise_seeds is None else list(noise_seeds)
    Fd = np.zeros((n, 3)) if disturbance_force is None else np.asarray(disturbance_force, float)
    Td = np.zeros((n, 3)) if disturbance_torque is None else np.asarray(disturbance_torque, float)
    Fd, Td = Fd.reshape(n, 3), Td.reshape(n, 3)
    use_kernel, why_not = _kernel_choice(kernel, policy, items, estimator)
    job = dict(items=items, plant=plant, policy=policy, X0=X0, dt=dt, n_steps=n_steps, ref=ref, cg=cg,
               esc=esc, nstd=nstd, seeds=seeds, Fd=Fd, Td=Td, delay=int(delay_samples),
               saturate=saturate, substeps=int(substeps), band_pct=settling_band_pct,
               band=settling_band, min_gap=min_gap_required, trace_every=max(0, int(trace_every)),
               compiled=use_kernel, estimator=estimator, jacobians=jacobians,
               keep_nees=bool(keep_nees), sensors=sensors, truth_compiled=kernel != "numpy",
               process_noise=None if process_noise is None else np.asarray(process_noise, float).reshape(2))
    if policy.batched:
        groups = [np.arange(n)]
    else:
        groups = [np.array([i]) for i in range(n)]
    metrics: list[Metrics] = [None] * n
    final = np.zeros((n, ns))
    results = _run_groups(job, groups, progress, n)
    every = job["trace_every"]
    trace = None
    if every:
        ks = np.arange(0, n_steps + 1, every)
        trace = {"t": ks * dt, "dx": np.full((n, ks.size, 12), np.nan),
                 "gap": np.full((n, ks.size), np.nan)}
    nees_all = np.full((n, n_steps), np.nan) if (keep_nees and estimator is not None) else None
    for g, (fin, mtr, tr, nz) in zip(groups, results, strict=True):
        final[g] = fin
        for j, mm in zip(g, mtr, strict=True):
            metrics[j] = mm
        if trace is not None:
            trace["dx"][g], trace["gap"][g] = tr
        if nees_all is not None and nz is not None:
            nees_all[g, :nz.shape[1]] = nz
    how = f"fixed-step RK4, {int(substeps)} step(s) of {dt / substeps:g} s per sample, batched"
    how += ", compiled kernel (numba)" if use_kernel else f", numpy ({why_not})"
    if estimator is not None:
        how += (f"; output feedback: {len(estimator.suite)} sensor(s), multiplicative EKF "
                f"({jacobians} Jacobians)")
    return BatchResult(metrics=metrics, final_state=final, integrator=how,
                       wall_time_s=time.perf_counter() - t_start, trace=trace,
                       kernel="compiled" if use_kernel else "numpy", nees=nees_all)


#: Values of ``simulate_batch(kernel=...)``.
KERNELS = ("auto", "compiled", "numpy")


def _kernel_choice(kernel: str, policy, items, estimator=None) -> tuple[bool, str]:
    """(run the compiled kernel?, why not) for :func:`simulate_batch`."""
    if kernel not in KERNELS:
        raise SimulationError(f"kernel = {kernel!r} must be one of {', '.join(KERNELS)}")
    if kernel == "numpy":
        return False, "reference path asked for"
    why = ""
    if estimator is not None:
        why = "output feedback (sensors and the EKF) flies the numpy loop"
    elif not isinstance(policy, _GainPolicy):
        why = f"controller {policy.name!r} is stepped one run at a time"
    elif any(type(i) is not Interface for i in items):
        why = f"no compiled kernel for a {type(items[0]).__name__} model yet"
    elif any(i.coils for i in items):
        why = "no compiled kernel for coils fixed in the superconductors' frame yet"
    elif any(i.n_superconductors == 0 for i in items):
        why = "no compiled kernel for an interface without superconductors"
    else:
        from ..plant import compiled

        if not compiled.available():
            why = f"compiled kernel unavailable: {compiled.unavailable_reason()}"
    if why and kernel == "compiled":
        raise SimulationError(f"kernel = 'compiled' cannot run: {why}")
    return not why, why


def _run_group(job, g, progress=None):
    sub = [job["items"][i] for i in g]
    dt, n_steps, eq = job["dt"], job["n_steps"], loop_equilibrium(job["plant"])
    if job.get("compiled"):
        return _run_group_compiled(job, g, sub, progress)
    stacked = stack_interfaces(sub)
    chaser = image_interface(stacked).body
    rk = _RK4(stacked, chaser.mass, chaser.inertia, job["Fd"][g], job["Td"][g], dt,
              job["substeps"])
    if job.get("estimator") is not None and job.get("truth_compiled", True):
        _compiled_truth(rk, sub)
    geometry = BatchGeometry(sub)
    r_ref, q_ref = _reference_pose(eq, job["ref"])
    limits = _limits_of(sub[0])
    acc = MetricAccumulator(np.tile(r_ref, (g.size, 1)), np.tile(q_ref, (g.size, 1)),
                            _chaser_relative(job["X0"][g])[:, 0:3] - r_ref, n_steps + 1, dt, limits,
                            job["band_pct"], job["band"], job["min_gap"],
                            equilibrium=(getattr(eq, "relative", eq).position,
                                         getattr(eq, "relative", eq).quaternion))
    rngs = [np.random.default_rng(job["seeds"][i]) for i in g]
    every = job.get("trace_every", 0)
    kept = None
    trace = None
    if every:
        kept = (np.full((g.size, n_steps // every + 1, 12), np.nan),
                np.full((g.size, n_steps // every + 1), np.nan))

        def trace(k, X, gmin, alive):
            if k % every == 0:
                kept[0][alive, k // every] = deviation_from_state(X[alive], eq)
                kept[1][alive, k // every] = gmin[alive]
    observer = None
    nees_rows = None
    if job.get("estimator") is not None:
        from .estimation import Observer

        _one_body_only(sub[0])

        observer = Observer(job["estimator"], stacked,
                            [np.random.default_rng(np.random.SeedSequence([_entropy(job["seeds"][i]), 7]))
                             for i in g], jacobians=job["jacobians"], draw_biases=True,
                            sensors=job.get("sensors"))
        if job.get("keep_nees"):
            nees_rows = []
            inner = observer.estimate

            def estimate(k, X, u_prev, active):
                out = inner(k, X, u_prev, active)
                nees_rows.append(np.where(active, observer.last_nees, np.nan))
                return out
            observer.estimate = estimate
    pn = job.get("process_noise")
    if pn is not None:
        prng = [np.random.default_rng(np.random.SeedSequence([_entropy(job["seeds"][i]), 9])) for i in g]
        masses = np.asarray(chaser.mass, dtype=float).reshape(-1)
        Iinv = np.linalg.inv(np.asarray(chaser.inertia, dtype=float).reshape(-1, 3, 3))
        base = rk.acc.copy()

        def advance(X, U, _t0):
            w = np.stack([r.standard_normal(6) for r in prng])
            rk.acc = base.copy()
            rk.acc[:, 3:6] += w[:, 0:3] * pn[0] / masses[:, None]
            rk.acc[:, 10:13] += np.einsum("nij,nj->ni", Iinv, w[:, 3:6] * pn[1])
            rk.any_dist = True
            return rk.advance(X, U)
    else:
        def advance(X, U, _t0):
            return rk.advance(X, U)
    setup = _LoopSetup(policy=job["policy"], stepper=_Stepper(advance),
                       geometry=geometry, equilibrium=eq, reference=job["ref"], n_steps=n_steps, dt=dt,
                       delay=job["delay"], limits=limits, saturate=job["saturate"],
                       noise_std=job["nstd"], contact_gap=job["cg"], escape=job["esc"], observer=observer)
    fin, reason, messages, _ = _loop(setup, job["X0"][g], rngs, acc, history=False, progress=progress,
                                     trace=trace)
    msgs = [mm or f"completed {n_steps * dt:.6g} s" for mm in messages]
    metrics = acc.finish(reason, msgs)
    if observer is not None:
        metrics = [_with_estimation(mm, e) for mm, e in zip(metrics, observer.metrics(dt), strict=True)]
    nz = None if nees_rows is None else np.array(nees_rows).T
    return fin, metrics, kept, nz


#: Runs from which the compiled truth's right-hand side runs on numba's threads (fewer: on
#: the calling thread, where a parallel launch would cost more than the arithmetic).
PARALLEL_TRUTH_RUNS = 256


def _compiled_truth(rk: _RK4, sub) -> bool:
    """Output feedback flies the numpy loop (sensors and the EKF step with it), but its truth
    needs no numpy: where the compiled image model serves these runs (one body, as the fused
    kernel's conditions) the RK4 stages evaluate it (:func:`fpcontrol.plant.compiled.jit`,
    equal to ``Interface.rhs`` to round-off), the per-run tables built once."""
    from ..plant import compiled

    if not (compiled.available() and all(type(i) is Interface and not i.coils and i.n_superconductors
                                         for i in sub)):
        return False
    J = compiled.jit()
    tables = compiled.tables_of(sub)
    dynamics = J.dynamics if len(sub) >= PARALLEL_TRUTH_RUNS else J.dynamics_serial

    def f(X, Uc):
        out = np.empty_like(X)
        dynamics(np.ascontiguousarray(X), np.ascontiguousarray(np.stack(Uc, axis=1)), tables,
                 compiled.SCALAR, out)
        return out + rk.acc if rk.any_dist else out
    rk.f = f
    return True


def _one_body_only(model):
    """Output feedback flies the sensors on one body over a fixed target."""
    if isinstance(model, TwoBody):
        raise SimulationError("output feedback (an estimator in the loop) is flown on a fixed target "
                              "only; a free target's relative sensors are not modelled yet")


def _entropy(seed):
    """An integer or SeedSequence as SeedSequence entropy (the run's own stream)."""
    if isinstance(seed, np.random.SeedSequence):
        ent = seed.entropy
        return [int(ent)] + [int(v) for v in seed.spawn_key] if not isinstance(ent, list) else \
            [int(e) for e in ent] + [int(v) for v in seed.spawn_key]
    return int(seed)


def _run_group_compiled(job, g, sub, progress=None):
    """:func:`_run_group` on the fused compiled kernel (same results to round-off)."""
    from . import _fused

    dt, n_steps, eq = job["dt"], job["n_steps"], loop_equilibrium(job["plant"])
    r_ref, q_ref = _reference_pose(eq, job["ref"])
    limits = _limits_of(sub[0])
    acc = MetricAccumulator(np.tile(r_ref, (g.size, 1)), np.tile(q_ref, (g.size, 1)),
                            job["X0"][g, 0:3] - r_ref, n_steps + 1, dt, limits, job["band_pct"],
                            job["band"], job["min_gap"], equilibrium=(eq.position, eq.quaternion))
    rngs = [np.random.default_rng(job["seeds"][i]) for i in g]
    fin, reason, messages, kept = _fused.run_group(
        sub, job["policy"], job["X0"][g], eq=eq, dt=dt, n_steps=n_steps, ref=job["ref"], limits=limits,
        saturate=job["saturate"], delay=job["delay"], substeps=job["substeps"], Fd=job["Fd"][g],
        Td=job["Td"][g], cg=job["cg"], esc=job["esc"], noise_std=job["nstd"], rngs=rngs, acc=acc,
        every=job.get("trace_every", 0), progress=progress)
    msgs = [mm or f"completed {n_steps * dt:.6g} s" for mm in messages]
    return fin, acc.finish(reason, msgs), kept, None


def _run_groups(job, groups, progress, n):
    total = n * job["n_steps"]
    out = []
    done = 0
    for g in groups:
        def tick(k, g=g, base=done):
            if progress is not None and (k % 20 == 0 or k == job["n_steps"]):
                progress((base + g.size * k) / total)
        out.append(_run_group(job, g, tick))
        done += g.size * job["n_steps"]
    return out
