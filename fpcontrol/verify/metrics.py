"""Closed-loop performance metrics, accumulated sample by sample over a batch of runs.

One implementation serves single runs (which also keep their histories) and batched Monte
Carlo runs (which keep none): :class:`MetricAccumulator` is fed the true state, the
controller output and the applied input at every sample and returns one :class:`Metrics`
per run.

Definitions (``e(t) = r(t) − r_ref``, the centre-of-mass position error, m):

* **settling time**: the first sample time after which ``|e|`` stays inside the band
  ``max(band_pct/100 · |e(0)|, band_floor)``; ``inf`` when it is outside at the end;
* **overshoot**: the largest travel past the reference along the approach direction,
  ``max(0, max_t −e(t)·ê₀) / |e(0)|`` in % (0 when the run starts on the reference);
* **steady-state error**: the mean of ``|e|`` over the last 10 % of the run (mm), and the
  mean attitude error angle over the same window (deg);
* **min gap**: the smallest magnet-to-superconductor gap over the run (mm) and the gap
  violation ``max(0, required − min gap)``;
* **effort**: the peak controller command *before* any clipping over its actuator limit
  (%; above 100 when the law asks for more than the actuator gives), the share of samples
  with any applied input at its limit (within :data:`SATURATION_TOLERANCE`, %), and the
  impulse ``Σ |u| T`` per input (N·s, N·m·s);
* **excursion**: the largest deviation from the equilibrium (the linearization point) per
  axis, ``|δr_x|, |δr_y|, |δr_z|`` (m) and the body-axis rotation ``|δθ_x|, |δθ_y|, |δθ_z|``
  (rad): what the linear model's validity envelope is held against;
* **fallbacks** and **solver failures**: controller steps whose ``StepResult.fallback`` is
  set, and steps whose :class:`~fpcontrol.controllers.status.SolveStatus` is not ``ok``
  without a fallback (the closed loop decides both from the result, never from words);
* **lost pinning**: the run left the potential well (or touched a surface); its metrics
  cover what came before.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._format import fmt
from .._json import json_number
from ..plant.rotations import attitude_error, small_rotation

__all__ = ["Metrics", "MetricAccumulator", "STEADY_WINDOW_FRACTION", "SATURATION_TOLERANCE",
           "EXCURSION_AXES"]

#: Share of the run at its end over which steady-state errors are averaged.
STEADY_WINDOW_FRACTION = 0.1
#: An applied input counts as saturated within this fraction of its limit (a QP solution at
#: an active bound lands within the solver's tolerance of it, not exactly on it).
SATURATION_TOLERANCE = 1e-3
#: Axes of :attr:`Metrics.peak_excursion` (those of the validity envelope).
EXCURSION_AXES = ("x", "y", "z", "theta_x", "theta_y", "theta_z")


@dataclass(frozen=True)
class Metrics:
    """Performance of one closed-loop run (units in the names).

    Attributes
    ----------
    settling_time_s, overshoot_pct, steady_state_error_mm, steady_state_attitude_error_deg
        See the module notes.
    peak_error_mm, peak_attitude_error_deg : float
        Largest position and attitude errors over the run.
    settling_band_mm : float
        The band used.
    min_gap_mm, gap_violation_mm : float
        Smallest gap over the run and how far it fell below the required gap (0 if not).
    max_effort_pct : float
        Peak controller command before clipping over its limit, %.
    saturated_pct : float
        Share of samples with an applied input at its limit, %.
    impulse : (m,) array
        ``Σ |u_applied| T`` per input, input unit·s.
    fallbacks, solver_failures : int
    lost_pinning : bool
    lost_reason : str
        ``""``, ``"contact"``, ``"escaped"`` or ``"non-finite"``.
    t_end_s : float
        Time reached (the loss time when pinning was lost).
    message : str
    worst_gap_detail : str
        Which magnet and superconductor gave the smallest gap, and when.
    peak_excursion : (6,) array
        Largest deviation from the equilibrium per axis of :data:`EXCURSION_AXES`
        (m, m, m, rad, rad, rad).
    estimation_error_mm, estimation_error_deg : float
        Output feedback: largest position and attitude estimation errors once every sensor
        has delivered (NaN with state feedback).
    estimation_ready_s : float
        When every sensor had delivered, s.
    mean_nees : float
        Time average of the estimator's NEES over the run (12 expected when consistent).
    """

    settling_time_s: float
    overshoot_pct: float
    steady_state_error_mm: float
    steady_state_attitude_error_deg: float
    peak_error_mm: float
    peak_attitude_error_deg: float
    settling_band_mm: float
    min_gap_mm: float
    gap_violation_mm: float
    max_effort_pct: float
    saturated_pct: float
    impulse: np.ndarray
    fallbacks: int
    solver_failures: int
    lost_pinning: bool
    lost_reason: str
    t_end_s: float
    message: str = ""
    worst_gap_detail: str = field(default="", compare=False)
    peak_excursion: np.ndarray = field(default_factory=lambda: np.full(6, np.nan), compare=False)
    estimation_error_mm: float = float("nan")
    estimation_error_deg: float = float("nan")
    estimation_ready_s: float = float("nan")
    mean_nees: float = float("nan")

    def requirement_values(self) -> dict[str, float]:
        """Measured value for each time-domain requirement key (file units)."""
        return {
            "settling_time_s": self.settling_time_s,
            "max_overshoot_pct": self.overshoot_pct,
            "max_steady_state_error_mm": self.steady_state_error_mm,
            "max_steady_state_attitude_error_deg": self.steady_state_attitude_error_deg,
            "min_gap_mm": self.min_gap_mm,
            "max_effort_pct": self.max_effort_pct,
            "max_saturation_pct": self.saturated_pct,
            "max_fallbacks": float(self.fallbacks + self.solver_failures),
            "max_estimation_error_mm": self.estimation_error_mm,
            "max_estimation_error_deg": self.estimation_error_deg,
        }

    def detail_for(self, key: str) -> str:
        if key == "settling_time_s":
            return f"band {fmt(self.settling_band_mm, 3)} mm"
        if key == "min_gap_mm":
            return f"violation {fmt(self.gap_violation_mm, 3)} mm"
        if key == "max_fallbacks":
            return f"{self.fallbacks} fallback(s), {self.solver_failures} solver failure(s)"
        if key in ("max_estimation_error_mm", "max_estimation_error_deg"):
            return (f"from {fmt(self.estimation_ready_s, 3)} s (every sensor delivered); mean NEES "
                    f"{fmt(self.mean_nees, 3)} (12 expected)")
        return ""

    def to_dict(self) -> dict:

        out = {}
        for k, v in self.__dict__.items():
            if isinstance(v, np.ndarray):
                out[k] = [json_number(x) for x in v]
            elif isinstance(v, float):
                out[k] = json_number(v)
            else:
                out[k] = v
        return out


class MetricAccumulator:
    """Running metrics of ``n`` runs that share a sample time and a number of samples.

    Parameters
    ----------
    r_ref : (n, 3) array, m
        Reference position of each run (inertial).
    q_ref : (n, 4) array
        Reference attitude of each run.
    e0 : (n, 3) array, m
        Initial position error (defines the band and the approach direction).
    n_samples : int
        Samples per run, including the initial one (``N + 1`` for ``N`` intervals).
    sample_time : float, s
    input_limits : (m,) array
        Actuator limits (``inf`` where none: such inputs count 0 % effort).
    band_pct, band_floor : float
        Settling band, % of ``|e(0)|`` and its floor (m).
    min_gap_required : float or None, m
    equilibrium : ((3,), (4,)) arrays, optional
        Position (m) and attitude of the equilibrium the excursions are measured from;
        the reference pose of each run by default.
    """

    def __init__(self, r_ref, q_ref, e0, n_samples: int, sample_time: float, input_limits,
                 band_pct: float, band_floor: float, min_gap_required: float | None,
                 equilibrium=None):
        self.r_ref = np.asarray(r_ref, dtype=float)
        self.q_ref = np.asarray(q_ref, dtype=float)
        n = self.r_ref.shape[0]
        if equilibrium is None:
            self.r_eq, self.q_eq = self.r_ref, self.q_ref
        else:
            self.r_eq = np.broadcast_to(np.asarray(equilibrium[0], dtype=float), (n, 3))
            self.q_eq = np.broadcast_to(np.asarray(equilibrium[1], dtype=float), (n, 4))
        self.excursion = np.zeros((n, 6))
        e0 = np.asarray(e0, dtype=float)
        self.e0n = np.linalg.norm(e0, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            self.dir = np.where(self.e0n[:, None] > 0, e0 / self.e0n[:, None], 0.0)
        self.band = np.maximum(band_pct / 100.0 * self.e0n, band_floor)
        self.n_samples = int(n_samples)
        self.dt = float(sample_time)
        lim = np.asarray(input_limits, dtype=float)
        self.inv_lim = np.where(np.isfinite(lim), 1.0 / lim, 0.0)
        self.lim = lim
        self.min_gap_required = min_gap_required
        self.steady_start = int(np.floor((1.0 - STEADY_WINDOW_FRACTION) * (self.n_samples - 1)))
        m = lim.size
        self.last_outside = np.full(n, -1)
        self.overshoot = np.zeros(n)
        self.peak_err = np.zeros(n)
        self.peak_att = np.zeros(n)
        self.ss_err = np.zeros(n)
        self.ss_att = np.zeros(n)
        self.ss_count = np.zeros(n)
        self.min_gap = np.full(n, np.inf)
        self.effort = np.zeros(n)
        self.saturated = np.zeros(n)
        self.n_inputs_seen = np.zeros(n)
        self.impulse = np.zeros((n, m))
        self.fallbacks = np.zeros(n, dtype=int)
        self.failures = np.zeros(n, dtype=int)
        self.last_sample = np.full(n, -1)

    def state(self, k: int, X, gaps_min, active) -> None:
        """Feed the true states ``X (n, 13)`` at sample ``k`` and their smallest gaps (m)."""
        a = np.asarray(active, dtype=bool)
        if not np.any(a):
            return
        e = X[:, 0:3] - self.r_ref
        en = np.linalg.norm(e, axis=1)
        att = attitude_error(X[:, 6:10], self.q_ref)
        out = a & (en > self.band)
        self.last_outside[out] = k
        over = -np.sum(e * self.dir, axis=1)
        self.overshoot = np.where(a, np.maximum(self.overshoot, over), self.overshoot)
        self.peak_err = np.where(a, np.maximum(self.peak_err, en), self.peak_err)
        self.peak_att = np.where(a, np.maximum(self.peak_att, att), self.peak_att)
        exc = np.abs(np.concatenate([X[:, 0:3] - self.r_eq, small_rotation(X[:, 6:10], self.q_eq)], axis=1))
        self.excursion = np.where(a[:, None], np.maximum(self.excursion, exc), self.excursion)
        self.min_gap = np.where(a, np.minimum(self.min_gap, gaps_min), self.min_gap)
        if k >= self.steady_start:
            self.ss_err += np.where(a, en, 0.0)
            self.ss_att += np.where(a, att, 0.0)
            self.ss_count += a
        self.last_sample[a] = k

    def inputs(self, u_cmd, u_applied, active, fallback=None, failed=None, u_unclipped=None) -> None:
        """Feed the controller outputs, applied inputs and (when the controller clipped its
        own law) the unclipped commands ``(n, m)`` of one sample."""
        a = np.asarray(active, dtype=bool)
        if not np.any(a) or self.lim.size == 0:
            return
        raw = u_cmd if u_unclipped is None else u_unclipped
        ratio = np.abs(raw) * self.inv_lim
        peak = ratio.max(axis=1)
        self.effort = np.where(a, np.maximum(self.effort, peak), self.effort)
        sat = np.any(np.abs(u_applied) >= self.lim * (1.0 - SATURATION_TOLERANCE), axis=1)
        self.saturated += a & sat
        self.n_inputs_seen += a
        self.impulse += np.where(a[:, None], np.abs(u_applied) * self.dt, 0.0)
        if fallback is not None:
            self.fallbacks += a & np.asarray(fallback, dtype=bool)
        if failed is not None:
            self.failures += a & np.asarray(failed, dtype=bool)

    def finish(self, lost_reason, messages) -> list[Metrics]:
        """One :class:`Metrics` per run. ``lost_reason``: per run, ``""`` when it completed."""
        out = []
        for i in range(self.r_ref.shape[0]):
            lost = bool(lost_reason[i])
            k_end = int(self.last_sample[i])
            if lost or self.last_outside[i] >= self.n_samples - 1:
                settle = np.inf
            elif self.last_outside[i] < 0:
                settle = 0.0
            else:
                settle = (self.last_outside[i] + 1) * self.dt
            if self.ss_count[i] > 0:
                ss = self.ss_err[i] / self.ss_count[i]
                ssa = self.ss_att[i] / self.ss_count[i]
            else:  # lost before the window: the error is unbounded as far as we know
                ss = ssa = np.inf
            over = 100.0 * max(0.0, self.overshoot[i]) / self.e0n[i] if self.e0n[i] > 0 else 0.0
            gap = self.min_gap[i] * 1e3
            viol = 0.0 if self.min_gap_required is None else max(0.0, self.min_gap_required * 1e3 - gap)
            nsat = self.n_inputs_seen[i]
            out.append(Metrics(
                settling_time_s=float(settle), overshoot_pct=float(over),
                steady_state_error_mm=float(ss * 1e3),
                steady_state_attitude_error_deg=float(np.rad2deg(ssa)),
                peak_error_mm=float(self.peak_err[i] * 1e3),
                peak_attitude_error_deg=float(np.rad2deg(self.peak_att[i])),
                settling_band_mm=float(self.band[i] * 1e3), min_gap_mm=float(gap),
                gap_violation_mm=float(viol), max_effort_pct=float(100.0 * self.effort[i]),
                saturated_pct=float(100.0 * self.saturated[i] / nsat) if nsat else 0.0,
                impulse=self.impulse[i].copy(), fallbacks=int(self.fallbacks[i]),
                solver_failures=int(self.failures[i]), lost_pinning=lost,
                lost_reason=str(lost_reason[i]), t_end_s=float(max(k_end, 0) * self.dt),
                message=str(messages[i]), peak_excursion=self.excursion[i].copy(),
            ))
        return out
