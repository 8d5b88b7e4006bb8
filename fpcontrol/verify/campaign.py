"""Campaigns: many independent evaluations cut into chunks, run in-process or on ``dask.distributed``.

A :class:`Campaign` is ``size`` items (Monte Carlo runs, sweep points, later atlas cells or
worst-case samples) cut into chunks of ``chunk_size`` consecutive items. Chunk ``c`` covers
items ``[c·chunk_size, min((c+1)·chunk_size, size))`` and is computed by
``chunk_fn(payload, start, stop, progress=None)``: a module-level function (importable on
every worker), a pure function of its arguments, returning compact per-item results as a
dict of equal-length columns (one row per item, never full trajectories unless asked).
:func:`run_campaign` runs the chunks that are not yet done and returns one table in item
order.

Where the chunks run (:class:`CampaignOptions` ``scheduler``):

``"in-process"``
    A loop in this process: no cluster, no pickling.
``"local"``
    A :class:`distributed.LocalCluster` on this machine: one process per core, one thread
    each (``workers`` to change the count). Its dashboard address is printed.
``"tcp://HOST:PORT"``
    An existing Dask scheduler (``dask scheduler`` + ``dask worker``, dask-jobqueue,
    Kubernetes...): the same chunks, the same code path as ``"local"``.
``None``
    ``$FPCONTROL_SCHEDULER`` when set, else automatic: in-process when the campaign has a
    single chunk left or its estimated serial compute is under :data:`IN_PROCESS_BELOW_S`
    (measured: starting a two-worker LocalCluster and importing fpcontrol on it costs
    about 1.5 s here, so a cluster pays off from a few seconds of work), else ``"local"``.

Reproducibility: a chunk's rows depend only on the payload and ``(start, stop)``, so the
same campaign gives bit-identical rows in-process, on one worker or many, and after a
resume. The chunk layout is part of the campaign (recorded in the store's manifest):
batched simulation reorders floating-point work with the batch, so a different chunk size
may change results in the last bits (round-off only).

The store (``store=DIR``): one Parquet file per chunk (``DIR/chunks/chunk-START-STOP.parquet``)
written atomically (temporary file, fsync, rename) by this process as each chunk arrives,
and ``DIR/manifest.json`` naming the campaign kind, its identity (design content hash,
seed, controller, settings) and the chunk layout. Re-running resumes: chunks already in
the store are read, not recomputed. A store whose identity differs is refused unless
``fresh=True``. Parquet (pyarrow) rather than Zarr because the results are records of mixed
types (floats, integers, flags, the one-line reason of a lost run or an invalid sweep
point), one row per run: columnar, typed, compressed, one self-describing file per chunk
that pandas, polars, DuckDB or Spark read directly; Zarr suits N-d arrays of one type.

Failures: a worker that dies mid-chunk costs that chunk only, which the scheduler runs
again elsewhere (finished chunks are already on disk); SIGINT (and SIGTERM) stops cleanly,
keeping every finished chunk, and a re-run resumes.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import importlib
import json
import math
import os
import signal
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import _checks
from .._progress import LOGGER, bars_allowed, logged
from ..errors import CampaignError

__all__ = ["Campaign", "CampaignOptions", "CampaignResult", "CampaignStats", "CampaignStore",
           "Progress", "run_campaign", "content_hash", "design_hash", "IN_PROCESS_BELOW_S",
           "SCHEDULER_ENV", "CONNECT_TIMEOUT_S", "STORE_FORMAT", "check_scheduler",
           "tables_identical"]

#: Environment variable naming the default scheduler (an address, ``local`` or ``in-process``).
SCHEDULER_ENV = "FPCONTROL_SCHEDULER"
#: Below this estimated serial compute (s) an automatic campaign runs in-process: a
#: LocalCluster of two workers starts and imports fpcontrol in about 1.5 s on this machine
#: (``benchmarks/bench_campaign.py``), which two workers win back from about 3 s of work;
#: the margin covers slower machines.
IN_PROCESS_BELOW_S = 5.0
#: Seconds to wait for a scheduler to answer before giving up.
CONNECT_TIMEOUT_S = 5.0
#: Seconds to wait for a connected scheduler to have at least one worker.
WORKER_WAIT_S = 30.0
#: Environment of a LocalCluster's worker processes: one thread each for numba (the compiled
#: closed loop's ``prange``) and the BLAS/OpenMP pools, read when the worker starts.
WORKER_ENV = (("NUMBA_NUM_THREADS", "1"), ("OMP_NUM_THREADS", "1"), ("OPENBLAS_NUM_THREADS", "1"),
              ("MKL_NUM_THREADS", "1"))
#: ``format`` of the store's manifest.
STORE_FORMAT = "fpcontrol-campaign/1"
#: A larger ``manifest.json`` is not one this module wrote (its own are about 1 kB).
MAX_MANIFEST_BYTES = 1_000_000
_IN_PROCESS = ("in-process", "inprocess", "none", "serial")
_LOCAL = ("local", "localcluster")


# ---------------------------------------------------------------------------- identity
def _canonical(obj, seen: set, depth: int = 0):
    """A JSON-able canonical form of model data: floats exactly (hex), arrays by bytes."""
    if depth > 40:
        return "<deep>"
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, enum.Enum):
        return _canonical(obj.value, seen, depth + 1)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        return float(obj).hex()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        if a.dtype == object:
            return ["ndarray-object", [_canonical(x, seen, depth + 1) for x in a.ravel()], list(a.shape)]
        return ["ndarray", str(a.dtype), list(a.shape), hashlib.sha256(a.tobytes()).hexdigest()]
    if isinstance(obj, dict):
        items = sorted(obj.items(), key=lambda kv: str(kv[0]))
        return {str(k): _canonical(v, seen, depth + 1) for k, v in items}
    if isinstance(obj, list | tuple):
        return [_canonical(x, seen, depth + 1) for x in obj]
    if id(obj) in seen:
        return "<cycle>"
    seen = seen | {id(obj)}
    kind = f"{type(obj).__module__}.{type(obj).__qualname__}"
    if dataclasses.is_dataclass(obj):
        return [kind, {f.name: _canonical(getattr(obj, f.name), seen, depth + 1)
                       for f in dataclasses.fields(obj)}]
    if callable(obj) and not hasattr(obj, "__dict__"):
        return kind
    if type(obj).__module__.startswith("fpcontrol") and hasattr(obj, "__dict__"):
        public = {k: v for k, v in vars(obj).items() if not k.startswith("_") and not callable(v)}
        return [kind, {k: _canonical(v, seen, depth + 1) for k, v in sorted(public.items())}]
    return kind  # a foreign object (a solver handle): its type only


def content_hash(obj) -> str:
    """SHA-256 of the content of ``obj`` (dataclasses, arrays, numbers, fpcontrol objects).

    Parameters
    ----------
    obj
        Model data. Floats enter exactly, arrays by their bytes; private attributes
        (caches), callables and foreign objects (solver handles) by their type only.

    Returns
    -------
    str
        64 hex digits.
    """
    text = json.dumps(_canonical(obj, set()), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def design_hash(design) -> str:
    """Content hash of everything in a design that changes a result.

    The model, ``[control]``, ``[requirements]`` and ``[uncertainty]`` enter; the name, the
    description, the file path and ``[uncertainty] runs``/``seed`` (recorded by the
    campaign itself) do not, so a renamed or moved file, or a longer campaign, still resumes.

    Parameters
    ----------
    design : Design

    Returns
    -------
    str
    """
    parts = {}
    for f in dataclasses.fields(design):
        if f.name in ("name", "description", "source"):
            continue
        v = getattr(design, f.name)
        if f.name == "uncertainty" and v is not None:
            v = dataclasses.replace(v, runs=0, seed=0)
        parts[f.name] = v
    return content_hash(parts)


def tables_identical(a, b) -> bool:
    """Two result tables hold the same columns with bit-identical values (NaN included).

    Parameters
    ----------
    a, b : pyarrow.Table

    Returns
    -------
    bool
        ``pyarrow.Table.equals`` calls NaN unequal to itself; here a float column is
        compared by its bits.
    """
    import pyarrow as pa

    if a.schema != b.schema or a.num_rows != b.num_rows:
        return False
    for name in a.column_names:
        x, y = a.column(name).combine_chunks(), b.column(name).combine_chunks()
        while pa.types.is_fixed_size_list(x.type) or pa.types.is_list(x.type):
            x, y = x.flatten(), y.flatten()
        if pa.types.is_floating(x.type):
            xa, ya = x.to_numpy(zero_copy_only=False), y.to_numpy(zero_copy_only=False)
            if xa.shape != ya.shape or xa.tobytes() != ya.tobytes():
                return False
        elif not x.equals(y):
            return False
    return True


# ---------------------------------------------------------------------------- the campaign
@dataclass(frozen=True)
class Campaign:
    """What to compute: ``size`` items in chunks of ``chunk_size``.

    Attributes
    ----------
    kind : str
        ``"monte_carlo"``, ``"sweep"``... (recorded in the store).
    label : str
        Shown in the progress bar and the summary (``"zhu2018_table1 Monte Carlo"``).
    chunk_fn : callable
        ``chunk_fn(payload, start, stop, progress=None) -> dict of columns``; module level,
        pure. ``progress(fraction)`` is given only in-process.
    payload
        Everything the chunks need; pickled (cloudpickle) to the workers.
    size : int
        Number of items (>= 1).
    chunk_size : int
        Items per chunk (>= 1).
    identity : dict
        JSON-able description of what the rows depend on (design hash, seed, settings);
        a store holding another identity is refused.
    unit : str
        What an item is, for messages (``"run"``, ``"point"``).
    cost_s : float
        Estimated serial compute of the whole campaign, s (picks in-process or a cluster).
    """

    kind: str
    label: str
    chunk_fn: Callable
    payload: object
    size: int
    chunk_size: int
    identity: dict
    unit: str = "run"
    cost_s: float = math.inf

    def __post_init__(self):
        for name in ("size", "chunk_size"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
                raise CampaignError(f"campaign {name} = {v!r} must be an integer >= 1")
        try:
            json.dumps(self.identity)
        except TypeError as e:
            raise CampaignError(f"campaign identity must be JSON-able: {e}") from None

    @property
    def n_chunks(self) -> int:
        return -(-int(self.size) // int(self.chunk_size))

    def chunk(self, index: int) -> tuple[int, int]:
        """``(start, stop)`` of chunk ``index``."""
        start = index * int(self.chunk_size)
        return start, min(start + int(self.chunk_size), int(self.size))


@dataclass(frozen=True)
class CampaignOptions:
    """Where and how a campaign runs (the ``--scheduler/--workers/--store/--fresh`` options).

    Attributes
    ----------
    scheduler : str or None
        ``"in-process"``, ``"local"``, a scheduler address ``tcp://HOST:PORT``, or None
        (``$FPCONTROL_SCHEDULER``, else automatic; see the module notes).
    workers : int or None
        LocalCluster worker processes (default: the usable cores).
    store : str, Path or None
        Campaign directory (resumable); None keeps results in memory only.
    fresh : bool
        Discard what ``store`` holds and start again.
    chunk_size : int or None
        Items per chunk; None: the campaign's default (or the store's when resuming).
    progress : bool or None
        Progress bar on a terminal / a log line per 10 % otherwise (None), forced on
        (True) or silent (False).
    """

    scheduler: str | None = None
    workers: int | None = None
    store: str | Path | None = None
    fresh: bool = False
    chunk_size: int | None = None
    progress: bool | None = None

    def __post_init__(self):
        for name in ("workers", "chunk_size"):
            v = getattr(self, name)
            if v is not None and (isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1):
                raise CampaignError(f"{name} = {v!r} must be an integer >= 1")

    def for_design(self, name: str) -> CampaignOptions:
        """The same options with the store in a sub-directory named after a design."""
        if self.store is None:
            return self
        return dataclasses.replace(self, store=Path(self.store) / name)


@dataclass(frozen=True)
class CampaignStats:
    """Where a campaign's time went.

    Attributes
    ----------
    label, unit, mode : str
        ``mode`` is ``"in-process"``, ``"LocalCluster"`` or the scheduler address.
    items, chunks : int
    items_from_store, chunks_from_store : int
        Read from the store instead of computed.
    workers : int
        Worker threads that computed (1 in-process).
    dashboard : str
        Dask dashboard address ("" in-process).
    wall_s : float
        The whole call.
    startup_s : float
        Starting or connecting to the cluster.
    run_s : float
        From the first chunk sent to the last one stored (cluster start and shut-down excluded).
    compute_s : float
        Sum of the chunks' own compute times (in the workers).
    store_read_s, store_write_s : float
    """

    label: str
    unit: str
    mode: str
    items: int
    chunks: int
    items_from_store: int
    chunks_from_store: int
    workers: int
    dashboard: str
    wall_s: float
    startup_s: float
    run_s: float
    compute_s: float
    store_read_s: float
    store_write_s: float

    @property
    def computed_items(self) -> int:
        return self.items - self.items_from_store

    @property
    def throughput(self) -> float:
        """Computed items per second of ``run_s``."""
        return self.computed_items / self.run_s if self.run_s > 0 else math.inf

    @property
    def efficiency(self) -> float:
        """``compute_s / (workers · run_s)``: the share of the workers' time spent computing."""
        return self.compute_s / (self.workers * self.run_s) if self.run_s > 0 else 1.0

    def summary(self) -> str:
        """One line: what ran where, throughput and where the time went."""
        u = self.unit
        parts = [f"{self.label}: {self.items} {u}s in {self.chunks} chunk(s)"]
        if self.chunks_from_store:
            parts[0] += f" ({self.chunks_from_store} read from the store)"
        how = self.mode if self.mode == "in-process" else f"{self.mode}, {self.workers} worker(s)"
        line = f"{parts[0]}, {how}: {self.wall_s:.3g} s"
        if self.computed_items:
            line += (f", {self.throughput:.4g} {u}s/s; time: compute {self.compute_s:.3g} s "
                     f"({100 * self.efficiency:.0f} % of {self.workers} worker(s) x {self.run_s:.3g} s)")
        else:
            line += "; time:"
        line += (f", cluster start {self.startup_s:.2g} s, store read {self.store_read_s:.2g} s, "
                 f"write {self.store_write_s:.2g} s")
        return line

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.update(throughput_per_s=self.throughput if math.isfinite(self.throughput) else None,
                 efficiency=self.efficiency)
        return d


@dataclass(frozen=True)
class CampaignResult:
    """Rows of every item, in item order, and the time split.

    Attributes
    ----------
    table : pyarrow.Table
        One row per item; the chunks' columns.
    stats : CampaignStats
    store : Path or None
    """

    table: object
    stats: CampaignStats
    store: Path | None = None

    def column(self, name: str) -> np.ndarray:
        """One column as a numpy array."""
        return self.table.column(name).to_numpy(zero_copy_only=False)


# ---------------------------------------------------------------------------- progress
class Progress:
    """Progress over items: a tqdm bar (runs/s, ETA) on a terminal, a log line per 10 % otherwise.

    Parameters
    ----------
    label : str
    total : int
        Items in the campaign.
    unit : str
    enabled : bool or None
        None: bar on a terminal, log lines otherwise; True: the bar even without a
        terminal; False: silent.
    stream : file, optional
        Default ``sys.stderr``.
    """

    def __init__(self, label: str, total: int, unit: str = "run", enabled: bool | None = None,
                 stream=None):
        self.own_stream = stream is None
        self.stream = stream or sys.stderr
        self.label, self.total, self.unit = label, int(total), unit
        if enabled is None:
            enabled = bars_allowed()  # -q on the command line: no bar, no lines
        self.silent = enabled is False
        tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.bar = None
        self.done = 0
        self.partial = 0.0
        self.start_done = 0
        self.t0 = time.perf_counter()
        self.last_decile = -1
        if not self.silent and (enabled or tty):
            from tqdm import tqdm

            self.bar = tqdm(total=self.total, desc=label, unit=unit, file=self.stream,
                            dynamic_ncols=True, smoothing=0.1, leave=True)

    def message(self, text: str) -> None:
        """A line of its own (dashboard address, resume note)."""
        if self.silent:
            return
        if self.bar is not None:
            self.bar.write(text, file=self.stream)
        else:
            self._line(text)

    def skip(self, n: int) -> None:
        """``n`` items were read from the store (not counted in the rate)."""
        self.done += int(n)
        self.start_done = self.done
        self.last_decile = int(10 * self.done / self.total) if self.total else 10
        if self.bar is not None:
            self.bar.initial = self.done  # the rate counts what is computed now
            self.bar.n = self.done
            self.bar.refresh()

    def advance(self, n: int) -> None:
        """``n`` more items finished."""
        self.done += int(n)
        self.partial = 0.0
        self._show()

    def within(self, items_in_chunk: int, fraction: float) -> None:
        """In-process: the running chunk is ``fraction`` done."""
        self.partial = max(0.0, min(1.0, float(fraction))) * items_in_chunk
        self._show()

    def _show(self) -> None:
        if self.silent:
            return
        now = self.done + self.partial
        if self.bar is not None:
            self.bar.n = min(self.total, int(now))
            self.bar.refresh() if self.bar.n >= self.total else self.bar.update(0)
            return
        decile = int(10 * now / self.total) if self.total else 10
        if decile > self.last_decile and decile >= 1:
            self.last_decile = decile
            dt = time.perf_counter() - self.t0
            rate = (now - self.start_done) / dt if dt > 0 else math.inf
            left = (self.total - now) / rate if rate > 0 else math.inf
            eta = "" if not math.isfinite(left) or now >= self.total else f", ETA {_duration(left)}"
            self._line(f"{self.label}: {100 * now / self.total:.0f} % ({int(now)}/{self.total} "
                       f"{self.unit}s), {rate:.4g} {self.unit}s/s{eta}")

    def _line(self, text: str) -> None:
        if self.own_stream and logged():  # the command line's stage log: timestamped
            LOGGER.info("%s", text)
        else:
            print(text, file=self.stream, flush=True)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _duration(s: float) -> str:
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


# ---------------------------------------------------------------------------- the store
class CampaignStore:
    """A campaign directory: ``manifest.json`` and one Parquet file per chunk.

    Parameters
    ----------
    path : str or Path
    campaign : Campaign
    fresh : bool
        Discard a previous campaign's files first.

    Raises
    ------
    CampaignError
        The path is a file; a non-empty directory that is no campaign store; a store of
        another campaign (without ``fresh``); unwritable.
    """

    def __init__(self, path, campaign: Campaign, *, fresh: bool = False):
        self.path = Path(path)
        self.campaign = campaign
        self.chunks_dir = self.path / "chunks"
        self.manifest_path = self.path / "manifest.json"
        if self.path.exists() and not self.path.is_dir():
            raise CampaignError(f"--store {self.path}: exists and is not a directory")
        old = self._read_manifest()
        if old is None and self.path.is_dir() and any(self.path.iterdir()):
            raise CampaignError(f"--store {self.path}: is not empty and holds no campaign manifest "
                                "(manifest.json); give a new or empty directory")
        if old is not None and fresh:
            self._clear()
            old = None
        if old is not None:
            self._check(old)
        try:
            self.chunks_dir.mkdir(parents=True, exist_ok=True)
            for p in self.chunks_dir.glob(".tmp-*"):
                p.unlink(missing_ok=True)  # left by a killed writer
        except OSError as e:
            raise CampaignError(f"--store {self.path}: cannot create the directory ({e.strerror})") from None
        self.created = old["created"] if old else time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        self._write_manifest()

    def _read_manifest(self):
        if not self.manifest_path.is_file():
            return None
        try:
            if self.manifest_path.stat().st_size > MAX_MANIFEST_BYTES:
                raise ValueError(f"larger than {MAX_MANIFEST_BYTES} bytes")
            m = json.loads(self.manifest_path.read_bytes())
        except (OSError, ValueError, RecursionError) as e:  # RecursionError: nested too deeply
            why = "nested too deeply" if isinstance(e, RecursionError) else _checks.printable(str(e))[:100]
            raise CampaignError(f"--store {self.path}: manifest.json is unreadable ({why}); use "
                                "--fresh to discard the store") from None
        if not isinstance(m, dict) or m.get("format") != STORE_FORMAT:
            raise CampaignError(f"--store {self.path}: manifest.json is not an {STORE_FORMAT} manifest")
        bad = [k for k, t in (("identity", dict), ("created", str)) if not isinstance(m.get(k), t)]
        if bad:
            raise CampaignError(f"--store {self.path}: manifest.json has no valid {', '.join(bad)}; use "
                                "--fresh to discard the store")
        return m

    def _check(self, old: dict) -> None:
        c = self.campaign
        diffs = []
        if old.get("kind") != c.kind:
            diffs.append(f"kind {old.get('kind')!r} here, {c.kind!r} now")
        ident = old.get("identity", {})
        for k in sorted(set(ident) | set(c.identity)):
            a, b = ident.get(k), c.identity.get(k)
            if a != b:
                diffs.append(f"{k} {_short(a)} here, {_short(b)} now")
        if old.get("chunk_size") != c.chunk_size:
            diffs.append(f"chunk_size {old.get('chunk_size')} here, {c.chunk_size} now")
        if diffs:
            raise CampaignError(f"--store {self.path}: holds another campaign ({'; '.join(diffs[:4])}); "
                                "use --fresh to discard it, or another --store directory")

    def _clear(self) -> None:
        try:
            if self.chunks_dir.is_dir():
                for p in self.chunks_dir.iterdir():
                    if p.suffix == ".parquet" or p.name.startswith(".tmp-"):
                        p.unlink()
            self.manifest_path.unlink(missing_ok=True)
        except OSError as e:
            raise CampaignError(f"--store {self.path}: cannot discard the old results "
                                f"({e.strerror})") from None

    def _write_manifest(self) -> None:
        c = self.campaign
        from .. import __version__

        m = {"format": STORE_FORMAT, "kind": c.kind, "label": c.label, "identity": c.identity,
             "size": int(c.size), "chunk_size": int(c.chunk_size), "n_chunks": c.n_chunks,
             "chunk_files": "chunks/chunk-START-STOP.parquet (items START..STOP-1)",
             "unit": c.unit, "created": self.created, "fpcontrol_version": __version__}
        _atomic_write(self.manifest_path, json.dumps(m, indent=1).encode())

    def file(self, index: int) -> Path:
        start, stop = self.campaign.chunk(index)
        return self.chunks_dir / f"chunk-{start:012d}-{stop:012d}.parquet"

    def read(self, index: int):
        """The chunk's table, or None when it is missing or incomplete."""
        import pyarrow.parquet as pq

        p = self.file(index)
        if not p.is_file():
            return None
        start, stop = self.campaign.chunk(index)
        try:
            t = pq.read_table(p)
        except Exception:  # noqa: BLE001 - a damaged file is recomputed
            return None
        return t if t.num_rows == stop - start else None

    def write(self, index: int, table) -> None:
        import pyarrow.parquet as pq

        p = self.file(index)
        tmp = self.chunks_dir / f".tmp-{uuid.uuid4().hex}.parquet"
        try:
            with open(tmp, "wb") as f:
                pq.write_table(table, f, compression="zstd")
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, p)
        except OSError as e:
            tmp.unlink(missing_ok=True)
            raise CampaignError(f"--store {self.path}: cannot write {p.name} ({e.strerror})") from None
        except BaseException:  # Ctrl-C mid-write: no partial file is left behind
            tmp.unlink(missing_ok=True)
            raise


def _short(v) -> str:
    s = json.dumps(v)
    return s if len(s) <= 24 else s[:20] + "..."


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise CampaignError(f"{path}: cannot write ({e.strerror})") from None
    except BaseException:  # Ctrl-C mid-write: no partial file is left behind
        tmp.unlink(missing_ok=True)
        raise


# ---------------------------------------------------------------------------- running
def _timed_chunk(chunk_fn, payload, start, stop):
    """Worker side: the chunk's columns as a pyarrow table, and its compute time."""
    t0 = time.perf_counter()
    cols = chunk_fn(payload, start, stop)
    return _table(cols, stop - start), time.perf_counter() - t0


def _table(cols: dict, n: int):
    import pyarrow as pa

    if not isinstance(cols, dict):
        raise CampaignError(f"a chunk function must return a dict of columns, got {type(cols).__name__}")
    out = {}
    for k, v in cols.items():
        arr = v if isinstance(v, pa.Array | pa.ChunkedArray) else pa.array(
            v.tolist() if isinstance(v, np.ndarray) and v.dtype == object else v)
        if len(arr) != n:
            raise CampaignError(f"chunk column {k!r} has {len(arr)} rows, expected {n}")
        out[k] = arr
    return pa.table(out)


def _usable_cores() -> int:
    if hasattr(os, "sched_getaffinity"):
        return max(1, len(os.sched_getaffinity(0)))
    return max(1, os.cpu_count() or 1)


def _resolve_mode(options: CampaignOptions, pending: int, campaign: Campaign) -> str:
    sched = options.scheduler
    if sched is None:
        sched = os.environ.get(SCHEDULER_ENV) or None
    if sched is None:
        workers = options.workers or _usable_cores()
        if pending <= 1 or workers <= 1 or campaign.cost_s < IN_PROCESS_BELOW_S:
            return "in-process"
        return "local"
    s = str(sched).strip()
    if s.lower() in _IN_PROCESS:
        return "in-process"
    if s.lower() in _LOCAL:
        return "local"
    if "://" not in s:
        if ":" in s and s.rsplit(":", 1)[1].isdigit():
            return "tcp://" + s
        raise CampaignError(f"--scheduler {s!r} must be a Dask scheduler address tcp://HOST:PORT, "
                            "'local' (a LocalCluster here) or 'in-process'")
    return s


def check_scheduler(scheduler: str | None) -> None:
    """Fail fast (within :data:`CONNECT_TIMEOUT_S`) when a scheduler address does not answer.

    Parameters
    ----------
    scheduler : str or None
        As :attr:`CampaignOptions.scheduler`; only a ``tcp://HOST:PORT`` address (given or
        from ``$FPCONTROL_SCHEDULER``) is probed.

    Raises
    ------
    CampaignError
        A malformed address, or nothing listening there.
    """
    import socket

    s = scheduler if scheduler is not None else (os.environ.get(SCHEDULER_ENV) or None)
    if s is None:
        return
    mode = _resolve_mode(CampaignOptions(scheduler=s), 2, None)
    if not mode.startswith("tcp://"):
        return
    hostport = mode[len("tcp://"):].rstrip("/")
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise CampaignError(f"--scheduler {s!r}: expected tcp://HOST:PORT")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=CONNECT_TIMEOUT_S):
            pass
    except OSError as e:
        raise CampaignError(
            f"--scheduler {mode}: cannot reach the Dask scheduler ({e.strerror or e}); start one "
            "(dask scheduler; dask worker ADDRESS), check the address, or drop --scheduler to run "
            "here") from None


class _Cluster:
    """A dask client on a LocalCluster or an existing scheduler."""

    def __init__(self, mode: str, workers: int | None, progress: Progress, warm: str = ""):
        import logging

        t0 = time.perf_counter()
        self.cluster = None
        try:
            from distributed import Client, LocalCluster
        except ImportError as e:  # pragma: no cover - a runtime dependency
            raise CampaignError(f"the campaign engine needs dask.distributed ({e})") from None
        if mode == "local":
            n = workers or _usable_cores()
            try:
                # one thread per worker process, numba's and BLAS's pools included: the compiled
                # closed loop runs numba threads, and n workers of 2 threads each on 2 cores
                # oversubscribed them (2 workers ran at 1.21x one in-process campaign)
                self.cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                            dashboard_address=":0", silence_logs=logging.ERROR,
                                            env=dict(WORKER_ENV))
            except Exception as e:  # noqa: BLE001 - one line for the user
                raise CampaignError(f"cannot start a LocalCluster of {n} worker(s): {e}") from None
            self.client = Client(self.cluster, set_as_default=False)
            self.mode = "LocalCluster"
        else:
            try:
                self.client = Client(mode, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
            except (OSError, TimeoutError) as e:
                raise CampaignError(
                    f"--scheduler {mode}: cannot reach the Dask scheduler within {CONNECT_TIMEOUT_S:g} s "
                    f"({e}); start one (dask scheduler; dask worker ADDRESS), check the address, or "
                    "drop --scheduler to run here") from None
            try:
                self.client.wait_for_workers(1, timeout=WORKER_WAIT_S)
            except (OSError, TimeoutError):
                self.close()
                raise CampaignError(f"--scheduler {mode}: the scheduler has no worker after "
                                    f"{WORKER_WAIT_S:g} s; start some with dask worker {mode}") from None
            self.mode = mode
        if warm:  # import the chunk's module on every worker now: start-up, not chunk time
            self._warm(warm)
        info = self.client.scheduler_info()
        self.workers = max(1, sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values()))
        self.dashboard = self.client.dashboard_link if _has_dashboard() else ""
        self.startup_s = time.perf_counter() - t0
        where = f"{self.mode} of {self.workers} worker(s)"
        progress.message(f"{progress.label}: {where}; dashboard {self.dashboard}" if self.dashboard
                         else f"{progress.label}: {where} (dashboard needs bokeh)")

    def _warm(self, module: str) -> None:
        """Import the chunk function's module on every worker; a worker that cannot would
        never run a chunk (dask cannot even deserialize the task), so that is an error."""
        try:
            self.client.run(importlib.import_module, module)
        except ImportError as e:
            self.close()
            raise CampaignError(
                f"the workers cannot import {module} ({e}); they need the same fpcontrol and "
                "Python environment as this process (see docs/campaigns.md)") from None

    def close(self) -> None:
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()


def _quiet_dask() -> None:
    """Silence distributed's loggers (a stop in progress is reported by us, in one line)."""
    import logging

    for name in ("distributed", "tornado"):
        logging.getLogger(name).setLevel(logging.CRITICAL + 1)


def _has_dashboard() -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


class _SigTerm:
    """SIGTERM (a batch system's time limit) stops like Ctrl-C while a campaign runs."""

    def __enter__(self):
        self.old = None
        try:
            self.old = signal.signal(signal.SIGTERM, self._raise)
        except ValueError:  # not the main thread
            self.old = None
        return self

    @staticmethod
    def _raise(signum, frame):
        raise KeyboardInterrupt

    def __exit__(self, *exc):
        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)
        return False


def run_campaign(campaign: Campaign, options: CampaignOptions | None = None) -> CampaignResult:
    """Run the chunks of a campaign that are not done yet; all rows, in item order.

    Parameters
    ----------
    campaign : Campaign
    options : CampaignOptions, optional
        Where to run, the store, progress (defaults: automatic, no store).

    Returns
    -------
    CampaignResult

    Raises
    ------
    CampaignError
        An unreachable scheduler (within :data:`CONNECT_TIMEOUT_S`), a store of another
        campaign, a chunk that killed its workers repeatedly.
    KeyboardInterrupt
        Stopped (SIGINT/SIGTERM); the finished chunks are in the store.
    """
    import pyarrow as pa

    opts = options or CampaignOptions()
    t_wall = time.perf_counter()
    store = CampaignStore(opts.store, campaign, fresh=opts.fresh) if opts.store is not None else None
    progress = Progress(campaign.label, campaign.size, campaign.unit, enabled=opts.progress)
    tables: list = [None] * campaign.n_chunks
    read_s = write_s = compute_s = startup_s = 0.0
    from_store = items_from_store = 0
    if store is not None:
        t0 = time.perf_counter()
        for i in range(campaign.n_chunks):
            t = store.read(i)
            if t is not None:
                tables[i] = t
                from_store += 1
                items_from_store += t.num_rows
        read_s = time.perf_counter() - t0
        if from_store:
            progress.message(f"{campaign.label}: resuming from {store.path}: {from_store} of "
                             f"{campaign.n_chunks} chunk(s) ({items_from_store} {campaign.unit}s) done")
            progress.skip(items_from_store)
    pending = [i for i in range(campaign.n_chunks) if tables[i] is None]
    mode = _resolve_mode(opts, len(pending), campaign) if pending else "in-process"
    workers, dashboard, label_mode = 1, "", "in-process"
    t_run = t_end = time.perf_counter()

    def finish(i, table, dt):
        nonlocal write_s, compute_s
        compute_s += dt
        if store is not None:
            t0 = time.perf_counter()
            store.write(i, table)
            write_s += time.perf_counter() - t0
        tables[i] = table
        progress.advance(table.num_rows)

    try:
        with _SigTerm():
            if pending and mode == "in-process":
                t_run = time.perf_counter()
                for i in pending:
                    start, stop = campaign.chunk(i)
                    t0 = time.perf_counter()
                    cols = campaign.chunk_fn(campaign.payload, start, stop,
                                             progress=lambda f, n=stop - start: progress.within(n, f))
                    table = _table(cols, stop - start)
                    finish(i, table, time.perf_counter() - t0)
                t_end = time.perf_counter()
            elif pending:
                cl = _Cluster(mode, opts.workers, progress, warm=campaign.chunk_fn.__module__)
                startup_s, workers, dashboard, label_mode = cl.startup_s, cl.workers, cl.dashboard, cl.mode
                try:
                    t_run = time.perf_counter()
                    _run_on_cluster(cl.client, campaign, pending, finish)
                    t_end = time.perf_counter()
                except KeyboardInterrupt:
                    _quiet_dask()  # Ctrl-C also hit the workers: their nannies' shutdown noise
                    raise
                finally:
                    cl.close()
    except KeyboardInterrupt:
        progress.close()
        done = sum(t is not None for t in tables)
        where = (f"{done} of {campaign.n_chunks} chunk(s) are kept in {store.path}; run the same "
                 "command again to resume") if store is not None else "nothing was kept (no --store)"
        print(f"{campaign.label}: stopped; {where}", file=sys.stderr, flush=True)
        raise
    finally:
        progress.close()
    run_s = t_end - t_run if pending else 0.0
    table = pa.concat_tables(tables, promote_options="default") if len(tables) > 1 else tables[0]
    stats = CampaignStats(
        label=campaign.label, unit=campaign.unit, mode=label_mode, items=int(campaign.size),
        chunks=campaign.n_chunks, items_from_store=items_from_store, chunks_from_store=from_store,
        workers=workers, dashboard=dashboard, wall_s=time.perf_counter() - t_wall, startup_s=startup_s,
        run_s=run_s, compute_s=compute_s, store_read_s=read_s, store_write_s=write_s)
    return CampaignResult(table=table, stats=stats, store=None if store is None else store.path)


def _run_on_cluster(client, campaign: Campaign, pending, finish) -> None:
    """Submit the pending chunks; store each as it completes (a lost worker's chunk is rerun
    by the scheduler)."""
    from distributed import as_completed
    from distributed.scheduler import KilledWorker

    token = uuid.uuid4().hex[:10]
    futures = {}
    for i in pending:
        start, stop = campaign.chunk(i)
        f = client.submit(_timed_chunk, campaign.chunk_fn, campaign.payload, start, stop,
                          key=f"{campaign.kind}-chunk-{i}-{token}", pure=False)
        futures[f.key] = (i, f)
    seq = as_completed([f for _, f in futures.values()], loop=client.loop)
    try:
        for fut in seq:
            i, _ = futures[fut.key]
            try:
                table, dt = fut.result()
            except KilledWorker as e:
                start, stop = campaign.chunk(i)
                raise CampaignError(
                    f"{campaign.label}: chunk {i} ({campaign.unit}s {start}-{stop - 1}) killed its "
                    f"worker repeatedly ({e}); the finished chunks are kept") from None
            finish(i, table, dt)
            fut.release()
    except BaseException:
        for _, f in futures.values():
            f.cancel()
        raise
    return None
