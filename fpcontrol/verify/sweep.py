"""Design sweeps and trade studies: numeric design keys varied over a grid, as a campaign.

A sweep parameter is ``KEY=START:STOP:N``: a numeric key of the design file by its TOML
path (``field_cooling.position_m[2]``, ``magnets[0].surface_field_T``,
``control.weights.bryson_state_max.z_m``) and ``N`` evenly spaced values from ``START`` to
``STOP`` (file units, as the key names them). Several parameters make the full grid. Each
point is the design file with those values, read and validated like any design, then:

* the equilibrium (position, mm) and the diagonal of its stiffness (N/m, N·m/rad);
* the oscillatory modes of the linear plant, lowest first (Hz, and the dominant state);
* the validity envelope (the smaller of ± where the linear force/torque error reaches
  1 % and 5 %, mm and deg);
* the synthesized discrete LQR (``dlqr``) and its margins at the plant input (gain, phase,
  disk; the requirements' delay) and the closed-loop spectral radius;
* optionally a Monte Carlo of ``runs`` runs (its pass rate).

A point whose design is invalid (or whose equilibrium or synthesis fails) is a row with
``valid = False`` and the one-line reason; the sweep goes on. Points are the items of a
:class:`~fpcontrol.verify.campaign.Campaign` (chunks of :data:`CHUNK_POINTS`).
"""

from __future__ import annotations

import copy
import itertools
import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import CampaignError, DesignError, FPControlError
from .campaign import Campaign, CampaignOptions, CampaignResult, content_hash, run_campaign

__all__ = ["SweepParameter", "parse_parameter", "sweep_campaign", "run_sweep", "sweep_chunk",
           "CHUNK_POINTS", "MAX_POINTS"]

#: Points per chunk: one point costs about 2-3 s (linearization, synthesis, margins).
CHUNK_POINTS = 1
#: Largest grid accepted.
MAX_POINTS = 100_000
_SEG = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


@dataclass(frozen=True)
class SweepParameter:
    """One swept key.

    Attributes
    ----------
    key : str
        The TOML path as given (``field_cooling.position_m[2]``).
    path : tuple
        Its segments: table/key names (str) and indices (int).
    values : (N,) array
        The values, file units.
    integer : bool
        The key holds an integer (the values are then whole numbers).
    """

    key: str
    path: tuple
    values: np.ndarray
    integer: bool = False


def _split(key: str, flag: str) -> tuple:
    path = []
    for seg in key.split("."):
        m = _SEG.match(seg.strip())
        if not m:
            raise CampaignError(f"{flag} {key!r}: {seg!r} is not a key name optionally followed by "
                                "[index] (e.g. field_cooling.position_m[2], magnets[0].surface_field_T)")
        path.append(m.group(1))
        path += [int(i) for i in re.findall(r"\[(\d+)\]", m.group(2))]
    return tuple(path)


def _show(path) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (("." if out else "") + p)
    return out


def _lookup(data, path, key: str, where: str):
    node = data
    for depth, p in enumerate(path):
        here = _show(path[:depth]) or "the top level"
        if isinstance(p, int):
            if not isinstance(node, list):
                raise CampaignError(f"--param {key}: {where}: {here} is not an array, so [{p}] "
                                    "does not exist")
            if p >= len(node):
                raise CampaignError(f"--param {key}: {where}: {here} has {len(node)} entries, index {p} "
                                    f"is out of range (0..{len(node) - 1})")
            node = node[p]
        else:
            if not isinstance(node, dict):
                raise CampaignError(f"--param {key}: {where}: {here} is not a table, so .{p} "
                                    "does not exist")
            if p not in node:
                keys = ", ".join(sorted(node)) or "none"
                raise CampaignError(f"--param {key}: {where} has no key {_show(path[:depth + 1])} "
                                    f"(keys of {here}: {keys})")
            node = node[p]
    return node


def parse_parameter(spec: str, data: dict, where: str = "<design>") -> SweepParameter:
    """A ``KEY=START:STOP:N`` sweep parameter, checked against the design's data.

    Parameters
    ----------
    spec : str
    data : dict
        The design file's TOML data.
    where : str
        The design file, for messages.

    Returns
    -------
    SweepParameter

    Raises
    ------
    CampaignError
        Malformed, a key that does not exist or is not a number, an empty range.
    """
    if "=" not in spec:
        raise CampaignError(f"--param {spec!r}: expected KEY=START:STOP:N, e.g. "
                            "field_cooling.position_m[2]=0.005:0.02:16")
    key, rng = (s.strip() for s in spec.split("=", 1))
    path = _split(key, "--param")
    value = _lookup(data, path, key, where)
    if isinstance(value, bool) or not isinstance(value, int | float):
        what = {list: f"an array of {len(value) if isinstance(value, list) else 0}; pick one element, "
                      f"e.g. {key}[0]", dict: "a table", str: f"a string ({value!r})",
                bool: f"a boolean ({value})"}.get(type(value), type(value).__name__)
        raise CampaignError(f"--param {key}: {where}: {key} is {what}, not a number; only numeric keys "
                            "can be swept")
    parts = rng.split(":")
    if len(parts) != 3:
        raise CampaignError(f"--param {key}={rng}: the range must be START:STOP:N")
    try:
        start, stop = float(parts[0]), float(parts[1])
    except ValueError:
        raise CampaignError(f"--param {key}={rng}: START and STOP must be numbers") from None
    try:
        n = int(parts[2])
    except ValueError:
        raise CampaignError(f"--param {key}={rng}: N = {parts[2]!r} must be an integer >= 1") from None
    if not (math.isfinite(start) and math.isfinite(stop)):
        raise CampaignError(f"--param {key}={rng}: START and STOP must be finite")
    if n < 1:
        raise CampaignError(f"--param {key}={rng}: N = {n} gives an empty range; N must be >= 1")
    if n == 1 and start != stop:
        raise CampaignError(f"--param {key}={rng}: N = 1 needs START = STOP (one point)")
    values = np.linspace(start, stop, n)
    integer = isinstance(value, int)
    if integer:
        if not np.all(values == np.round(values)):
            raise CampaignError(f"--param {key}={rng}: {key} is an integer ({value}) but the range "
                                f"gives {values.tolist()}; choose START, STOP and N that give whole numbers")
        values = np.round(values)
    return SweepParameter(key=key, path=path, values=values, integer=integer)


def _assign(data, path, value):
    node = data
    for p in path[:-1]:
        node = node[p]
    node[path[-1]] = value


@dataclass(frozen=True)
class _SweepTask:
    data: dict
    where: str
    params: tuple
    runs: int
    seed: int | None


def _point_values(task: _SweepTask, index: int) -> list[float]:
    sizes = [p.values.size for p in task.params]
    idx = np.unravel_index(index, sizes)
    return [float(p.values[i]) for p, i in zip(task.params, idx, strict=True)]


_AXES_T = ("x", "y", "z")
_AXES_R = ("theta_x", "theta_y", "theta_z")


def _evaluate(task: _SweepTask, values) -> dict:
    from ..controllers.synthesis import synthesize
    from ..design.loader import design_from_data
    from ..plant.envelope import validity_envelope
    from ..plant.modes import modal_analysis
    from .gate import requirements_of
    from .margins import loop_margins

    data = copy.deepcopy(task.data)
    for p, v in zip(task.params, values, strict=True):
        _assign(data, p.path, int(v) if p.integer else float(v))
    design = design_from_data(data, where=task.where)
    row: dict = {}
    cs = synthesize(design, mpc=False, nmpc=False)
    plant, eq = cs.plant, cs.plant.equilibrium
    for a, v in zip(_AXES_T, eq.position, strict=True):
        row[f"equilibrium_{a}_mm"] = 1e3 * float(v)
    row["min_gap_mm"] = 1e3 * float(design.interface.gaps(eq.position, eq.quaternion).min())
    k = np.diag(eq.stiffness)
    for j, a in enumerate(_AXES_T):
        row[f"stiffness_{a}_N_m"] = float(k[j])
    for j, a in enumerate(_AXES_R):
        row[f"stiffness_{a}_N_m_rad"] = float(k[3 + j])
    osc = sorted((m for m in modal_analysis(plant).modes if not m.rigid_body and m.eigenvalue.imag >= 0),
                 key=lambda m: m.frequency_Hz)
    for j in range(6):
        m = osc[j] if j < len(osc) else None
        row[f"mode{j + 1}_Hz"] = m.frequency_Hz if m is not None else math.nan
        row[f"mode{j + 1}_state"] = m.dominant_states[0] if m is not None and m.dominant_states else ""
    env = validity_envelope(design.interface, eq, n=41)
    for level in env.levels:
        pct = f"{100 * level:g}pct"
        for a in _AXES_T:
            row[f"envelope_{pct}_{a}_mm"] = 1e3 * float(min(env.axes[a].crossings[level]))
        for a in _AXES_R:
            row[f"envelope_{pct}_{a}_deg"] = float(np.degrees(min(env.axes[a].crossings[level])))
    req = requirements_of(design)
    ctrl = cs["dlqr"]
    scales = getattr(cs.weights, "state_scale", None)
    lm = loop_margins(plant, ctrl, discrete=True, delay_samples=req.delay_samples,
                      input_scale=design.interface.input_limits,
                      state_scale=scales if scales is not None and len(scales) == 12 else None)
    row["closed_loop_spectral_radius_1"] = float(lm.spectral_abscissa)
    row["gain_margin_dB"] = float(lm.gain_margin_db)
    row["phase_margin_deg"] = float(lm.phase_margin_deg)
    row["disk_margin_1"] = float(lm.disk_margin)
    if task.runs:
        from .montecarlo import run_monte_carlo

        unc = design.uncertainty
        if unc is None:
            raise DesignError(f"{task.where}: --runs needs an [uncertainty] table")
        mc = run_monte_carlo(design, plant, ctrl, req, unc, runs=task.runs, seed=task.seed,
                             reference=cs.reference if req.reference is None else req.reference,
                             campaign=CampaignOptions(scheduler="in-process", progress=False))
        row["mc_pass_rate_pct"] = mc.pass_rate_pct
        row["mc_lost_pinning_runs"] = mc.lost_pinning
    return row


def sweep_chunk(task: _SweepTask, start: int, stop: int, progress=None) -> dict:
    """Points ``start .. stop-1`` of a sweep: one row each (invalid points with their reason).

    Parameters
    ----------
    task
        The sweep (design data, parameters, Monte Carlo runs).
    start, stop : int
        Point range (row-major over the parameters' grid).
    progress : callable, optional
        ``progress(fraction)`` in-process.

    Returns
    -------
    dict of str to list
    """
    rows = []
    for n, i in enumerate(range(start, stop)):
        values = _point_values(task, i)
        row = {"point": i}
        row.update({p.key: v for p, v in zip(task.params, values, strict=True)})
        try:
            row.update(_evaluate(task, values))
            row["valid"], row["reason"] = True, ""
        except FPControlError as e:
            row["valid"], row["reason"] = False, " ".join(str(e).split())
        rows.append(row)
        if progress is not None:
            progress((n + 1) / (stop - start))
    names: list = []
    for r in rows:
        names += [k for k in r if k not in names]
    out = {}
    for k in names:
        col = [r.get(k) for r in rows]
        sample = next((v for v in col if v is not None), None)
        if isinstance(sample, str):
            out[k] = ["" if v is None else v for v in col]
        elif isinstance(sample, bool):
            out[k] = [bool(v) for v in col]
        elif isinstance(sample, int) and k in ("point", "mc_lost_pinning_runs"):
            out[k] = [-1 if v is None else int(v) for v in col]
        else:
            out[k] = [math.nan if v is None else float(v) for v in col]
    return out


def sweep_campaign(design_path, specs, *, runs: int = 0, seed: int | None = None,
                   chunk_size: int | None = None) -> tuple[Campaign, list[SweepParameter]]:
    """The sweep as a campaign.

    Parameters
    ----------
    design_path : str or Path
        The design file.
    specs : sequence of str
        ``KEY=START:STOP:N`` each.
    runs : int
        Monte Carlo runs per point (0: none).
    seed : int, optional
        Monte Carlo seed (default the design's).
    chunk_size : int, optional
        Points per chunk (default :data:`CHUNK_POINTS`).

    Returns
    -------
    (Campaign, list of SweepParameter)

    Raises
    ------
    DesignError
        The file cannot be read or is not TOML.
    CampaignError
        No parameter, a bad parameter, the same key twice, too many points.
    """
    p = Path(design_path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DesignError(f"{p}: no such design file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise DesignError(f"{p}: cannot read design file ({e})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise DesignError(f"{p}: invalid TOML: {e}") from None
    if not specs:
        raise CampaignError("sweep needs at least one --param KEY=START:STOP:N")
    params = [parse_parameter(s, data, str(p)) for s in specs]
    seen = set()
    for q in params:
        if q.path in seen:
            raise CampaignError(f"--param {q.key}: given twice")
        seen.add(q.path)
    n = int(np.prod([q.values.size for q in params]))
    if n > MAX_POINTS:
        raise CampaignError(f"the sweep grid has {n} points; at most {MAX_POINTS} are allowed")
    if runs < 0:
        raise CampaignError(f"--runs = {runs} must be >= 0")
    task = _SweepTask(data=data, where=str(p), params=tuple(params), runs=int(runs), seed=seed)
    name = data.get("name", p.stem) if isinstance(data.get("name"), str) else p.stem
    identity = {"design_data_sha256": content_hash(data),
                "parameters": [[q.key, [float(v).hex() for v in q.values]] for q in params],
                "runs": int(runs), "seed": seed}
    camp = Campaign(kind="sweep", label=f"{name} sweep", chunk_fn=sweep_chunk, payload=task, size=n,
                    chunk_size=int(chunk_size or CHUNK_POINTS), identity=identity, unit="point",
                    cost_s=3.0 * n + 0.02 * n * runs)
    return camp, params


def run_sweep(design_path, specs, *, runs: int = 0, seed: int | None = None,
              options: CampaignOptions | None = None) -> tuple[CampaignResult, list[SweepParameter]]:
    """Run a sweep (see :func:`sweep_campaign`); rows in grid order.

    Parameters
    ----------
    design_path : str or Path
    specs : sequence of str
    runs : int
    seed : int, optional
    options : CampaignOptions, optional

    Returns
    -------
    (CampaignResult, list of SweepParameter)
    """
    opts = options or CampaignOptions()
    camp, params = sweep_campaign(design_path, specs, runs=runs, seed=seed, chunk_size=opts.chunk_size)
    return run_campaign(camp, opts), params


def grid(params) -> list[tuple]:
    """All points of the grid, row-major (the campaign's item order)."""
    return list(itertools.product(*[q.values.tolist() for q in params]))
