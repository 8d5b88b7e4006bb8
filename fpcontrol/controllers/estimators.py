"""Estimators: the error-state model of a sensor suite, its steady-state Kalman filter (LQE)
and a multiplicative EKF on the nonlinear image model.

Error state (:class:`EstimatorModel`, the same for every estimator)
-------------------------------------------------------------------
``[δr (m), δv (m/s), δθ (rad, body axes), δω (rad/s), biases, disturbances]``: the 12
linear deviation states, one bias state per channel of every sensor that declares a bias
or a bias random walk (channel units), and, when ``[estimator] disturbance_force_N`` /
``disturbance_torque_N_m`` are set, a constant force (inertial, N) and torque (body,
N·m). The continuous model is the linear plant about the equilibrium with the disturbance
entering ``v̇`` (``F/m``) and ``ω̇`` (``I⁻¹ T``), white force and torque process noise
(``[estimator] force_noise_N_rt_hz``, ``torque_noise_N_m_rt_hz``), bias random walks, and
the sensors' measurement Jacobians (:func:`fpcontrol.plant.sensors.measurement_jacobian`)
plus the identity on each sensor's own biases. It is discretized at the control period by
Van Loan's method.

Observability (:func:`check_observable`) is the PBH test of that continuous model from
:mod:`fpcontrol.controllers.checks`: unobservable modes are named by their dominant
states (``b_hall_ne_B``, ``dist_fx``...).

Steady-state Kalman filter (:func:`steady_state_kf`)
----------------------------------------------------
The DARE of the dual problem ``(Φᵀ, Hᵀ, Q_d, R)`` solved by the one scaled Riccati solve
(:func:`~fpcontrol.controllers.riccati.solve_riccati`; states scaled by the prior standard
deviations, outputs by their noise), checked against python-control's ``dlqe`` in the
tests. The time-invariant filter needs one measurement per control sample: a sensor at a
lower rate enters with its variance times the rate ratio (the same information per
second), a latency as a delay line of its outputs (state augmentation). It is the
estimator of the LQG loop whose margins are taken at the plant input.

Multiplicative EKF (:class:`MultiplicativeEKF`)
-----------------------------------------------
The nominal state is the full 13-state (quaternion attitude); the covariance is that of
the error state, the attitude error a body-axis 3-vector folded into the quaternion after
each update (``q ← q ⊗ exp(δθ/2)``, no renormalization hack; the reset Jacobian
``I − ½[δθ]ₓ`` is second order in the correction and neglected). Each control sample:
the measurements delivered then update the state (sensor-rate multi-rate updates: a sensor
is used at the samples it delivers), then the nominal state is propagated over the ZOH
interval with the applied input by RK4 on the nominal image model (:meth:`Interface.rhs`)
and the covariance by the error-state transition. **Latency is handled by state
augmentation (stochastic cloning)**: at each scheduled capture of a delayed sensor the
12 plant error states are cloned into the covariance; the measurement delivered
``latency`` samples later updates against the clone (and, through the cross covariance, the
present state); the clone is then dropped (also when the measurement was lost). Bias
states are taken at delivery (their walk over a latency is neglected). Jacobians:
``"estimate"`` relinearizes the transition (CasADi AD of the RK4 step) and the measurement
models (closed form) at the current estimate every sample — the EKF, for single runs;
``"equilibrium"`` keeps those at the equilibrium, exactly the steady-state filter's model,
for batches of Monte Carlo runs that stay inside the linear model's validity envelope.
Everything runs on a batch of runs (``n``) at once; the covariance algebra is done in
coordinates scaled to the prior standard deviations and the measurement noise. The per-run
model evaluations (the RK4 step with its error-state Jacobian, the field sensors' readings
and Jacobians) are CasADi Functions generated to C once per content and cached on disk
(:mod:`fpcontrol.controllers._jit`; common subexpressions eliminated, ``-O2``), built once
per process and model and evaluated row by row over the batch; without a C compiler they
stay interpreted (mapped over the batch). With the field sensors on one body the step
function also gives their readings and Jacobians at the predicted state, which the next
update uses: one compiled model call per sample.

**Fast path** (the default): clones live in fixed covariance slots (zero rows and columns
while free, allocated once per reset; a layout grows by a slot only if more clones are
alive than the schedule allows). Where numba imports, each measurement update is one
compiled call per batch (a plan per combination of sensors, built once: residuals with the
pose attitude as the body rotation vector from the prediction, the rows at the estimate,
the scaled standard-form update through a Cholesky factor of ``S``, the NIS of each sensor,
and the fold ``q ← q ⊗ exp(δθ/2)`` into the state, biases, disturbances and clones), and
each prediction at the estimate another (the Taylor series of ``Φ`` on the 12 plant rows
that move, ``Φ`` being the identity on biases, disturbances and clones, and ``P ← Φ P Φᵀ +
Q`` on those rows and columns only). Accelerometers, a pose sensor with a bias and field
sensors on both bodies take the numpy update, as does everything where numba does not
import. ``MultiplicativeEKF(fast=False)`` keeps the reference path (the list-ordered clone
layout, per-run interpreted CasADi, ``einsum`` algebra) the tests hold both fast variants
to at round-off (``tests/test_ekf_fast.py``).

**Acquisition** (a suite with a pose sensor): each run's filter starts uninitialized and
uses no measurement until the first valid pose fix arrives; it is then initialized from
that fix (position and attitude as measured, velocity and rate at the prior's zero), the
fix propagated over its latency by the nominal model at the equilibrium input (which the
closed loop holds until then), the covariance the pose noise on position and attitude and
the prior elsewhere, propagated alike. Without it a filter started at the equilibrium
while the chaser is 10 mm out (the cubesat's manoeuvre) took the Hall probes' innovations
through their equilibrium linearization: 6 mm of estimation error in the first second and
a mean NEES of 1245 against 12. A suite without a pose sensor starts at the prior.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import SynthesisError
from ..plant.backends import CASADI, NUMPY
from ..plant.rotations import (
    compose_rotation_vector,
    quaternion_multiply_components,
    small_rotation,
    small_rotation_quaternion_components,
)
from ..plant.sensors import SensorSuite, field_jacobian, measure_many, measurement_jacobian, residual
from ..plant.states import LINEAR_STATE_NAMES, LINEAR_STATE_UNITS
from ._jit import JITError
from .checks import unobservable_modes

__all__ = [
    "EstimatorModel",
    "estimator_model",
    "check_observable",
    "unobservable_of",
    "SteadyStateKF",
    "steady_state_kf",
    "MultiplicativeEKF",
    "JACOBIANS",
    "PSEUDO_WALK",
]

#: Where the EKF's Jacobians are taken.
JACOBIANS = ("estimate", "equilibrium")
#: Random walk given to constant bias and disturbance states, as a fraction of their prior
#: 1-sigma per √s (1 %: a tenth of the prior over 100 s, slow against every plant mode).
PSEUDO_WALK = 0.01

_DIST_NAMES = ("dist_fx", "dist_fy", "dist_fz", "dist_tx", "dist_ty", "dist_tz")
_DIST_UNITS = ("N",) * 3 + ("N*m",) * 3


@dataclass(frozen=True)
class EstimatorModel:
    """The error-state model of a sensor suite about an equilibrium (SI).

    Attributes
    ----------
    names, units : tuple of str
        Error states: the 12 linear states, ``b_<sensor>_<channel>`` biases, ``dist_*``.
    A : (N, N) array
        Continuous error-state matrix, 1/s.
    G : (N, N) array
        Continuous process-noise covariance density (``Q_c``), unit²/s.
    Phi, Qd : (N, N) arrays
        Transition and process-noise covariance over one control period (Van Loan).
    Bd : (N, n_inputs) array
        ZOH input matrix (plant rows).
    H : list of (p_i, N) arrays
        Measurement Jacobian of each sensor at the equilibrium (plant, own bias and, for
        an accelerometer, disturbance-force columns).
    R : list of (p_i,) arrays
        Noise variance per channel and measurement, channel unit².
    P0 : (N,) array
        Prior variances.
    scale : (N,) array
        Characteristic magnitude of each error state (the scaling of the algebra).
    bias_slices : list of slice or None
        Each sensor's bias states.
    dist : slice or None
        The disturbance states.
    suite : SensorSuite
    sample_time : float, s
    equilibrium : Equilibrium
    interface : Interface
        The nominal model the estimator predicts with.
    mass : float, kg
    inertia_inv : (3, 3) array, 1/(kg·m²)
    """

    names: tuple
    units: tuple
    A: np.ndarray
    G: np.ndarray
    Phi: np.ndarray
    Qd: np.ndarray
    Bd: np.ndarray
    H: list
    R: list
    P0: np.ndarray
    scale: np.ndarray
    bias_slices: list
    dist: slice | None
    suite: SensorSuite
    sample_time: float
    equilibrium: object
    interface: object = field(repr=False)
    mass: float = 1.0
    inertia_inv: np.ndarray = field(default_factory=lambda: np.eye(3))

    @property
    def n(self) -> int:
        return len(self.names)

    def output_matrix(self) -> tuple[np.ndarray, np.ndarray]:
        """All sensors stacked: ``C`` (p, N) and the noise standard deviations (p,)."""
        return np.vstack(self.H), np.sqrt(np.concatenate(self.R))


def _van_loan(A, Qc, dt):
    from scipy.linalg import expm

    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A * dt
    M[:n, n:] = Qc * dt
    M[n:, n:] = A.T * dt
    E = expm(M)
    Phi = E[n:, n:].T
    Qd = Phi @ E[:n, n:]
    return Phi, 0.5 * (Qd + Qd.T)


def estimator_model(plant, suite: SensorSuite, settings, interface, *, sample_time: float) -> EstimatorModel:
    """The error-state model of ``suite`` on ``plant`` (see the module notes).

    Parameters
    ----------
    plant : LinearPlant
        The linear plant (its equilibrium and A, B; its outputs are not used).
    suite : SensorSuite
        The sensors (not the legacy state selection).
    settings : EstimatorSettings
        ``[estimator]``: process noise, prior, disturbance states.
    interface : Interface
        The nominal image model.
    sample_time : float, s
        The control period.

    Returns
    -------
    EstimatorModel
    """
    eq = plant.equilibrium
    A12, B12 = plant.A, plant.B
    nu = B12.shape[1]
    names = list(LINEAR_STATE_NAMES)
    units = list(LINEAR_STATE_UNITS)
    P0 = list(np.asarray(settings.initial_std, dtype=float) ** 2)
    walk = [0.0] * 12
    bias_slices = []
    for s in suite:
        if s.has_bias:
            start = len(names)
            for ch, u, sd, w in zip(s.channels, s.units, s.bias_std, s.bias_walk, strict=True):
                names.append(f"b_{s.name}_{ch}")
                units.append(u)
                P0.append(float(sd) ** 2)
                walk.append(float(w) ** 2)
            bias_slices.append(slice(start, len(names)))
        else:
            bias_slices.append(None)
    dist = None
    if settings.estimates_disturbance:
        start = len(names)
        names += list(_DIST_NAMES)
        units += list(_DIST_UNITS)
        P0 += [settings.disturbance_force ** 2] * 3 + [settings.disturbance_torque ** 2] * 3
        walk += [0.0] * 6
        dist = slice(start, start + 6)
    N = len(names)
    m = float(interface.body.mass)
    Iinv = np.linalg.inv(interface.body.inertia)
    A = np.zeros((N, N))
    A[:12, :12] = A12
    if dist is not None:
        A[3:6, dist.start:dist.start + 3] = np.eye(3) / m
        A[9:12, dist.start + 3:dist.stop] = Iinv
    Qc = np.zeros((N, N))
    Qc[3:6, 3:6] = (settings.force_noise / m) ** 2 * np.eye(3)
    Qc[9:12, 9:12] = settings.torque_noise ** 2 * Iinv @ Iinv.T
    # constant states (a bias without random walk, the disturbances) get a pseudo-walk of
    # PSEUDO_WALK of their prior per sqrt(s): without it their unit eigenvalue is not
    # excited by any noise and the steady-state filter equation has no stabilizing solution
    walk = np.asarray(walk)
    P0a = np.asarray(P0, dtype=float)
    walk = np.where((np.arange(N) >= 12) & (walk == 0.0), PSEUDO_WALK ** 2 * P0a, walk)
    Qc[np.arange(N), np.arange(N)] += walk
    dt = float(sample_time)
    Phi, Qd = _van_loan(A, Qc, dt)
    Bd = np.zeros((N, nu))
    if plant.discrete is not None and np.isclose(float(plant.discrete.dt), dt, rtol=1e-12):
        Bd[:12] = np.asarray(plant.discrete.B)
    else:
        import control

        Bd[:12] = np.asarray(control.c2d(control.ss(A12, B12, np.eye(12), 0), dt, "zoh").B)
    x_eq = np.concatenate([eq.position, np.zeros(3), eq.quaternion, np.zeros(3)])
    Hs, Rs = [], []
    for s, bs in zip(suite, bias_slices, strict=True):
        if s.kind == "states":
            raise SynthesisError(f"sensor {s.name!r}: an ideal state selection cannot feed an estimator")
        Hp, _ = measurement_jacobian(s, interface, x_eq, eq.inputs)
        H = np.zeros((s.n_channels, N))
        H[:, :12] = Hp
        if bs is not None:
            H[:, bs] = np.eye(s.n_channels)
        if s.kind == "accelerometer" and dist is not None:
            from ..plant.rotations import rotation_matrix

            H[:, dist.start:dist.start + 3] = rotation_matrix(eq.quaternion).T / m
        Hs.append(H)
        Rs.append(np.asarray(s.noise_std, dtype=float) ** 2)
    P0 = np.asarray(P0, dtype=float)
    scale = np.sqrt(np.where(P0 > 0, P0, np.maximum(np.diag(Qd), 1e-300)))
    scale = np.where(scale > 0, scale, 1.0)
    return EstimatorModel(
        names=tuple(names), units=tuple(units), A=A, G=Qc, Phi=Phi, Qd=Qd, Bd=Bd, H=Hs, R=Rs,
        P0=P0, scale=scale, bias_slices=bias_slices, dist=dist, suite=suite, sample_time=dt,
        equilibrium=eq, interface=interface, mass=m, inertia_inv=Iinv)


def unobservable_of(model: EstimatorModel) -> list:
    """The boundary modes of the error-state model its sensors do not see (PBH), each
    confirmed in a second, balanced scaling.

    The PBH test runs in the prior's scaling (the filter's algebra); a mode found there is
    kept only if the test in a scaling balanced from ``[A; C]`` (scipy's
    ``matrix_balance``) finds it too: the prior's scaling alone (a 1 um/s velocity prior
    against a 1 mm position one) called the cubesat's lateral modes unobservable from its
    pose sensor (``make fuzz``, case 6960 of seed 20), while a mode that is truly
    unobservable is so in every scaling.

    Parameters
    ----------
    model : EstimatorModel

    Returns
    -------
    list of Mode
    """
    import scipy.linalg

    C, sd = model.output_matrix()
    modes = unobservable_modes(model.A, C, model.names, state_scale=model.scale, output_scale=sd)
    if not modes:
        return []
    n = model.A.shape[0]
    M = np.zeros((n + C.shape[0],) * 2)
    M[:n, :n] = model.A
    M[n:, :n] = C / sd[:, None]
    _, (bal, _) = scipy.linalg.matrix_balance(M, permute=False, separate=True)
    again = unobservable_modes(model.A, C, model.names, state_scale=bal[:n], output_scale=sd)

    def confirmed(m):
        return any(abs(m.eigenvalue - o.eigenvalue) <= 1e-6 * max(1.0, abs(m.eigenvalue)) for o in again)
    return [m for m in modes if confirmed(m)]


def check_observable(model: EstimatorModel, *, where: str = "design", sensors=None) -> None:
    """Raise :class:`SynthesisError` naming every unobservable boundary mode (PBH).

    Parameters
    ----------
    model : EstimatorModel
    where : str
        Prefix of the message (the design file).
    sensors : sequence of str, optional
        Sensor names for the message (the model's suite by default).

    Raises
    ------
    SynthesisError
        ``design.toml: the x/.../b_hall_B mode (eigenvalue 0 1/s) is not observable from
        sensors gyro, hall: ...``.
    """
    modes = unobservable_of(model)
    if not modes:
        return
    from .checks import _some

    seen = _some(list(sensors if sensors is not None else model.suite.names), 6)
    advice = ("add a sensor that sees it (a pose sensor anchors position and attitude) or drop the "
              "bias or disturbance states that hide it")
    # one line under 300 characters: as many modes as fit, the rest counted
    for shown in range(len(modes), 0, -1):
        what = "; ".join(m.describe(False) for m in modes[:shown])
        if shown < len(modes):
            what += f" (and {len(modes) - shown} more)"
        msg = (f"{where}: {what} {'is' if len(modes) == 1 else 'are'} not observable from sensors "
               f"{seen}: {advice}")
        if len(msg) < 280:
            break
    raise SynthesisError(msg)


# ---------------------------------------------------------------------------- steady state
@dataclass(frozen=True)
class SteadyStateKF:
    """A time-invariant Kalman filter at the control rate (the LQG loop's estimator).

    ``x̂⁻[k+1] = Φ x̂⁺[k] + B_d u[k]``, ``x̂⁺[k] = x̂⁻[k] + M (y[k] − C x̂⁻[k])`` on the
    augmented state (error states, then one delay line per delayed sensor's channels).

    Attributes
    ----------
    Phi, Bd, C : arrays
        The augmented model (``C`` picks undelayed channels from the error state, delayed
        ones from the end of their delay lines).
    M : (Na, p) array
        Filter (current-estimate) gain.
    L : (Na, p) array
        Predictor gain ``Φ M`` (python-control ``dlqe``'s ``L``).
    P : (Na, Na) array
        A-priori steady-state covariance.
    R : (p,) array
        Noise variance per channel at the control rate (rate-equivalent).
    n_error : int
        Error states (the rest are delay lines).
    residual : float
        Relative Riccati residual (scaled).
    model : EstimatorModel
    """

    Phi: np.ndarray
    Bd: np.ndarray
    C: np.ndarray
    M: np.ndarray
    L: np.ndarray
    P: np.ndarray
    R: np.ndarray
    n_error: int
    residual: float
    model: EstimatorModel = field(repr=False)

    @property
    def poles(self) -> np.ndarray:
        """Eigenvalues of ``Φ − L C`` (z)."""
        return np.linalg.eigvals(self.Phi - self.L @ self.C)


def _augmented(model: EstimatorModel):
    """Error-state model with delay lines for delayed sensors, at the control rate."""
    N = model.n
    lines = []
    for i, s in enumerate(model.suite):
        if s.latency_samples > 0:
            lines.append((i, s.latency_samples, s.n_channels))
    Na = N + sum(d * p for _, d, p in lines)
    Phi = np.zeros((Na, Na))
    Phi[:N, :N] = model.Phi
    Q = np.zeros((Na, Na))
    Q[:N, :N] = model.Qd
    Bd = np.zeros((Na, model.Bd.shape[1]))
    Bd[:N] = model.Bd
    rows, var = [], []
    pos = N
    where = {}
    for i, d, p in lines:
        where[i] = (pos, d, p)
        # first stage takes H x, later stages shift
        Phi[pos:pos + p, :N] = model.H[i]
        for j in range(1, d):
            Phi[pos + j * p:pos + (j + 1) * p, pos + (j - 1) * p:pos + j * p] = np.eye(p)
        pos += d * p
    for i, s in enumerate(model.suite):
        ratio = float(s.period_samples)
        if i in where:
            start, d, p = where[i]
            C = np.zeros((p, Na))
            C[:, start + (d - 1) * p:start + d * p] = np.eye(p)
        else:
            C = np.zeros((s.n_channels, Na))
            C[:, :N] = model.H[i]
        rows.append(C)
        var.append(model.R[i] * ratio)
    return Phi, Q, Bd, np.vstack(rows), np.concatenate(var)


def steady_state_kf(model: EstimatorModel, *, where: str = "design") -> SteadyStateKF:
    """The steady-state filter of an estimator model (one scaled DARE, see module notes).

    Parameters
    ----------
    model : EstimatorModel
    where : str
        Prefix of error messages.

    Returns
    -------
    SteadyStateKF

    Raises
    ------
    SynthesisError
        The dual Riccati solve fails or its filter is not stable.
    """
    from .riccati import solve_riccati

    Phi, Q, Bd, C, R = _augmented(model)
    Na = Phi.shape[0]
    # scaling: error states by their prior sigma, delay lines by the noise of what they carry
    s = np.ones(Na)
    s[:model.n] = model.scale
    pos = model.n
    for i, sen in enumerate(model.suite):
        if sen.latency_samples > 0:
            sd = np.sqrt(model.R[i])
            s[pos:pos + sen.latency_samples * sen.n_channels] = np.tile(sd, sen.latency_samples)
            pos += sen.latency_samples * sen.n_channels
    sol = solve_riccati(Phi.T, C.T, Q, np.diag(R), discrete=True, state_scale=1.0 / s,
                        input_scale=1.0 / np.sqrt(R), where=where, name="steady-state Kalman filter")
    P = sol.P
    L = sol.K.T
    S = C @ P @ C.T + np.diag(R)
    M = P @ C.T @ np.linalg.inv(S)
    return SteadyStateKF(Phi=Phi, Bd=Bd, C=C, M=M, L=L, P=P, R=R, n_error=model.n,
                         residual=sol.residual, model=model)


# ---------------------------------------------------------------------------- the EKF
def _error_functions(interface, dt: float, n_dist: int):
    """CasADi ``(x⁺, J) = f(x̂, u, d̂)``: one RK4 step of the nominal state (with the
    estimated disturbance) and the Jacobian of ``[v̇; ω̇]`` with respect to the error state
    ``x = x̂ ⊕ δx`` (``q = q̂ ⊗ [δθ/2; 1]``) and the disturbance error, at ``δx = 0``."""
    import casadi as ca

    nu = interface.n_inputs
    xh = ca.SX.sym("x", 13)
    u = ca.SX.sym("u", nu)
    dh = ca.SX.sym("d", 6)
    dx = ca.SX.sym("dx", 12)
    dd = ca.SX.sym("dd", max(n_dist, 1))
    m = float(interface.body.mass)
    Iinv = np.linalg.inv(interface.body.inertia)

    def f(x, d):
        xd = interface.rhs(tuple(x[i] for i in range(13)), tuple(u[i] for i in range(nu)), CASADI)
        acc = [xd[3 + c] + d[c] / m for c in range(3)]
        wd = [xd[10 + c] + sum(float(Iinv[c, j]) * d[3 + j] for j in range(3)) for c in range(3)]
        return ca.vertcat(*xd[0:3], *acc, *xd[6:10], *wd)

    k1 = f(xh, dh)
    k2 = f(xh + 0.5 * dt * k1, dh)
    k3 = f(xh + 0.5 * dt * k2, dh)
    k4 = f(xh + dt * k3, dh)
    xn = xh + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    qh = tuple(xh[6 + i] for i in range(4))
    q = quaternion_multiply_components(
        qh, small_rotation_quaternion_components(tuple(dx[6 + i] for i in range(3))))
    x = ca.vertcat(xh[0:3] + dx[0:3], xh[3:6] + dx[3:6], *q, xh[10:13] + dx[9:12])
    d = dh + (ca.vertcat(dd, ca.SX.zeros(6 - n_dist)) if n_dist else 0)
    xd = f(x, d)
    rates = ca.vertcat(xd[3:6], xd[10:13])
    wrt = ca.vertcat(dx, dd) if n_dist else dx
    J = ca.substitute(ca.jacobian(rates, wrt), wrt, ca.DM.zeros(wrt.shape[0]))
    # common subexpressions eliminated (the Jacobian at δx = 0 repeats the first RK4 stage's
    # field terms): 58.7k instructions become 23.2k on the cubesat, the same numbers to the bit
    return ca.Function("fpcontrol_ekf_step", [xh, u, dh], ca.cse([xn, ca.densify(J)]), ["x", "u", "d"],
                       ["x_next", "J"])


def _field_function(interface, sensors, mount: str):
    """CasADi ``(B, H) = f(x̂, u)``: the field ``(3P,)`` at the points of ``sensors`` and its
    Jacobian ``(3P, 12)`` at the points of
    ``sensors`` (one mount) with respect to the error state (``q = q̂ ⊗ [δθ/2; 1]``), at
    ``δx = 0`` (what :func:`~fpcontrol.plant.sensors.field_jacobian` gives in closed form)."""
    import casadi as ca

    from ..plant.sensors import field_at

    nu = interface.n_inputs
    xh = ca.SX.sym("x", 13)
    u = ca.SX.sym("u", nu)
    dx = ca.SX.sym("dx", 12)
    r = tuple(xh[i] + dx[i] for i in range(3))
    dq = small_rotation_quaternion_components(tuple(dx[6 + i] for i in range(3)))
    q = quaternion_multiply_components(tuple(xh[6 + i] for i in range(4)), dq)
    pts = np.array([s.position for s in sensors], dtype=float).reshape(-1, 3)
    B = field_at(interface, pts, r, q, tuple(u[i] for i in range(nu)) if nu else None, CASADI, mount=mount)
    comp = [ca.vertcat(*[ca.reshape(B[c], -1, 1)[i] for c in range(3)]) for i in range(len(pts))]
    Bv = ca.vertcat(*comp)
    J = ca.substitute(ca.jacobian(Bv, dx), dx, ca.DM.zeros(12))
    B0 = ca.substitute(Bv, dx, ca.DM.zeros(12))
    return ca.Function(f"fpcontrol_ekf_field_{mount}", [xh, u], ca.cse([B0, ca.densify(J)]), ["x", "u"],
                       ["B", "H"])


#: Flags of the EKF's generated C: ``-O2`` (the cubesat's RK4 step with its Jacobian in
#: 10 us per run against 14 us at ``-O1``, 6.5 s to compile once; the same numbers).
_JIT_FLAGS = ("-O2",)

def _field_reads_inputs(interface, sensors, mount: str) -> bool:
    """Whether the field at ``sensors`` depends on the inputs (electromagnet currents)."""
    import casadi as ca

    f = _field_function(interface, sensors, mount)
    x = ca.SX.sym("x", 13)
    u = ca.SX.sym("u", interface.n_inputs)
    return bool(ca.depends_on(ca.vertcat(*[ca.vec(o) for o in f.call([x, u])]), u))


def _step_field_function(interface, dt: float, n_dist: int, sensors, mount: str):
    """``(x⁺, J, B⁺, H⁺) = f(x̂, u, d̂)``: :func:`_error_functions`' step and Jacobian, and
    :func:`_field_function`'s fields and Jacobians of ``sensors`` at ``x⁺`` with its
    quaternion normalized (the state the next update reads), in one Function."""
    import casadi as ca

    step = _error_functions(interface, dt, n_dist)
    field = _field_function(interface, sensors, mount)
    x = ca.SX.sym("x", 13)
    u = ca.SX.sym("u", interface.n_inputs)
    d = ca.SX.sym("d", 6)
    xn, J = step.call([x, u, d])
    q = xn[6:10]
    B, H = field.call([ca.vertcat(xn[0:6], q / ca.sqrt(ca.sumsqr(q)), xn[10:13]), u])
    return ca.Function(f"fpcontrol_ekf_step_field_{mount}", [x, u, d], ca.cse([xn, J, B, H]),
                       ["x", "u", "d"], ["x_next", "J", "B_next", "H_next"])


#: Per process: the EKF's CasADi functions (and their compiled twins) by model, so that the
#: Observer of every Monte Carlo group builds and loads them once.
_FUNCTIONS: dict = {}


class _Batched:
    """A CasADi Function evaluated row by row on ``(n, ...)`` batches: compiled to C once per
    content (:mod:`fpcontrol.controllers._jit`, cached on disk) when a C compiler works,
    else the interpreted Function mapped over the batch (:attr:`status` says which).

    ``shapes`` are the outputs' ``(rows, cols)``; calls return ``(n, rows, cols)`` arrays
    (``(n, rows)`` for a column).
    """

    def __init__(self, fun, shapes):
        import threading

        from ._jit import CFunction, JITError, compile_function

        self.fun = fun
        self.shapes = [tuple(sh) for sh in shapes]
        self._maps: dict = {}
        self._c = None
        self._lock = threading.Lock()  # shared by the filters of a process: one work array
        self._bufs: dict = {}  # per batch size: bound input and output arrays (raw)
        try:
            built = compile_function(fun, compiler="gcc", flags=_JIT_FLAGS)
            self._c = CFunction(built)
            self.status = "compiled (loaded from the cache)" if built.cached else \
                f"compiled in {built.compile_s:.1f} s and cached"
        except (JITError, RuntimeError, OSError) as e:  # casadi raises RuntimeError for a bad library
            self.status = f"interpreted (JIT compilation failed: {e})"[:300]

    def __call__(self, *inputs):
        n = inputs[0].shape[0]
        if self._c is not None:
            ins = [np.ascontiguousarray(a, dtype=float).reshape(n, -1) for a in inputs]
            # column-major data of each (rows, cols) output: a (cols, rows) C array per row
            outs = [np.empty((n, c, r)) for r, c in self.shapes]
            with self._lock:
                self._c.call_rows(ins, outs)
            return [o[:, 0, :] if c == 1 else o.transpose(0, 2, 1)
                    for o, (_, c) in zip(outs, self.shapes, strict=True)]
        f = self._maps.get(n)
        if f is None:
            f = self._maps[n] = self.fun.map(n)
        res = f(*[np.asarray(a, dtype=float).reshape(n, -1).T for a in inputs])
        res = res if isinstance(res, (list, tuple)) else [res]
        out = []
        for o, (r, c) in zip(res, self.shapes, strict=True):
            o = np.asarray(o, dtype=float).reshape(r, n, c)  # horizontally concatenated per run
            out.append(o[:, :, 0].T if c == 1 else o.transpose(1, 0, 2))
        return out


def _call_rows(fun: _Batched, inputs):
    """``fun``'s compiled outputs for ``(n, k)`` float inputs, raw: each output as the C
    array of its column-major data per row, ``(n, cols, rows)`` (fresh arrays).

    The inputs are copied into arrays bound once per batch size (no per-call validation or
    pointer lookups: for one run the call costs the evaluation and little else).
    """
    c = fun._c
    n = inputs[0].shape[0]
    bufs = fun._bufs.get(n)
    if bufs is None:
        ins = [np.zeros((n, k)) for k in c.nnz_in]
        outs = [np.zeros((n, cc, r)) for r, cc in fun.shapes]
        bufs = fun._bufs[n] = (ins, outs, [(a.ctypes.data, a.strides[0]) for a in ins],
                               [(o.ctypes.data, o.strides[0]) for o in outs])
    ins, outs, pin, pout = bufs
    with fun._lock:
        for b, a in zip(ins, inputs, strict=True):
            b[...] = a
        try:
            c.run_rows(n, pin, pout)
        except JITError as e:
            raise SynthesisError(str(e)) from None
        return [o.copy() for o in outs]


def _cached(key, owner, build):
    hit = _FUNCTIONS.get(key)
    if hit is not None and hit[0] is owner:
        return hit[1]
    value = build()
    if len(_FUNCTIONS) > 16:
        _FUNCTIONS.clear()
    _FUNCTIONS[key] = (owner, value)
    return value


class MultiplicativeEKF:
    """Multiplicative EKF on the nonlinear image model, for a batch of runs.

    Parameters
    ----------
    model : EstimatorModel
        Error-state layout, noise, prior and the Jacobians at the equilibrium.
    jacobians : {"estimate", "equilibrium"}
        Relinearize at the estimate every sample, or keep the equilibrium's (module notes).
    name : str
    fast : bool
        Evaluate the per-run model functions (the RK4 step with its Jacobian, the field
        sensors' Jacobians) as compiled CasADi Functions over the whole batch, the clones in
        fixed covariance slots and the update and prediction algebra as compiled kernels
        (numba; batched numpy products where it does not import) — the default (module
        notes: fast path); ``False`` keeps the reference path (one interpreted CasADi call
        and one closed-form field Jacobian per run, ``einsum`` algebra), which the tests
        hold the fast path to at round-off.
    acquire : bool
        With a pose sensor in the suite, start each run uninitialized and initialize it from
        its first valid pose fix (module notes: acquisition; :attr:`acquired` says which runs
        hold a solution); False starts every run at the prior and updates from sample 0.

    Notes
    -----
    Per sample ``k`` the loop calls :meth:`update` with the measurements delivered at
    ``k`` (:class:`~fpcontrol.plant.sensors.Delivery`), reads :meth:`estimate`, and
    calls :meth:`predict` with the input applied over ``[t_k, t_{k+1})``.
    """

    def __init__(self, model: EstimatorModel, *, jacobians: str = "estimate", name: str = "ekf",
                 fast: bool = True, acquire: bool = True):
        if jacobians not in JACOBIANS:
            raise SynthesisError(f"jacobians = {jacobians!r} must be one of {', '.join(JACOBIANS)}")
        self.model = model
        self.jacobians = jacobians
        self.name = name
        self.fast = bool(fast)
        self.sample_time = model.sample_time
        itf = model.interface
        self.itf = itf
        eq = model.equilibrium
        self.x_eq = np.concatenate([eq.position, np.zeros(3), eq.quaternion, np.zeros(3)])
        self.u_eq = np.asarray(eq.inputs, dtype=float)
        s = model.scale
        self.s = s
        self.Phi_s = model.Phi * (1.0 / s)[:, None] * s[None, :]
        self.Q_s = model.Qd / np.outer(s, s)
        self._trans = None
        self._step = None
        self._fields: dict = {}
        self._field_last: dict = {}
        self.n_dist = 0 if model.dist is None else 6
        self._latency = tuple(int(x.latency_samples) for x in model.suite)
        self._delayed = tuple((i, int(x.period_samples)) for i, x in enumerate(model.suite)
                              if x.latency_samples > 0)
        #: the compiled covariance algebra of the fast path (None: numpy; module notes)
        self._nb = _kernels() if self.fast else None
        self._plans: dict = {}
        self._fpred = None
        self._fmount = None
        self._freads_u = True
        #: the pose sensor that initializes each run (module notes: acquisition), or None
        self.pose_index = next((i for i, s in enumerate(model.suite) if s.kind == "pose"), None) \
            if acquire else None
        self.reset(1)

    # ------------------------------------------------------------------ state
    def reset(self, n: int = 1, x0=None) -> None:
        """Start ``n`` runs at the prior: the equilibrium at rest (or ``x0 (n, 13)``),
        zero biases and disturbances, covariance ``P0``.

        Parameters
        ----------
        n : int
        x0 : (n, 13) array, optional
        """
        self.n_runs = int(n)
        self.X = np.tile(self.x_eq, (n, 1)) if x0 is None else np.array(x0, dtype=float).reshape(n, 13)
        nb = self.model.n - 12 - self.n_dist
        self.bias = np.zeros((n, nb))
        self.dist = np.zeros((n, 6))
        P = np.diag(self.model.P0 / self.s ** 2)
        self.clones: list[dict] = []  # {"sensor", "captured", "X"} (and "col" on the fast path)
        if self.fast:
            # fixed layout: one 12-state slot per clone that can be alive at once (zero rows
            # and columns while free), allocated once per reset instead of per capture
            slots = sum(-(-self._latency[i] // per) for i, per in self._delayed)
            N = self.model.n
            self.P = np.zeros((n, N + 12 * slots, N + 12 * slots))
            self.P[:, :N, :N] = P
            self._CX = np.zeros((slots, n, 13))
            self._slot_of: list = [None] * slots
            self._slot_on = np.zeros(slots, dtype=np.bool_)
        else:
            self.P = np.tile(P, (n, 1, 1))
        self._field_last = {}
        self._fpred = None
        self.k = 0
        self._nis: dict[int, list] = {}
        #: per run: initialized (from the first pose fix, or from the start without a pose
        #: sensor) and the sample it happened at (-1 before)
        self.acquired = np.full(n, self.pose_index is None)
        self.acquired_at = np.where(self.acquired, 0, -1)

    @property
    def nis(self) -> dict:
        """Per sensor index: the normalized innovation squared of each of its updates, an
        ``(n,)`` array per update (NaN where the run's measurement was lost)."""
        return {i: [np.where(v[1], v[0], np.nan) if isinstance(v, tuple) else v for v in rows]
                for i, rows in self._nis.items()}

    @property
    def n_error(self) -> int:
        return self.model.n

    def estimate(self):
        """``(X̂ (n, 13), δx̂ (n, 12))``: the estimate and its deviation from the equilibrium."""
        eq = self.model.equilibrium
        dth = small_rotation(self.X[:, 6:10], eq.quaternion)
        dx = np.concatenate([self.X[:, 0:3] - eq.position, self.X[:, 3:6], dth, self.X[:, 10:13]], axis=1)
        return self.X.copy(), dx

    def covariance(self) -> np.ndarray:
        """Error covariance of the error states ``(n, N, N)`` in SI units (no clones)."""
        N = self.model.n
        return self.P[:, :N, :N] * np.outer(self.s, self.s)

    def _bias_of(self, i):
        bs = self.model.bias_slices[i]
        if bs is None:
            return None
        off = 12
        return slice(bs.start - off, bs.stop - off)

    # ------------------------------------------------------------------ predict
    def _rhs(self, X, Uc, dist):
        d = np.stack(self.itf.rhs(tuple(X.T), Uc, NUMPY), axis=1)
        if self.n_dist:
            d[:, 3:6] += dist[:, 0:3] / self.model.mass
            d[:, 10:13] += dist[:, 3:6] @ self.model.inertia_inv.T
        return d

    def _rk4(self, X, Uc, dist):
        """One RK4 step of the nominal state over the sample (numpy), quaternion renormalized."""
        h = self.sample_time
        k1 = self._rhs(X, Uc, dist)
        k2 = self._rhs(X + 0.5 * h * k1, Uc, dist)
        k3 = self._rhs(X + 0.5 * h * k2, Uc, dist)
        k4 = self._rhs(X + h * k3, Uc, dist)
        out = X + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        out[:, 6:10] /= np.linalg.norm(out[:, 6:10], axis=1, keepdims=True)
        return out

    def predict(self, u_applied) -> None:
        """Propagate over one control period with the applied input deviation ``(n, m)``.

        Parameters
        ----------
        u_applied : (n, m) array
            Input deviation from the equilibrium input held over the period (input units).
        """
        n = self.n_runs
        U = np.asarray(u_applied, dtype=float).reshape(n, -1) + self.u_eq
        X = self.X
        if self.jacobians == "estimate" and self._nb is not None:
            self._predict_compiled(X, U)
            return
        if self.jacobians == "estimate":
            Phi, Xn = self._transition(X, U)
            Xn[:, 6:10] /= np.linalg.norm(Xn[:, 6:10], axis=1, keepdims=True)
            self.X = Xn
        else:
            Phi = None
            self.X = self._rk4(X, tuple(U.T), self.dist)
        N = self.model.n
        if Phi is None:
            top = self.Phi_s @ self.P[:, :N, :]  # (n, N, Na), shared Φ: batched product
        elif self.fast:
            top = Phi @ self.P[:, :N, :]
        else:
            top = np.einsum("nij,njk->nik", Phi, self.P[:, :N, :])
        P = self.P.copy()
        P[:, :N, :] = top
        if Phi is None:
            P[:, :, :N] = P[:, :, :N] @ self.Phi_s.T
        elif self.fast:
            P[:, :, :N] = P[:, :, :N] @ Phi.transpose(0, 2, 1)
        else:
            P[:, :, :N] = np.einsum("nij,nkj->nik", P[:, :, :N], Phi)
        P[:, :N, :N] += self.Q_s
        self.P = 0.5 * (P + np.transpose(P, (0, 2, 1)))
        self.k += 1

    def _predict_compiled(self, X, U):
        """The prediction of :meth:`predict` (at the estimate): the compiled RK4 step with
        its Jacobian, then one compiled call per batch for the transition (the Taylor series
        on the 12 plant rows that move: ``Φ`` is the identity on biases, disturbances and
        clones) and ``P ← Φ P Φᵀ + Q`` touching only those rows and columns."""
        if self._step is None:
            self._build_step()
        n = X.shape[0]
        if self._step._c is None:  # interpreted (no C compiler): column-major as the compiled one
            Xn, J = self._step(X, U, self.dist)[:2]
            Jc = np.ascontiguousarray(J.transpose(0, 2, 1))
        else:
            out = _call_rows(self._step, (X, U, self.dist))
            Xn, Jc = out[0].reshape(n, 13), out[1]
            if len(out) == 4:  # the field sensors at the predicted state, for the next update
                self._fpred = (self.k + 1, out[2].reshape(n, -1), out[3],
                               U.copy() if self._freads_u else None)
        self._nb.predict(self.P, Xn, Jc, X, self.s, self.Q_s, self.sample_time, self._cols, self.model.n)
        self.X = Xn
        self.k += 1

    def _build_step(self):
        """The compiled RK4 step with its Jacobian; with the field sensors on one mount, the
        same function also gives their fields and Jacobians at the predicted state (the next
        update's, one call per sample instead of two)."""
        itf, n_dist, dt, suite = self.itf, self.n_dist, self.sample_time, self.model.suite
        ncol = 12 + n_dist
        mounts = list(dict.fromkeys(x.mount for x in suite if x.kind in ("hall", "magnetometer")))
        if len(mounts) == 1:
            mount = mounts[0]
            every = [i for i, x in enumerate(suite)
                     if x.kind in ("hall", "magnetometer") and x.mount == mount]
            P3 = 3 * len(every)
            key = ("step+field", id(itf), dt, n_dist, mount, tuple(tuple(suite[i].position) for i in every))
            self._step = _cached(key, itf, lambda: _Batched(
                _step_field_function(itf, dt, n_dist, [suite[i] for i in every], mount),
                [(13, 1), (6, ncol), (P3, 1), (P3, 12)]))
            self._fmount = mount
            # an input-dependent field (electromagnets) is reused only at the same input
            self._freads_u = bool(itf.n_inputs) and _field_reads_inputs(itf, [suite[i] for i in every], mount)
            self._field_fun(mount)  # for an update at a state that is not the predicted one
        else:
            self._step = _cached(("step", id(itf), dt, n_dist), itf, lambda: _Batched(
                _error_functions(itf, dt, n_dist), [(13, 1), (6, ncol)]))
        dist = self.model.dist
        dcols = [] if dist is None else list(range(dist.start, dist.stop))
        self._cols = np.array(list(range(12)) + dcols, dtype=np.int64)

    def _transition(self, X, U):
        """Scaled error transition per run at the estimate, and the propagated nominal state.

        ``Φ = expm(F T)`` with ``F`` the error-state Jacobian at the estimate: CasADi AD of
        the image model's ``v̇`` and ``ω̇`` through the error chart, ``δṙ = δv`` and the
        body-axis attitude error ``δθ̇ = −[ω̂]ₓ δθ + δω``; biases and disturbances constant.
        """
        from ..plant.jacobians import skew

        N = self.model.n
        s = self.s
        dt = self.sample_time
        dcols = [] if self.model.dist is None else list(range(self.model.dist.start, self.model.dist.stop))
        cols = list(range(12)) + dcols
        if self.fast:
            if self._step is None:
                itf, n_dist = self.itf, self.n_dist
                self._step = _cached(("step", id(itf), dt, n_dist), itf, lambda: _Batched(
                    _error_functions(itf, dt, n_dist), [(13, 1), (6, len(cols))]))
            Xn, J = self._step(X, U, self.dist)
            n = X.shape[0]
            F = np.zeros((n, N, N))
            F[:, 0:3, 3:6] = np.eye(3)
            F[:, 3:6, cols] = J[:, 0:3]
            F[:, 6:9, 6:9] = -skew(X[:, 10:13])
            F[:, 6:9, 9:12] = np.eye(3)
            F[:, 9:12, cols] = J[:, 3:6]
            return _expm_taylor(F * dt) * (1.0 / s)[:, None] * s[None, :], Xn
        if self._trans is None:
            self._trans = _error_functions(self.itf, self.sample_time, self.n_dist)
        out = np.empty((self.n_runs, N, N))
        Xn = np.empty_like(X)
        for i in range(self.n_runs):
            xn, J = self._trans(X[i], U[i], self.dist[i])
            Xn[i] = np.asarray(xn).reshape(13)
            J = np.asarray(J)
            F = np.zeros((N, N))
            F[0:3, 3:6] = np.eye(3)
            F[np.ix_(range(3, 6), cols)] = J[0:3]
            F[6:9, 6:9] = -skew(X[i, 10:13])
            F[6:9, 9:12] = np.eye(3)
            F[np.ix_(range(9, 12), cols)] = J[3:6]
            out[i] = _expm_taylor(F * dt) * (1.0 / s)[:, None] * s[None, :]
        return out, Xn

    # ------------------------------------------------------------------ update
    def update(self, deliveries, u_prev=None) -> None:
        """Fold the measurements delivered at this sample into the estimate.

        Parameters
        ----------
        deliveries : sequence of Delivery
            From :meth:`fpcontrol.plant.sensors.SensorSimulator.sample`.
        u_prev : (n, m) array, optional
            Input deviation held over the period before this sample (accelerometers and
            electromagnet fields read it).
        """
        n = self.n_runs
        U = (np.zeros((n, self.itf.n_inputs)) if u_prev is None
             else np.asarray(u_prev, dtype=float).reshape(n, -1)) + self.u_eq
        fixes = []
        if not self.acquired.all():
            # acquisition: runs not yet initialized use no measurement; a valid pose fix
            # initializes them (after the others' updates)
            import dataclasses

            fixes = [d for d in deliveries if d.sensor == self.pose_index]
            deliveries = [dataclasses.replace(d, valid=np.asarray(d.valid, dtype=bool) & self.acquired)
                          for d in deliveries]
        # a measurement no run may use carries nothing (its clone is dropped on schedule)
        lat = self._latency
        now, late = [], []
        for d in deliveries:
            if d.valid.any() if isinstance(d.valid, np.ndarray) else np.any(d.valid):
                (late if lat[d.sensor] else now).append(d)
        if now:
            self._update(now, U, clone=None)
        for d in late:
            c = next((c for c in self.clones if c["sensor"] == d.sensor and c["captured"] == d.captured),
                     None)
            if c is not None:
                self._update([d], U, clone=c)
        for d in fixes:
            self._acquire(d)
        self._expire()
        self._capture()

    def _acquire(self, d) -> None:
        """Initialize the runs without a solution from the pose fix ``d`` (module notes)."""
        new = np.flatnonzero(~self.acquired & np.asarray(d.valid, dtype=bool))
        if new.size == 0:
            return
        self._fpred = None
        N = self.model.n
        X = self.X[new].copy()
        X[:, 0:3] = d.values[new, 0:3]
        X[:, 3:6] = 0.0
        q = np.asarray(d.values[new, 3:7], dtype=float)
        X[:, 6:10] = q / np.linalg.norm(q, axis=1, keepdims=True)
        X[:, 10:13] = 0.0
        P = np.diag(self.model.P0 / self.s ** 2)
        R = np.asarray(self.model.R[d.sensor], dtype=float)
        for k, j in enumerate((0, 1, 2, 6, 7, 8)):
            P[j, j] = R[k] / self.s[j] ** 2
        # over the latency: the nominal model at the equilibrium input (held by the loop),
        # no disturbance estimate yet
        Uc = tuple(np.tile(self.u_eq, (new.size, 1)).T)
        for _ in range(self.k - d.captured):
            X = self._rk4(X, Uc, np.zeros((new.size, 6)))
            P = self.Phi_s @ P @ self.Phi_s.T + self.Q_s
        # pending clones of these runs: as if captured now
        Na = self.P.shape[1]
        Pa = np.zeros((Na, Na))
        Pa[:N, :N] = P
        starts = [self._clone_start(c) for c in self.clones]
        for j, a in enumerate(starts):
            c = slice(a, a + 12)
            Pa[c, :N] = P[:12, :]
            Pa[:N, c] = P[:, :12]
            for b in starts:
                Pa[c, b:b + 12] = P[:12, :12]
            self.clones[j]["X"][new] = X
        self.X[new] = X
        self.P[new] = 0.5 * (Pa + Pa.T)
        self.bias[new] = 0.0
        self.dist[new] = 0.0
        self.acquired[new] = True
        self.acquired_at[new] = self.k

    def _expire(self):
        if not self.clones:
            return
        for c in list(self.clones):
            if c["captured"] + self._latency[c["sensor"]] <= self.k:
                self._drop(c)

    def _clone_start(self, c) -> int:
        """First covariance row of clone ``c``: its slot (fast path), or its place in the list."""
        if self.fast:
            return c["col"]
        return self.model.n + 12 * self._clone_index(c)

    def _drop(self, c):
        N = self.model.n
        if self.fast:  # free the slot: zero rows and columns
            a = c["col"]
            self.P[:, a:a + 12, :] = 0.0
            self.P[:, :, a:a + 12] = 0.0
            self._slot_of[(a - N) // 12] = None
            self._slot_on[(a - N) // 12] = False
            self.clones.remove(c)
            return
        j = self._clone_index(c)
        idx = np.r_[np.arange(0, N + 12 * j), np.arange(N + 12 * (j + 1), self.P.shape[1])]
        self.P = self.P[:, idx][:, :, idx]
        self.clones.pop(j)

    def _clone_index(self, c) -> int:
        return next(j for j, o in enumerate(self.clones) if o is c)

    def _capture(self):
        """Clone the plant error states at the scheduled captures of delayed sensors."""
        for i, per in self._delayed:
            if self.k % per:
                continue
            if self.fast:
                self._capture_slot(i)
                continue
            P = self.P
            Na = P.shape[1]
            new = np.zeros((self.n_runs, Na + 12, Na + 12))
            new[:, :Na, :Na] = P
            new[:, Na:, :Na] = P[:, :12, :]
            new[:, :Na, Na:] = P[:, :, :12]
            new[:, Na:, Na:] = P[:, :12, :12]
            self.P = new
            self.clones.append({"sensor": i, "captured": self.k, "X": self.X.copy()})

    def _capture_slot(self, i):
        """Clone into a free slot of the fixed layout (a new slot when none is free)."""
        N = self.model.n
        if None not in self._slot_of:  # more clones alive than the schedule said: grow once
            n, Na = self.P.shape[0], self.P.shape[1]
            P = np.zeros((n, Na + 12, Na + 12))
            P[:, :Na, :Na] = self.P
            self.P = P
            self._CX = np.concatenate([self._CX, np.zeros((1, n, 13))])
            for c in self.clones:  # views into the new clone array
                c["X"] = self._CX[(c["col"] - N) // 12]
            self._slot_of.append(None)
            self._slot_on = np.append(self._slot_on, False)
        j = self._slot_of.index(None)
        a = N + 12 * j
        P = self.P
        P[:, a:a + 12, :] = P[:, :12, :]  # rows first: the slot's own block comes from them
        P[:, :, a:a + 12] = P[:, :, :12]
        self._CX[j] = self.X
        c = {"sensor": i, "captured": self.k, "X": self._CX[j], "col": a}
        self._slot_of[j] = c
        self._slot_on[j] = True
        self.clones.append(c)

    def _field_eval(self, mount, Xref, U):
        """Compiled field readings and Jacobians of every field sensor on ``mount``:
        ``(sensor indices, B (n, P, 3), dB/dx (n, P, 3, 12))``, evaluated once per state
        batch (the update's predictions and rows share it)."""
        hit = self._field_last.get(mount)
        if hit is not None and hit[0] is Xref and hit[1] is U:
            return hit[2]
        every, fun = self._field_fun(mount)
        B, J = fun(Xref, U)
        n = Xref.shape[0]
        out = (every, B.reshape(n, len(every), 3), J.reshape(n, len(every), 3, 12))
        self._field_last[mount] = (Xref, U, out)  # held: the identity check stays sound
        return out

    def _field_fun(self, mount):
        """``(sensor indices, compiled field function)`` of the field sensors on ``mount``."""
        f = self._fields.get(mount)
        if f is None:
            suite = self.model.suite
            every = [i for i, s in enumerate(suite)
                     if s.kind in ("hall", "magnetometer") and s.mount == mount]
            itf = self.itf
            f = self._fields[mount] = (every, _cached(
                ("field", id(itf), mount, tuple(tuple(suite[i].position) for i in every)), itf,
                lambda: _Batched(_field_function(itf, [suite[i] for i in every], mount),
                                 [(3 * len(every), 1), (3 * len(every), 12)])))
        return f

    def _measurement_rows(self, ids, Xref, U):
        """Plant Jacobians ``(n, p_i, 12)`` of sensors ``ids``: at the equilibrium, or at the
        estimate (field sensors of one mount in one closed-form evaluation)."""
        suite = self.model.suite
        out = {}
        field = {}
        for i in ids:
            s = suite[i]
            H = self.model.H[i][:, :12]
            if self.jacobians == "equilibrium" or s.kind in ("pose", "gyro"):
                out[i] = np.broadcast_to(H, (self.n_runs,) + H.shape)
            elif s.kind in ("hall", "magnetometer"):
                field.setdefault(s.mount, []).append(i)
            else:
                out[i] = np.stack([measurement_jacobian(s, self.itf, Xref[r], U[r])[0]
                                   for r in range(self.n_runs)])
        if field and self.fast:
            for mount, idx in field.items():
                every, _, J = self._field_eval(mount, Xref, U)
                for i in idx:
                    s = suite[i]
                    Ji = J[:, every.index(i)]
                    out[i] = (s.axis @ Ji)[:, None, :] if s.kind == "hall" else Ji
            return out
        for mount, idx in field.items():
            pts = np.array([suite[i].position for i in idx])
            J = np.stack([field_jacobian(self.itf, pts, Xref[r, 0:3], Xref[r, 6:10], U[r], mount=mount)[1]
                          for r in range(self.n_runs)])  # (n, P, 3, 12)
            for col, i in enumerate(idx):
                s = suite[i]
                out[i] = np.einsum("c,ncj->nj", s.axis, J[:, col])[:, None, :] if s.kind == "hall" \
                    else J[:, col]
        return out

    def _plan_of(self, deliveries, clone):
        """The compiled update's layout for this combination of sensors (and clone), built
        once: None where it does not serve (an accelerometer, a pose sensor with a bias: the
        numpy update then runs)."""
        Na = self.P.shape[1]
        key = (tuple([d.sensor for d in deliveries]), None if clone is None else clone["col"], Na)
        plan = self._plans.get(key, False)
        if plan is not False:
            return plan
        self._plans[key] = plan = _compiled_plan(self, key[0], key[1], Na)
        return plan

    def _update(self, deliveries, U, clone):
        if self._nb is not None:
            plan = self._plan_of(deliveries, clone)
            if plan is not None:
                return self._update_compiled(plan, deliveries, U, clone)
        N = self.model.n
        Na = self.P.shape[1]
        n = self.n_runs
        Hs, rs, sd, valid, ids = [], [], [], [], []
        Xref = self.X if clone is None else clone["X"]
        suite = self.model.suite
        if self.fast:
            preds = [None] * len(deliveries)
            other = [j for j, d in enumerate(deliveries)
                     if suite[d.sensor].kind not in ("hall", "magnetometer")]
            got = measure_many([suite[deliveries[j].sensor] for j in other], self.itf, Xref, U)
            for j, pr in zip(other, got, strict=True):
                preds[j] = pr
            for j, d in enumerate(deliveries):
                s = suite[d.sensor]
                if preds[j] is None:
                    every, B, _ = self._field_eval(s.mount, Xref, U)
                    Bi = B[:, every.index(d.sensor)]
                    preds[j] = (Bi @ s.axis)[:, None] if s.kind == "hall" else Bi
        else:
            preds = measure_many([suite[d.sensor] for d in deliveries], self.itf, Xref, U)
        rows_of = self._measurement_rows([d.sensor for d in deliveries], Xref, U)
        for d, pred in zip(deliveries, preds, strict=True):
            i = d.sensor
            s = suite[i]
            b = self._bias_of(i)
            if b is not None:
                if s.kind == "pose":
                    bb = self.bias[:, b]
                    pred = np.concatenate([pred[:, 0:3] + bb[:, 0:3],
                                           compose_rotation_vector(pred[:, 3:7], bb[:, 3:6])], axis=1)
                else:
                    pred = pred + self.bias[:, b]
            r = residual(s, d.values, pred)
            H = np.zeros((n, s.n_channels, Na))
            rows = rows_of[i]
            if clone is None:
                H[:, :, :12] = rows
            else:
                a = self._clone_start(clone)
                H[:, :, a:a + 12] = rows
            full = self.model.H[i]
            if N > 12:
                H[:, :, 12:N] = full[:, 12:N]
            Hs.append(H)
            rs.append(r)
            sd.append(np.sqrt(self.model.R[i]))
            valid.append(np.asarray(d.valid, dtype=bool))
            ids.append((i, s.n_channels))
        H = np.concatenate(Hs, axis=1)
        r = np.concatenate(rs, axis=1)
        sd = np.concatenate(sd)
        sa = np.r_[self.s, np.ones(Na - N)]
        # clones are scaled like the plant error states
        if Na > N:
            sa[N:] = np.tile(self.s[:12], (Na - N) // 12)
        Hn = H * sa[None, None, :] / sd[None, :, None]
        rn = r / sd[None, :]
        mask = np.concatenate([np.repeat(v[:, None], p, axis=1)
                               for v, (_, p) in zip(valid, ids, strict=True)], axis=1)
        Hn = np.where(mask[:, :, None], Hn, 0.0)
        rn = np.where(mask, rn, 0.0)
        P = self.P
        if self.fast:
            PHt = P @ Hn.transpose(0, 2, 1)
            S = Hn @ PHt + np.eye(Hn.shape[1])[None]
            Sinv = np.linalg.inv(S)
            K = PHt @ Sinv
            dx = (K @ rn[:, :, None])[:, :, 0]
            P = P - K @ PHt.transpose(0, 2, 1)
        else:
            PHt = np.einsum("nij,nkj->nik", P, Hn)
            S = np.einsum("nij,njk->nik", Hn, PHt) + np.eye(Hn.shape[1])[None]
            Sinv = np.linalg.inv(S)
            K = np.einsum("nij,njk->nik", PHt, Sinv)
            dx = np.einsum("nij,nj->ni", K, rn)
            P = P - np.einsum("nij,nkj->nik", K, PHt)
        self.P = 0.5 * (P + np.transpose(P, (0, 2, 1)))
        # NIS per sensor (valid runs only)
        off = 0
        for (i, p), v in zip(ids, valid, strict=True):
            sl = slice(off, off + p)
            nis = np.einsum("ni,nij,nj->n", rn[:, sl], np.linalg.inv(S[:, sl, sl]), rn[:, sl])
            self._nis.setdefault(i, []).append(np.where(v, nis, np.nan))
            off += p
        e = dx * sa[None, :]
        self._inject(e[:, :N])
        for c in self.clones:
            a = self._clone_start(c)
            if self.fast:
                c["X"][...] = _fold(c["X"], e[:, a:a + 12])  # in its slot
            else:
                c["X"] = _fold(c["X"], e[:, a:a + 12])

    def _update_compiled(self, plan, deliveries, U, clone):
        """The update of :meth:`_update` in one compiled call per batch (module notes):
        residuals (the pose attitude as a body rotation vector), the rows at the estimate, the
        scaled algebra, the NIS of each sensor and the fold into the state, biases,
        disturbances and clones."""
        n = self.n_runs
        Xref = self.X if clone is None else clone["X"]
        fp, self._fpred = self._fpred, None  # the predicted state's fields: for this update only
        if plan.mounts and fp is not None and clone is None and fp[0] == self.k and \
                plan.mounts[0][0] == self._fmount and (fp[3] is None or np.array_equal(fp[3], U)):
            B, Hf = fp[1], fp[2]
        elif plan.mounts:
            B, Hf = self._field_raw(plan.mounts[0][0], Xref, U)
        else:
            B, Hf = np.zeros((n, 0)), np.zeros((n, 12, 0))
        Y = deliveries[0].values if len(deliveries) == 1 else \
            np.concatenate([d.values for d in deliveries], axis=1)
        valid = np.empty((n, len(deliveries)), dtype=np.bool_)
        for j, d in enumerate(deliveries):
            valid[:, j] = d.valid
        nis = np.empty((n, len(deliveries)))
        self._nb.update(self.P, self.X, self.bias, self.dist, self._CX, self._slot_on,
                        -1 if clone is None else (clone["col"] - self.model.n) // 12,
                        B, Hf, np.ascontiguousarray(Y, dtype=float), valid, plan, nis)
        for j, d in enumerate(deliveries):
            self._nis.setdefault(d.sensor, []).append((nis[:, j], valid[:, j]))

    def _field_raw(self, mount, Xref, U):
        """The compiled field function of ``mount``'s sensors at ``Xref``: its raw outputs, the
        fields ``(n, 3P)`` and their Jacobians column-major ``(n, 12, 3P)`` (no copies)."""
        fun = self._field_fun(mount)[1]
        if fun._c is None:  # interpreted: the generic evaluation, rearranged
            every, B, J = self._field_eval(mount, Xref, U)
            n = Xref.shape[0]
            return B.reshape(n, -1), np.ascontiguousarray(J.reshape(n, -1, 12).transpose(0, 2, 1))
        B, H = _call_rows(fun, (Xref, U))
        return B.reshape(Xref.shape[0], -1), H

    def _inject(self, e):
        self.X = _fold(self.X, e[:, :12])
        nb = self.bias.shape[1]
        if nb:
            self.bias = self.bias + e[:, 12:12 + nb]
        if self.n_dist:
            self.dist = self.dist + e[:, 12 + nb:12 + nb + 6]


def _expm_taylor(A, order: int = 6):
    """``expm(A)`` by its Taylor series, for ``‖A‖`` well below one (``F T``: the fastest
    mode times the sample, 0.12 on the CubeSat): the truncation is ``‖A‖⁷/7!`` relative
    (7e-11 there). Plain small matrix products: no LAPACK call, whose threads would spin
    against the closed loop's own work."""
    out = np.eye(A.shape[-1])
    term = out
    for j in range(1, order + 1):
        term = term @ A / j
        out = out + term
    return out


def _fold(X, e):
    """The nominal state corrected by an error ``e (n, 12)`` (attitude multiplicatively)."""
    out = X.copy()
    out[:, 0:6] += e[:, 0:6]
    out[:, 6:10] = compose_rotation_vector(X[:, 6:10], e[:, 6:9])
    out[:, 10:13] += e[:, 9:12]
    return out




# ---------------------------------------------------------------------------- compiled algebra
@dataclass(frozen=True)
class _Plan:
    """The layout of one compiled update (one combination of sensors, one clone or none).

    ``T (p, nc)`` holds the static, unscaled measurement rows on the covariance columns
    ``hc`` the update touches (the others are zero in every row); the plant (or clone)
    columns of rows taken at the estimate start at ``pos12`` in ``hc`` and come from
    ``row_dyn`` rows of the field sensors' Jacobians. The raw prediction ``z[j]`` is entry
    ``g_idx[j]`` of the reference state (``g_src`` 0) or of the field channels (1), plus bias
    ``g_bias[j]`` (-1: none); channel rows are plain differences (``row_kind`` 0) or a pose
    attitude (1 on its first row, 2 on the others) read from raw entry ``row_raw``. The field
    channels are ``proj`` times the compiled field function's raw output (one mount).
    """

    T: np.ndarray
    hc: np.ndarray
    pos12: int
    G: np.ndarray  # (3, m): g_src, g_idx, g_bias
    R: np.ndarray  # (4, p): row_kind, row_raw, row_blk, row_dyn
    proj: np.ndarray  # (p_f, 3P): field channels of the raw field output (one mount)
    sd: np.ndarray
    sa: np.ndarray
    blk: np.ndarray
    n_err: int
    mounts: tuple
    dynamic: bool


def _compiled_plan(ekf, sensors, clone_col, Na):
    """The :class:`_Plan` of ``sensors`` updating the state (``clone_col`` None) or the clone
    starting at that covariance row; None for what only the numpy update serves."""
    model = ekf.model
    suite = model.suite
    N = model.n
    for i in sensors:
        k = suite[i].kind
        if k not in ("pose", "gyro", "hall", "magnetometer") or \
                (k == "pose" and model.bias_slices[i] is not None):
            return None
    estimate = ekf.jacobians == "estimate"
    c0 = 0 if clone_col is None else int(clone_col)
    field_off, mounts, off = {}, [], 0
    for mount in dict.fromkeys(suite[i].mount for i in sensors if suite[i].kind in ("hall", "magnetometer")):
        every = [j for j, x in enumerate(suite) if x.kind in ("hall", "magnetometer") and x.mount == mount]
        rows = []
        for col, j in enumerate(every):
            x = suite[j]
            field_off[j] = off
            for c in range(1 if x.kind == "hall" else 3):
                r = np.zeros(3 * len(every))
                if x.kind == "hall":
                    r[3 * col:3 * col + 3] = x.axis
                else:
                    r[3 * col + c] = 1.0
                rows.append(r)
                off += 1
        mounts.append((mount, np.array(rows)))
    if len(mounts) > 1:  # field sensors on both bodies: the numpy update
        return None
    p = sum(suite[i].n_channels for i in sensors)
    H = np.zeros((p, Na))
    dyn_cols = np.zeros(Na, dtype=bool)
    g_src, g_idx, g_bias = [], [], []
    row_kind, row_raw, row_blk, row_dyn = [], [], [], []
    blk = [0]
    r0 = raw0 = 0
    dynamic = False
    for b, i in enumerate(sensors):
        x = suite[i]
        pc = x.n_channels
        bs = model.bias_slices[i]
        Hs = model.H[i]
        rows = slice(r0, r0 + pc)
        if x.kind == "pose":
            g_src += [0] * 7
            g_idx += [0, 1, 2, 6, 7, 8, 9]
            g_bias += [-1] * 7
            row_kind += [0, 0, 0, 1, 2, 2]
            row_raw += [raw0, raw0 + 1, raw0 + 2, raw0 + 3, raw0 + 3, raw0 + 3]
            row_dyn += [-1] * 6
        else:
            field = x.kind in ("hall", "magnetometer")
            g_src += [1 if field else 0] * pc
            g_idx += [field_off[i] + c for c in range(pc)] if field else [10, 11, 12]
            g_bias += [-1] * pc if bs is None else list(range(bs.start - 12, bs.stop - 12))
            row_kind += [0] * pc
            row_raw += list(range(raw0, raw0 + pc))
            if field and estimate:
                row_dyn += [field_off[i] + c for c in range(pc)]
                dyn_cols[c0:c0 + 12] = True
                dynamic = True
            else:
                row_dyn += [-1] * pc
        if row_dyn[-1] < 0:
            H[rows, c0:c0 + 12] = Hs[:, :12]
        H[rows, 12:N] = Hs[:, 12:N]
        row_blk += [b] * pc
        r0 += pc
        raw0 += x.raw_size
        blk.append(r0)
    hc = np.flatnonzero(np.any(H != 0.0, axis=0) | dyn_cols).astype(np.int64)
    pos12 = int(np.searchsorted(hc, c0)) if dynamic else -1
    sd = np.concatenate([np.sqrt(model.R[i]) for i in sensors])
    sa = np.r_[ekf.s, np.tile(ekf.s[:12], (Na - N) // 12)]
    G = np.ascontiguousarray(np.array([g_src, g_idx, g_bias], dtype=np.int64))
    R = np.ascontiguousarray(np.array([row_kind, row_raw, row_blk, row_dyn], dtype=np.int64))
    proj = np.ascontiguousarray(mounts[0][1]) if mounts else np.zeros((0, 0))
    return _Plan(np.ascontiguousarray(H[:, hc]), hc, pos12, G, R, proj, sd=sd, sa=sa,
                 blk=np.asarray(blk, np.int64), n_err=N, mounts=tuple(mounts), dynamic=dynamic)


# Written for numba (compiled by fpcontrol.plant.compiled.compile_kernel, which binds the
# shared quaternion product); plain loops over the runs of a batch, no allocation per run.
def _k_chol(S, L, lo, hi):
    """Lower Cholesky factor of ``S[lo:hi, lo:hi]`` into ``L[:hi-lo, :hi-lo]``."""
    q = hi - lo
    for i in range(q):
        for j in range(i + 1):
            acc = S[lo + i, lo + j]
            for m in range(j):
                acc -= L[i, m] * L[j, m]
            if i == j:
                L[i, i] = np.sqrt(acc) if acc > 0.0 else np.nan
            else:
                L[i, j] = acc / L[j, j]


def _k_fold(x, e, off):
    """``x (13,)`` corrected by the error ``e[off:off+12]`` in place: position, velocity and
    rate added, the attitude ``q ← q ⊗ exp(δθ/2)`` (the exponential as scipy's
    ``Rotation.from_rotvec``: its series below 1e-3 rad)."""
    for c in range(6):
        x[c] += e[off + c]
    for c in range(3):
        x[10 + c] += e[off + 9 + c]
    tx, ty, tz = e[off + 6], e[off + 7], e[off + 8]
    angle = np.sqrt(tx * tx + ty * ty + tz * tz)
    if angle <= 1e-3:
        a2 = angle * angle
        scale = 0.5 - a2 / 48.0 + a2 * a2 / 3840.0
    else:
        scale = np.sin(0.5 * angle) / angle
    qx, qy, qz, qw = quaternion_multiply_components(
        (x[6], x[7], x[8], x[9]), (scale * tx, scale * ty, scale * tz, np.cos(0.5 * angle)))
    x[6], x[7], x[8], x[9] = qx, qy, qz, qw


def _k_update(P, X, bias, dist, CX, on, slot, Braw, Hraw, Y, valid, T, hc, pos12, G, R, proj, sd, sa,
              blk, n_err, nis):
    n, Na = P.shape[0], P.shape[1]
    p, nc, m = T.shape[0], hc.shape[0], G.shape[1]
    g_src, g_idx, g_bias = G[0], G[1], G[2]
    row_kind, row_raw, row_blk, row_dyn = R[0], R[1], R[2], R[3]
    pf, nraw = proj.shape[0], proj.shape[1]
    Fk = np.empty(pf)
    Hk = np.empty((pf, 12))
    nb = bias.shape[1]
    nd = n_err - 12 - nb
    Z = np.empty(m)
    r = np.empty(p)
    Hn = np.empty((p, nc))
    PHt = np.empty((p, Na))  # (P Hᵀ)ᵀ = H P: rows contiguous, as K below
    S = np.empty((p, p))
    L = np.empty((p, p))
    K = np.empty((p, Na))  # Kᵀ
    w = np.empty(p)
    e = np.empty(Na)
    for k in range(n):
        Xr = X[k] if slot < 0 else CX[slot, k]
        for d in range(pf):  # field channels and their rows (the Jacobian is column-major)
            acc = 0.0
            for q in range(nraw):
                acc += proj[d, q] * Braw[k, q]
            Fk[d] = acc
            if Hraw.shape[2] == nraw:
                for c in range(12):
                    acc = 0.0
                    for q in range(nraw):
                        acc += proj[d, q] * Hraw[k, c, q]
                    Hk[d, c] = acc
        for j in range(m):
            z = Xr[g_idx[j]] if g_src[j] == 0 else Fk[g_idx[j]]
            if g_bias[j] >= 0:
                z = z + bias[k, g_bias[j]]
            Z[j] = z
        for i in range(p):
            j = row_raw[i]
            if row_kind[i] == 0:
                r[i] = Y[k, j] - Z[j]
            elif row_kind[i] == 1:  # body rotation vector from the predicted to the measured attitude
                ny = np.sqrt(Y[k, j] ** 2 + Y[k, j + 1] ** 2 + Y[k, j + 2] ** 2 + Y[k, j + 3] ** 2)
                nz = np.sqrt(Z[j] ** 2 + Z[j + 1] ** 2 + Z[j + 2] ** 2 + Z[j + 3] ** 2)
                cx, cy, cz, cw = quaternion_multiply_components(
                    (-Z[j] / nz, -Z[j + 1] / nz, -Z[j + 2] / nz, Z[j + 3] / nz),
                    (Y[k, j] / ny, Y[k, j + 1] / ny, Y[k, j + 2] / ny, Y[k, j + 3] / ny))
                nq = np.sqrt(cx * cx + cy * cy + cz * cz + cw * cw)
                cx, cy, cz, cw = cx / nq, cy / nq, cz / nq, cw / nq
                if cw < 0.0:
                    cx, cy, cz, cw = -cx, -cy, -cz, -cw
                sv = np.sqrt(cx * cx + cy * cy + cz * cz)
                scale = 2.0 * np.arctan2(sv, cw) / sv if sv > 0.0 else 2.0
                r[i], r[i + 1], r[i + 2] = cx * scale, cy * scale, cz * scale
        for i in range(p):
            if valid[k, row_blk[i]]:
                for c in range(nc):
                    Hn[i, c] = T[i, c] * sa[hc[c]] / sd[i]
                d = row_dyn[i]
                if d >= 0:
                    for c in range(12):
                        Hn[i, pos12 + c] = Hk[d, c] * sa[hc[pos12 + c]] / sd[i]
                r[i] = r[i] / sd[i]
            else:
                for c in range(nc):
                    Hn[i, c] = 0.0
                r[i] = 0.0
        # loops written as row updates (a[:] += x * b[:]) over contiguous rows: vectorized
        Pk = P[k]
        for i in range(p):  # (H P)[i] = sum_c H[i, c] P[hc[c]] (P symmetric)
            for a in range(Na):
                PHt[i, a] = 0.0
            for c in range(nc):
                h = Hn[i, c]
                if h != 0.0:
                    row = Pk[hc[c]]
                    for a in range(Na):
                        PHt[i, a] += h * row[a]
        for i in range(p):
            for j in range(p):
                acc = 0.0
                for c in range(nc):
                    acc += Hn[i, c] * PHt[j, hc[c]]
                S[i, j] = acc + (1.0 if i == j else 0.0)
        for b in range(blk.shape[0] - 1):  # NIS of each sensor: |L_b^-1 r_b|^2
            lo, hi = blk[b], blk[b + 1]
            _k_chol(S, L, lo, hi)
            acc = 0.0
            for i in range(hi - lo):
                v = r[lo + i]
                for j in range(i):
                    v -= L[i, j] * w[j]
                w[i] = v / L[i, i]
                acc += w[i] * w[i]
            nis[k, b] = acc
        _k_chol(S, L, 0, p)
        for i in range(p):  # Kᵀ = S^-1 (H P): forward substitution, then back, on whole rows
            for a in range(Na):
                K[i, a] = PHt[i, a]
            for j in range(i):
                lij = L[i, j]
                for a in range(Na):
                    K[i, a] -= lij * K[j, a]
            d = 1.0 / L[i, i]
            for a in range(Na):
                K[i, a] *= d
        for i in range(p - 1, -1, -1):
            for j in range(i + 1, p):
                lji = L[j, i]
                for a in range(Na):
                    K[i, a] -= lji * K[j, a]
            d = 1.0 / L[i, i]
            for a in range(Na):
                K[i, a] *= d
        for a in range(Na):
            e[a] = 0.0
        for i in range(p):
            ri = r[i]
            for a in range(Na):
                e[a] += K[i, a] * ri
        for a in range(Na):
            e[a] *= sa[a]
            row = Pk[a]
            for i in range(p):  # P <- P - K (H P)
                kai = K[i, a]
                if kai != 0.0:
                    hp = PHt[i]
                    for b in range(Na):
                        row[b] -= kai * hp[b]
        for a in range(Na):  # symmetric part
            for b in range(a + 1, Na):
                v = 0.5 * (Pk[a, b] + Pk[b, a])
                Pk[a, b] = v
                Pk[b, a] = v
        _k_fold(X[k], e, 0)
        for c in range(nb):
            bias[k, c] += e[12 + c]
        for c in range(nd):
            dist[k, c] += e[12 + nb + c]
        for j in range(on.shape[0]):
            if on[j]:
                _k_fold(CX[j, k], e, n_err + 12 * j)


def _k_predict(P, Xn, J, X, s, Qs, dt, cols, n_err):
    n, Na, c = P.shape[0], P.shape[1], cols.shape[0]
    A = np.empty((12, c))
    term = np.empty((12, c))
    nxt = np.empty((12, c))
    Phi = np.empty((12, c))
    M = np.empty((12, Na))
    B = np.empty((12, 12))
    for k in range(n):
        nq = np.sqrt(Xn[k, 6] ** 2 + Xn[k, 7] ** 2 + Xn[k, 8] ** 2 + Xn[k, 9] ** 2)
        for i in range(6, 10):
            Xn[k, i] = Xn[k, i] / nq
        # F T on the 12 rows that move (columns: plant, then disturbances)
        for i in range(12):
            for j in range(c):
                A[i, j] = 0.0
        wx, wy, wz = X[k, 10], X[k, 11], X[k, 12]
        for i in range(3):
            A[i, 3 + i] = dt
            A[6 + i, 9 + i] = dt
            for j in range(c):
                A[3 + i, j] = J[k, j, i] * dt
                A[9 + i, j] = J[k, j, 3 + i] * dt
        A[6, 7], A[6, 8], A[7, 6] = wz * dt, -wy * dt, -wz * dt  # -[w]x T
        A[7, 8], A[8, 6], A[8, 7] = wx * dt, wy * dt, -wx * dt
        for i in range(12):  # Taylor series, order 6 (_expm_taylor)
            for j in range(c):
                term[i, j] = A[i, j]
                Phi[i, j] = (1.0 if i == j else 0.0) + A[i, j]
        for o in range(2, 7):
            for i in range(12):
                for j in range(c):
                    nxt[i, j] = 0.0
                for q in range(12):
                    t = term[i, q]
                    if t == 0.0:
                        continue
                    if q < 3:  # the rows of F T that are not dense: δṙ = δv
                        nxt[i, 3 + q] += t * A[q, 3 + q]
                    elif 6 <= q < 9:  # δθ̇ = -[ω]x δθ + δω
                        nxt[i, 6] += t * A[q, 6]
                        nxt[i, 7] += t * A[q, 7]
                        nxt[i, 8] += t * A[q, 8]
                        nxt[i, q + 3] += t * A[q, q + 3]
                    else:
                        for j in range(c):
                            nxt[i, j] += t * A[q, j]
            for i in range(12):
                for j in range(c):
                    term[i, j] = nxt[i, j] / o
                    Phi[i, j] += term[i, j]
        Pk = P[k]
        for i in range(12):  # scaled coordinates; M = Φ P on the moving rows
            for j in range(c):
                Phi[i, j] = Phi[i, j] * (1.0 / s[i]) * s[cols[j]]
            for a in range(Na):
                M[i, a] = 0.0
            for j in range(c):
                ph = Phi[i, j]
                row = Pk[cols[j]]
                for a in range(Na):
                    M[i, a] += ph * row[a]
        for i in range(12):
            for l in range(12):
                acc = 0.0
                for j in range(c):
                    acc += M[i, cols[j]] * Phi[l, j]
                B[i, l] = acc
        for i in range(12):
            for l in range(12):
                P[k, i, l] = 0.5 * ((B[i, l] + Qs[i, l]) + (B[l, i] + Qs[l, i]))
            for a in range(12, Na):
                v = M[i, a] + (Qs[i, a] if a < n_err else 0.0)
                P[k, i, a] = v
                P[k, a, i] = v
        for a in range(12, n_err):
            for b in range(12, n_err):
                P[k, a, b] += Qs[a, b]


_KERNELS: dict = {}


def _kernels():
    """The compiled update and prediction (numba, built once per process and cached on
    disk), or None where numba does not import (the numpy fast path runs then)."""
    if "k" in _KERNELS:
        return _KERNELS["k"]
    from types import SimpleNamespace

    from ..plant import compiled

    out = None
    if compiled.available():
        upd = compiled.compile_kernel(_k_update, helpers=(_k_chol, _k_fold))
        pred = compiled.compile_kernel(_k_predict)

        def update(P, X, bias, dist, CX, on, slot, B, Hf, Y, valid, plan, nis):
            upd(P, X, bias, dist, CX, on, slot, B, Hf, Y, valid, plan.T, plan.hc, plan.pos12, plan.G,
                plan.R, plan.proj, plan.sd, plan.sa, plan.blk, plan.n_err, nis)
        out = SimpleNamespace(update=update, predict=pred)
    _KERNELS["k"] = out
    return out
