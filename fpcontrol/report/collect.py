"""Gather everything a design report shows, by calling the pipeline, into plain data.

:func:`collect` runs the pipeline stages in order (design → equilibrium → linear plant →
modes → validity envelope → controllers → closed-loop verification) and returns a
:class:`ReportData`. It computes nothing of its own beyond unit-free bookkeeping: every
number comes from a pipeline function that has its own tests. The verification sections
(margins, nominal run, Monte Carlo, requirements, the manoeuvre) are views of one call of
:func:`fpcontrol.verify.gate.verify_design`, the function ``fpcontrol verify`` and
``fpcontrol check`` run, so the report and the CI gate cannot disagree. A stage that is not part of
this version of fpcontrol, or that refuses the design with an
:class:`~fpcontrol.errors.FPControlError`, is recorded as :class:`Unavailable` with the
reason, and the report shows a labelled box instead of the section.
"""

from __future__ import annotations

import datetime as _dt
import importlib.metadata as _md
import platform
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from .._progress import stage
from ..controllers import synthesize
from ..design import Design
from ..errors import FPControlError
from ..plant import find_equilibrium, linearize, modal_analysis, validity_envelope
from ..plant.twobody import find_two_body_equilibrium
from ..verify.gate import requirements_of, uncertainty_of, verify_design
from ..verify.target import target_motion
from .c_export import c_export_rows

__all__ = [
    "Unavailable",
    "Geometry",
    "Provenance",
    "TableIIComparison",
    "ReportData",
    "NominalRun",
    "MarginsData",
    "MonteCarloData",
    "ManeuverRun",
    "BasinData",
    "RobustnessData",
    "TwoBodyData",
    "MC_BAND_POINTS",
    "REPORT_BASIN_CELLS",
    "REPORT_ROBUST_SAMPLES",
    "PAPER_TABLE_II",
    "collect_report",
    "available",
]

#: Zhu & Peck 2018, Table II ("Single magnet and superconductor eigenpairs"), as printed:
#: (eigenpair, eigenvalue imaginary part rad/s, mode state, shape state). The paper gives
#: 12 eigenpairs of its 13-state model; states use its notation (ṙ for velocity, q₃ for
#: the quaternion's z component).
PAPER_TABLE_II = (
    (1, 108.5, "ω_y", "ṙ_x"),
    (2, -108.5, "ω_y", "ṙ_x"),
    (3, 108.5, "ω_x", "ṙ_y"),
    (4, -108.5, "ω_x", "ṙ_y"),
    (5, 37.4, "ω_x", "ω_y"),
    (6, -37.4, "ω_x", "ω_y"),
    (7, 37.4, "ω_y", "ω_x"),
    (8, -37.4, "ω_y", "ω_x"),
    (9, 146.4, "ṙ_z", "r_z"),
    (10, -146.4, "ṙ_z", "r_z"),
    (11, 0.0, "q₃", "r_z"),
    (12, 0.0, "q₃", ""),
)

#: Runtime dependencies whose versions the provenance section lists.
_DEPENDENCIES = ("numpy", "scipy", "control", "slycot", "casadi", "osqp", "matplotlib",
                 "jinja2", "weasyprint")


@dataclass(frozen=True)
class Unavailable:
    """A section that could not be produced.

    Attributes
    ----------
    reason : str
        One line saying why (the stage is not in this version, or its error message).
    """

    reason: str

    def __bool__(self) -> bool:  # lets templates write ``{% if section %}``
        return False


def available(value) -> bool:
    """True unless ``value`` is :class:`Unavailable` or None.

    Parameters
    ----------
    value : object
        A report section's data.
    """
    return value is not None and not isinstance(value, Unavailable)


@dataclass(frozen=True)
class Geometry:
    """What the configuration drawing shows, inertial frame, SI units.

    Attributes
    ----------
    magnet_names : tuple of str
    superconductor_names : tuple of str
    magnets_fc : (M, 3) array, m
        Magnet positions at the field-cooling pose.
    magnets_eq : (M, 3) array, m
        Magnet positions at the equilibrium (equal to ``magnets_fc`` without loads).
    moments_eq : (M, 3) array, A·m²
        Magnet moments at the equilibrium.
    frozen_positions, frozen_moments : (K*M, 3) arrays, m and A·m²
        Frozen images (:attr:`Interface.frozen_images`), order (superconductor, magnet).
    mobile_positions, mobile_moments : (K*M, 3) arrays, m and A·m²
        Mobile images at the equilibrium, same order: the mirror ``p − 2((p − O)·n) n`` of
        each magnet position and ``S m`` of its moment (paper eqs. 4–6).
    sc_points, sc_normals : (K, 3) arrays, m and unit
    com_fc, com_eq : (3,) arrays, m
        Centre of mass at field cooling and at the equilibrium.
    frame : str
        The frame of every vector: ``"inertial frame"``, or ``"target frame"`` for a free
        target (the chaser's pose relative to the target).
    coil_names : tuple of str
    coil_positions, coil_axes : (C, 3) arrays, m and unit
        The coils fixed with the superconductors (on the target).
    target_com : (3,) array or None, m
        The free target's centre of mass (the origin of the target frame); None for a
        fixed target.
    """

    magnet_names: tuple[str, ...]
    superconductor_names: tuple[str, ...]
    magnets_fc: np.ndarray
    magnets_eq: np.ndarray
    moments_eq: np.ndarray
    frozen_positions: np.ndarray
    frozen_moments: np.ndarray
    mobile_positions: np.ndarray
    mobile_moments: np.ndarray
    sc_points: np.ndarray
    sc_normals: np.ndarray
    com_fc: np.ndarray
    com_eq: np.ndarray
    frame: str = "inertial frame"
    coil_names: tuple[str, ...] = ()
    coil_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    coil_axes: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    target_com: np.ndarray | None = None


@dataclass(frozen=True)
class TableIIComparison:
    """The paper's Table II beside the authors' convention and the physical model.

    Attributes
    ----------
    paper : tuple
        :data:`PAPER_TABLE_II`.
    authors : ModalAnalysis
        Modes of the plant in the authors' 13-state convention (``convention="zhu2018"``).
    physical : ModalAnalysis
        Modes of the physically consistent 12-state plant (the toolkit's default).
    """

    paper: tuple
    authors: Any
    physical: Any

    @property
    def paper_frequencies_rad_s(self) -> np.ndarray:
        """Distinct non-zero frequencies of the printed table, rad/s, decreasing."""
        return np.array(sorted({abs(row[1]) for row in self.paper if row[1] != 0.0},
                               reverse=True))

    def frequency_rows(self) -> list[tuple]:
        """``(paper, authors, physical)`` distinct frequencies (rad/s), matched by rank.

        A missing entry (one list shorter) is None.
        """
        cols = [list(self.paper_frequencies_rad_s),
                list(self.authors.distinct_frequencies_rad_s()),
                list(self.physical.distinct_frequencies_rad_s())]
        n = max(len(c) for c in cols)
        return [tuple(c[i] if i < len(c) else None for c in cols) for i in range(n)]

    def eigenpair_rows(self) -> list[tuple]:
        """Eigenpairs side by side, each column ordered like the modal tables (oscillatory
        pairs by decreasing frequency, positive imaginary part first, zero modes last):
        ``(i, paper row or None, authors Mode or None, physical Mode or None)``."""
        paper = sorted(self.paper, key=lambda r: (r[1] == 0.0, -abs(r[1]), -r[1], r[0]))
        cols = [paper, list(self.authors.modes), list(self.physical.modes)]
        n = max(len(c) for c in cols)
        return [(i + 1, *(c[i] if i < len(c) else None for c in cols)) for i in range(n)]


@dataclass(frozen=True)
class TwoBodyData:
    """A free target: where both bodies rest, the relative plant's modes beside the fixed
    target's, and how the target moved in the verification runs.

    Attributes
    ----------
    equilibrium : TwoBodyEquilibrium
        Both bodies at rest (:func:`~fpcontrol.plant.twobody.find_two_body_equilibrium`).
    relative_modes : ModalAnalysis or Unavailable
        Modes of the 12-state relative plant (the one the controllers see).
    fixed_modes : ModalAnalysis or Unavailable
        Modes of the same chaser pinned to an immovable target (the interface alone).
    absolute_modes : ModalAnalysis or Unavailable
        Modes of the 24-state plant of both bodies (adds the pair's free motion).
    nominal_target : TargetMotion, Unavailable or None
        The target in the nominal verification run.
    maneuver_target : TargetMotion, Unavailable or None
        The target in the ``[control.maneuver]`` run.
    """

    equilibrium: Any
    relative_modes: Any
    fixed_modes: Any
    absolute_modes: Any
    nominal_target: Any = None
    maneuver_target: Any = None

    def mode_rows(self) -> list[tuple]:
        """``(i, fixed Mode or None, relative Mode or None)``, both in the modal tables' order."""
        cols = [list(self.fixed_modes.modes) if available(self.fixed_modes) else [],
                list(self.relative_modes.modes) if available(self.relative_modes) else []]
        n = max(len(c) for c in cols)
        return [(i + 1, *(c[i] if i < len(c) else None for c in cols)) for i in range(n)]


@dataclass(frozen=True)
class Provenance:
    """Where and how the report was made.

    Attributes
    ----------
    package_version : str
    git_commit : str
        ``git rev-parse HEAD`` of the source tree, with ``+dirty`` when it has uncommitted
        changes; ``"unknown"`` outside a git checkout.
    date_utc : str
        ISO 8601 time the data was collected.
    python : str
    platform : str
    dependencies : dict of str to str
    seed : int or None
        Monte Carlo seed used (None: no Monte Carlo ran).
    runs : int
        Monte Carlo runs requested.
    design_file : str
    """

    package_version: str
    git_commit: str
    date_utc: str
    python: str
    platform: str
    dependencies: dict
    seed: int | None
    runs: int
    design_file: str


@dataclass
class ReportData:
    """All results of one design report. Sections that failed are :class:`Unavailable`.

    Attributes
    ----------
    design : Design
    parameters : list of (group, quantity, value, unit)
        The parameters table; ``value`` is a number, an array or a string.
    geometry : Geometry or Unavailable
    equilibrium : Equilibrium or Unavailable
    gaps_eq : (M, K) array or Unavailable
        Magnet-to-surface gaps at the equilibrium, m.
    plant : LinearPlant or Unavailable
    modes : ModalAnalysis or Unavailable
    table_ii : TableIIComparison, Unavailable or None
        Only for the paper's Table I design (``zhu2018*``); None otherwise.
    envelope : Envelope or Unavailable
    controllers : ControllerSet or Unavailable
    verification : Verdict or Unavailable
        What :func:`fpcontrol.verify.gate.verify_design` returned (the ``fpcontrol
        verify`` verdict), run once; the next four are views of it.
    margins : MarginsData or Unavailable
    closed_loop : NominalRun or Unavailable
    monte_carlo : MonteCarloData or Unavailable
    requirements : list of RequirementResult or Unavailable
    maneuver : ManeuverRun, Unavailable or None
        None when the design declares no ``[control.maneuver]``.
    basin : BasinData or Unavailable
        The capture-basin atlas and the energy certificate.
    robustness : RobustnessData or Unavailable
        The worst-case margins over the ``[uncertainty]`` box.
    provenance : Provenance
    extra : dict
        Sections added by later stages (free-form, shown where a template reads them).
    two_body : TwoBodyData, Unavailable or None
        For a free target (:attr:`Design.free_target`); None otherwise.
    capture : CaptureData, Unavailable or None
        The flown ``[[sequence]]`` and its Monte Carlo; None without ``[capture]``.
    estimation : EstimationData, Unavailable or None
        Sensors, filter, observability and (output feedback) the estimation errors; None
        for a design without sensor models.
    """

    design: Design
    parameters: list
    geometry: Any
    equilibrium: Any
    gaps_eq: Any
    plant: Any
    modes: Any
    table_ii: Any
    envelope: Any
    controllers: Any = None
    verification: Any = None
    margins: Any = None
    closed_loop: Any = None
    monte_carlo: Any = None
    requirements: Any = None
    maneuver: Any = None
    basin: Any = None
    robustness: Any = None
    provenance: Provenance | None = None
    extra: dict = field(default_factory=dict)
    two_body: Any = None
    capture: Any = None
    estimation: Any = None

    def sections(self) -> dict:
        """Section name -> data or :class:`Unavailable`, in report order (``maneuver`` only
        when the design declares one)."""
        return {
            "configuration": self.geometry,
            "equilibrium": self.equilibrium,
            "modes": self.modes,
            **({} if self.two_body is None else {"two_body": self.two_body}),
            "envelope": self.envelope,
            "controllers": self.controllers,
            "margins": self.margins,
            "closed_loop": self.closed_loop,
            **({} if self.maneuver is None else {"maneuver": self.maneuver}),
            **({} if self.capture is None else {"capture": self.capture}),
            **({} if self.estimation is None else {"estimation": self.estimation}),
            "monte_carlo": self.monte_carlo,
            "basin": self.basin,
            "robustness": self.robustness,
            "requirements": self.requirements,
        }


# ---------------------------------------------------------------------------- stages
def _stage(what: str, fn, *args, **kwargs):
    """Run one pipeline stage; a refusal (bad input for that stage) becomes :class:`Unavailable`.

    A campaign error (unreachable scheduler, a store of another campaign) is no refusal of
    the design: it stops the report."""
    from ..errors import CampaignError

    try:
        with stage(what):
            return fn(*args, **kwargs)
    except CampaignError:
        raise
    except FPControlError as e:
        return Unavailable(f"{what}: {e}")


def _after(needs: tuple, what: str, fn, *args, **kwargs):
    """Run a stage unless one of the results it ``needs`` is :class:`Unavailable`, which is
    then passed on (the reason names the first stage that failed)."""
    for v in needs:
        if isinstance(v, Unavailable):
            return v
    return _stage(what, fn, *args, **kwargs)


def _parameters(design: Design) -> list:
    itf = design.interface
    rows: list = [
        ("body", "mass", itf.body.mass, "kg"),
        ("body", "inertia (diagonal)", np.diag(itf.body.inertia), "kg·m²"),
    ]
    off = itf.body.inertia - np.diag(np.diag(itf.body.inertia))
    if np.any(off != 0.0):
        rows.append(("body", "inertia (off-diagonal xy, xz, yz)",
                     np.array([off[0, 1], off[0, 2], off[1, 2]]), "kg·m²"))
    for m in itf.magnets:
        kind = "electromagnet" if m.is_electromagnet else "permanent magnet"
        rows.append((f"magnet {m.name}", f"position (body, {kind})", m.position, "m"))
        rows.append((f"magnet {m.name}", "moment (body)", m.moment, "A·m²"))
        rows.append((f"magnet {m.name}", "|moment|", float(np.linalg.norm(m.moment)), "A·m²"))
        if m.is_electromagnet:
            rows.append((f"magnet {m.name}", "moment per ampere", m.moment_per_ampere, "A·m²/A"))
    for s in itf.superconductors:
        rows.append((f"superconductor {s.name}", "surface point", s.point, "m"))
        rows.append((f"superconductor {s.name}", "normal", s.normal, "—"))
    for c in itf.coils:
        rows.append((f"coil {c.name}", "position (target frame)" if design.free_target else "position",
                     c.position, "m"))
        rows.append((f"coil {c.name}", "moment per ampere (eq. 3)", c.moment_per_ampere, "A·m²/A"))
        rows.append((f"coil {c.name}", "field-cooling current", c.field_cooling_current, "A"))
        rows.append((f"coil {c.name}", "resistance", c.resistance, "Ω"))
    free = design.free_target
    rel = " (relative to the target, target frame)" if free else ""
    rows.append(("field cooling", "position" + rel, itf.fc_position, "m"))
    rows.append(("field cooling", "quaternion (x, y, z, w)" + rel, itf.fc_quaternion, "—"))
    rows.append(("initial state", "position" + (" (chaser, inertial)" if free else ""),
                 design.initial_state[0:3], "m"))
    rows.append(("initial state", "quaternion (x, y, z, w)" + (" (chaser, inertial)" if free else ""),
                 design.initial_state[6:10], "—"))
    if free:
        model = design.model
        rows.append(("target", "mass", model.target.mass, "kg"))
        rows.append(("target", "inertia (diagonal)", np.diag(model.target.inertia), "kg·m²"))
        rows.append(("target", "initial position", design.initial_state[13:16], "m"))
        rows.append(("target", "initial quaternion (x, y, z, w)", design.initial_state[19:23], "—"))
        rows.append(("target", "initial velocity", design.initial_state[16:19], "m/s"))
        rows.append(("target", "initial rate (body)", design.initial_state[23:26], "rad/s"))
        rows.append(("target", "reduced mass m_c m_t / (m_c + m_t)", model.reduced_mass, "kg"))
        rows.append(("orbit", "mean motion (Hill terms, LVLH frame)", model.mean_motion, "rad/s"))
    rows.append(("environment", "gravity", itf.gravity, "m/s²"))
    rows.append(("environment", "translational damping", itf.translational_damping, "N·s/m"))
    rows.append(("environment", "rotational damping", itf.rotational_damping, "N·m·s/rad"))
    rows.append(("environment", "external force", itf.external_force, "N"))
    rows.append(("environment", "external torque", itf.external_torque, "N·m"))
    acts = design.model.actuators
    if not acts:
        rows.append(("actuators", "inputs", "none", "—"))
    for a in acts:
        rows.append(("actuators", f"{a.name} ({a.kind}) limit", a.limit, a.unit.replace("*", "·")))
    rows.append(("control", "sample time", "none" if design.sample_time is None
                 else design.sample_time, "s"))
    rows.append(("sensors", "outputs", "all 12 states" if design.sensors is None
                 else ", ".join(design.sensors.output_names), "—"))
    return rows


def _geometry(design: Design, eq) -> Geometry:
    itf = design.interface
    p_fc, _ = itf.magnet_states(itf.fc_position, itf.fc_quaternion)
    p_eq, m_eq = itf.magnet_states(eq.position, eq.quaternion)
    fpos, fmom = itf.frozen_images
    mob_pos, mob_mom = itf.mobile_images(eq.position, eq.quaternion)
    n = np.array([s.normal for s in itf.superconductors])
    O = np.array([s.point for s in itf.superconductors])
    return Geometry(
        magnet_names=tuple(m.name for m in itf.magnets),
        superconductor_names=tuple(s.name for s in itf.superconductors),
        magnets_fc=p_fc, magnets_eq=p_eq, moments_eq=m_eq,
        frozen_positions=fpos, frozen_moments=fmom,
        mobile_positions=mob_pos, mobile_moments=mob_mom,
        sc_points=O, sc_normals=n, com_fc=itf.fc_position.copy(), com_eq=eq.position.copy(),
        frame="target frame" if design.free_target else "inertial frame",
        coil_names=tuple(c.name for c in itf.coils),
        coil_positions=np.array([c.position for c in itf.coils]).reshape(-1, 3),
        coil_axes=np.array([c.axis for c in itf.coils]).reshape(-1, 3),
        target_com=np.zeros(3) if design.free_target else None,
    )


def _table_ii(design: Design, physical_modes):
    authors = modal_analysis(linearize(design, convention="zhu2018"))
    return TableIIComparison(paper=PAPER_TABLE_II, authors=authors, physical=physical_modes)


def is_table1_design(design: Design) -> bool:
    """True for the paper's Table I design, whose report shows Table II."""
    return design.name.startswith("zhu2018")


def _git_commit() -> str:
    root = Path(__file__).resolve().parents[2]
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--",
                                "fpcontrol"], capture_output=True, text=True, timeout=10,
                               check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "") if head else "unknown"


def _provenance(design: Design, *, seed: int | None, runs: int) -> Provenance:
    deps = {}
    for name in _DEPENDENCIES:
        try:
            deps[name] = _md.version(name)
        except _md.PackageNotFoundError:
            deps[name] = "not installed"
    return Provenance(
        package_version=__version__,
        git_commit=_git_commit(),
        date_utc=_dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M:%S UTC"),
        python=sys.version.split()[0],
        platform=platform.platform(),
        dependencies=deps,
        seed=None if seed is None else int(seed),
        runs=int(runs),
        design_file="(built in code)" if design.source is None else str(design.source),
    )


# ---------------------------------------------------------------------------- entry point
def collect_report(design: Design, *, runs: int = 100, seed: int | None = None,
                   campaign=None) -> ReportData:
    """Run the pipeline on a design and gather the results a report shows.

    Parameters
    ----------
    design : Design
        A loaded design.
    runs : int
        Monte Carlo runs (``>= 1``).
    seed : int, optional
        Monte Carlo seed (``>= 0``); the design's ``[uncertainty] seed`` by default, as for
        ``fpcontrol verify``. The seed used is recorded in the provenance.
    campaign : CampaignOptions, optional
        Where the Monte Carlo runs and its store (:mod:`fpcontrol.verify.campaign`).

    Returns
    -------
    ReportData

    Raises
    ------
    DesignError
        ``runs`` or ``seed`` out of range.
    """
    from ..errors import DesignError

    if isinstance(runs, bool) or not isinstance(runs, int | np.integer) or runs < 1:
        raise DesignError(f"runs = {runs!r} must be an integer >= 1")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)
                             or seed < 0):
        raise DesignError(f"seed = {seed!r} must be an integer >= 0")
    itf = design.interface
    two_eq = None
    if design.free_target:
        tgt = design.target.initial_state
        two_eq = _stage("equilibrium", find_two_body_equilibrium, design.model,
                        target_pose=(tgt[0:3], tgt[6:10]))
        eq = two_eq if isinstance(two_eq, Unavailable) else two_eq.relative
    else:
        eq = _stage("equilibrium", find_equilibrium, itf)
    geometry = _after((eq,), "configuration", _geometry, design, eq)
    gaps = _after((eq,), "gaps", lambda: itf.gaps(eq.position, eq.quaternion))
    plant = _after((eq,), "linearization", linearize, design,
                   equilibrium=eq if two_eq is None else two_eq)
    modes = _after((plant,), "modal analysis", modal_analysis, plant)
    table_ii = None
    if is_table1_design(design):
        table_ii = _after((modes,), "Table II comparison", _table_ii, design, modes)
    envelope = _after((eq,), "validity envelope", validity_envelope, itf, eq)
    data = ReportData(
        design=design, parameters=_parameters(design), geometry=geometry, equilibrium=eq,
        gaps_eq=gaps, plant=plant, modes=modes, table_ii=table_ii, envelope=envelope,
    )
    if design.free_target:
        data.two_body = _after((two_eq,), "free target", _two_body, design, two_eq, modes)
    _collect_downstream(data, runs=runs, seed=seed, campaign=campaign)
    _collect_where_it_works(data, campaign=campaign)
    if available(data.two_body):
        data.two_body = _with_target_motion(data.two_body, data)
    mc = data.monte_carlo
    data.provenance = _provenance(design, seed=mc.result.seed if available(mc) else seed, runs=runs)
    return data


def _two_body(design: Design, two_eq, relative_modes) -> TwoBodyData:
    fixed = _stage("fixed-target modes", lambda: modal_analysis(linearize(design.interface)))
    absolute = _stage("absolute modes", lambda: modal_analysis(
        linearize(design.model, equilibrium=two_eq, frame="absolute")))
    return TwoBodyData(equilibrium=two_eq, relative_modes=relative_modes, fixed_modes=fixed,
                       absolute_modes=absolute)


def _with_target_motion(tb: TwoBodyData, data: ReportData) -> TwoBodyData:
    """The target's motion in the verification runs (once they have been flown)."""
    model = data.design.model
    masses = (model.chaser.mass, model.target.mass)

    def motion(run):
        if not available(run) or getattr(run, "result", None) is None:
            return run if isinstance(run, Unavailable) else None
        return _stage("target motion", target_motion, run.result.t, run.result.x, *masses)

    import dataclasses

    return dataclasses.replace(tb, nominal_target=motion(data.closed_loop),
                               maneuver_target=motion(data.maneuver))


def _synthesize(design: Design, plant):
    return synthesize(design, plant)


#: Time samples kept for the Monte Carlo envelopes over time.
MC_BAND_POINTS = 300


@dataclass(frozen=True)
class NominalRun:
    """The nominal closed-loop run of ``[requirements]`` on the nonlinear model.

    Attributes
    ----------
    controller : str
        Name of the controller flown (``[requirements] controller``).
    requirements : Requirements
        The scenario and thresholds (defaults when the design declares none).
    result : ClosedLoopResult
        Histories of the nonlinear run with the linear prediction (the verification
        stage's :attr:`~fpcontrol.verify.gate.Verdict.nominal`).
    declared : bool
        Whether the design declares a ``[requirements]`` table.
    """

    controller: str
    requirements: Any
    result: Any
    declared: bool


@dataclass(frozen=True)
class MarginsData:
    """Stability margins at the plant input, with each channel's loop response.

    Attributes
    ----------
    forms : dict of str to LoopMargins
        ``"discrete"`` and ``"continuous"``, from the verification stage.
    omega : (K,) array, rad/s
        Frequencies of the responses (the discrete form's grid, up to the Nyquist frequency).
    response : dict of str to (m, K) complex array
        Loop-at-a-time loop ``ℓ_j`` of every input channel, per form
        (:meth:`~fpcontrol.verify.margins.LoopMargins.channel_response`).
    channels, units : tuple of str
        Input names and units.
    thresholds : dict of str to float
        Declared margin requirements (dB, deg, 1).
    """

    forms: dict
    omega: np.ndarray
    response: dict
    channels: tuple
    units: tuple
    thresholds: dict


@dataclass(frozen=True)
class MonteCarloData:
    """The verification stage's Monte Carlo, with the scenario it perturbs.

    Attributes
    ----------
    result : MonteCarloResult
        With :attr:`~fpcontrol.verify.montecarlo.MonteCarloResult.bands`.
    requirements : Requirements
    uncertainty : Uncertainty
    """

    result: Any
    requirements: Any
    uncertainty: Any


@dataclass(frozen=True)
class ManeuverRun:
    """The ``[control.maneuver]`` flown and judged by the verification stage.

    Attributes
    ----------
    controller : str
    settings : ManeuverSettings
    result : ClosedLoopResult
    requirements : ManeuverRequirements or None
        ``[requirements.maneuver]`` (None: the run is flown but not judged).
    results : list of RequirementResult
        The ``maneuver.*`` results of the verdict.
    envelope_fraction : (6,) array or None
        Largest excursion per axis over the 5 % validity bound, for a controller designed
        on the linear model (None for the nonlinear MPC, where the bound does not apply).
    """

    controller: str
    settings: Any
    result: Any
    requirements: Any = None
    results: list = field(default_factory=list)
    envelope_fraction: Any = None

    @property
    def status(self) -> str:
        """``"PASS"``, ``"FAIL"`` or ``"NOT JUDGED"`` (no ``[requirements.maneuver]``)."""
        if any(not r.passed for r in self.results):
            return "FAIL"
        if self.requirements is None or not self.requirements.thresholds:
            return "NOT JUDGED"
        return "PASS"


def _verify(design: Design, cset, *, runs: int, seed: int | None, campaign=None):
    return verify_design(design, runs=runs, seed=seed, controllers=cset, maneuver=True,
                         bands=MC_BAND_POINTS, campaign=campaign)


def _margins(design: Design, verdict) -> MarginsData:
    forms = dict(verdict.margins)
    disc = forms.get("discrete")
    omega = (disc if disc is not None else next(iter(forms.values()))).frequency_grid()
    marks = [x for m in forms.values() for x in
             [c.crossover_rad_s for c in m.channels] + [m.disk_frequency_rad_s]]
    marks = [x for x in marks if np.isfinite(x) and omega[0] <= x <= omega[-1]]
    omega = np.unique(np.r_[omega, marks])  # every form's crossovers lie on the curves
    response = {form: m.channel_response(omega)[1] for form, m in forms.items()}
    acts = design.model.actuators
    return MarginsData(forms=forms, omega=omega, response=response,
                       channels=tuple(a.name for a in acts),
                       units=tuple(a.unit.replace("*", "·") for a in acts),
                       thresholds=dict(requirements_of(design).margins))


@dataclass(frozen=True)
class CaptureData:
    """The capture section: the flown sequence, its Monte Carlo and its judged results.

    Attributes
    ----------
    run : CaptureRun
    monte_carlo : CaptureMonteCarlo or None
    results : list of RequirementResult
        The ``capture.*`` results.
    settings : CaptureSettings
    """

    run: Any
    monte_carlo: Any
    results: list
    settings: Any


#: Display unit and factor of each SI sensor-channel unit in the sensor table.
_SENSOR_UNITS = {"m": ("mm", 1e3), "rad": ("deg", 180.0 / np.pi), "rad/s": ("deg/s", 180.0 / np.pi),
                 "m/s^2": ("mm/s²", 1e3), "T": ("µT", 1e6)}


def _channel_text(values, units) -> str:
    """``0.1 mm, 0.1 deg`` from per-channel SI values (equal channels of a unit once)."""
    from .._format import fmt

    parts = []
    seen = {}
    for v, u in zip(values, units, strict=True):
        seen.setdefault(u, []).append(float(v))
    for u, vs in seen.items():
        du, f = _SENSOR_UNITS.get(u, (u, 1.0))
        shown = sorted({fmt(x * f, 3) for x in vs})
        parts.append(f"{'/'.join(shown)} {du}")
    return ", ".join(parts)


@dataclass(frozen=True)
class SensorRow:
    """One row of the report's sensor table (display units).

    Attributes
    ----------
    name, kind : str
    where : str
        Field sensors: mount and point (mm); pose/gyro/accelerometer: what they read.
    rate_hz : float
    latency_ms : float
    noise, bias : str
        Per-sample noise standard deviation and turn-on bias (1-sigma) with units ("—": none).
    dropout_pct : float
    """

    name: str
    kind: str
    where: str
    rate_hz: float
    latency_ms: float
    noise: str
    bias: str
    dropout_pct: float


@dataclass(frozen=True)
class EstimationData:
    """The report's Estimation section: sensors, filter, observability and, with output
    feedback, the LQG margins and the estimation errors of the verification stage's runs.

    Attributes
    ----------
    sensors : list of SensorRow
    feedback : str
        ``"state"`` or ``"output"`` (``[requirements] feedback``).
    settings : EstimatorSettings
    states : tuple of str
        The filter's error states.
    observable : bool
    unobservable : tuple of str
        PBH: the unobservable modes named (empty when observable).
    kalman : SteadyStateKF or None
        The steady-state filter (LQG loop's estimator): its poles and covariance.
    steady_sigma : (12,) array or None
        The steady-state filter's a-priori 1-sigma of the 12 plant states (SI).
    margins : list of (form, LoopMargins)
        The sampled full-state loop and the LQG loop (output feedback only).
    nominal : EstimationHistory or None
        The nominal run's estimation errors and bounds (output feedback only).
    nominal_metrics : Metrics or None
    monte_carlo : dict or None
        ``{"runs", "error_mm", "error_deg", "nees"}`` arrays over the Monte Carlo runs, and
        ``"summary"``: per key ``(median, p95, worst, runs judged)``.
    thresholds : dict
        Declared ``max_estimation_error_mm`` / ``_deg``.
    slowest_pole : (float, float)
        The steady-state filter's largest pole magnitude and its time constant (s).
    """

    sensors: list
    feedback: str
    settings: Any
    states: tuple
    observable: bool
    unobservable: tuple
    kalman: Any
    steady_sigma: Any
    margins: list
    nominal: Any
    nominal_metrics: Any
    monte_carlo: Any
    thresholds: dict
    slowest_pole: tuple = (float("nan"), float("nan"))


def _sensor_rows(suite, dt: float) -> list:
    from .._format import fmt

    rows = []
    for s in suite:
        if s.kind in ("hall", "magnetometer"):
            where = f"{s.mount}, [{', '.join(fmt(v * 1e3, 3) for v in s.position)}] mm"
            if s.kind == "hall":
                where += f", axis {', '.join(f'{a:.3g}' for a in s.axis)}"
        else:
            where = {"pose": "chaser pose in the target frame", "gyro": "body rate",
                     "accelerometer": "specific force, body"}.get(s.kind, s.kind)
        bias = _channel_text(s.bias_std, s.units) if np.any(s.bias_std > 0) else "—"
        if np.any(s.bias_walk > 0):
            bias += " (random walk)"
        rows.append(SensorRow(name=s.name, kind=s.kind, where=where,
                              rate_hz=1.0 / (s.period_samples * dt), latency_ms=s.latency_samples * dt * 1e3,
                              noise=_channel_text(s.noise_std, s.units), bias=bias,
                              dropout_pct=100.0 * s.dropout))
    return rows


def _spread(values) -> tuple:
    """(median, 95th percentile, worst, runs judged) of the finite values (NaN: none)."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if not v.size:
        return (float("nan"),) * 3 + (0,)
    return float(np.median(v)), float(np.percentile(v, 95)), float(v.max()), int(v.size)


def _estimation(design: Design, cset, verdict):
    """The Estimation section, or None for a design without sensor models."""
    est = getattr(cset, "estimator", None) if available(cset) else None
    if est is None:
        return None
    req = requirements_of(design)
    kf = cset.kalman
    unobs = tuple(m.describe(False) for m in getattr(cset, "unobservable", ()))
    steady = None
    pole = (float("nan"), float("nan"))
    if kf is not None:
        steady = np.sqrt(np.clip(np.diag(kf.P)[:12], 0.0, None))
        zmax = float(np.abs(kf.poles).max())
        pole = (zmax, -est.sample_time / np.log(zmax) if 0.0 < zmax < 1.0 else float("inf"))
    feedback = getattr(req, "feedback", "state")
    margins, nominal, nom_metrics, mc = [], None, None, None
    if available(verdict) and feedback == "output":
        for form in ("discrete", "output"):
            if form in verdict.margins:
                margins.append((form, verdict.margins[form]))
        if verdict.nominal is not None:
            nominal = verdict.nominal.estimation
            nom_metrics = verdict.nominal.metrics
        if verdict.monte_carlo is not None:
            ms = verdict.monte_carlo.metrics
            mc = {"runs": len(ms),
                  "error_mm": np.array([m.estimation_error_mm for m in ms], dtype=float),
                  "error_deg": np.array([m.estimation_error_deg for m in ms], dtype=float),
                  "nees": np.array([m.mean_nees for m in ms], dtype=float)}
            mc["summary"] = {k: _spread(mc[k]) for k in ("error_mm", "error_deg", "nees")}
    thresholds = {k: v for k, v in req.thresholds.items()
                  if k in ("max_estimation_error_mm", "max_estimation_error_deg")}
    return EstimationData(sensors=_sensor_rows(est.suite, est.sample_time), feedback=feedback,
                          settings=design.estimator, states=tuple(est.names), observable=not unobs,
                          unobservable=unobs, kalman=kf, steady_sigma=steady, margins=margins,
                          nominal=nominal, nominal_metrics=nom_metrics, monte_carlo=mc,
                          thresholds=thresholds, slowest_pole=pole)


def _downstream_of(verdict, design: Design) -> dict:
    """The report's verification sections from one :class:`~fpcontrol.verify.gate.Verdict`."""
    req = requirements_of(design)
    unc = uncertainty_of(design)
    out = {
        "margins": _stage("stability margins", _margins, design, verdict),
        "closed_loop": NominalRun(controller=verdict.controller, requirements=req,
                                  result=verdict.nominal,
                                  declared=design.requirements is not None and req.declared),
        "requirements": list(verdict.results),
    }
    if verdict.monte_carlo is not None:
        out["monte_carlo"] = MonteCarloData(result=verdict.monte_carlo, requirements=req,
                                            uncertainty=unc)
    elif unc is None:
        out["monte_carlo"] = Unavailable("the design declares no [uncertainty] table, so there "
                                         "is nothing to perturb")
    else:
        out["monte_carlo"] = Unavailable("the verification stage ran no Monte Carlo")
    man = design.control.maneuver
    if man is None:
        out["maneuver"] = None
    elif verdict.maneuver is None:
        out["maneuver"] = Unavailable("the verification stage did not fly [control.maneuver]")
    else:
        out["maneuver"] = ManeuverRun(
            controller=verdict.maneuver_controller, settings=man, result=verdict.maneuver,
            requirements=req.maneuver,
            results=[r for r in verdict.results if r.name.startswith("maneuver.")],
            envelope_fraction=(verdict.envelope_fractions(verdict.maneuver)
                               if verdict.linear_controller(maneuver=True) else None))
    if design.capture is None:
        out["capture"] = None
    elif verdict.capture is None:
        out["capture"] = Unavailable("the verification stage did not fly the capture [[sequence]]")
    else:
        out["capture"] = CaptureData(run=verdict.capture, monte_carlo=verdict.capture_monte_carlo,
                                     results=[r for r in verdict.results if r.name.startswith("capture.")],
                                     settings=design.capture)
    return out


def _collect_downstream(data: ReportData, *, runs: int, seed: int | None, campaign=None) -> None:
    """Controllers, then the verification stage once (what ``fpcontrol verify`` runs)."""
    design = data.design
    data.extra["c_export"] = c_export_rows(design.name)
    data.controllers = _after((data.plant,), "controller synthesis", _synthesize, design,
                              data.plant)
    data.verification = _after((data.controllers,), "closed-loop verification", _verify,
                               design, data.controllers, runs=runs, seed=seed, campaign=campaign)
    data.estimation = (None if not available(data.controllers) or data.controllers.estimator is None
                       else _stage("estimation", _estimation, design, data.controllers, data.verification))
    if isinstance(data.verification, Unavailable):
        for key in ("margins", "closed_loop", "monte_carlo", "requirements"):
            setattr(data, key, data.verification)
        data.maneuver = None if design.control.maneuver is None else data.verification
        data.capture = None if design.capture is None else data.verification
        return
    for key, value in _downstream_of(data.verification, design).items():
        setattr(data, key, value)


# ---------------------------------------------------------------------------- where it works
#: Largest atlas a report flies per controller: the ``[basin]`` grid is coarsened to at most
#: this many states (a Sobol atlas to this many samples); ``fpcontrol basin`` flies it whole.
REPORT_BASIN_CELLS = 400
#: Latin-hypercube plants of the report's worst-case search when the verdict ran none (no
#: ``min_worst_case_*`` requirement declared), without local refinement.
REPORT_ROBUST_SAMPLES = 32


@dataclass(frozen=True)
class BasinData:
    """The capture-basin atlas of the report and the energy certificate.

    Attributes
    ----------
    atlas : BasinAtlas
    declared_cells : int
        States per controller of the design's ``[basin]`` table.
    thresholds : dict
        Declared ``min_basin_box_mm`` / ``min_certified_offset_mm``.
    """

    atlas: Any
    declared_cells: int
    thresholds: dict

    @property
    def certificate(self):
        return self.atlas.certificate

    @property
    def reduced(self) -> bool:
        """The report flies a coarser atlas than the ``[basin]`` table declares."""
        return self.atlas.cells.size < self.declared_cells


@dataclass(frozen=True)
class RobustnessData:
    """The worst-case margins over the uncertainty box.

    Attributes
    ----------
    result : WorstCaseMargins
    thresholds : dict
        Declared ``min_worst_case_*`` requirements.
    from_verdict : bool
        The verification stage's search (judged); else the report's smaller one.
    """

    result: Any
    thresholds: dict
    from_verdict: bool


def _report_basin_settings(settings):
    """The ``[basin]`` table coarsened to :data:`REPORT_BASIN_CELLS` states."""
    import dataclasses as _dc
    import math as _math

    if settings.cells <= REPORT_BASIN_CELLS:
        return settings
    if settings.sampling == "grid":
        d = len(settings.axes)
        p = max(3, int(_math.floor(REPORT_BASIN_CELLS ** (1.0 / d) + 1e-9)))
        p -= (p + 1) % 2  # odd: the equilibrium stays a grid point of a symmetric range
        return _dc.replace(settings, points=max(3, p))
    return _dc.replace(settings, samples=REPORT_BASIN_CELLS)


def _basin(design: Design, cset, verdict, campaign):
    from ..verify.basin import run_basin_atlas

    if design.basin is None:
        raise _NotDeclared("the design declares no [basin] table (axes and ranges of the atlas)")
    cert = getattr(verdict, "certificate", None) if available(verdict) else None
    atlas = run_basin_atlas(design, controller_set=cset, settings=_report_basin_settings(design.basin),
                            certificate=cert, campaign=campaign)
    return BasinData(atlas=atlas, declared_cells=design.basin.cells,
                     thresholds=dict(requirements_of(design).basin))


def _robustness(design: Design, cset, verdict, campaign):
    from ..verify.robust import worst_case_margins

    req = requirements_of(design)
    if available(verdict) and verdict.robustness is not None:
        return RobustnessData(result=verdict.robustness, thresholds=dict(req.robust), from_verdict=True)
    if design.uncertainty is None:
        raise _NotDeclared("the design declares no [uncertainty] table, so there is no box to search")
    name = req.controller
    if name not in cset:
        raise _NotDeclared(f"the [requirements] controller {name!r} is not synthesized")
    wc = worst_case_margins(design, cset[name], controller_name=name, plant=cset.plant,
                            delay_samples=req.delay_samples, samples=REPORT_ROBUST_SAMPLES, refine_starts=0,
                            campaign=campaign)
    return RobustnessData(result=wc, thresholds=dict(req.robust), from_verdict=False)


class _NotDeclared(FPControlError):
    """A section whose input the design does not declare (shown as not available)."""


def _collect_where_it_works(data: ReportData, *, campaign=None) -> None:
    """The capture basin and the worst-case margins (after the verification stage)."""
    import dataclasses as _dc

    design = data.design
    side = None if campaign is None else _dc.replace(campaign, store=None, fresh=False)
    data.basin = _after((data.controllers,), "capture basin", _basin, design, data.controllers,
                        data.verification, side)
    data.robustness = _after((data.controllers,), "worst-case margins", _robustness, design,
                             data.controllers, data.verification, side)
