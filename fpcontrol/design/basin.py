"""The ``[basin]`` table of a design file: which initial states the capture-basin atlas classifies.

Schema (units in every key; SI inside)::

    [basin]
    sampling = "grid"            # "grid" (points per axis) or "sobol" (scrambled, seeded)
    points = 21                  # grid: points per axis (>= 2)
    samples = 4096               # sobol: number of states (>= 1)
    seed = 1                     # sobol scrambling (recorded for a grid too)
    time_limit_s = 2.0           # simulated time of each run (default [requirements] duration_s)
    controllers = ["passive", "dlqr"]   # "passive" = no control; default passive + [requirements] controller
    held_band_mm = 0.1           # closed loop: "held" = within this of the equilibrium ...
    held_band_deg = 0.5          # ... and this in attitude over the last 10 % of the run

    [basin.axes]                 # deviations from the equilibrium, [low, high]; axes in file order
    z_mm = [-5.0, 5.0]
    vz_mm_s = [-200.0, 200.0]

Axis keys are the linear state names with their file unit: ``x_mm`` ``y_mm`` ``z_mm``,
``vx_mm_s`` ``vy_mm_s`` ``vz_mm_s``, ``theta_x_deg`` ``theta_y_deg`` ``theta_z_deg``,
``omega_x_deg_s`` ``omega_y_deg_s`` ``omega_z_deg_s``. States not named start at the
equilibrium value (zero deviation, at rest).

The loader checks what it can without the physics (unknown keys, empty or inverted ranges,
counts, controller names). A range whose end alone puts a magnet inside a superconductor is
refused when the atlas is built (it needs the equilibrium), with the same one-line message
naming the file and the key; sampled states that combine several axes into such a pose are
counted as "invalid start", never dropped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..errors import DesignError
from ..plant.states import LINEAR_STATE_NAMES

__all__ = ["BasinAxis", "BasinSettings", "read_basin", "AXIS_KEYS", "BASIN_CONTROLLERS", "PASSIVE"]

#: The uncontrolled run of an atlas (no input: the well alone, with its damping).
PASSIVE = "passive"
#: Controllers an atlas may fly (``passive`` and those of ``synthesize``).
BASIN_CONTROLLERS = (PASSIVE, "dlqr", "lqr", "dlqi", "lqi", "mpc", "nmpc")

_FILE_UNIT = {"m": ("mm", 1e-3), "m/s": ("mm_s", 1e-3), "rad": ("deg", math.pi / 180.0),
              "rad/s": ("deg_s", math.pi / 180.0)}
_SI_UNIT = ("m",) * 3 + ("m/s",) * 3 + ("rad",) * 3 + ("rad/s",) * 3
#: Axis key -> (linear state name, file unit, file-to-SI factor).
AXIS_KEYS = {f"{n}_{_FILE_UNIT[u][0]}": (n, _FILE_UNIT[u][0].replace("_", "/"), _FILE_UNIT[u][1])
             for n, u in zip(LINEAR_STATE_NAMES, _SI_UNIT, strict=True)}
_KEYS = ("sampling", "points", "samples", "seed", "time_limit_s", "controllers", "held_band_mm",
         "held_band_deg", "axes")
#: Most axes an atlas can have (the 12 deviation states).
MAX_AXES = 12


@dataclass(frozen=True)
class BasinAxis:
    """One axis of the atlas: a deviation state and its range.

    Attributes
    ----------
    key : str
        The design-file key (``z_mm``).
    state : str
        Linear state name (``z``).
    index : int
        Its index in the 12 deviation states.
    low, high : float
        The range in SI (m, m/s, rad, rad/s).
    unit : str
        The file unit (``mm``, ``mm/s``, ``deg``, ``deg/s``).
    scale : float
        File unit to SI (``1e-3`` for mm).
    """

    key: str
    state: str
    index: int
    low: float
    high: float
    unit: str
    scale: float

    @property
    def low_file(self) -> float:
        return self.low / self.scale

    @property
    def high_file(self) -> float:
        return self.high / self.scale

    @property
    def label(self) -> str:
        """``δz (mm)``-style label for tables and plot axes."""
        return f"{self.state} ({self.unit})"

    @property
    def is_offset(self) -> bool:
        """A centre-of-mass offset (``x``, ``y``, ``z``)."""
        return self.index < 3


@dataclass(frozen=True)
class BasinSettings:
    """The ``[basin]`` table, validated.

    Attributes
    ----------
    axes : tuple of BasinAxis
        In file order.
    sampling : {"grid", "sobol"}
    points : int
        Grid points per axis.
    samples : int
        Sobol states.
    seed : int
    time_limit : float or None, s
        None: the ``[requirements]`` duration.
    controllers : tuple of str or None
        None: ``passive`` and the ``[requirements]`` controller.
    held_band : float or None, m
    held_band_rad : float or None, rad
    source : str
        The file, for messages raised when the atlas is built.
    """

    axes: tuple
    sampling: str = "grid"
    points: int = 21
    samples: int = 1024
    seed: int = 1
    time_limit: float | None = None
    controllers: tuple | None = None
    held_band: float | None = None
    held_band_rad: float | None = None
    source: str = "<design>"

    @property
    def cells(self) -> int:
        """Initial states per controller."""
        return int(self.points) ** len(self.axes) if self.sampling == "grid" else int(self.samples)

    def where(self, key: str) -> str:
        """``designs/x.toml: [basin.axes] z_mm`` (or ``[basin] points``) for messages."""
        table = "[basin.axes]" if key in AXIS_KEYS else "[basin]"
        return f"{self.source}: {table} {key}"


def read_basin(t) -> BasinSettings:
    """Read ``[basin]`` (a key-tracking table of the design loader).

    Parameters
    ----------
    t : Table
        The key-tracking ``[basin]`` table.

    Returns
    -------
    BasinSettings
    """
    t.check_keys(_KEYS)
    sampling = t.string("sampling", "grid")
    if sampling not in ("grid", "sobol"):
        raise t.error("sampling", sampling, "must be 'grid' or 'sobol'")
    points = t.integer("points", 21, minimum=2)
    samples = t.integer("samples", 1024, minimum=1)
    if sampling == "grid" and t.has("samples"):
        raise t.error("samples", samples, "applies to sampling = 'sobol'; a grid takes points")
    if sampling == "sobol" and t.has("points"):
        raise t.error("points", points, "applies to sampling = 'grid'; sobol takes samples")
    seed = t.integer("seed", 1, minimum=0)
    limit = t.number("time_limit_s", None, positive=True)
    controllers = None
    if t.has("controllers"):
        raw = t.names("controllers", BASIN_CONTROLLERS)
        if not raw:
            raise t.error("controllers", list(raw), "must be a non-empty list of names")
        if len(set(raw)) != len(raw):
            raise t.error("controllers", raw, "names a controller twice")
        controllers = tuple(raw)
    band = t.number("held_band_mm", None, positive=True)
    band_deg = t.number("held_band_deg", None, positive=True)
    at = t.table("axes")
    if at is None:
        raise DesignError(f"{t.where}: [basin.axes] table is required (ranges of deviations from the "
                          "equilibrium, e.g. z_mm = [-5.0, 5.0])")
    at.check_keys(tuple(AXIS_KEYS))
    axes = []
    for key in list(at.data):
        raw = at.raw(key)
        if not (isinstance(raw, list) and len(raw) == 2 and all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in raw)):
            raise at.error(key, raw, "must be a range [low, high] of two numbers")
        lo, hi = (float(v) for v in at.vector(key, 2))
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise at.error(key, raw, "must be finite")
        if lo == hi:
            raise at.error(key, raw, "is an empty range: low must be < high")
        if lo > hi:
            raise at.error(key, raw, "is inverted: low must be < high")
        state, unit, scale = AXIS_KEYS[key]
        axes.append(BasinAxis(key=key, state=state, index=LINEAR_STATE_NAMES.index(state),
                              low=lo * scale, high=hi * scale, unit=unit, scale=scale))
    if not axes:
        raise DesignError(f"{t.where}: [basin.axes] names no axis: give at least one range, e.g. "
                          "z_mm = [-5.0, 5.0]")
    at.finish(tuple(AXIS_KEYS))
    t.finish(_KEYS)
    return BasinSettings(axes=tuple(axes), sampling=sampling, points=points, samples=samples, seed=seed,
                         time_limit=limit, controllers=controllers,
                         held_band=None if band is None else band * 1e-3,
                         held_band_rad=None if band_deg is None else math.radians(band_deg),
                         source=t.where)
