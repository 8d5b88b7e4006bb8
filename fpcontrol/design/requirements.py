"""The ``[requirements]`` and ``[uncertainty]`` tables of a design file, as typed settings.

Two top-level tables, read by :func:`fpcontrol.design.load_design` (units in every key;
SI inside)::

    [requirements]
    controller = "dlqr"              # which synthesized controller is verified
    duration_s = 2.0                 # length of each closed-loop run
    initial_offset_mm = [0.05, 0.05, 0.02]   # nominal start: offset from the equilibrium
    initial_rotation_deg = [0.0, 0.0, 0.0]
    delay_samples = 1                # computation delay, whole samples
    settling_band_pct = 5.0          # band: % of the initial position error ...
    settling_band_mm = 0.002         # ... but never tighter than this
    reference_offset_mm = [0.0, 0.0, 0.0]    # optional: overrides [control.reference]
    reference_rotation_deg = [0.0, 0.0, 0.0]
    settling_time_s = 0.5            # the thresholds (all optional):
    max_overshoot_pct = 20.0
    max_steady_state_error_mm = 0.005
    max_steady_state_attitude_error_deg = 0.5
    min_gap_mm = 9.5
    max_effort_pct = 100.0           # peak command before clipping, % of the actuator limit
    max_saturation_pct = 50.0        # share of samples with an applied input at its limit
    max_fallbacks = 0
    max_envelope_fraction = 1.0      # off unless given: excursion / 5 % validity bound, worst axis
    min_gain_margin_db = 6.0
    min_phase_margin_deg = 30.0
    min_disk_margin = 0.3
    min_damping_ratio = 0.3          # closed-loop poles of the linear loop with the delay
    min_pass_rate_pct = 95.0         # Monte Carlo: runs that meet every time-domain requirement
    min_worst_case_disk_margin = 0.3 # over the [uncertainty] box (fpcontrol robust)
    min_worst_case_gain_margin_db = 6.0
    min_worst_case_phase_margin_deg = 30.0
    min_basin_box_mm = 0.5           # [basin] atlas of the controller: largest held box, offset axes
    min_certified_offset_mm = 1.0    # passive energy certificate: offset at rest along +-x, y, z

    [requirements.maneuver]          # judged on the [control.maneuver] run (nonlinear model)
    settling_band_pct = 5.0          # the reference band: % of the initial error ...
    settling_band_mm = 0.5           # ... but never tighter than this
    settling_time_s = 6.0            # time to reach the band and stay in it
    max_overshoot_pct = 25.0
    min_gap_mm = 25.0
    max_saturation_pct = 50.0
    max_steady_state_error_mm = 0.01 # the final error: mean over the last 10 % of the run
    # ... and any other time-domain key above

    [uncertainty]                    # Monte Carlo; numbers are half-widths (uniform) or 1-sigma
    distribution = "uniform"         # or "normal"
    runs = 100
    seed = 1
    magnet_moment_pct = 2.0
    field_cooling_height_mm = 0.01
    mass_pct = 2.0
    inertia_pct = 5.0
    superconductor_tilt_deg = 0.2
    initial_offset_mm = [0.02, 0.02, 0.01]
    initial_rotation_deg = [0.1, 0.1, 0.1]
    initial_velocity_mm_s = [0.0, 0.0, 0.0]
    position_noise_mm = 0.0005       # white sensor noise, 1-sigma, every sample
    velocity_noise_mm_s = 0.01
    attitude_noise_deg = 0.001
    rate_noise_deg_s = 0.01
    disturbance_force_N = [0.0, 0.0, 0.0]      # constant per run, inertial frame
    disturbance_torque_N_m = [0.0, 0.0, 0.0]   # constant per run, body frame

The pass/fail checks against these thresholds live in :mod:`fpcontrol.verify.requirements`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .._limits import MAX_DELAY_SAMPLES, MAX_RUN_SAMPLES, MAX_RUNS, MAX_SEED
from ..errors import DesignError
from .control import read_duration

__all__ = [
    "Requirements",
    "ManeuverRequirements",
    "Uncertainty",
    "MANEUVER_KEYS",
    "RENAMED_KEYS",
    "read_maneuver_requirements",
    "REQUIREMENT_KEYS",
    "TIME_DOMAIN_KEYS",
    "MARGIN_KEYS",
    "ROBUST_KEYS",
    "BASIN_KEYS",
    "ESTIMATION_KEYS",
    "FEEDBACK_KINDS",
    "CONTROLLER_NAMES",
    "CaptureRequirements",
    "CAPTURE_REQUIREMENT_KEYS",
    "read_capture_requirements",
    "read_requirements",
    "read_uncertainty",
    "Trace",
    "read_trace",
    "ALWAYS_JUDGED",
    "TRACE_SCHEMA",
]

#: Controllers that ``[requirements] controller`` may name (those of ``synthesize``).
CONTROLLER_NAMES = ("dlqr", "lqr", "dlqi", "lqi", "mpc", "nmpc")

#: Threshold keys: name -> (comparison, unit, what is measured). ``max`` passes when
#: measured <= threshold, ``min`` when measured >= threshold.
REQUIREMENT_KEYS = {
    "settling_time_s": ("max", "s", "settling time of the position error into the band"),
    "max_overshoot_pct": ("max", "%", "overshoot past the reference along the approach"),
    "max_steady_state_error_mm": ("max", "mm", "mean position error over the last 10 % of the run"),
    "max_steady_state_attitude_error_deg": ("max", "deg", "mean attitude error over the last 10 %"),
    "min_gap_mm": ("min", "mm", "smallest magnet-to-superconductor gap over the run"),
    "max_effort_pct": ("max", "%", "peak controller command before clipping over its actuator limit"),
    "max_saturation_pct": ("max", "%", "share of samples with an applied input at its limit"),
    "max_fallbacks": ("max", "steps", "controller steps that fell back or failed"),
    "max_envelope_fraction": ("max", "1", "largest excursion from the equilibrium over the linear "
                                          "model's 5 % validity bound, worst axis"),
    "min_gain_margin_db": ("min", "dB", "loop-at-a-time gain margin at the plant input"),
    "min_phase_margin_deg": ("min", "deg", "loop-at-a-time phase margin at the plant input"),
    "min_disk_margin": ("min", "1", "MIMO disk margin alpha (skew 0) at the plant input"),
    "min_damping_ratio": ("min", "1", "smallest damping ratio of the closed-loop poles (linear loop "
                                      "with the delay)"),
    "min_pass_rate_pct": ("min", "%", "Monte Carlo runs meeting every time-domain requirement"),
    "min_worst_case_disk_margin": ("min", "1", "smallest MIMO disk margin alpha of the fixed nominal "
                                               "controller over the [uncertainty] box (discrete loop "
                                               "with the delay)"),
    "min_worst_case_gain_margin_db": ("min", "dB", "smallest loop-at-a-time gain margin of the fixed "
                                                   "nominal controller over the [uncertainty] box"),
    "min_worst_case_phase_margin_deg": ("min", "deg", "smallest loop-at-a-time phase margin of the "
                                                      "fixed nominal controller over the [uncertainty] box"),
    "min_basin_box_mm": ("min", "mm", "smallest half-width over the offset axes of the largest box of "
                                      "held initial states around the equilibrium ([basin] atlas, the "
                                      "[requirements] controller)"),
    "min_certified_offset_mm": ("min", "mm", "smallest offset at rest along +-x, +-y, +-z inside the "
                                             "passive energy certificate"),
    "max_estimation_error_mm": ("max", "mm", "largest position estimation error once every sensor "
                                             "has delivered (output feedback)"),
    "max_estimation_error_deg": ("max", "deg", "largest attitude estimation error once every sensor "
                                               "has delivered (output feedback)"),
}
#: Requirements checked on closed-loop runs (nominal, each Monte Carlo run, the manoeuvre).
TIME_DOMAIN_KEYS = ("settling_time_s", "max_overshoot_pct", "max_steady_state_error_mm",
                    "max_steady_state_attitude_error_deg", "min_gap_mm", "max_effort_pct",
                    "max_saturation_pct", "max_fallbacks", "max_envelope_fraction",
                    "max_estimation_error_mm", "max_estimation_error_deg")
#: Requirements on the estimator (``[requirements] feedback = "output"`` only).
ESTIMATION_KEYS = ("max_estimation_error_mm", "max_estimation_error_deg")
#: ``[requirements] feedback``: the controller is handed the true state plus white noise
#: (``"state"``), or flies on the estimator fed by the ``[[sensors]]`` (``"output"``).
FEEDBACK_KINDS = ("state", "output")
#: Requirements checked on the linear loop (both forms).
MARGIN_KEYS = ("min_gain_margin_db", "min_phase_margin_deg", "min_disk_margin", "min_damping_ratio")
#: Requirements on the worst case over the ``[uncertainty]`` box (:mod:`fpcontrol.verify.robust`).
ROBUST_KEYS = ("min_worst_case_disk_margin", "min_worst_case_gain_margin_db",
               "min_worst_case_phase_margin_deg")
#: Requirements on the capture basin and the energy certificate (:mod:`fpcontrol.verify.basin`).
BASIN_KEYS = ("min_basin_box_mm", "min_certified_offset_mm")
#: Keys of ``[requirements.maneuver]``: the band of the manoeuvre and its time-domain thresholds.
MANEUVER_KEYS = ("settling_band_pct", "settling_band_mm") + TIME_DOMAIN_KEYS
#: Keys renamed since an earlier version: old -> new.
RENAMED_KEYS = {"max_saturated_pct": "max_saturation_pct"}

_SCENARIO_KEYS = ("controller", "duration_s", "initial_offset_mm", "initial_rotation_deg",
                  "delay_samples", "settling_band_pct", "settling_band_mm", "reference_offset_mm",
                  "reference_rotation_deg", "maneuver", "feedback", "capture", "trace")

#: Requirements the gate judges whatever the thresholds (a trace entry may name them too).
ALWAYS_JUDGED = ("pinning", "closed_loop_stable")

#: Keys of one ``[requirements.trace]`` entry and the longest text each may hold.
_TRACE_KEYS = {"id": 40, "rationale": 300}


#: JSON Schema of ``[requirements.trace]``: its keys are requirement names chosen by the
#: design, so the recorded schema (fpcontrol.design.schema) takes this shape for it.
TRACE_SCHEMA = {
    "type": "object",
    "additionalProperties": {
        "type": "object", "minProperties": 1, "additionalProperties": False,
        "properties": {k: {"type": "string", "minLength": 1, "maxLength": n} for k, n in _TRACE_KEYS.items()},
    },
}


@dataclass(frozen=True)
class Trace:
    """Where a requirement comes from: its identifier and rationale (``[requirements.trace]``).

    Attributes
    ----------
    id : str or None
        The requirement's identifier in the user's requirement set (``"DOCK-012"``).
    rationale : str or None
        Why the threshold is what it is, shown beside the verdict in the report.
    """

    id: str | None = None
    rationale: str | None = None

#: Thresholds of ``[requirements.capture]``, judged on the flown ``[[sequence]]``:
#: name -> (comparison, unit, what is measured).
CAPTURE_REQUIREMENT_KEYS = {
    "max_time_to_capture_s": ("max", "s", "time from the start to the end of the capture phase"),
    "max_speed_at_cooling_mm_s": ("max", "mm/s", "relative speed at the cooling instant"),
    "min_gap_mm": ("min", "mm", "smallest magnet-to-superconductor gap over the whole sequence"),
    "max_final_position_error_mm": ("max", "mm", "distance from the docked pose at the end"),
    "max_final_attitude_error_deg": ("max", "deg", "rotation from the docked attitude at the end"),
    "max_delta_v_mm_s": ("max", "mm/s", "thruster impulse over the chaser's mass, whole sequence"),
    "min_capture_probability_pct": ("min", "%", "lower end of the Wilson 95 % interval of the "
                                                "Monte Carlo capture probability"),
}
_CAPTURE_MC_KEYS = ("runs", "seed", "navigation_error_mm", "speed_error_mm_s",
                    "attitude_error_deg", "cooling_delay_s")


@dataclass(frozen=True)
class CaptureRequirements:
    """``[requirements.capture]``: thresholds on the flown sequence and its Monte Carlo.

    Every judged sequence must end captured (held in the well, no contact, no escape, no
    timeout); the thresholds add to that.

    Attributes
    ----------
    thresholds : dict of str to float
        By key of :data:`CAPTURE_REQUIREMENT_KEYS` (file units).
    runs : int
        Monte Carlo runs (0: none).
    seed : int
    navigation_error : float, m
        Half-width (uniform, per axis) of the position error at the cooling instant: the
        pose the guard believes differs from the true one by this.
    speed_error : float, m/s
        Half-width (per axis) of the velocity error at the start of the approach.
    attitude_error : float, rad
        Half-width (per axis) of the attitude error at the start.
    cooling_delay : float, s
        Largest extra delay of the cooling event (uniform in ``[0, cooling_delay]``).
    """

    thresholds: dict = field(default_factory=dict)
    runs: int = 0
    seed: int = 1
    navigation_error: float = 0.0
    speed_error: float = 0.0
    attitude_error: float = 0.0
    cooling_delay: float = 0.0


def read_capture_requirements(t) -> CaptureRequirements:
    """Read ``[requirements.capture]`` (a key-tracking table of the design loader).

    Parameters
    ----------
    t : Table
        The key-tracking ``[requirements.capture]`` table.

    Returns
    -------
    CaptureRequirements
    """
    allowed = tuple(CAPTURE_REQUIREMENT_KEYS) + _CAPTURE_MC_KEYS
    t.check_keys(allowed)
    thresholds = {}
    for key in CAPTURE_REQUIREMENT_KEYS:
        if t.has(key):
            v = t.number(key, nonneg=True)
            if key.endswith("_pct") and v > 100.0:
                raise t.error(key, v, "must be <= 100")
            thresholds[key] = float(v)
    runs = t.integer("runs", 0, minimum=0)
    if "min_capture_probability_pct" in thresholds and runs < 1:
        raise t.error("runs", runs, "must be >= 1: min_capture_probability_pct needs Monte Carlo runs")
    seed = t.integer("seed", 1, minimum=0)
    out = CaptureRequirements(
        thresholds=thresholds, runs=runs, seed=seed,
        navigation_error=1e-3 * t.number("navigation_error_mm", 0.0, nonneg=True),
        speed_error=1e-3 * t.number("speed_error_mm_s", 0.0, nonneg=True),
        attitude_error=math.radians(t.number("attitude_error_deg", 0.0, nonneg=True)),
        cooling_delay=t.number("cooling_delay_s", 0.0, nonneg=True))
    t.finish(allowed)
    return out


@dataclass(frozen=True)
class ManeuverRequirements:
    """``[requirements.maneuver]``: thresholds judged on the ``[control.maneuver]`` run.

    Attributes
    ----------
    settling_band_pct : float, %
    settling_band : float, m
        The reference band ``max(settling_band_pct/100 · |e(0)|, settling_band)``.
    thresholds : dict of str to float
        Time-domain thresholds by key (:data:`TIME_DOMAIN_KEYS`, file units).
    """

    settling_band_pct: float = 5.0
    settling_band: float = 2e-6
    thresholds: dict = field(default_factory=dict)

    @property
    def time_domain(self) -> dict:
        return dict(self.thresholds)

    @property
    def min_gap(self) -> float | None:
        """Required smallest gap, m (None when not declared)."""
        v = self.thresholds.get("min_gap_mm")
        return None if v is None else v * 1e-3


@dataclass(frozen=True)
class Requirements:
    """The verification scenario and the thresholds of ``[requirements]`` (SI inside).

    Attributes
    ----------
    controller : str
        Name of the verified controller in the synthesized set (``"dlqr"`` by default).
    duration : float, s
    initial_offset : (3,) array, m
        Start of the nominal run: offset of the centre of mass from the equilibrium.
    initial_rotation : (3,) array, rad
        Start attitude: body-axis rotation vector from the equilibrium attitude.
    delay_samples : int
        Computation delay: the input computed at sample k is applied from sample k + d.
    settling_band_pct : float, %
    settling_band : float, m
        The settling band is ``max(settling_band_pct/100 · |e(0)|, settling_band)``.
    thresholds : dict of str to float
        The declared thresholds by key (file units: s, %, mm, deg, dB, steps).
    reference : (12,) array or None
        Commanded deviation of the verification runs (``reference_offset_mm``,
        ``reference_rotation_deg``); None: the design's ``[control.reference]``.
    maneuver : ManeuverRequirements or None
        ``[requirements.maneuver]``; None when absent.
    capture : CaptureRequirements or None
        ``[requirements.capture]``; None when absent.
    trace : dict of str to Trace
        ``[requirements.trace]``: identifier and rationale by requirement name (the name of
        its verdict row without the loop-form suffix, e.g. ``"min_disk_margin"``,
        ``"maneuver.max_overshoot_pct"``); empty when absent.
    envelope_bound : (6,) array or None
        The linear model's 5 % validity bound per axis (m, m, m, rad, rad, rad) that
        ``max_envelope_fraction`` is judged against. Not read from the file: the
        verification stage sets it from the plant (:func:`dataclasses.replace`).
    feedback : {"state", "output"}
        What the verified controller is handed: the true state plus white noise, or the
        estimate of the ``[estimator]`` fed by the ``[[sensors]]`` (then margins are taken
        on the loop with the estimator, and the estimation requirements apply).
    """

    controller: str = "dlqr"
    duration: float = 2.0
    initial_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    initial_rotation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    delay_samples: int = 1
    settling_band_pct: float = 5.0
    settling_band: float = 2e-6
    thresholds: dict = field(default_factory=dict)
    reference: np.ndarray | None = None
    maneuver: ManeuverRequirements | None = None
    envelope_bound: np.ndarray | None = None
    feedback: str = "state"
    capture: CaptureRequirements | None = None
    trace: dict = field(default_factory=dict)

    def trace_of(self, name: str) -> Trace | None:
        """The trace entry of a verdict row (its loop-form suffix ``[...]`` ignored).

        Parameters
        ----------
        name : str
            A requirement result's name, e.g. ``"min_gain_margin_db[discrete]"``.
        """
        return self.trace.get(name.split("[", 1)[0])

    @property
    def declared(self) -> bool:
        """Whether any threshold is declared (here or in ``[requirements.maneuver]``)."""
        return (bool(self.thresholds) or (self.maneuver is not None and bool(self.maneuver.thresholds))
                or self.capture is not None)

    @property
    def time_domain(self) -> dict:
        return {k: v for k, v in self.thresholds.items() if k in TIME_DOMAIN_KEYS}

    @property
    def margins(self) -> dict:
        return {k: v for k, v in self.thresholds.items() if k in MARGIN_KEYS}

    @property
    def robust(self) -> dict:
        """Declared worst-case margin thresholds (:data:`ROBUST_KEYS`)."""
        return {k: v for k, v in self.thresholds.items() if k in ROBUST_KEYS}

    @property
    def basin(self) -> dict:
        """Declared capture-basin and certificate thresholds (:data:`BASIN_KEYS`)."""
        return {k: v for k, v in self.thresholds.items() if k in BASIN_KEYS}

    @property
    def min_gap(self) -> float | None:
        """Required smallest gap, m (None when not declared)."""
        v = self.thresholds.get("min_gap_mm")
        return None if v is None else v * 1e-3


@dataclass(frozen=True)
class Uncertainty:
    """Monte Carlo uncertainty of ``[uncertainty]``, SI inside.

    Scalars are half-widths of a uniform distribution or standard deviations of a normal
    one (``distribution``); per-axis vectors likewise per component. Sensor noise is always
    white Gaussian with the given standard deviation, drawn every sample.

    Attributes
    ----------
    distribution : {"uniform", "normal"}
    runs : int
        Monte Carlo runs.
    seed : int
        Base seed; run i draws from a seed derived from it and i.
    magnet_moment, mass, inertia : float
        Relative spreads (0.02 = 2 %) of every magnet's moment, the mass and each principal
        inertia.
    field_cooling_height : float
        Spread of the field-cooling height, m.
    superconductor_tilt : float
        Spread of each superconductor's tilt, rad.
    initial_offset, initial_rotation, initial_velocity : (3,) arrays
        Spreads of the start offset (m), rotation (rad) and velocity (m/s) per axis.
    position_noise, velocity_noise, attitude_noise, rate_noise : float
        Sensor-noise standard deviations, m, m/s, rad, rad/s.
    disturbance_force, disturbance_torque : (3,) arrays
        Spreads of a constant disturbance force (N, inertial) and torque (N·m, body).
    """

    distribution: str = "uniform"
    runs: int = 100
    seed: int = 1
    magnet_moment: float = 0.0  # relative
    field_cooling_height: float = 0.0  # m
    mass: float = 0.0  # relative
    inertia: float = 0.0  # relative, per principal axis
    superconductor_tilt: float = 0.0  # rad
    initial_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m
    initial_rotation: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad
    initial_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s
    position_noise: float = 0.0  # m
    velocity_noise: float = 0.0  # m/s
    attitude_noise: float = 0.0  # rad
    rate_noise: float = 0.0  # rad/s
    disturbance_force: np.ndarray = field(default_factory=lambda: np.zeros(3))  # N
    disturbance_torque: np.ndarray = field(default_factory=lambda: np.zeros(3))  # N·m

    @property
    def noise_std(self) -> np.ndarray:
        """Sensor-noise standard deviation of the 12 deviation states (SI)."""
        return np.r_[np.full(3, self.position_noise), np.full(3, self.velocity_noise),
                     np.full(3, self.attitude_noise), np.full(3, self.rate_noise)]


# ---------------------------------------------------------------------------- reading
def _vec3(t, key, default):
    v = t.vector(key, 3)
    return np.asarray(default, dtype=float) if v is None else v


def _check_renamed(t) -> None:
    for old, new in RENAMED_KEYS.items():
        if t.has(old):
            raise t.error(old, t.raw(old), f"is no longer a key: it was renamed to {new!r}")


def _threshold(t, key: str, duration: float | None):
    """One threshold of ``key`` in file units, checked against its range."""
    unit = REQUIREMENT_KEYS[key][1]
    if key == "max_fallbacks":
        v = float(t.integer(key, minimum=0, maximum=MAX_RUN_SAMPLES))  # at most one per step
    elif key in ("min_gain_margin_db", "min_phase_margin_deg", "min_worst_case_gain_margin_db",
                 "min_worst_case_phase_margin_deg"):
        v = t.number(key)
    elif key == "max_envelope_fraction":
        v = t.number(key, positive=True)
    else:
        v = t.number(key, nonneg=True)
    if unit == "%" and v > 100.0 and (key.startswith("min_") or key == "max_saturation_pct"):
        raise t.error(key, v, "must be <= 100")
    if key in ("min_phase_margin_deg", "min_worst_case_phase_margin_deg") and not (0.0 <= v < 180.0):
        raise t.error(key, v, "must be in [0, 180)")
    if key in ("min_disk_margin", "min_worst_case_disk_margin") and v >= 2.0:
        raise t.error(key, v, "must be < 2 (alpha of a balanced disk margin)")
    if key == "min_damping_ratio" and v > 1.0:
        raise t.error(key, v, "must be <= 1 (a damping ratio)")
    if key == "settling_time_s" and duration is not None and v > duration:
        raise t.error(key, v, f"must be <= duration_s = {duration:g}")
    return v


def _band(t, default_mm: float) -> tuple[float, float]:
    band_pct = t.number("settling_band_pct", 5.0, positive=True)
    if band_pct >= 100.0:
        raise t.error("settling_band_pct", band_pct, "must be < 100")
    return band_pct, t.number("settling_band_mm", default_mm, positive=True) * 1e-3


def read_maneuver_requirements(t) -> ManeuverRequirements:
    """Read ``[requirements.maneuver]`` (a key-tracking table of the design loader).

    Parameters
    ----------
    t : Table
        The key-tracking ``[requirements.maneuver]`` table.

    Returns
    -------
    ManeuverRequirements
    """
    _check_renamed(t)
    t.check_keys(MANEUVER_KEYS)
    band_pct, band = _band(t, 0.002)
    thresholds = {key: _threshold(t, key, None) for key in TIME_DOMAIN_KEYS if t.has(key)}
    t.finish(MANEUVER_KEYS)
    return ManeuverRequirements(settling_band_pct=band_pct, settling_band=band, thresholds=thresholds)


def read_requirements(t) -> Requirements:
    """Read ``[requirements]`` (a key-tracking table of the design loader).

    Parameters
    ----------
    t : Table
        The key-tracking ``[requirements]`` table.

    Returns
    -------
    Requirements
    """
    allowed = _SCENARIO_KEYS + tuple(REQUIREMENT_KEYS)
    _check_renamed(t)
    t.check_keys(allowed)
    controller = t.string("controller", "dlqr")
    if controller not in CONTROLLER_NAMES:
        raise t.error("controller", controller,
                      f"must be one of {', '.join(repr(c) for c in CONTROLLER_NAMES)}")
    duration = read_duration(t, "duration_s", 2.0)
    offset = _vec3(t, "initial_offset_mm", np.zeros(3)) * 1e-3
    rotation = np.deg2rad(_vec3(t, "initial_rotation_deg", np.zeros(3)))
    delay = t.integer("delay_samples", 1, minimum=0, maximum=MAX_DELAY_SAMPLES)
    band_pct, band = _band(t, 0.002)
    reference = None
    if t.has("reference_offset_mm") or t.has("reference_rotation_deg"):
        reference = np.r_[_vec3(t, "reference_offset_mm", np.zeros(3)) * 1e-3, np.zeros(3),
                          np.deg2rad(_vec3(t, "reference_rotation_deg", np.zeros(3))), np.zeros(3)]
    feedback = t.string("feedback", "state")
    if feedback not in FEEDBACK_KINDS:
        raise t.error("feedback", feedback, f"must be one of {', '.join(repr(k) for k in FEEDBACK_KINDS)}")
    thresholds = {key: _threshold(t, key, duration) for key in REQUIREMENT_KEYS if t.has(key)}
    for key in ESTIMATION_KEYS:
        if key in thresholds and feedback != "output":
            raise t.error(key, thresholds[key], "judges an estimator: it needs feedback = 'output'")
    if "max_envelope_fraction" in thresholds and controller == "nmpc":
        raise t.error("max_envelope_fraction", thresholds["max_envelope_fraction"],
                      "applies to controllers designed on the linear model, not controller = 'nmpc'")
    mt = t.table("maneuver")
    maneuver = None if mt is None else read_maneuver_requirements(mt)
    if maneuver is not None and feedback != "output":
        for key in ESTIMATION_KEYS:
            if key in maneuver.thresholds:
                raise mt.error(key, maneuver.thresholds[key], "judges an estimator: it needs "
                               "[requirements] feedback = 'output'")
    ct = t.table("capture")
    capture = None if ct is None else read_capture_requirements(ct)
    tt = t.table("trace")
    names = list(ALWAYS_JUDGED) + list(thresholds)
    if maneuver is not None:
        names += ["maneuver.pinning"] + [f"maneuver.{k}" for k in maneuver.thresholds]
    if capture is not None:
        names += ["capture.captured"] + [f"capture.{k}" for k in capture.thresholds]
    trace = {} if tt is None else read_trace(tt, tuple(names))
    t.finish(allowed)
    return Requirements(controller=controller, duration=duration, initial_offset=offset,
                        initial_rotation=rotation, delay_samples=delay, settling_band_pct=band_pct,
                        settling_band=band, thresholds=thresholds, reference=reference,
                        maneuver=maneuver, feedback=feedback, capture=capture, trace=trace)


def read_trace(t, names: tuple[str, ...]) -> dict:
    """Read ``[requirements.trace]``: ``NAME = {id = "...", rationale = "..."}`` per requirement.

    Parameters
    ----------
    t : Table
        The key-tracking ``[requirements.trace]`` table.
    names : tuple of str
        The requirements the design declares (an entry must name one of them).

    Returns
    -------
    dict of str to Trace
    """
    out = {}
    for name in list(t.data):
        if name not in names:
            t.check_keys(names)  # the one-line unknown-key error, with a near miss suggested
        entry = t.table(name, label=f"{t.label[:-1]}.{name!r}]" if "." in name else None)
        entry.check_keys(tuple(_TRACE_KEYS))
        values = {}
        for key, longest in _TRACE_KEYS.items():
            v = entry.string(key, max_chars=None)
            if v is not None and not (0 < len(v.strip()) <= longest and v.isprintable()):
                raise entry.error(key, v, f"must be printable text of 1 to {longest} characters")
            values[key] = None if v is None else v.strip()
        if values["id"] is None and values["rationale"] is None:
            raise DesignError(f"{t.where}: {t.label} {name!r} needs an id or a rationale (or both)")
        entry.finish(tuple(_TRACE_KEYS))
        out[name] = Trace(**values)
    ids = [tr.id for tr in out.values() if tr.id is not None]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise DesignError(f"{t.where}: {t.label} requirement id {dup[0]!r} is given to more than one "
                          "requirement")
    t.finish(names)
    return out


_UNCERTAINTY_KEYS = (
    "distribution", "runs", "seed", "magnet_moment_pct", "field_cooling_height_mm", "mass_pct",
    "inertia_pct", "superconductor_tilt_deg", "initial_offset_mm", "initial_rotation_deg",
    "initial_velocity_mm_s", "position_noise_mm", "velocity_noise_mm_s", "attitude_noise_deg",
    "rate_noise_deg_s", "disturbance_force_N", "disturbance_torque_N_m",
)


def read_uncertainty(t) -> Uncertainty:
    """Read ``[uncertainty]`` (a key-tracking table of the design loader).

    Parameters
    ----------
    t : Table
        The key-tracking ``[uncertainty]`` table.

    Returns
    -------
    Uncertainty
    """
    t.check_keys(_UNCERTAINTY_KEYS)
    dist = t.string("distribution", "uniform")
    if dist not in ("uniform", "normal"):
        raise t.error("distribution", dist, "must be 'uniform' or 'normal'")
    runs = t.integer("runs", 100, minimum=1, maximum=MAX_RUNS)
    seed = t.integer("seed", 1, minimum=0, maximum=MAX_SEED)

    def pct(key, limit):
        v = t.number(key, 0.0, nonneg=True)
        if v >= limit:
            raise t.error(key, v, f"must be < {limit:g}")
        return v / 100.0

    def nonneg_vec(key, scale):
        v = _vec3(t, key, np.zeros(3))
        if np.any(v < 0):
            raise t.error(key, v, "entries must be >= 0 (half-widths or standard deviations)")
        return v * scale

    deg = math.pi / 180.0
    tilt = t.number("superconductor_tilt_deg", 0.0, nonneg=True)
    if tilt >= 45.0:
        raise t.error("superconductor_tilt_deg", tilt, "must be < 45")
    out = Uncertainty(
        distribution=dist, runs=runs, seed=seed,
        magnet_moment=pct("magnet_moment_pct", 50.0),
        field_cooling_height=t.number("field_cooling_height_mm", 0.0, nonneg=True) * 1e-3,
        mass=pct("mass_pct", 50.0), inertia=pct("inertia_pct", 50.0),
        superconductor_tilt=tilt * deg,
        initial_offset=nonneg_vec("initial_offset_mm", 1e-3),
        initial_rotation=nonneg_vec("initial_rotation_deg", deg),
        initial_velocity=nonneg_vec("initial_velocity_mm_s", 1e-3),
        position_noise=t.number("position_noise_mm", 0.0, nonneg=True) * 1e-3,
        velocity_noise=t.number("velocity_noise_mm_s", 0.0, nonneg=True) * 1e-3,
        attitude_noise=t.number("attitude_noise_deg", 0.0, nonneg=True) * deg,
        rate_noise=t.number("rate_noise_deg_s", 0.0, nonneg=True) * deg,
        disturbance_force=nonneg_vec("disturbance_force_N", 1.0),
        disturbance_torque=nonneg_vec("disturbance_torque_N_m", 1.0),
    )
    t.finish(_UNCERTAINTY_KEYS)
    return out
