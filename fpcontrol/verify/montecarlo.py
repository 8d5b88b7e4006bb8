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

The runs are a campaign (:mod:`fpcontrol.verify.campaign`): chunks of consecutive runs,
each a pure function of (design, controller, seed, run range) computed by
:func:`monte_carlo_chunk` on the batched simulator, in-process or on ``dask.distributed``,
optionally kept in a resumable store. A chunk returns one row per run: the
:class:`~fpcontrol.verify.metrics.Metrics` fields (units in the names), the measured value
and pass flag of every declared requirement (``measured[KEY]``, ``pass[KEY]``) and
``passed``; with ``bands`` also the deviations and gaps on a coarse time grid.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .._display import Display, displayed
from .._json import jsonable
from .._limits import MAX_RUNS, MAX_SEED
from ..design.requirements import REQUIREMENT_KEYS, Requirements, Uncertainty
from ..errors import DesignError
from ..plant.interface import Interface, Magnet, RigidBody, Superconductor
from ..plant.twobody import TwoBody
from .campaign import Campaign, CampaignOptions, CampaignStats, content_hash, design_hash, run_campaign
from .closedloop import as_policy, loop_equilibrium, simulate_batch, state_from_deviation
from .metrics import Metrics
from .requirements import check_metrics

__all__ = ["MonteCarloResult", "MonteCarloBands", "MonteCarloTask", "run_monte_carlo",
           "monte_carlo_campaign", "monte_carlo_chunk", "metrics_columns", "metrics_from_table",
           "perturbed_interface", "apply_perturbation", "sample_runs", "summarize", "PERCENTILES",
           "bands_of", "CHUNK_RUNS", "wilson_interval"]

#: Runs per chunk: a batched controller (LQR/LQI) amortizes the per-sample Python overhead
#: over the batch (Table I, 2 s: 31 ms/run at 100 runs, 11 ms/run at 1000); a controller
#: stepped one run at a time (MPC, NMPC) gains nothing from a big chunk.
CHUNK_RUNS = {"batched": 1000, "stepped": 10}
#: Estimated compute per run and sample (s), batched and stepped controllers (this
#: machine; picks in-process or a cluster, see :data:`~fpcontrol.verify.campaign.IN_PROCESS_BELOW_S`).
COST_PER_RUN_SAMPLE_S = {"batched": 5e-6, "stepped": 3e-4}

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
    """One draw of the model (steps 1–4 of the module notes).

    A :class:`~fpcontrol.plant.twobody.TwoBody` draws its interface first (the same draws
    as one body), then the target's mass and inertia with the same half-widths.

    Parameters
    ----------
    nominal : Interface or TwoBody
        The nominal model.
    unc : Uncertainty
        The half-widths (or standard deviations) of the draws.
    rng : numpy.random.Generator
        The run's generator (drawn from in the order of the module notes).

    Returns
    -------
    Interface or TwoBody
    """
    if isinstance(nominal, TwoBody):
        itf = perturbed_interface(nominal.interface, unc, rng)
        d = unc.distribution
        e_mass = float(_draw(rng, d, unc.mass))
        S = np.diag(np.sqrt(1.0 + _draw(rng, d, np.full(3, unc.inertia))))
        target = RigidBody(nominal.target.mass * (1.0 + e_mass), S @ nominal.target.inertia @ S)
        return TwoBody(itf, target, target_actuators=nominal.target_actuators,
                       mean_motion=nominal.mean_motion)
    d = unc.distribution
    eps_m = _draw(rng, d, np.full(nominal.n_magnets, unc.magnet_moment))
    dh = float(_draw(rng, d, unc.field_cooling_height))
    e_mass = float(_draw(rng, d, unc.mass))
    e_inertia = _draw(rng, d, np.full(3, unc.inertia))
    normals = []
    for s in nominal.superconductors:
        ang = float(abs(_draw(rng, d, unc.superconductor_tilt)))
        normals.append(_tilted(s.normal, ang, rng))
    return apply_perturbation(nominal, moment=eps_m, height=dh, mass=e_mass, inertia=e_inertia,
                              normals=normals)


def apply_perturbation(nominal: Interface, *, moment, height: float, mass: float, inertia,
                       normals) -> Interface:
    """The nominal model with given parameter errors: the one perturbation model of the
    Monte Carlo (:func:`perturbed_interface`) and the worst-case search
    (:mod:`fpcontrol.verify.robust`).

    Parameters
    ----------
    nominal : Interface
    moment : (M,) array
        Relative error of each magnet's moment (0.02 = +2 %).
    height : float, m
        Field-cooling height error along the mean superconductor normal.
    mass : float
        Relative mass error.
    inertia : (3,) array
        Relative errors of the principal inertias (``I → S I S``, ``S = diag(√(1 + e))``).
    normals : sequence of (3,) arrays
        The superconductors' (tilted) unit normals, in order; the surface points stay.

    Returns
    -------
    Interface
    """
    mags = [Magnet(m.position, m.moment * (1.0 + float(e)), name=m.name,
                   moment_per_ampere=m.moment_per_ampere)
            for m, e in zip(nominal.magnets, np.asarray(moment, dtype=float).reshape(-1), strict=True)]
    nrm = np.array([s.normal for s in nominal.superconductors])
    nbar = nrm.mean(axis=0)
    nbar = nbar / np.linalg.norm(nbar) if np.linalg.norm(nbar) > 1e-12 else np.array([0.0, 0.0, 1.0])
    S = np.diag(np.sqrt(1.0 + np.asarray(inertia, dtype=float).reshape(3)))
    body = RigidBody(nominal.body.mass * (1.0 + float(mass)), S @ nominal.body.inertia @ S)
    scs = [Superconductor(s.point, n, name=s.name)
           for s, n in zip(nominal.superconductors, normals, strict=True)]
    return Interface(
        body, mags, scs, field_cooling_position=nominal.fc_position + float(height) * nbar,
        field_cooling_quaternion=nominal.fc_quaternion, gravity=nominal.gravity,
        translational_damping=nominal.translational_damping,
        rotational_damping=nominal.rotational_damping, actuators=nominal.actuators,
        external_force=nominal.external_force, external_torque=nominal.external_torque,
        coils=nominal.coils,
    )


def sample_runs(nominal: Interface, equilibrium, unc: Uncertainty, requirements: Requirements,
                runs: int, seed: int, *, start: int = 0):
    """Draw perturbed models, initial states, disturbances and noise seeds of runs
    ``start .. start + runs - 1`` (run ``i`` from ``SeedSequence([seed, i, ·])`` only).

    Parameters
    ----------
    nominal : Interface or TwoBody
        The nominal model (for a free target, the chaser's release is relative to the
        target, which starts at rest at its equilibrium).
    equilibrium : Equilibrium or TwoBodyEquilibrium
        The nominal plant's (:func:`~fpcontrol.verify.closedloop.loop_equilibrium`); the
        initial states are offsets from it.
    unc : Uncertainty
    requirements : Requirements
        Their initial offset and rotation are the nominal start.
    runs, seed : int
    start : int
        Index of the first run.

    Returns
    -------
    tuple
        Models (list of Interface or TwoBody), initial states ((runs, 13) or (runs, 26)
        array), disturbance forces ((runs, 3), N), torques ((runs, 3), N·m), noise seeds
        (list of SeedSequence).
    """
    items, x0, fd, td, noise = [], [], [], [], []
    d = unc.distribution
    for i in range(int(start), int(start) + int(runs)):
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
    """:class:`MonteCarloBands` of a :attr:`~fpcontrol.verify.closedloop.BatchResult.trace`.

    Parameters
    ----------
    trace : dict
        ``"t"`` (K,) s, ``"dx"`` (n, K, 12) SI, ``"gap"`` (n, K) m.

    Returns
    -------
    MonteCarloBands
    """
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



# ---------------------------------------------------------------------------- per-run columns
def _array_columns(name: str, inputs, size: int | None = None) -> list[str]:
    """Column names of an array field of Metrics, each with its unit."""
    if name == "impulse":
        return [f"impulse[{n}]_{u.replace('*', '_')}_s" for n, u in inputs]
    if name == "peak_excursion":
        from .metrics import EXCURSION_AXES

        return [f"peak_excursion[{a}]_{'rad' if a.startswith('theta') else 'm'}" for a in EXCURSION_AXES]
    return [f"{name}[{j}]" for j in range(int(size or 0))]


def metrics_columns(metrics, inputs) -> dict:
    """Columns of a list of :class:`~fpcontrol.verify.metrics.Metrics` (one row per run).

    Parameters
    ----------
    metrics : sequence of Metrics
    inputs : sequence of (str, str)
        ``(name, unit)`` of each input, naming the per-input columns
        (``impulse[fx]_N_s``).

    Returns
    -------
    dict of str to numpy array
    """
    out = {}
    for f in dataclasses.fields(Metrics):
        vals = [getattr(m, f.name) for m in metrics]
        first = vals[0] if vals else None
        if isinstance(first, np.ndarray):
            arr = np.array(vals, dtype=float).reshape(len(vals), -1)
            for j, col in enumerate(_array_columns(f.name, inputs, arr.shape[1])):
                out[col] = arr[:, j]
        elif isinstance(first, bool | np.bool_):
            out[f.name] = np.array(vals, dtype=bool)
        elif isinstance(first, int | np.integer):
            out[f.name] = np.array(vals, dtype=np.int64)
        elif isinstance(first, float | np.floating):
            out[f.name] = np.array(vals, dtype=float)
        else:
            out[f.name] = np.array([str(v) for v in vals], dtype=object)
    return out


def metrics_from_table(table, inputs) -> list:
    """:class:`~fpcontrol.verify.metrics.Metrics` of each row (inverse of :func:`metrics_columns`).

    Parameters
    ----------
    table : pyarrow.Table
    inputs : sequence of (str, str)
        ``(name, unit)`` of each input, as given to :func:`metrics_columns`.

    Returns
    -------
    list of Metrics
    """
    cols = {}
    for f in dataclasses.fields(Metrics):
        names = _array_columns(f.name, inputs)
        if not names:  # an array field of unknown length: its columns by their prefix
            names = [c for c in table.column_names if c.startswith(f"{f.name}[")]
        if names and names[0] in table.column_names:
            cols[f.name] = np.column_stack([table.column(n).to_numpy() for n in names])
        elif f.name in table.column_names:
            cols[f.name] = table.column(f.name).to_pylist()
    n = table.num_rows
    out = []
    for i in range(n):
        kw = {k: (v[i].copy() if isinstance(v, np.ndarray) else v[i]) for k, v in cols.items()}
        out.append(Metrics(**kw))
    return out


# ---------------------------------------------------------------------------- the chunk
@dataclass(frozen=True)
class MonteCarloTask:
    """Everything one Monte Carlo chunk needs (the campaign payload, pickled to workers).

    Attributes
    ----------
    design : Design
    plant : LinearPlant
        Nominal plant of the controller.
    controller
        The controller flown; None on a worker when it could not be pickled (the MPCs hold
        their solver), which then synthesizes ``controller_name`` from ``design``.
    controller_name : str
    requirements : Requirements
    uncertainty : Uncertainty
    seed : int
    reference : (12,) array or None
    substeps : int
    trace_every : int
        Keep deviations and gaps every ``trace_every`` samples (0: none).
    estimator : EstimatorModel or None
        Output feedback: the sensors and filter flown in every run (None: state feedback).
    rebuild : bool
        ``controller`` cannot be pickled: it is left out of the pickle and rebuilt there.
    """

    design: object
    plant: object
    controller: object
    controller_name: str
    requirements: Requirements
    uncertainty: Uncertainty
    seed: int
    reference: np.ndarray | None = None
    substeps: int = 1
    trace_every: int = 0
    estimator: object = None
    rebuild: bool = False

    def __getstate__(self):
        state = dict(self.__dict__)
        if state.get("rebuild"):
            state["controller"] = None  # rebuilt on the worker (see resolved_controller)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)

    def resolved_controller(self):
        if self.controller is not None:
            return self.controller
        return _synthesized(self.design, self.controller_name)


_SYNTHESIZED: dict = {}


def _synthesized(design, name: str):
    """The design's controller ``name``, synthesized once per process (a worker's cache)."""
    key = (design_hash(design), name)
    if key not in _SYNTHESIZED:
        from ..controllers.synthesis import synthesize

        cs = synthesize(design, mpc=name == "mpc", nmpc=name == "nmpc")
        if len(_SYNTHESIZED) > 4:
            _SYNTHESIZED.clear()
        _SYNTHESIZED[key] = cs[name]
    return _SYNTHESIZED[key]


def _inputs(interface) -> list[tuple[str, str]]:
    return [(a.name, a.unit) for a in interface.actuators]


def monte_carlo_chunk(task: MonteCarloTask, start: int, stop: int, progress=None) -> dict:
    """Runs ``start .. stop-1`` of a Monte Carlo: one batch on the batched simulator.

    Parameters
    ----------
    task : MonteCarloTask
    start, stop : int
        Run range.
    progress : callable, optional
        ``progress(fraction)`` of this chunk (in-process only).

    Returns
    -------
    dict of str to array
        ``run``, the metrics columns, ``measured[KEY]``/``pass[KEY]`` for ``pinning`` and every
        declared time-domain requirement, ``passed``; with ``trace_every`` also ``trace_dx``
        (K·12 deviations per run, SI) and ``trace_gap_m`` (K per run).
    """
    design, req, unc = task.design, task.requirements, task.uncertainty
    eq = loop_equilibrium(task.plant)  # for a free target: the chaser relative to the target
    n = int(stop) - int(start)
    items, x0, fd, td, noise = sample_runs(design.model, eq, unc, req, n, task.seed, start=start)
    batch = simulate_batch(
        items, task.plant, task.resolved_controller(), x0, duration=req.duration, reference=task.reference,
        delay_samples=req.delay_samples, noise_std=unc.noise_std, noise_seeds=noise,
        disturbance_force=fd, disturbance_torque=td, substeps=task.substeps,
        settling_band_pct=req.settling_band_pct, settling_band=req.settling_band,
        min_gap_required=req.min_gap, progress=progress, trace_every=task.trace_every,
        estimator=task.estimator, jacobians="estimate")
    cols = {"run": np.arange(start, stop, dtype=np.int64)}
    cols.update(metrics_columns(batch.metrics, _inputs(design.model)))
    checks = [check_metrics(m, req) for m in batch.metrics]
    keys = ["pinning"] + list(req.time_domain)
    for j, key in enumerate(keys):
        cols[f"measured[{key}]"] = np.array([c[j].measured for c in checks], dtype=float)
        cols[f"pass[{key}]"] = np.array([c[j].passed for c in checks], dtype=bool)
    cols["passed"] = np.array([all(r.passed for r in c) for c in checks], dtype=bool)
    if batch.trace is not None:
        import pyarrow as pa

        k = batch.trace["gap"].shape[1]
        cols["trace_dx"] = pa.FixedSizeListArray.from_arrays(
            pa.array(batch.trace["dx"].reshape(-1)), k * 12)
        cols["trace_gap_m"] = pa.FixedSizeListArray.from_arrays(pa.array(batch.trace["gap"].reshape(-1)), k)
    return cols


# ---------------------------------------------------------------------------- the campaign
def monte_carlo_campaign(design, plant, controller, requirements: Requirements, uncertainty: Uncertainty,
                         *, runs: int, seed: int, reference=None, substeps: int = 1, bands: int = 0,
                         estimator=None, chunk_size: int | None = None) -> Campaign:
    """The Monte Carlo as a :class:`~fpcontrol.verify.campaign.Campaign` (see :func:`run_monte_carlo`).

    Parameters
    ----------
    design, plant, controller, requirements, uncertainty
        As :func:`run_monte_carlo`.
    runs, seed : int
    reference : (12,) array, optional
    substeps : int
    bands : int
        Trace points kept per run (0: none).
    estimator : EstimatorModel, optional
        Output feedback (see :func:`run_monte_carlo`).
    chunk_size : int, optional
        Runs per chunk; default :data:`CHUNK_RUNS` by the controller's kind.

    Returns
    -------
    Campaign
    """
    import cloudpickle

    policy = as_policy(controller)
    kind = "batched" if policy.batched else "stepped"
    name = getattr(controller, "name", type(controller).__name__)
    rebuild = False
    try:
        cloudpickle.dumps(controller)
    except Exception:  # noqa: BLE001 - e.g. an OSQP solver inside: rebuilt on the worker
        rebuild = True
    every = _trace_every(requirements.duration, plant, controller, bands)
    ref = None if reference is None else np.asarray(reference, dtype=float).reshape(12)
    task = MonteCarloTask(design=design, plant=plant, controller=controller, controller_name=str(name),
                          requirements=requirements, uncertainty=uncertainty, seed=int(seed), reference=ref,
                          substeps=int(substeps), trace_every=every, estimator=estimator,
                          rebuild=rebuild)
    dt = getattr(controller, "sample_time", None) or plant.sample_time or 1e-3
    steps = max(1, int(round(requirements.duration / float(dt)))) * int(substeps)
    cost = runs * steps * COST_PER_RUN_SAMPLE_S[kind]
    identity = {
        "design_sha256": design_hash(design), "controller": str(name),
        "controller_sha256": content_hash(controller), "seed": int(seed),
        "requirements_sha256": content_hash(requirements),
        "uncertainty_sha256": content_hash(dataclasses.replace(uncertainty, runs=0, seed=0)),
        "reference": None if ref is None else [float(x).hex() for x in ref],
        "substeps": int(substeps), "trace_every_samples": int(every),
    }
    if estimator is not None:  # state-feedback campaigns keep their identity (resumable stores)
        identity["estimator_sha256"] = content_hash(estimator)
    return Campaign(kind="monte_carlo", label=f"{design.name} Monte Carlo", chunk_fn=monte_carlo_chunk,
                    payload=task, size=int(runs), chunk_size=int(chunk_size or CHUNK_RUNS[kind]),
                    identity=identity, unit="run", cost_s=cost)


def wilson_interval(successes: int, trials: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion, in percent (scipy's ``binomtest``).

    Unlike the normal approximation it stays inside [0, 100] and is not empty at 0 or
    ``trials`` successes (100 of 100 passing runs give about [96.3, 100] %).

    Parameters
    ----------
    successes, trials : int
        Passing runs and all runs.
    confidence : float
        Two-sided confidence level (0.95: z = 1.96).

    Returns
    -------
    (float, float)
        Lower and upper bound, %; ``(nan, nan)`` without trials.
    """
    from scipy.stats import binomtest

    n, k = int(trials), int(successes)
    if n <= 0:
        return math.nan, math.nan
    ci = binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    return 100.0 * float(ci.low), 100.0 * float(ci.high)


@displayed
@dataclass(frozen=True)
class MonteCarloResult:
    """Statistics of a Monte Carlo verification.

    Attributes
    ----------
    runs, seed : int
    table : pyarrow.Table
        One row per run (``run``, metrics, ``measured[KEY]``, ``pass[KEY]``, ``passed``).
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
    campaign : CampaignStats or None
        Where the runs ran and where the time went.
    store : Path or None
        The campaign directory, when kept.
    inputs : tuple of str
        ``(name, unit)`` of each input, for the per-input columns (effort, impulse).
    """

    runs: int
    seed: int
    table: object = field(repr=False)
    passed: np.ndarray = field(repr=False)
    pass_rate_pct: float
    per_requirement: dict
    lost_pinning: int
    wall_time_s: float
    integrator: str
    uncertainty: Uncertainty = field(repr=False, default=None)
    bands: MonteCarloBands | None = field(repr=False, default=None)
    campaign: CampaignStats | None = field(repr=False, default=None)
    store: object = None
    inputs: tuple = field(repr=False, default=())

    @property
    def pass_interval_pct(self) -> tuple[float, float]:
        """Wilson 95 % interval of the pass rate, % (:func:`wilson_interval`)."""
        return wilson_interval(int(np.count_nonzero(self.passed)), self.runs)

    @cached_property
    def metrics(self) -> list:
        """One :class:`~fpcontrol.verify.metrics.Metrics` per run (built from :attr:`table`)."""
        return metrics_from_table(self.table, self.inputs)

    def to_dict(self) -> dict:
        return jsonable({
            "runs": self.runs, "seed": self.seed, "pass_rate_pct": self.pass_rate_pct,
            "lost_pinning_runs": self.lost_pinning, "wall_time_s": self.wall_time_s,
            "integrator": self.integrator, "per_requirement": self.per_requirement,
            "failed_runs": [int(i) for i in np.flatnonzero(~self.passed)][:50],
            "campaign": None if self.campaign is None else self.campaign.to_dict(),
            "store": None if self.store is None else str(self.store),
        })

    def _display(self):
        return Display("MonteCarloResult", [f"{self.runs} runs", f"seed {self.seed}",
                                            f"pass {self.pass_rate_pct:.4g} %",
                                            f"{self.lost_pinning} lost pinning",
                                            f"{self.wall_time_s:.3g} s"], [
            ("runs", self.runs), ("seed", self.seed), ("pass rate (%)", float(self.pass_rate_pct)),
            ("lost pinning", self.lost_pinning), ("integrator", self.integrator),
            ("wall time (s)", float(self.wall_time_s)),
        ] + [(f"{k} worst", f"{v.get('worst')} (threshold {v.get('threshold')} {v.get('unit', '')})")
             for k, v in self.per_requirement.items()])


def run_monte_carlo(design, plant, controller, requirements: Requirements, uncertainty: Uncertainty,
                    *, runs: int | None = None, seed: int | None = None, reference=None,
                    progress: bool | None = None, workers: int | None = None,
                    substeps: int = 1, bands: int = 0, estimator=None,
                    campaign: CampaignOptions | None = None) -> MonteCarloResult:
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
        Progress on stderr (a bar on a terminal, a line per 10 % otherwise); False: silent.
        Overrides ``campaign.progress`` when given.
    workers : int, optional
        LocalCluster workers (overrides ``campaign.workers``); results do not depend on it.
    substeps : int
        RK4 steps per sample.
    bands : int
        Keep envelopes over time (:class:`MonteCarloBands`) on about this many samples;
        0 keeps none.
    estimator : EstimatorModel, optional
        Output feedback: every run flies the sensors (turn-on biases drawn per run from its
        sensor stream) and the multiplicative EKF (relinearized at the estimate); the
        ``[uncertainty]`` state noise is not flown then.
    campaign : CampaignOptions, optional
        Scheduler, store, chunk size (default: automatic, no store).

    Returns
    -------
    MonteCarloResult
    """
    n = int(uncertainty.runs if runs is None else runs)
    s = int(uncertainty.seed if seed is None else seed)
    if not 1 <= n <= MAX_RUNS:
        raise DesignError(f"Monte Carlo runs = {n} must be in [1, {MAX_RUNS}] (designs/README.md, Limits)")
    if not 0 <= s <= MAX_SEED:
        raise DesignError(f"Monte Carlo seed = {s} must be in [0, {MAX_SEED}]")
    if "max_envelope_fraction" in requirements.time_domain and requirements.envelope_bound is None:
        # the design's own [requirements] (not through the gate): the bound comes from its
        # validity envelope, as the gate takes it; without it every run read inf and failed
        from .requirements import design_envelope_bound

        requirements = dataclasses.replace(requirements, envelope_bound=design_envelope_bound(design, plant))
    opts = campaign or CampaignOptions()
    if progress is not None:
        opts = dataclasses.replace(opts, progress=progress)
    if workers is not None:
        opts = dataclasses.replace(opts, workers=int(workers))
    camp = monte_carlo_campaign(design, plant, controller, requirements, uncertainty, runs=n, seed=s,
                                reference=reference, substeps=substeps, bands=bands, estimator=estimator,
                                chunk_size=opts.chunk_size or _stored_chunk_size(opts.store))
    res = run_campaign(camp, opts)
    return summarize(res, requirements, uncertainty, design, plant, controller, runs=n, seed=s,
                     substeps=substeps, chunk_size=camp.chunk_size, trace_every=camp.payload.trace_every)


def _stored_chunk_size(store) -> int | None:
    """A resumed store keeps its chunk layout unless one is given."""
    if store is None:
        return None
    import json
    from pathlib import Path

    from .._limits import MAX_CHUNK
    from .campaign import MAX_MANIFEST_BYTES

    p = Path(store) / "manifest.json"
    try:  # a damaged or foreign manifest is refused, in one line, by the store itself
        if p.stat().st_size > MAX_MANIFEST_BYTES:
            return None
        v = json.loads(p.read_bytes()).get("chunk_size")
    except (OSError, ValueError, AttributeError, RecursionError):
        return None
    return int(v) if isinstance(v, int) and not isinstance(v, bool) and 1 <= v <= MAX_CHUNK else None


def summarize(res, requirements: Requirements, uncertainty: Uncertainty, design, plant, controller, *,
              runs: int, seed: int, substeps: int = 1, chunk_size: int | None = None,
              trace_every: int = 0) -> MonteCarloResult:
    """:class:`MonteCarloResult` of a finished Monte Carlo campaign's rows.

    Parameters
    ----------
    res : CampaignResult
    requirements, uncertainty, design, plant, controller
        As :func:`run_monte_carlo`.
    runs, seed, substeps, chunk_size, trace_every : int
        The campaign's settings.

    Returns
    -------
    MonteCarloResult
    """
    t = res.table
    passed = res.column("passed").astype(bool)
    run_ids = res.column("run")
    per = {}
    for key in ["pinning"] + list(requirements.time_domain):
        vals = res.column(f"measured[{key}]").astype(float)
        ok = res.column(f"pass[{key}]").astype(bool)
        if key == "pinning":
            per[key] = {"pass_rate_pct": float(100.0 * ok.mean()), "unit": "1",
                        "worst_run": int(run_ids[int(np.argmin(vals))]), "worst": float(vals.min()),
                        "threshold": 1.0}
            continue
        comparison, unit, _ = REQUIREMENT_KEYS[key]
        worst_i = int(np.argmax(vals) if comparison == "max" else np.argmin(vals))
        fin = vals[np.isfinite(vals)]
        entry = {"pass_rate_pct": float(100.0 * ok.mean()), "worst": float(vals[worst_i]),
                 "worst_run": int(run_ids[worst_i]), "threshold": float(requirements.thresholds[key]),
                 "unit": unit}
        for p in PERCENTILES:
            entry[f"p{p}"] = float(np.percentile(fin, p)) if fin.size else math.inf
        per[key] = entry
    dt = getattr(controller, "sample_time", None) or plant.sample_time
    how = (f"fixed-step RK4, {int(substeps)} step(s) of {float(dt) / substeps:g} s per sample, batched "
           f"in chunks of {chunk_size} runs")
    bands = None
    if "trace_dx" in t.column_names:
        gap = np.asarray(t.column("trace_gap_m").combine_chunks().flatten()).reshape(t.num_rows, -1)
        k = gap.shape[1]
        dx = np.asarray(t.column("trace_dx").combine_chunks().flatten()).reshape(t.num_rows, k, 12)
        bands = bands_of({"t": np.arange(k) * trace_every * float(dt), "dx": dx, "gap": gap})
    return MonteCarloResult(
        runs=runs, seed=seed, table=t, passed=passed, pass_rate_pct=float(100.0 * passed.mean()),
        per_requirement=per, lost_pinning=int(res.column("lost_pinning").astype(bool).sum()),
        wall_time_s=res.stats.wall_s, integrator=how, uncertainty=uncertainty, bands=bands,
        campaign=res.stats, store=res.store, inputs=tuple(_inputs(design.model)))


def _trace_every(duration: float, plant, controller, points: int) -> int:
    """Samples between kept trace points for about ``points`` points (0: none)."""
    if points <= 0:
        return 0
    dt = getattr(controller, "sample_time", None) or plant.sample_time
    n_steps = max(1, int(round(duration / float(dt)))) if dt else 1
    return max(1, n_steps // int(points))
