"""Capture-basin atlas: from which initial states does the design hold, on the nonlinear model?

For a design's ``[basin]`` table (:mod:`fpcontrol.design.basin`), every initial state of a grid
or a scrambled Sobol sequence over its axes (offsets, velocities, attitude and rates from the
equilibrium) is flown on the nonlinear image model, without control (``passive``: the well
alone, with its damping) and with each named controller, and classified by its outcome:

``held``
    Passive: still pinned at the time limit *and* below the critical energy of the energy
    certificate (:mod:`fpcontrol.verify.certificate`): provably captured for ever (without a
    certificate: the closed-loop rule). Closed loop: within ``held_band_mm`` and
    ``held_band_deg`` of the equilibrium at every trace point of the last 10 % of the run.
``contact``
    A magnet came within the contact gap of a superconductor.
``escaped``
    A magnet moved the escape distance from its field-cooled position.
``undecided``
    Still pinned at the time limit, but not (yet) held; also a run whose integration became
    non-finite (counted apart as ``non_finite``).
``invalid_start``
    The state puts a magnet on or behind a superconductor plane: the model cannot start
    there. Counted, never dropped.

The states run as a campaign (:mod:`fpcontrol.verify.campaign`, chunks of consecutive
cells on the batched simulator :func:`~fpcontrol.verify.closedloop.simulate_batch`), so an
atlas of 10⁵–10⁷ states runs on a LocalCluster or a scheduler and resumes from its store;
each chunk returns a few numbers per state, never a trajectory.

**A free target** (``[target]``): the states are the chaser's relative to the target, which
starts at rest at its equilibrium; both bodies are flown (:class:`~fpcontrol.plant.twobody.TwoBody`,
the target recoils), the gaps and the final offset are relative. The energy certificate and
the Lyapunov level set are one-body constructions and are not computed (the atlas says so);
passive ``held`` is then the closed-loop rule.

The atlas also carries, per state, whether it starts inside the certified set and inside
the discrete LQR's sampled Lyapunov level set (:func:`lyapunov_level_set`), so that the
slice plots can draw both, and the **largest axis-aligned box of held states** around the
equilibrium (:func:`largest_box`). :meth:`BasinAtlas.save` writes ``basin.npz`` (the
outcomes and the axes) and ``basin.json`` (axes, units, counts, boxes, the seed).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._json import jsonable
from ..design.basin import PASSIVE, BasinSettings
from ..errors import CampaignError, DesignError, SimulationError
from ..plant.interface import MIN_GAP_M
from ..plant.rotations import compose_rotation_vector
from .campaign import Campaign, CampaignOptions, content_hash, design_hash, run_campaign
from .closedloop import as_policy, deviation_from_state, loop_equilibrium, loss_thresholds, simulate_batch

__all__ = ["OUTCOMES", "AtlasCells", "AtlasTask", "ControllerAtlas", "BasinAtlas", "Box", "LevelSet",
           "atlas_chunk", "run_basin_atlas", "largest_box", "lyapunov_level_set", "MAX_RUNS_IN_PROCESS",
           "BASIN_FILES", "default_held_band"]

#: Outcome classes, in code order (``basin.npz`` stores the index).
OUTCOMES = ("held", "contact", "escaped", "undecided", "invalid_start")
#: More runs than this need the campaign engine's store (resumable; a cluster to be quick).
MAX_RUNS_IN_PROCESS = 10_000_000
#: Files an atlas writes.
BASIN_FILES = ("basin.npz", "basin.json")
#: States per chunk (batched controllers) and for controllers stepped one run at a time.
CHUNK_CELLS = {"batched": 1000, "stepped": 10}
#: Why a free target's atlas has no energy certificate.
FREE_TARGET_CERTIFICATE = ("the energy certificate is for a fixed target: with [target] free, the "
                           "well's energy depends on both bodies' attitudes and the target's recoil "
                           "(not computed)")
#: Estimated compute per run and sample (s) of a batched controller (picks in-process or a cluster).
COST_PER_RUN_SAMPLE_S = {"batched": 5e-6, "stepped": 3e-4}


def default_held_band(interface) -> tuple[float, float]:
    """``(position band m, attitude band rad)`` of "held": 1 % of the smallest field-cooling
    gap, and 0.5 deg.

    Parameters
    ----------
    interface : Interface
    """
    g0 = float(interface.gaps(interface.fc_position, interface.fc_quaternion).min())
    return 0.01 * g0, math.radians(0.5)


# ---------------------------------------------------------------------------- the cells
@dataclass(frozen=True)
class AtlasCells:
    """The initial states of an atlas: a grid over the axes or a scrambled Sobol sequence.

    Parameters
    ----------
    settings : BasinSettings
    """

    settings: BasinSettings

    @property
    def axes(self) -> tuple:
        return self.settings.axes

    @property
    def size(self) -> int:
        return self.settings.cells

    @property
    def is_grid(self) -> bool:
        return self.settings.sampling == "grid"

    def grid_values(self) -> list:
        """The grid's values per axis (SI), ``points`` each."""
        return [np.linspace(a.low, a.high, int(self.settings.points)) for a in self.axes]

    def coordinates(self, start: int, stop: int) -> np.ndarray:
        """Axis values (SI) of cells ``start .. stop-1``, ``(n, d)``.

        Parameters
        ----------
        start, stop : int
        """
        d = len(self.axes)
        idx = np.arange(int(start), int(stop))
        if self.is_grid:
            p = int(self.settings.points)
            sub = np.unravel_index(idx, (p,) * d)
            vals = self.grid_values()
            return np.column_stack([vals[k][sub[k]] for k in range(d)]) if d else np.zeros((idx.size, 0))
        from scipy.stats import qmc

        eng = qmc.Sobol(d, scramble=True, seed=np.random.default_rng(
            np.random.SeedSequence([int(self.settings.seed), 14, 1])))
        if start:
            eng.fast_forward(int(start))
        import warnings

        with warnings.catch_warnings():  # Sobol balance needs 2^k points; any count is fine here
            warnings.simplefilter("ignore", UserWarning)
            x = eng.random(int(stop) - int(start))
        lo = np.array([a.low for a in self.axes])
        hi = np.array([a.high for a in self.axes])
        return lo + (hi - lo) * x

    def deviations(self, start: int, stop: int) -> np.ndarray:
        """12-state deviations (SI) of cells ``start .. stop-1``, ``(n, 12)``.

        Parameters
        ----------
        start, stop : int
        """
        c = self.coordinates(start, stop)
        dx = np.zeros((c.shape[0], 12))
        for k, a in enumerate(self.axes):
            dx[:, a.index] = c[:, k]
        return dx

    def describe(self) -> dict:
        s = self.settings
        return {"sampling": s.sampling, "points_per_axis": s.points if self.is_grid else None,
                "samples": None if self.is_grid else s.samples, "seed": s.seed, "cells": self.size,
                "axes": [{"key": a.key, "state": a.state, "unit": a.unit, "range": [a.low_file, a.high_file]}
                         for a in self.axes]}


def _free(design) -> bool:
    return bool(getattr(design, "free_target", False))


def starts_of(design, eq, dx) -> np.ndarray:
    """The model's initial states of deviations ``dx (n, 12)`` from the loop's equilibrium
    ``eq`` (:func:`~fpcontrol.verify.closedloop.loop_equilibrium`): ``(n, 13)``, or ``(n, 26)``
    for a free target (the chaser relative to the target, the target at rest at its
    equilibrium)."""
    from .closedloop import state_from_deviation

    if not _free(design):
        return states_of(dx, eq)
    return np.array([state_from_deviation(d, eq) for d in np.atleast_2d(dx)])


def _smallest_gaps(design, X) -> np.ndarray:
    """``(n,)`` smallest magnet-to-surface gap of states ``X`` (m) and the ``(n, M, K)`` gaps."""
    n = X.shape[0]
    if _free(design):
        g = np.asarray(design.model.gaps(X), dtype=float).reshape(n, len(design.interface.magnets), -1)
    else:
        g = design.interface.gaps(X[:, 0:3], X[:, 6:10]).reshape(n, len(design.interface.magnets), -1)
    return g.reshape(n, -1).min(axis=1), g


def states_of(dx, equilibrium) -> np.ndarray:
    """Nonlinear states ``(n, 13)`` of deviations ``(n, 12)`` (vectorized
    :func:`~fpcontrol.verify.closedloop.state_from_deviation`).

    Parameters
    ----------
    dx : (n, 12) array
    equilibrium : Equilibrium
    """
    dx = np.atleast_2d(dx)
    q = compose_rotation_vector(np.broadcast_to(equilibrium.quaternion, (dx.shape[0], 4)), dx[:, 6:9])
    return np.concatenate([equilibrium.position + dx[:, 0:3], dx[:, 3:6], q, dx[:, 9:12]], axis=1)


# ---------------------------------------------------------------------------- level set
@dataclass(frozen=True)
class LevelSet:
    """The largest level set ``{dxᵀ P dx ≤ c}`` of the LQR's Riccati function in which the
    nonlinear one-sample decrease ``V(x_{k+1}) < V(x_k)`` held on every sample drawn.

    *Sampled, not proved*: a finite sample of the set, not a proof.

    Attributes
    ----------
    controller : str
    P : (12, 12) array
        The Riccati solution (SI).
    level : float
        ``c``.
    samples : int
        States tested at the accepted level (on its boundary and inside).
    trials : int
        Levels tried (doubling, then bisection).
    offsets : dict of str to float
        ``√(c / P_ii)``: the set's extent along each deviation state alone (SI).
    note : str
    """

    controller: str
    P: np.ndarray
    level: float
    samples: int
    trials: int
    offsets: dict
    note: str = "sampled, not proved"

    def contains(self, dx) -> np.ndarray:
        """Which deviations ``(n, 12)`` lie in the set.

        Parameters
        ----------
        dx : (n, 12) array
        """
        dx = np.atleast_2d(dx)
        return np.einsum("ni,ij,nj->n", dx, self.P, dx) <= self.level

    def to_dict(self) -> dict:
        return jsonable({"controller": self.controller, "level": self.level, "samples": self.samples,
                         "trials": self.trials, "offsets_SI": self.offsets, "note": self.note})


def _level_samples(P, c, n, rng):
    """``n`` deviations in ``{dxᵀ P dx ≤ c}``: half on its boundary, half inside."""
    L = np.linalg.cholesky(P)
    y = rng.standard_normal((n, P.shape[0]))
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    s = np.ones(n)
    s[n // 2:] = np.maximum(rng.uniform(size=n - n // 2) ** (1.0 / 6.0), 1e-3)
    y *= np.sqrt(c * s)[:, None]
    return np.linalg.solve(L.T, y.T).T


def lyapunov_level_set(interface, plant, controller, *, samples: int = 2000, seed: int = 0,
                       iterations: int = 24, name: str = "dlqr") -> LevelSet:
    """The largest sampled level set of an LQR's Riccati function where the nonlinear decrease holds.

    ``V(dx) = dxᵀ P dx`` with the controller's ``P``; one sample of the nonlinear sampled-data
    loop (ZOH, saturation at the actuator limits, no delay: the loop the Riccati equation is
    for) from each drawn state must lower ``V``, and keep pinning. The level doubles from
    ``c₀ = min_i P_ii g₀²`` (``g₀`` the field-cooling gap) until a drawn state fails, then is
    bisected; every trial draws ``samples`` fresh states.

    Parameters
    ----------
    interface : Interface
    plant : LinearPlant
        The controller's nominal plant (equilibrium).
    controller : LQRController
        With ``P`` (12×12) and no integrators.
    samples : int
        States per trial.
    seed : int
    iterations : int
        Doublings plus bisections at most.
    name : str
        The controller's name, for the result.

    Returns
    -------
    LevelSet

    Raises
    ------
    SimulationError
        The controller has no Riccati solution of the 12 plant states.
    """
    P = np.asarray(getattr(controller, "P", np.zeros((0, 0))), dtype=float)
    if P.shape != (12, 12) or getattr(controller, "integrated", ()):
        raise SimulationError(f"controller {name!r} has no 12-state Riccati function (an LQR without "
                              "integrators has one)")
    P = 0.5 * (P + P.T)
    eq = plant.equilibrium
    dt = float(controller.sample_time or plant.sample_time)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 14, 2]))
    g0 = float(interface.gaps(interface.fc_position, interface.fc_quaternion).min())
    cg, esc = loss_thresholds(interface)

    def holds(c) -> bool:
        dx = _level_samples(P, c, int(samples), rng)
        X = states_of(dx, eq)
        gaps = interface.gaps(X[:, 0:3], X[:, 6:10]).reshape(X.shape[0], -1).min(axis=1)
        if np.any(gaps <= cg):
            return False
        res = simulate_batch([interface] * X.shape[0], plant, controller, X, duration=dt, delay_samples=0,
                             sample_time=dt, saturate=True)
        if any(m.lost_pinning for m in res.metrics):
            return False
        dx1 = deviation_from_state(res.final_state, eq)
        v0 = np.einsum("ni,ij,nj->n", dx, P, dx)
        v1 = np.einsum("ni,ij,nj->n", dx1, P, dx1)
        return bool(np.all(v1 < v0))

    c = float(np.min(np.diag(P))) * g0 * g0
    lo, hi, trials = 0.0, math.inf, 0
    while trials < iterations:
        trials += 1
        if holds(c):
            lo = c
            c = 2.0 * c if not math.isfinite(hi) else 0.5 * (c + hi)
        else:
            hi = c
            c = 0.5 * (lo + hi) if lo > 0 else 0.25 * c
        if math.isfinite(hi) and lo > 0 and hi / lo < 1.02:
            break
    from ..plant.states import LINEAR_STATE_NAMES

    offsets = {n: math.sqrt(lo / P[i, i]) if lo > 0 else 0.0 for i, n in enumerate(LINEAR_STATE_NAMES)}
    return LevelSet(controller=name, P=P, level=lo, samples=int(samples), trials=trials, offsets=offsets)


# ---------------------------------------------------------------------------- the chunk
@dataclass(frozen=True)
class AtlasTask:
    """What one atlas chunk needs (the campaign payload, pickled to the workers).

    Attributes
    ----------
    design : Design
    plant : LinearPlant
        Nominal plant (equilibrium; the controllers' sample time).
    controller
        The controller flown; None for ``passive`` or when it could not be pickled (then
        rebuilt from the design on the worker).
    controller_name : str
        ``passive`` or a synthesized controller's name.
    cells : AtlasCells
    duration : float, s
    delay_samples : int
    sample_time : float, s
    substeps : int
        RK4 steps per sample.
    held_band : float, m
    held_band_rad : float, rad
    critical_energy : float or None, J
        The certificate's ``E_c`` (passive "held" and the ``certified`` column).
    level_set : LevelSet or None
        For the ``in_level_set`` column.
    rebuild : bool
    """

    design: object
    plant: object
    controller: object
    controller_name: str
    cells: AtlasCells
    duration: float
    delay_samples: int
    sample_time: float
    substeps: int
    held_band: float
    held_band_rad: float
    critical_energy: float | None = None
    level_set: LevelSet | None = None
    rebuild: bool = False

    def __getstate__(self):
        state = dict(self.__dict__)
        if state.get("rebuild"):
            state["controller"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)

    def policy(self):
        if self.controller_name == PASSIVE:
            return np.zeros((np.asarray(self.plant.B).shape[1], 12))
        if self.controller is not None:
            return self.controller
        from .montecarlo import _synthesized

        return _synthesized(self.design, self.controller_name)


def atlas_chunk(task: AtlasTask, start: int, stop: int, progress=None) -> dict:
    """Cells ``start .. stop-1`` of an atlas: one batch, one row per cell.

    Parameters
    ----------
    task : AtlasTask
    start, stop : int
    progress : callable, optional
        ``progress(fraction)`` (in-process only).

    Returns
    -------
    dict of columns
        ``cell``, ``outcome`` (an :data:`OUTCOMES` name), ``t_end_s``, ``min_gap_mm``,
        ``final_offset_mm``, ``initial_energy_J``, ``final_energy_J``, ``non_finite``,
        ``certified`` (starts inside the energy certificate), ``in_level_set``.
    """
    itf = task.design.interface
    model = task.design.model if _free(task.design) else itf
    eq = task.plant.equilibrium
    rel_position = getattr(getattr(task.plant, "two_body_equilibrium", None), "relative", eq).position
    n = int(stop) - int(start)
    dx = task.cells.deviations(start, stop)
    X0 = starts_of(task.design, loop_equilibrium(task.plant), dx)
    gaps0 = _smallest_gaps(task.design, X0)[0]
    valid = gaps0 > MIN_GAP_M
    outcome = np.array(["invalid_start"] * n, dtype=object)
    t_end = np.zeros(n)
    min_gap = np.where(valid, gaps0, np.nan) * 1e3
    final_off = np.full(n, np.nan)
    e0 = np.full(n, np.nan)
    e1 = np.full(n, np.nan)
    nonfinite = np.zeros(n, dtype=bool)
    cg, esc = loss_thresholds(itf)
    if np.any(valid):
        e0[valid] = model.energy(X0[valid])
    certified = np.zeros(n, dtype=bool)
    if task.critical_energy is not None and np.any(valid):
        from .certificate import safe_set_measure

        g, exc = safe_set_measure(itf, X0[valid])
        certified[valid] = (g > cg) & (exc < esc) & (e0[valid] < task.critical_energy)
    in_level = np.zeros(n, dtype=bool) if task.level_set is None else task.level_set.contains(dx)
    ids = np.flatnonzero(valid)
    if ids.size:
        n_steps = max(1, int(round(task.duration / task.sample_time)))
        every = max(1, n_steps // 10)
        res = simulate_batch([model] * ids.size, task.plant, task.policy(), X0[ids], duration=task.duration,
                             delay_samples=task.delay_samples, sample_time=task.sample_time,
                             substeps=task.substeps, trace_every=every, progress=progress)
        fin = res.final_state
        tail = res.trace["t"] >= 0.9 * n_steps * task.sample_time - 1e-12
        tr = res.trace["dx"][:, tail]
        pos_ok = np.all(np.linalg.norm(tr[..., 0:3], axis=-1) <= task.held_band, axis=1)
        att_ok = np.all(np.linalg.norm(tr[..., 6:9], axis=-1) <= task.held_band_rad, axis=1)
        with np.errstate(all="ignore"):
            ef = np.full(ids.size, np.nan)
            finite = np.all(np.isfinite(fin), axis=1)
            ef[finite] = model.energy(fin[finite])
        if fin.shape[1] == 26:  # the chaser relative to the target
            from ..plant.twobody import relative_states

            fin = relative_states(fin)
        for j, (i, m) in enumerate(zip(ids, res.metrics, strict=True)):
            t_end[i] = m.t_end_s
            min_gap[i] = m.min_gap_mm
            e1[i] = ef[j]
            final_off[i] = 1e3 * float(np.linalg.norm(fin[j, 0:3] - rel_position))
            if m.lost_pinning:
                if m.lost_reason in ("contact", "escaped"):
                    outcome[i] = m.lost_reason
                else:
                    outcome[i], nonfinite[i] = "undecided", True
            elif task.controller_name == PASSIVE and task.critical_energy is not None:
                outcome[i] = "held" if ef[j] < task.critical_energy else "undecided"
            else:
                outcome[i] = "held" if (pos_ok[j] and att_ok[j]) else "undecided"
    return {"cell": np.arange(start, stop, dtype=np.int64), "outcome": outcome, "t_end_s": t_end,
            "min_gap_mm": min_gap, "final_offset_mm": final_off, "initial_energy_J": e0,
            "final_energy_J": e1, "non_finite": nonfinite, "certified": certified, "in_level_set": in_level}


# ---------------------------------------------------------------------------- the box
@dataclass(frozen=True)
class Box:
    """An axis-aligned box of held states around the equilibrium.

    Attributes
    ----------
    low, high : (d,) arrays
        Its faces per atlas axis (SI); ``low <= 0 <= high``.
    held : bool
        The state nearest the equilibrium is held (else the box is empty: zeros).
    """

    low: np.ndarray
    high: np.ndarray
    held: bool

    def half_width(self, k: int) -> float:
        """The smaller of ``−low[k]`` and ``high[k]`` (SI)."""
        return float(min(-self.low[k], self.high[k]))


def largest_box(cells: AtlasCells, held) -> Box:
    """The largest axis-aligned box around the equilibrium that holds no state which is not held.

    Grown greedily, one face a step in turn (each axis, each side), while the states the
    step adds are all held: on a grid, one grid layer per step, starting at the grid point
    nearest the equilibrium; for Sobol samples, steps of the mean sample spacing, a face
    stopping before the first non-held sample. Maximal (no face can grow), not necessarily
    the box of largest volume.

    Parameters
    ----------
    cells : AtlasCells
    held : (N,) bool array
        Per cell.

    Returns
    -------
    Box
    """
    held = np.asarray(held, dtype=bool)
    d = len(cells.axes)
    zero = np.zeros(d)
    if cells.is_grid:
        p = int(cells.settings.points)
        vals = cells.grid_values()
        H = held.reshape((p,) * d)
        o = [int(np.argmin(np.abs(v))) for v in vals]
        if not all(v[0] <= 0.0 <= v[-1] for v in vals) or not H[tuple(o)]:
            return Box(zero, zero, False)
        a, b = list(o), list(o)
        grown = True
        while grown:
            grown = False
            for k in range(d):
                for side in (-1, 1):
                    nxt = (a[k] - 1) if side < 0 else (b[k] + 1)
                    if nxt < 0 or nxt >= p:
                        continue
                    sl = tuple(slice(a[i], b[i] + 1) if i != k else slice(nxt, nxt + 1) for i in range(d))
                    if np.all(H[sl]):
                        if side < 0:
                            a[k] = nxt
                        else:
                            b[k] = nxt
                        grown = True
        return Box(np.array([min(vals[k][a[k]], 0.0) for k in range(d)]),
                   np.array([max(vals[k][b[k]], 0.0) for k in range(d)]), True)
    # samples: continuous faces blocked by non-held samples
    X = cells.coordinates(0, cells.size)
    lo_ax = np.array([ax.low for ax in cells.axes])
    hi_ax = np.array([ax.high for ax in cells.axes])
    span = hi_ax - lo_ax
    bad = X[~held]
    if np.any(lo_ax > 0) or np.any(hi_ax < 0):
        return Box(zero, zero, False)
    near = np.argmin(np.linalg.norm((X - 0.0) / span, axis=1))
    if not held[near]:
        return Box(zero, zero, False)
    step = span / max(2.0, cells.size ** (1.0 / max(d, 1)))
    lo, hi = zero.copy(), zero.copy()
    active = [[True, True] for _ in range(d)]

    def clear(l_, h_):
        if bad.size == 0:
            return True
        inside = np.all((bad >= l_) & (bad <= h_), axis=1)
        return not np.any(inside)

    while any(any(s) for s in active):
        for k in range(d):
            for si, side in enumerate((-1, 1)):
                if not active[k][si]:
                    continue
                l2, h2 = lo.copy(), hi.copy()
                if side < 0:
                    l2[k] = max(lo[k] - step[k], lo_ax[k])
                else:
                    h2[k] = min(hi[k] + step[k], hi_ax[k])
                if (l2[k] == lo[k] and side < 0) or (h2[k] == hi[k] and side > 0) or not clear(l2, h2):
                    active[k][si] = False
                    continue
                lo, hi = l2, h2
    return Box(lo, hi, True)


# ---------------------------------------------------------------------------- the atlas
@dataclass(frozen=True)
class ControllerAtlas:
    """The outcomes of one controller (or ``passive``) over the cells.

    Attributes
    ----------
    controller : str
    outcome : (N,) int8 array
        Index into :data:`OUTCOMES`, per cell.
    t_end_s, min_gap_mm, final_offset_mm, initial_energy_J, final_energy_J : (N,) arrays
    non_finite : (N,) bool array
    certified, in_level_set : (N,) bool arrays
        Per start: inside the energy certificate, inside the LQR level set.
    box : Box
    counts : dict of str to int
    duration : float, s
    held_rule : str
    campaign : CampaignStats
    """

    controller: str
    outcome: np.ndarray
    t_end_s: np.ndarray
    min_gap_mm: np.ndarray
    final_offset_mm: np.ndarray
    initial_energy_J: np.ndarray
    final_energy_J: np.ndarray
    non_finite: np.ndarray
    certified: np.ndarray
    in_level_set: np.ndarray
    box: Box
    counts: dict
    duration: float
    held_rule: str
    campaign: object = field(default=None, repr=False)

    def mask(self, name: str) -> np.ndarray:
        """Cells with outcome ``name``."""
        return self.outcome == OUTCOMES.index(name)


@dataclass(frozen=True)
class BasinAtlas:
    """A design's capture-basin atlas: every controller's outcomes over the same cells.

    Attributes
    ----------
    design : str
    cells : AtlasCells
    equilibrium_position_m, equilibrium_quaternion : arrays
    controllers : dict of str to ControllerAtlas
    certificate : EnergyCertificate or None
    certificate_reason : str
        Why there is none, when there is none.
    level_set : LevelSet or None
    level_set_reason : str
    contact_gap_m, escape_distance_m : float
    held_band_m, held_band_rad : float
    """

    design: str
    cells: AtlasCells
    equilibrium_position_m: np.ndarray
    equilibrium_quaternion: np.ndarray
    controllers: dict
    certificate: object
    certificate_reason: str
    level_set: LevelSet | None
    level_set_reason: str
    contact_gap_m: float
    escape_distance_m: float
    held_band_m: float
    held_band_rad: float

    def box_half_width_mm(self, controller: str) -> tuple[float, str]:
        """Smallest box half-width over the offset axes (mm) and where (``"−z"``)."""
        box = self.controllers[controller].box
        best, where = math.inf, ""
        for k, a in enumerate(self.cells.axes):
            if not a.is_offset:
                continue
            for sign, v in (("-", -box.low[k]), ("+", box.high[k])):
                if v * 1e3 < best:
                    best, where = v * 1e3, sign + a.state
        return best, where

    def summary(self) -> dict:
        """The ``basin.json`` content."""
        ctrl = {}
        for name, ca in self.controllers.items():
            ctrl[name] = {
                "counts": ca.counts, "duration_s": ca.duration, "held_rule": ca.held_rule,
                "box": {a.key: [ca.box.low[k] / a.scale, ca.box.high[k] / a.scale]
                        for k, a in enumerate(self.cells.axes)},
                "box_held_at_equilibrium": ca.box.held,
                "campaign": None if ca.campaign is None else ca.campaign.to_dict(),
            }
        return jsonable({
            "design": self.design, "cells": self.cells.describe(), "outcomes": list(OUTCOMES),
            "equilibrium_position_m": self.equilibrium_position_m,
            "equilibrium_quaternion_xyzw": self.equilibrium_quaternion,
            "contact_gap_m": self.contact_gap_m, "escape_distance_m": self.escape_distance_m,
            "held_band_mm": self.held_band_m * 1e3, "held_band_deg": math.degrees(self.held_band_rad),
            "controllers": ctrl,
            "certificate": None if self.certificate is None else self.certificate.to_dict(),
            "certificate_reason": self.certificate_reason,
            "level_set": None if self.level_set is None else self.level_set.to_dict(),
            "level_set_reason": self.level_set_reason,
        })

    def save(self, out_dir) -> Path:
        """Write ``basin.npz`` and ``basin.json`` into ``out_dir`` (both or neither).

        ``basin.npz``: ``axes`` (keys), ``units``, ``coordinates`` (file units, ``(N, d)`` for
        samples) or ``grid_<key>`` per axis, ``outcome_names``, and per controller
        ``outcome[<name>]`` (int8 index into ``outcome_names``), ``t_end_s[<name>]``,
        ``min_gap_mm[<name>]``, ``certified``, ``in_level_set``.

        Parameters
        ----------
        out_dir : str or Path
        """
        from .._files import staged_directory
        from ..errors import ReportError

        arrays = {"axes": np.array([a.key for a in self.cells.axes]),
                  "units": np.array([a.unit for a in self.cells.axes]),
                  "outcome_names": np.array(OUTCOMES)}
        if self.cells.is_grid:
            for a, v in zip(self.cells.axes, self.cells.grid_values(), strict=True):
                arrays[f"grid_{a.key}"] = v / a.scale
        else:
            c = self.cells.coordinates(0, self.cells.size)
            arrays["coordinates"] = c / np.array([a.scale for a in self.cells.axes])
        first = next(iter(self.controllers.values()))
        arrays["certified"] = first.certified
        arrays["in_level_set"] = first.in_level_set
        for name, ca in self.controllers.items():
            arrays[f"outcome[{name}]"] = ca.outcome
            arrays[f"t_end_s[{name}]"] = ca.t_end_s
            arrays[f"min_gap_mm[{name}]"] = ca.min_gap_mm
        with staged_directory(out_dir, BASIN_FILES, ReportError) as tmp:
            np.savez_compressed(tmp / "basin.npz", **arrays)
            (tmp / "basin.json").write_text(json.dumps(self.summary(), indent=1), encoding="utf-8")
        return Path(out_dir)


def _check_ranges(design, settings: BasinSettings, eq) -> None:
    """Each axis end alone must keep every magnet in front of every superconductor (``eq``:
    the loop's equilibrium, one- or two-body)."""
    itf = design.interface
    for a in settings.axes:
        for v in (a.low, a.high):
            dx = np.zeros((1, 12))
            dx[0, a.index] = v
            gaps = _smallest_gaps(design, starts_of(design, eq, dx))[1][0]
            i, k = np.unravel_index(int(np.argmin(gaps)), gaps.shape)
            if gaps[i, k] <= MIN_GAP_M:
                raise DesignError(
                    f"{settings.where(a.key)} = [{a.low_file:g}, {a.high_file:g}]: the start {a.state} = "
                    f"{v / a.scale:g} {a.unit} (the other states at the equilibrium) puts magnet "
                    f"{itf.magnets[i].name!r} on or behind superconductor {itf.superconductors[k].name!r} "
                    f"(gap {gaps[i, k] * 1e3:.4g} mm); the range must keep every magnet in front of every "
                    "surface")


def _controller_names(design, settings: BasinSettings, controllers) -> tuple:
    if settings.controllers is not None:
        names = settings.controllers
    else:
        req = design.requirements
        names = (PASSIVE, req.controller if req is not None else "dlqr")
    if controllers is not None:
        names = tuple(controllers)
    return tuple(dict.fromkeys(names))


def run_basin_atlas(design, *, controllers=None, controller_set=None, settings: BasinSettings | None = None,
                    campaign: CampaignOptions | None = None, certificate=None, level_set=None,
                    level_set_samples: int = 2000) -> BasinAtlas:
    """The capture-basin atlas of a design's ``[basin]`` table (see the module notes).

    Parameters
    ----------
    design : Design
    controllers : sequence of str, optional
        Override of ``[basin] controllers`` (``passive`` and synthesized names).
    controller_set : ControllerSet, optional
        Already synthesized controllers.
    settings : BasinSettings, optional
        Override of the design's ``[basin]`` (e.g. a coarser grid for a report).
    campaign : CampaignOptions, optional
        Where the runs go; a store gets one sub-directory per controller.
    certificate : EnergyCertificate, optional
        Already computed (else computed here; None when the model has none).
    level_set : LevelSet, optional
        Already computed (else the discrete LQR's, when the design synthesizes one).
    level_set_samples : int
        States per trial of :func:`lyapunov_level_set` (0: no level set).

    Returns
    -------
    BasinAtlas

    Raises
    ------
    DesignError
        No ``[basin]`` table; a range that puts the start inside a superconductor; a
        controller the design does not synthesize; more than
        :data:`MAX_RUNS_IN_PROCESS` runs without a campaign store.
    """
    from ..controllers.synthesis import synthesize
    from .certificate import energy_certificate

    where = str(design.source) if design.source is not None else f"design {design.name!r}"
    s = settings or design.basin
    if s is None:
        raise DesignError(f"{where}: the capture-basin atlas needs a [basin] table (axes and ranges, "
                          "see designs/README.md)")
    names = _controller_names(design, s, controllers)
    opts = campaign or CampaignOptions()
    cells = AtlasCells(s)
    runs = cells.size * len(names)
    if runs > MAX_RUNS_IN_PROCESS and opts.store is None:
        key = "points" if cells.is_grid else "samples"
        raise DesignError(f"{s.where(key)} = {s.points if cells.is_grid else s.samples}: {runs:.3g} runs "
                          f"({cells.size} states x {len(names)} controller(s)) are more than "
                          f"{MAX_RUNS_IN_PROCESS:.0e} without the campaign engine's store: give --store DIR "
                          "(resumable) and a --scheduler to spread them, or fewer points")
    cs = controller_set
    need = [n for n in names if n != PASSIVE]
    if cs is None:
        cs = synthesize(design, mpc="mpc" in need, nmpc="nmpc" in need)
    for n in need:
        if n not in cs:
            raise DesignError(f"{s.where('controllers')} names {n!r}, which the design does not synthesize "
                              f"(available: {', '.join(cs.names)})")
    plant = cs.plant
    eq = plant.equilibrium
    _check_ranges(design, s, loop_equilibrium(plant))
    itf = design.interface
    cg, esc = loss_thresholds(itf)
    band, band_rad = default_held_band(itf)
    band = s.held_band if s.held_band is not None else band
    band_rad = s.held_band_rad if s.held_band_rad is not None else band_rad
    req = design.requirements
    duration = s.time_limit if s.time_limit is not None else (req.duration if req is not None else 2.0)
    delay = req.delay_samples if req is not None else 0
    cert, cert_reason = certificate, ""
    if _free(design):
        cert, cert_reason = None, FREE_TARGET_CERTIFICATE
    elif cert is None:
        try:
            cert = energy_certificate(itf, eq)
        except SimulationError as e:
            cert, cert_reason = None, str(e)
    ls, ls_reason = level_set, ""
    if _free(design):
        ls, ls_reason = None, ("not computed for a free target (the level set is sampled on the "
                               "one-body model)")
    elif ls is None:
        if not level_set_samples:
            ls_reason = "not computed (level_set_samples = 0)"
        elif "dlqr" in cs:
            try:
                ls = lyapunov_level_set(itf, plant, cs["dlqr"], samples=level_set_samples, seed=s.seed)
            except SimulationError as e:
                ls_reason = str(e)
        else:
            ls_reason = "the design synthesizes no discrete LQR"
    out = {}
    for name in names:
        out[name] = _one_controller(design, plant, cs, name, cells, duration, delay, band, band_rad, cert, ls,
                                    opts)
    return BasinAtlas(design=design.name, cells=cells, equilibrium_position_m=eq.position.copy(),
                      equilibrium_quaternion=eq.quaternion.copy(), controllers=out, certificate=cert,
                      certificate_reason=cert_reason, level_set=ls, level_set_reason=ls_reason,
                      contact_gap_m=cg, escape_distance_m=esc, held_band_m=band, held_band_rad=band_rad)


def _passive_step(design, plant) -> tuple[float, int]:
    """Sample time and RK4 substeps of the passive runs: the design's sample time (1 ms
    without one), split so that the fastest linear mode has ``ω h <= 0.2``."""
    dt = float(design.sample_time or plant.sample_time or 1e-3)
    w = float(np.max(np.abs(np.linalg.eigvals(plant.A)))) if plant.A.size else 0.0
    return dt, max(1, int(math.ceil(w * dt / 0.2)))


def _one_controller(design, plant, cs, name, cells, duration, delay, band, band_rad, cert, ls, opts):
    import cloudpickle

    if name == PASSIVE:
        ctrl, dt, sub, kind = None, *_passive_step(design, plant), "batched"
        d_used = 0
    else:
        ctrl = cs[name]
        dt = float(getattr(ctrl, "sample_time", None) or plant.sample_time)
        sub = 1
        kind = "batched" if as_policy(ctrl).batched else "stepped"
        d_used = int(delay)
    rebuild = False
    if ctrl is not None:
        try:
            cloudpickle.dumps(ctrl)
        except Exception:  # noqa: BLE001 - e.g. an OSQP solver inside: rebuilt on the worker
            rebuild = True
    ec = None if cert is None else float(cert.critical_energy_J)
    task = AtlasTask(design=design, plant=plant, controller=ctrl, controller_name=name, cells=cells,
                     duration=float(duration), delay_samples=d_used, sample_time=dt, substeps=int(sub),
                     held_band=float(band), held_band_rad=float(band_rad), critical_energy=ec, level_set=ls,
                     rebuild=rebuild)
    steps = max(1, int(round(duration / dt))) * sub
    ident = {"design_sha256": design_hash(design), "controller": name,
             "controller_sha256": None if ctrl is None else content_hash(ctrl), "cells": cells.describe(),
             "duration_s": float(duration).hex(), "delay_samples": d_used, "sample_time_s": dt.hex(),
             "substeps": sub, "held_band_m": float(band).hex(), "held_band_rad": float(band_rad).hex(),
             "critical_energy_J": None if ec is None else ec.hex(),
             "level_set": None if ls is None else float(ls.level).hex()}
    size = cells.size
    camp = Campaign(kind="basin_atlas", label=f"{design.name} basin atlas ({name})", chunk_fn=atlas_chunk,
                    payload=task, size=size, chunk_size=int(opts.chunk_size or CHUNK_CELLS[kind]),
                    identity=jsonable(ident), unit="state", cost_s=size * steps * COST_PER_RUN_SAMPLE_S[kind])
    sub_opts = opts if opts.store is None else dataclasses.replace(
        opts, store=Path(opts.store) / f"atlas-{name}")
    try:
        res = run_campaign(camp, sub_opts)
    except CampaignError:
        raise
    t = res.table

    def col(k):
        return t.column(k).to_numpy(zero_copy_only=False)

    names = col("outcome")
    codes = np.array([OUTCOMES.index(str(v)) for v in names], dtype=np.int8) if names.size else \
        np.zeros(0, dtype=np.int8)
    held = codes == 0
    counts = {o: int(np.sum(codes == i)) for i, o in enumerate(OUTCOMES)}
    counts["non_finite"] = int(col("non_finite").astype(bool).sum())
    rule = ("below the certificate's critical energy at the time limit (captured for ever)"
            if name == PASSIVE and ec is not None else
            f"within {band * 1e3:.4g} mm and {math.degrees(band_rad):.3g} deg of the equilibrium over the "
            "last 10 % of the run")
    return ControllerAtlas(
        controller=name, outcome=codes, t_end_s=col("t_end_s").astype(float),
        min_gap_mm=col("min_gap_mm").astype(float), final_offset_mm=col("final_offset_mm").astype(float),
        initial_energy_J=col("initial_energy_J").astype(float),
        final_energy_J=col("final_energy_J").astype(float),
        non_finite=col("non_finite").astype(bool), certified=col("certified").astype(bool),
        in_level_set=col("in_level_set").astype(bool), box=largest_box(cells, held), counts=counts,
        duration=float(duration), held_rule=rule, campaign=res.stats)


def judge_basin(design, controller_set, requirements, *, campaign: CampaignOptions | None = None):
    """The certificate and the atlas behind ``min_certified_offset_mm`` / ``min_basin_box_mm``.

    ``min_certified_offset_mm`` is judged on the passive energy certificate's smallest
    offset at rest along ``±x, ±y, ±z``; ``min_basin_box_mm`` on the ``[basin]`` atlas of the
    ``[requirements]`` controller: the smallest half-width over the offset axes of its
    largest held box.

    Parameters
    ----------
    design : Design
    controller_set : ControllerSet
    requirements : Requirements
        With at least one of :data:`~fpcontrol.design.requirements.BASIN_KEYS`.
    campaign : CampaignOptions, optional

    Returns
    -------
    (EnergyCertificate or None, BasinAtlas or None, list of RequirementResult)

    Raises
    ------
    DesignError
        ``min_basin_box_mm`` without a ``[basin]`` table or without an offset axis in it.
    """
    from .certificate import energy_certificate
    from .requirements import judge

    where = str(design.source) if design.source is not None else f"design {design.name!r}"
    th = requirements.basin
    if _free(design) and "min_certified_offset_mm" in th:
        raise DesignError(f"{where}: [requirements] min_certified_offset_mm is for a fixed target; "
                          "[target] makes this target free (no energy certificate for it: judge "
                          "min_basin_box_mm on the atlas instead)")
    out = []
    eq = controller_set.plant.equilibrium
    cert, why = None, ""
    if not _free(design):
        try:
            cert = energy_certificate(design.interface, eq)
        except SimulationError as e:
            why = str(e)
    if "min_certified_offset_mm" in th:
        if cert is None:
            out.append(judge("min_certified_offset_mm", "min_certified_offset_mm", 0.0,
                             th["min_certified_offset_mm"], why))
        else:
            out.append(judge("min_certified_offset_mm", "min_certified_offset_mm",
                             cert.certified_offset_m * 1e3, th["min_certified_offset_mm"],
                             f"along {cert.certified_offset_axis} at rest; critical energy "
                             f"{cert.critical_energy_J:.6g} J ({cert.boundary.label}), "
                             f"{cert.margin_J:.4g} J above the equilibrium"))
    atlas = None
    if "min_basin_box_mm" in th:
        if design.basin is None:
            raise DesignError(f"{where}: [requirements] min_basin_box_mm needs a [basin] table (the atlas "
                              "whose held box it judges)")
        if not any(a.is_offset for a in design.basin.axes):
            raise DesignError(f"{where}: [requirements] min_basin_box_mm needs an offset axis (x_mm, y_mm or "
                              "z_mm) in [basin.axes]")
        name = requirements.controller
        atlas = run_basin_atlas(design, controllers=[name], controller_set=controller_set, certificate=cert,
                                campaign=campaign, level_set_samples=0)  # the level set only draws
        hw, axis = atlas.box_half_width_mm(name)
        ca = atlas.controllers[name]
        detail = (f"along {axis}; {ca.counts['held']} of {atlas.cells.size} states held ({ca.held_rule}, "
                  f"{ca.duration:g} s)" if ca.box.held else
                  "the state nearest the equilibrium is not held")
        out.append(judge("min_basin_box_mm", "min_basin_box_mm", hw if ca.box.held else 0.0,
                         th["min_basin_box_mm"], detail))
    return cert, atlas, out
