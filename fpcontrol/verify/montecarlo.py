"""Monte Carlo verification: N closed-loop runs on perturbed nonlinear models.

Each run ``i`` draws, from its own generator seeded by ``SeedSequence([seed, i, 0])`` (so
run ``i`` is the same whatever N and however the runs are batched), in this order:

1. a relative error of every magnet's moment (``magnet_moment``);
2. a field-cooling height error along the mean superconductor normal (m);
3. relative errors of the mass and of the three principal inertias;
4. a tilt of every superconductor plane about a random axis in the plane (rad);
5. the initial offset, rotation and velocity added to the nominal start;
6. the constant disturbance force and torque.

Its sensor noise comes from ``SeedSequence([seed, i, 1])``. Scalars are half-widths of a
uniform distribution or standard deviations of a normal one (``Uncertainty.distribution``).
The controller is the nominal one; it does not know the perturbations.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np

from .._json import jsonable
from ..design.requirements import REQUIREMENT_KEYS, Requirements, Uncertainty
from ..plant.interface import Interface, Magnet, RigidBody, Superconductor
from .closedloop import simulate_batch, state_from_deviation
from .requirements import check_metrics

__all__ = ["MonteCarloResult", "MonteCarloBands", "run_monte_carlo", "perturbed_interface",
           "sample_runs", "ProgressBar", "PERCENTILES", "bands_of"]

#: Percentiles reported for every metric.
PERCENTILES = (5, 50, 95)


def _draw(rng, dist: str, scale, size=None):
    scale = np.asarray(scale, dtype=float)
    if dist == "normal":
        return rng.standard_normal(size if size is not None else scale.shape) * scale
    return rng.uniform(-1.0, 1.0, size if size is not None else scale.shape) * scale


def _tilted(normal, angle, rng):
    """``normal`` rotated by ``angle`` (rad) about a random axis perpendicular to it."""
    n = np.asarray(normal, dtype=float)
    a = np.cross(n, rng.standard_normal(3))
    na = np.linalg.norm(a)
    if na < 1e-12 or angle == 0.0:
        return n
    a /= na
    # Rodrigues, axis ⟂ n
    return n * np.cos(angle) + np.cross(a, n) * np.sin(angle)


def perturbed_interface(nominal: Interface, unc: Uncertainty, rng) -> Interface:
    """One draw of the model (steps 1–4 of the module notes)."""
    d = unc.distribution
    mags = []
    eps_m = _draw(rng, d, np.full(nominal.n_magnets, unc.magnet_moment))
    for m, e in zip(nominal.magnets, eps_m, strict=True):
        mags.append(Magnet(m.position, m.moment * (1.0 + e), name=m.name,
                           moment_per_ampere=m.moment_per_ampere))
    normals = np.array([s.normal for s in nominal.superconductors])
    nbar = normals.mean(axis=0)
    nbar = nbar / np.linalg.norm(nbar) if np.linalg.norm(nbar) > 1e-12 else np.array([0.0, 0.0, 1.0])
    dh = float(_draw(rng, d, unc.field_cooling_height))
    e_mass = float(_draw(rng, d, unc.mass))
    e_inertia = _draw(rng, d, np.full(3, unc.inertia))
    S = np.diag(np.sqrt(1.0 + e_inertia))
    body = RigidBody(nominal.body.mass * (1.0 + e_mass), S @ nominal.body.inertia @ S)
    scs = []
    for s in nominal.superconductors:
        ang = float(abs(_draw(rng, d, unc.superconductor_tilt)))
        scs.append(Superconductor(s.point, _tilted(s.normal, ang, rng), name=s.name))
    return Interface(
        body, mags, scs, field_cooling_position=nominal.fc_position + dh * nbar,
        field_cooling_quaternion=nominal.fc_quaternion, gravity=nominal.gravity,
        translational_damping=nominal.translational_damping,
        rotational_damping=nominal.rotational_damping, actuators=nominal.actuators,
        external_force=nominal.external_force, external_torque=nominal.external_torque,
    )


def sample_runs(nominal: Interface, equilibrium, unc: Uncertainty, requirements: Requirements,
                runs: int, seed: int):
    """Draw ``runs`` perturbed models, initial states, disturbances and noise seeds."""
    items, x0, fd, td, noise = [], [], [], [], []
    d = unc.distribution
    for i in range(runs):
        rng = np.random.default_rng(np.random.SeedSequence([seed, i, 0]))
        items.append(perturbed_interface(nominal, unc, rng))
        off = requirements.initial_offset + _draw(rng, d, unc.initial_offset)
        rot = requirements.initial_rotation + _draw(rng, d, unc.initial_rotation)
        vel = _draw(rng, d, unc.initial_velocity)
        dx = np.r_[off, vel, rot, np.zeros(3)]
        x0.append(state_from_deviation(dx, equilibrium))
        fd.append(_draw(rng, d, unc.disturbance_force))
        td.append(_draw(rng, d, unc.disturbance_torque))
        noise.append(np.random.SeedSequence([seed, i, 1]))
    return items, np.array(x0), np.array(fd), np.array(td), noise


class ProgressBar:
    """A one-line progress bar on a terminal's stderr; silent when stderr is not a TTY."""

    def __init__(self, label: str, stream=None, enabled: bool | None = None):
        self.stream = stream or sys.stderr
        self.enabled = self.stream.isatty() if enabled is None else enabled
        self.label = label
        self.t0 = time.perf_counter()
        self.last = -1

    def __call__(self, fraction: float) -> None:
        if not self.enabled:
            return
        pct = int(100 * min(max(fraction, 0.0), 1.0))
        if pct == self.last:
            return
        self.last = pct
        bar = "#" * (pct // 4) + "." * (25 - pct // 4)
        self.stream.write(f"\r{self.label} [{bar}] {pct:3d}% {time.perf_counter() - self.t0:5.1f} s")
        self.stream.flush()

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


@dataclass(frozen=True)
class MonteCarloBands:
    """Envelopes of the Monte Carlo runs over time, on a subsampled time grid.

    Statistics at each time are over the runs still pinned then (a run that lost pinning
    leaves the statistics from the sample of its loss).

    Attributes
    ----------
    t : (K,) array, s
    percentiles : tuple of float
        :data:`PERCENTILES` (5, 50, 95).
    position, attitude : (P, K, 3) arrays, m and rad
        Percentiles of the centre-of-mass offset ``δr`` and the body rotation ``δθ`` from
        the equilibrium, per axis.
    position_min, position_max, attitude_min, attitude_max : (K, 3) arrays
        The extremes over the runs (the worst case either way).
    gap : (P, K) array, m
        Percentiles of the smallest magnet-to-superconductor gap.
    gap_min : (K,) array, m
        Smallest gap over the runs (the worst case).
    pinned : (K,) int array
        Runs still pinned.
    """

    t: np.ndarray
    percentiles: tuple
    position: np.ndarray
    position_min: np.ndarray
    position_max: np.ndarray
    attitude: np.ndarray
    attitude_min: np.ndarray
    attitude_max: np.ndarray
    gap: np.ndarray
    gap_min: np.ndarray
    pinned: np.ndarray


def bands_of(trace: dict) -> MonteCarloBands:
    """:class:`MonteCarloBands` of a :attr:`~fpcontrol.verify.closedloop.BatchResult.trace`."""
    import warnings

    dx, gap = trace["dx"], trace["gap"]
    alive = np.isfinite(gap)
    with warnings.catch_warnings():  # all runs lost at some time: NaN there, no warning
        warnings.simplefilter("ignore", RuntimeWarning)
        pos, att = dx[..., 0:3], dx[..., 6:9]
        return MonteCarloBands(
            t=np.asarray(trace["t"], dtype=float), percentiles=tuple(float(p) for p in PERCENTILES),
            position=np.nanpercentile(pos, PERCENTILES, axis=0),
            position_min=np.nanmin(pos, axis=0), position_max=np.nanmax(pos, axis=0),
            attitude=np.nanpercentile(att, PERCENTILES, axis=0),
            attitude_min=np.nanmin(att, axis=0), attitude_max=np.nanmax(att, axis=0),
            gap=np.nanpercentile(gap, PERCENTILES, axis=0), gap_min=np.nanmin(gap, axis=0),
            pinned=alive.sum(axis=0).astype(int))


@dataclass(frozen=True)
class MonteCarloResult:
    """Statistics of a Monte Carlo verification.

    Attributes
    ----------
    runs, seed : int
    metrics : list of Metrics
        One per run.
    passed : (runs,) bool array
        Run meets every declared time-domain requirement and kept pinning.
    pass_rate_pct : float
    per_requirement : dict
        Requirement key -> ``{"pass_rate_pct", "worst", "worst_run", "p5", "p50", "p95",
        "threshold", "unit"}``.
    lost_pinning : int
        Runs that lost pinning.
    wall_time_s : float
    integrator : str
    uncertainty : Uncertainty
    bands : MonteCarloBands or None
        Envelopes over time, when asked for (``run_monte_carlo(..., bands=K)``).
    """

    runs: int
    seed: int
    metrics: list
    passed: np.ndarray
    pass_rate_pct: float
    per_requirement: dict
    lost_pinning: int
    wall_time_s: float
    integrator: str
    uncertainty: Uncertainty = field(repr=False, default=None)
    bands: MonteCarloBands | None = field(repr=False, default=None)

    def to_dict(self) -> dict:
        return jsonable({
            "runs": self.runs, "seed": self.seed, "pass_rate_pct": self.pass_rate_pct,
            "lost_pinning_runs": self.lost_pinning, "wall_time_s": self.wall_time_s,
            "integrator": self.integrator, "per_requirement": self.per_requirement,
            "failed_runs": [int(i) for i in np.flatnonzero(~self.passed)][:50],
        })


def run_monte_carlo(design, plant, controller, requirements: Requirements, uncertainty: Uncertainty,
                    *, runs: int | None = None, seed: int | None = None, reference=None,
                    progress: bool | None = None, workers: int | None = None,
                    substeps: int = 1, bands: int = 0, estimator=None) -> MonteCarloResult:
    """N closed-loop runs with the declared uncertainty; statistics per requirement.

    Parameters
    ----------
    design : Design
    plant : LinearPlant
        Nominal plant of the controller.
    controller
        Nominal controller (see :func:`~fpcontrol.verify.closedloop.as_policy`).
    requirements, uncertainty
        From the design file.
    runs, seed : int, optional
        Override ``uncertainty.runs`` / ``uncertainty.seed``.
    reference : (12,) array, optional
    progress : bool, optional
        Progress bar on stderr; default: only when stderr is a terminal.
    workers : int, optional
        Processes (see :func:`~fpcontrol.verify.closedloop.simulate_batch`).
    substeps : int
        RK4 steps per sample.
    bands : int
        Keep envelopes over time (:class:`MonteCarloBands`) on about this many samples;
        0 keeps none.
    estimator : EstimatorModel, optional
        Output feedback: every run flies the sensors (turn-on biases drawn per run from its
        sensor stream) and the multiplicative EKF (equilibrium Jacobians); the
        ``[uncertainty]`` state noise is not flown then.

    Returns
    -------
    MonteCarloResult
    """
    n = int(uncertainty.runs if runs is None else runs)
    s = int(uncertainty.seed if seed is None else seed)
    eq = plant.equilibrium
    items, x0, fd, td, noise = sample_runs(design.interface, eq, uncertainty, requirements, n, s)
    bar = ProgressBar(f"{design.name}: Monte Carlo {n} runs", enabled=progress)
    try:
        batch = simulate_batch(
            items, plant, controller, x0, duration=requirements.duration, reference=reference,
            delay_samples=requirements.delay_samples, noise_std=uncertainty.noise_std, noise_seeds=noise,
            disturbance_force=fd, disturbance_torque=td, substeps=substeps,
            settling_band_pct=requirements.settling_band_pct, settling_band=requirements.settling_band,
            min_gap_required=requirements.min_gap, progress=bar, workers=workers,
            trace_every=_trace_every(requirements.duration, plant, controller, bands),
            estimator=estimator, jacobians="estimate")
    finally:
        bar.close()
    checks = [check_metrics(m, requirements) for m in batch.metrics]
    passed = np.array([all(r.passed for r in c) for c in checks], dtype=bool)
    per = {}
    keys = ["pinning"] + list(requirements.time_domain)
    for key in keys:
        col = [next(r for r in c if r.name == key) for c in checks]
        vals = np.array([r.measured for r in col], dtype=float)
        ok = np.array([r.passed for r in col])
        if key == "pinning":
            per[key] = {"pass_rate_pct": float(100.0 * ok.mean()), "unit": "1",
                        "worst_run": int(np.argmin(vals)), "worst": float(vals.min()), "threshold": 1.0}
            continue
        comparison, unit, _ = REQUIREMENT_KEYS[key]
        worst_i = int(np.argmax(vals) if comparison == "max" else np.argmin(vals))
        fin = vals[np.isfinite(vals)]
        entry = {"pass_rate_pct": float(100.0 * ok.mean()), "worst": float(vals[worst_i]),
                 "worst_run": worst_i, "threshold": float(requirements.thresholds[key]), "unit": unit}
        for p in PERCENTILES:
            entry[f"p{p}"] = float(np.percentile(fin, p)) if fin.size else float("inf")
        per[key] = entry
    return MonteCarloResult(
        runs=n, seed=s, metrics=batch.metrics, passed=passed,
        pass_rate_pct=float(100.0 * passed.mean()), per_requirement=per,
        lost_pinning=int(sum(m.lost_pinning for m in batch.metrics)), wall_time_s=batch.wall_time_s,
        integrator=batch.integrator, uncertainty=uncertainty,
        bands=None if batch.trace is None else bands_of(batch.trace))


def _trace_every(duration: float, plant, controller, points: int) -> int:
    """Samples between kept trace points for about ``points`` points (0: none)."""
    if points <= 0:
        return 0
    dt = getattr(controller, "sample_time", None) or plant.sample_time
    n_steps = max(1, int(round(duration / float(dt)))) if dt else 1
    return max(1, n_steps // int(points))

