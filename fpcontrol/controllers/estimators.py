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
(:mod:`fpcontrol.controllers._jit`), built once per process and model and evaluated row by
row over the batch; without a C compiler they stay interpreted (mapped over the batch).
``MultiplicativeEKF(fast=False)`` keeps the reference path the tests hold them to.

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
    return ca.Function("fpcontrol_ekf_step", [xh, u, dh], [xn, ca.densify(J)], ["x", "u", "d"],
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
    return ca.Function(f"fpcontrol_ekf_field_{mount}", [xh, u], [B0, ca.densify(J)], ["x", "u"], ["B", "H"])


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
        try:
            built = compile_function(fun, compiler="gcc")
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
        sensors' Jacobians) as compiled CasADi Functions over the whole batch and the
        covariance algebra as batched matrix products (the default); ``False`` keeps the
        reference path (one interpreted CasADi call and one closed-form field Jacobian per
        run, ``einsum`` algebra), which the tests hold the fast path to at round-off.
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
        self.P = np.tile(P, (n, 1, 1))
        self.clones: list[dict] = []  # {"sensor", "captured", "X"}
        self._field_last = {}
        self.k = 0
        self.nis: dict[int, list] = {}
        #: per run: initialized (from the first pose fix, or from the start without a pose
        #: sensor) and the sample it happened at (-1 before)
        self.acquired = np.full(n, self.pose_index is None)
        self.acquired_at = np.where(self.acquired, 0, -1)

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
        deliveries = [d for d in deliveries if np.any(d.valid)]
        now = [d for d in deliveries if self.model.suite[d.sensor].latency_samples == 0]
        late = [d for d in deliveries if self.model.suite[d.sensor].latency_samples > 0]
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
        for j in range(len(self.clones)):
            c = slice(N + 12 * j, N + 12 * (j + 1))
            Pa[c, :N] = P[:12, :]
            Pa[:N, c] = P[:, :12]
            for i in range(len(self.clones)):
                Pa[c, N + 12 * i:N + 12 * (i + 1)] = P[:12, :12]
            self.clones[j]["X"][new] = X
        self.X[new] = X
        self.P[new] = 0.5 * (Pa + Pa.T)
        self.bias[new] = 0.0
        self.dist[new] = 0.0
        self.acquired[new] = True
        self.acquired_at[new] = self.k

    def _expire(self):
        for c in list(self.clones):
            if c["captured"] + self.model.suite[c["sensor"]].latency_samples <= self.k:
                self._drop(c)

    def _drop(self, c):
        N = self.model.n
        j = self._clone_index(c)
        idx = np.r_[np.arange(0, N + 12 * j), np.arange(N + 12 * (j + 1), self.P.shape[1])]
        self.P = self.P[:, idx][:, :, idx]
        self.clones.pop(j)

    def _clone_index(self, c) -> int:
        return next(j for j, o in enumerate(self.clones) if o is c)

    def _capture(self):
        """Clone the plant error states at the scheduled captures of delayed sensors."""
        for i, s in enumerate(self.model.suite):
            if s.latency_samples == 0 or self.k % s.period_samples:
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

    def _field_eval(self, mount, Xref, U):
        """Compiled field readings and Jacobians of every field sensor on ``mount``:
        ``(sensor indices, B (n, P, 3), dB/dx (n, P, 3, 12))``, evaluated once per state
        batch (the update's predictions and rows share it)."""
        hit = self._field_last.get(mount)
        if hit is not None and hit[0] is Xref and hit[1] is U:
            return hit[2]
        f = self._fields.get(mount)
        suite = self.model.suite
        if f is None:
            every = [i for i, s in enumerate(suite)
                     if s.kind in ("hall", "magnetometer") and s.mount == mount]
            itf = self.itf
            f = self._fields[mount] = (every, _cached(
                ("field", id(itf), mount, tuple(tuple(suite[i].position) for i in every)), itf,
                lambda: _Batched(_field_function(itf, [suite[i] for i in every], mount),
                                 [(3 * len(every), 1), (3 * len(every), 12)])))
        every, fun = f
        B, J = fun(Xref, U)
        n = Xref.shape[0]
        out = (every, B.reshape(n, len(every), 3), J.reshape(n, len(every), 3, 12))
        self._field_last[mount] = (Xref, U, out)  # held: the identity check stays sound
        return out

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

    def _update(self, deliveries, U, clone):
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
                j = self._clone_index(clone)
                H[:, :, N + 12 * j:N + 12 * (j + 1)] = rows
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
            self.nis.setdefault(i, []).append(np.where(v, nis, np.nan))
            off += p
        e = dx * sa[None, :]
        self._inject(e[:, :N])
        for j, c in enumerate(self.clones):
            ec = e[:, N + 12 * j:N + 12 * (j + 1)]
            c["X"] = _fold(c["X"], ec)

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

