"""Output feedback in the closed loop: the sensors read the truth, the estimator feeds the
controller, and the estimate is judged against the truth.

:class:`Observer` is what :func:`~fpcontrol.verify.closedloop.simulate_closed_loop` and
:func:`~fpcontrol.verify.closedloop.simulate_batch` fly when given an estimator model:
at every sample the :class:`~fpcontrol.plant.sensors.SensorSimulator` captures from the
true state (of each run's own perturbed model) and delivers what its schedule, latency,
dropouts and outages allow; the :class:`~fpcontrol.controllers.estimators.MultiplicativeEKF`
updates with it; the controller is handed the estimate; the EKF then predicts over the
sample with the input that is applied. Acquisition: per run, the loop closes once every sensor has
delivered (from sample :attr:`Observer.ready`, the longest latency) and the filter holds a
navigation solution (with a pose sensor: initialized from its first valid fix, see
:class:`~fpcontrol.controllers.estimators.MultiplicativeEKF`; a lost fix delays it by a pose
period); until then the actuators hold the equilibrium inputs (:meth:`Observer.closed`).

Judged per run (:class:`EstimationMetrics`), from the sample its loop closes on: the
largest position error (mm) and attitude error angle (deg), and the mean
normalized estimation error squared ``NEES = eᵀ P⁻¹ e`` of the 12 plant error states
(position, velocity, attitude as the body-axis rotation from the estimate to the truth,
rate), whose Monte Carlo average is held against its χ² bounds in the tests.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..controllers.estimators import MultiplicativeEKF
from ..plant.rotations import attitude_error, small_rotation
from ..plant.sensors import SensorSimulator

__all__ = ["Observer", "EstimationMetrics", "EstimationHistory", "chi2_bounds", "nees"]


def nees(X_true, X_hat, P12) -> np.ndarray:
    """``eᵀ P⁻¹ e`` per run for the 12 plant error states.

    Parameters
    ----------
    X_true, X_hat : (n, 13) arrays
    P12 : (n, 12, 12) array
        Error covariance (SI).
    """
    e = np.concatenate([X_true[:, 0:6] - X_hat[:, 0:6], small_rotation(X_true[:, 6:10], X_hat[:, 6:10]),
                        X_true[:, 10:13] - X_hat[:, 10:13]], axis=1)
    return np.einsum("ni,ni->n", e, np.linalg.solve(P12, e[:, :, None])[:, :, 0])


def chi2_bounds(dof: int, runs: int, level: float = 0.95) -> tuple[float, float]:
    """Two-sided ``level`` bounds of the average of ``runs`` χ²(dof) samples.

    Parameters
    ----------
    dof : int
        Degrees of freedom of each sample (the NEES of 12 states: 12).
    runs : int
        Samples averaged.
    level : float
        Two-sided probability inside the bounds.

    Returns
    -------
    (float, float)
        Lower and upper bound of the average.
    """
    from scipy.stats import chi2

    a = (1.0 - level) / 2.0
    return float(chi2.ppf(a, dof * runs) / runs), float(chi2.ppf(1.0 - a, dof * runs) / runs)


@dataclass(frozen=True)
class EstimationMetrics:
    """Estimation of one run.

    Attributes
    ----------
    max_error_mm, max_error_deg : float
        Largest position (mm) and attitude (deg) errors from ``ready_s`` on; ``inf`` when
        the run's loop never closed (no navigation solution).
    ready_s : float
        When the run's loop closed: every sensor had delivered (the longest latency) and
        the filter held a solution (its first pose fix).
    mean_nees : float
        Time average of the NEES from ``ready_s`` on (12 degrees of freedom expected).
    """

    max_error_mm: float
    max_error_deg: float
    ready_s: float
    mean_nees: float


@dataclass(frozen=True)
class EstimationHistory:
    """Estimate of a single run over time (the report's estimation-error plots).

    Attributes
    ----------
    t : (K,) array, s
    error : (K, 12) array
        Truth minus estimate of the 12 plant states (SI; attitude as a body rotation).
    sigma : (K, 12) array
        Standard deviations of the estimator's covariance (SI).
    nees : (K,) array
    nis : dict of str to array
        Per sensor name: the normalized innovation squared of each update.
    names : tuple of str
        Sensor names of the suite.
    """

    t: np.ndarray
    error: np.ndarray
    sigma: np.ndarray
    nees: np.ndarray
    nis: dict = field(default_factory=dict)
    names: tuple = ()


class Observer:
    """Sensors plus estimator, flown by the closed loop (see module notes).

    Parameters
    ----------
    model : EstimatorModel
        The estimator's model (nominal interface, sensors, noise).
    truth : Interface
        The model flown (stacked for a batch: one run each).
    rngs : sequence of numpy Generator
        Sensor streams, one per run.
    jacobians : {"estimate", "equilibrium"}
        The EKF's linearization (:class:`~fpcontrol.controllers.estimators.MultiplicativeEKF`).
    draw_biases : bool
        Draw the sensors' turn-on biases per run (Monte Carlo); zero for the nominal run.
    history : bool
        Keep the error and covariance histories (single runs).
    sensors : SensorSuite, optional
        The sensors flown, when they differ from those the estimator believes in (a
        mismatched filter); ``model.suite`` by default.
    """

    def __init__(self, model, truth, rngs, *, jacobians: str = "estimate", draw_biases: bool = False,
                 history: bool = False, sensors=None):
        self.model = model
        self.truth = truth
        self.sim = SensorSimulator(model.suite if sensors is None else sensors, model.sample_time, rngs,
                                   draw_biases=draw_biases)
        self.ekf = MultiplicativeEKF(model, jacobians=jacobians)
        self.u_eq = np.asarray(model.equilibrium.inputs, dtype=float)
        eq = model.equilibrium
        self._x_eq = np.concatenate([eq.position, np.zeros(3), eq.quaternion, np.zeros(3)])
        self.keep = bool(history)
        self.ready = max((s.latency_samples for s in self.sim.suite), default=0)

    def closed(self, k: int) -> np.ndarray:
        """``(n,)`` bool: the runs whose loop is closed at sample ``k`` (every sensor has
        delivered and the filter holds a solution); the others hold the equilibrium inputs."""
        return self.ekf.acquired & (k >= self.ready)

    def reset(self, n: int) -> None:
        self.sim.reset()
        self.ekf.reset(n)
        self.closed_at = np.full(n, -1)
        self.max_err = np.zeros(n)
        self.max_att = np.zeros(n)
        self.nees_sum = np.zeros(n)
        self.nees_count = np.zeros(n)
        self.hist = {"error": [], "sigma": [], "nees": []} if self.keep else None
        self.last_nees = None

    def estimate(self, k: int, X, u_prev, active):
        """Measure the truth at sample ``k``, update, and return ``(δx̂, x̂)`` per run.

        Parameters
        ----------
        k : int
        X : (n, 13) array
            True states.
        u_prev : (n, m) array
            Input deviation applied over the previous period.
        active : (n,) bool array
            Runs still pinned (the others are not judged).
        """
        a = np.asarray(active, dtype=bool)
        if not a.all():
            # a run that lost pinning is no longer judged, but its truth may be far away or
            # non-finite: its sensors read the equilibrium from then on, so its filter (batched
            # with the others) stays finite
            X = np.where(a[:, None], X, self._x_eq[None, :])
            u_prev = np.where(a[:, None], u_prev, 0.0)
        deliveries = self.sim.sample(k, X, u_prev + self.u_eq, self.truth)
        self.ekf.update(deliveries, u_prev)
        Xh, dXh = self.ekf.estimate()
        P = self.ekf.covariance()[:, :12, :12]
        v = nees(X, Xh, P)
        self.last_nees = v
        on = a & self.closed(k)
        self.closed_at = np.where(on & (self.closed_at < 0), k, self.closed_at)
        if on.any():
            err = np.linalg.norm(X[:, 0:3] - Xh[:, 0:3], axis=1)
            att = attitude_error(X[:, 6:10], Xh[:, 6:10])
            self.max_err = np.where(on, np.maximum(self.max_err, err), self.max_err)
            self.max_att = np.where(on, np.maximum(self.max_att, att), self.max_att)
        self.nees_sum += np.where(on, v, 0.0)
        self.nees_count += on
        if self.keep:
            e = np.concatenate([X[0, 0:6] - Xh[0, 0:6], small_rotation(X[0, 6:10], Xh[0, 6:10]),
                                X[0, 10:13] - Xh[0, 10:13]])
            self.hist["error"].append(e)
            self.hist["sigma"].append(np.sqrt(np.clip(np.diag(P[0]), 0.0, None)))
            self.hist["nees"].append(float(v[0]))
        return dXh, Xh

    def predict(self, u_applied) -> None:
        """Propagate the estimate with the input deviation applied over this sample."""
        self.ekf.predict(u_applied)

    def metrics(self, dt: float) -> list[EstimationMetrics]:
        """One :class:`EstimationMetrics` per run."""
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = self.nees_sum / self.nees_count
        # a run whose loop never closed (no pose fix, e.g. an outage over the whole run) had
        # no navigation solution: its estimation error is unbounded as far as we know, not 0
        never = self.closed_at < 0
        err = np.where(never, np.inf, self.max_err)
        att = np.where(never, np.inf, self.max_att)
        return [EstimationMetrics(max_error_mm=float(err[i] * 1e3),
                                  max_error_deg=float(np.rad2deg(att[i])),
                                  ready_s=float(max(self.closed_at[i], self.ready) * dt),
                                  mean_nees=float(mean[i]))
                for i in range(self.max_err.size)]

    def history(self, dt: float) -> EstimationHistory | None:
        """The single run's histories (None without ``history``)."""
        if not self.keep:
            return None
        names = self.model.suite.names
        nis = {names[i]: np.asarray(v, dtype=float)[:, 0] for i, v in self.ekf.nis.items()}
        err = np.array(self.hist["error"]).reshape(-1, 12)
        return EstimationHistory(t=np.arange(err.shape[0]) * dt, error=err,
                                 sigma=np.array(self.hist["sigma"]).reshape(-1, 12),
                                 nees=np.array(self.hist["nees"]), nis=nis, names=names)
