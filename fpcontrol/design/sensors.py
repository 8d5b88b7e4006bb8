"""The ``[[sensors]]`` and ``[estimator]`` tables of a design file.

Sensors (one ``[[sensors]]`` table each; units in every key, SI inside)::

    [[sensors]]
    name = "pose"                    # unique; outputs are pose_x ... pose_theta_z
    kind = "pose"                    # pose | gyro | accelerometer | hall | magnetometer
    rate_hz = 20.0                   # default: the control rate; must divide it by a whole number
    latency_s = 0.05                 # capture to delivery, a whole number of control samples
    position_noise_mm = 0.1          # 1-sigma per sample (pose: position and attitude parts)
    attitude_noise_deg = 0.1
    dropout_pct = 1.0                # measurements lost at random
    outages_s = [[3.0, 3.5]]         # no measurement captured in these windows

    [[sensors]]
    name = "gyro"
    kind = "gyro"
    noise_density_deg_s_rt_hz = 0.005   # or noise_deg_s (1-sigma per sample)
    bias_deg_s = 0.05                # 1-sigma turn-on bias (drawn per Monte Carlo run)
    bias_walk_deg_s_rt_s = 0.001     # bias random walk
    quantization_deg_s = 0.001

    [[sensors]]
    name = "hall_ne"
    kind = "hall"                    # one field component; "magnetometer": all three
    position_m = [0.04, 0.02, 0.002] # target frame (mount = "target", default) or body frame
    axis = [0.0, 0.0, 1.0]
    noise_uT = 5.0
    bias_uT = 200.0

The legacy ``[sensors] outputs = ["x", ...]`` table (a state selection, TOML cannot hold it
beside ``[[sensors]]``) still reads: one ideal ``"states"`` sensor measuring those states,
used for the detectability check of state feedback only.

The estimator (``[estimator]``, optional: defaults below)::

    [estimator]
    kind = "ekf"                     # multiplicative EKF on the image model
    force_noise_N_rt_hz = 1e-3       # process noise: white force and torque densities
    torque_noise_N_m_rt_hz = 1e-5
    initial_position_mm = 1.0        # 1-sigma of the initial estimate (it starts at the equilibrium)
    initial_velocity_mm_s = 1.0
    initial_attitude_deg = 1.0
    initial_rate_deg_s = 0.5
    disturbance_force_N = 0.0        # > 0: estimate a constant force (1-sigma prior) ...
    disturbance_torque_N_m = 0.0     # ... and torque, body frame
    buffer_s = 0.5                   # horizon of the delayed-measurement buffer
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import DesignError
from ..plant.sensors import SENSOR_KINDS, Sensor, SensorSuite
from ..plant.states import LINEAR_STATE_NAMES

__all__ = ["EstimatorSettings", "read_sensors", "read_estimator", "SENSOR_KEYS", "ESTIMATOR_KEYS"]

_COMMON = ("name", "kind", "rate_hz", "latency_s", "dropout_pct", "outages_s")
_FIELD = ("position_m", "mount")
#: Per kind: (noise key, density key or None, bias, bias walk, quantization, extra keys);
#: scale to SI of the file unit.
_RATE_KEYS = {
    "gyro": ("deg_s", math.pi / 180.0),
    "accelerometer": ("mm_s2", 1e-3),
    "hall": ("uT", 1e-6),
    "magnetometer": ("uT", 1e-6),
}
_POSE_KEYS = ("position_noise_mm", "attitude_noise_deg", "position_bias_mm", "attitude_bias_deg",
              "position_bias_walk_mm_rt_s", "attitude_bias_walk_deg_rt_s",
              "position_quantization_mm", "attitude_quantization_deg")


def _rate_keys(unit: str) -> tuple[str, ...]:
    return (f"noise_{unit}", f"noise_density_{unit}_rt_hz", f"bias_{unit}", f"bias_walk_{unit}_rt_s",
            f"quantization_{unit}")


#: Allowed keys per sensor kind.
SENSOR_KEYS = {
    "pose": _COMMON + _POSE_KEYS,
    "gyro": _COMMON + _rate_keys("deg_s"),
    "accelerometer": _COMMON + _rate_keys("mm_s2"),
    "hall": _COMMON + _FIELD + ("axis",) + _rate_keys("uT"),
    "magnetometer": _COMMON + _FIELD + _rate_keys("uT"),
}
#: Keys of ``[estimator]``.
ESTIMATOR_KEYS = ("kind", "force_noise_N_rt_hz", "torque_noise_N_m_rt_hz", "initial_position_mm",
                  "initial_velocity_mm_s", "initial_attitude_deg", "initial_rate_deg_s",
                  "disturbance_force_N", "disturbance_torque_N_m", "buffer_s")
#: Estimator kinds.
ESTIMATOR_KINDS = ("ekf",)


@dataclass(frozen=True)
class EstimatorSettings:
    """``[estimator]``: the multiplicative EKF's tuning (SI inside).

    Attributes
    ----------
    kind : str
        ``"ekf"``.
    force_noise : float, N/√Hz
        White random force density on the centre of mass (process noise).
    torque_noise : float, N·m/√Hz
        White random torque density (body).
    initial_std : (12,) array
        1-sigma of the initial estimate per linear state (m, m/s, rad, rad/s).
    disturbance_force : float, N
        1-sigma prior of a constant force estimated as a state (0: none).
    disturbance_torque : float, N·m
        1-sigma prior of a constant body torque estimated as a state (0: none).
    buffer : float, s
        Longest latency the delayed-measurement buffer holds.
    """

    kind: str = "ekf"
    force_noise: float = 1e-3
    torque_noise: float = 1e-5
    initial_std: np.ndarray = None
    disturbance_force: float = 0.0
    disturbance_torque: float = 0.0
    buffer: float = 0.5

    def __post_init__(self):
        if self.initial_std is None:
            object.__setattr__(self, "initial_std", np.r_[np.full(3, 1e-3), np.full(3, 1e-3),
                                                          np.full(3, math.radians(1.0)),
                                                          np.full(3, math.radians(0.5))])
        v = np.asarray(self.initial_std, dtype=float).reshape(12)
        if not np.all(np.isfinite(v)) or np.any(v <= 0):
            raise DesignError(f"[estimator] initial standard deviations {v.tolist()} must be finite and > 0")
        object.__setattr__(self, "initial_std", v)
        for name in ("force_noise", "torque_noise", "buffer"):
            x = getattr(self, name)
            if not (math.isfinite(x) and x > 0):
                raise DesignError(f"[estimator] {name} = {x!r} must be finite and > 0")

    @property
    def estimates_disturbance(self) -> bool:
        return self.disturbance_force > 0 or self.disturbance_torque > 0


def _period(t, dt, rate_key="rate_hz"):
    rate = t.number(rate_key, positive=True)
    if rate is None:
        return 1
    ctrl = 1.0 / dt
    if rate > ctrl * (1 + 1e-9):
        raise t.error(rate_key, rate, f"is faster than the control rate {ctrl:g} Hz (1/[control] "
                      "sample_time_s): the estimator takes measurements at control samples, declare "
                      f"rate_hz = {ctrl:g} (the latest sample of a faster sensor)")
    k = ctrl / rate
    if abs(k - round(k)) > 1e-9 * k:
        ok = ", ".join(f"{ctrl / j:.4g}" for j in range(1, 7))
        raise t.error(rate_key, rate, f"must be the control rate {ctrl:g} Hz divided by a whole number "
                      f"({ok}, ...): measurements are taken at control samples")
    return int(round(k))


def _samples(t, key, dt, default=0.0):
    v = t.number(key, default, nonneg=True)
    k = v / dt
    if abs(k - round(k)) > 1e-9 * max(1.0, k):
        raise t.error(key, v, f"must be a whole number of control samples ({dt:g} s each)")
    return int(round(k))


def _noise(t, unit, scale, rate_samples_hz):
    std_key, dens_key = f"noise_{unit}", f"noise_density_{unit}_rt_hz"
    given = [k for k in (std_key, dens_key) if t.has(k)]
    if len(given) != 1:
        raise DesignError(f"{t.where}: {t.label} give exactly one of {std_key} (1-sigma per sample) or "
                          f"{dens_key} (white-noise density); got {', '.join(given) or 'none'}")
    if given[0] == std_key:
        v = t.number(std_key)
        if not v > 0:
            raise t.error(std_key, v, "must be > 0 (an estimator needs every measurement's noise)")
        return v * scale
    v = t.number(dens_key)
    if not v > 0:
        raise t.error(dens_key, v, "must be > 0 (an estimator needs every measurement's noise)")
    return v * scale * math.sqrt(rate_samples_hz)  # sigma per sample = density * sqrt(rate)


def _read_sensor(t, index: int, dt: float, buffer: float) -> Sensor:
    kind = t.string("kind")
    if kind is None:
        raise DesignError(f"{t.where}: {t.label} kind is required ({', '.join(SENSOR_KEYS)})")
    if kind not in SENSOR_KEYS:
        raise t.error("kind", kind, f"must be one of {', '.join(repr(k) for k in SENSOR_KEYS)}")
    allowed = SENSOR_KEYS[kind]
    t.check_keys(allowed)
    name = t.signal_name("name")
    if name is None:
        raise DesignError(f"{t.where}: {t.label} name is required (a label for the sensor's outputs)")
    if not name.replace("_", "").isalnum() or not name[0].isalpha():
        raise t.error("name", name, "must be letters, digits and underscores, starting with a letter")
    period = _period(t, dt)
    rate = 1.0 / (period * dt)
    latency = _samples(t, "latency_s", dt)
    if latency * dt > buffer * (1 + 1e-12):
        raise t.error("latency_s", latency * dt, f"is longer than [estimator] buffer_s = {buffer:g}, the "
                      "horizon of the estimator's delayed-measurement buffer")
    dropout = t.number("dropout_pct", 0.0, nonneg=True)
    if dropout >= 100.0:
        raise t.error("dropout_pct", dropout, "must be < 100")
    outages = []
    if t.has("outages_s"):
        raw = t.raw("outages_s")
        ok = isinstance(raw, list) and all(
            isinstance(w, list) and len(w) == 2 and all(isinstance(v, int | float) and not isinstance(v, bool)
                                                        and math.isfinite(v) for v in w) and w[0] < w[1]
            for w in raw)
        if not ok:
            raise t.error("outages_s", raw, "must be a list of [start, end] windows in s with start < end")
        outages = [(float(a), float(b)) for a, b in raw]
    kw = dict(name=name, kind=kind, period_samples=period, latency_samples=latency,
              dropout=dropout / 100.0, outages=tuple(outages))
    deg, mm = math.pi / 180.0, 1e-3
    if kind == "pose":
        pn = t.number("position_noise_mm")
        an = t.number("attitude_noise_deg")
        for key, v in (("position_noise_mm", pn), ("attitude_noise_deg", an)):
            if v is None:
                raise DesignError(f"{t.where}: {t.label} {key} is required (1-sigma per sample, > 0)")
            if not v > 0:
                raise t.error(key, v, "must be > 0 (an estimator needs every measurement's noise)")

        def pair(kp, ka, sp, sa):
            return np.r_[np.full(3, t.number(kp, 0.0, nonneg=True) * sp),
                         np.full(3, t.number(ka, 0.0, nonneg=True) * sa)]

        kw.update(noise_std=np.r_[np.full(3, pn * mm), np.full(3, an * deg)],
                  bias_std=pair("position_bias_mm", "attitude_bias_deg", mm, deg),
                  bias_walk=pair("position_bias_walk_mm_rt_s", "attitude_bias_walk_deg_rt_s", mm, deg),
                  quantization=pair("position_quantization_mm", "attitude_quantization_deg", mm, deg))
    else:
        unit, scale = _RATE_KEYS[kind]
        kw.update(noise_std=_noise(t, unit, scale, rate),
                  bias_std=t.number(f"bias_{unit}", 0.0, nonneg=True) * scale,
                  bias_walk=t.number(f"bias_walk_{unit}_rt_s", 0.0, nonneg=True) * scale,
                  quantization=t.number(f"quantization_{unit}", 0.0, nonneg=True) * scale)
        if kind in ("hall", "magnetometer"):
            pos = t.vector("position_m", 3)
            if pos is None:
                raise DesignError(f"{t.where}: {t.label} position_m is required (where the probe is, m)")
            mount = t.string("mount", "target")
            if mount not in ("target", "chaser"):
                raise t.error("mount", mount, "must be 'target' or 'chaser'")
            kw.update(position=pos, mount=mount)
            if kind == "hall":
                kw["axis"] = t.direction("axis", [0.0, 0.0, 1.0])
    t.finish(allowed)
    try:
        return Sensor(**kw)
    except DesignError as e:
        raise DesignError(f"{t.where}: {t.label}: {e}") from None


def read_sensors(top, dt: float | None, buffer: float) -> SensorSuite | None:
    """``[[sensors]]`` (or the legacy ``[sensors] outputs``) of the top-level table.

    Parameters
    ----------
    top : Table
        The design file's top-level key-tracking table.
    dt : float or None, s
        The control sample time (sensor rates and latencies count in its samples).
    buffer : float, s
        ``[estimator] buffer_s``.
    """
    if not top.has("sensors"):
        return None
    raw = top.data["sensors"]
    if isinstance(raw, dict):  # the legacy state selection
        t = top.table("sensors")
        t.check_keys(("outputs",))
        states = t.names("outputs", LINEAR_STATE_NAMES)
        t.finish(("outputs",))
        if states is None:
            return None
        if not states:
            raise t.error("outputs", [], "must name at least one state")
        return SensorSuite((Sensor("states", "states", states=states),), legacy=True)
    tables = top.array_of_tables("sensors")
    if not tables:  # `sensors = []`: no sensor to build a filter from (make fuzz, case 28540)
        raise DesignError(f"{top.where}: sensors = [] declares no sensor: give at least one [[sensors]] "
                          "table, or remove the key")
    if dt is None:
        raise DesignError(f"{top.where}: [[sensors]] needs [control] sample_time_s: sensor rates and "
                          "latencies count in control samples")
    sensors = [_read_sensor(t, i, dt, buffer) for i, t in enumerate(tables)]
    names = [s.name for s in sensors]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise DesignError(f"{top.where}: [[sensors]] #{i + 1} name = {n!r} is already used by sensor "
                              f"#{names.index(n) + 1}: names must be unique")
    return SensorSuite(tuple(sensors))


def read_estimator(t) -> EstimatorSettings:
    """``[estimator]`` (a key-tracking table of the design loader), or the defaults.

    Parameters
    ----------
    t : Table or None
        The key-tracking ``[estimator]`` table; None when the file has none.

    Returns
    -------
    EstimatorSettings
    """
    if t is None:
        return EstimatorSettings()
    t.check_keys(ESTIMATOR_KEYS)
    kind = t.string("kind", "ekf")
    if kind not in ESTIMATOR_KINDS:
        raise t.error("kind", kind, f"must be one of {', '.join(repr(k) for k in ESTIMATOR_KINDS)}")
    deg = math.pi / 180.0
    d = EstimatorSettings()

    def pos(key, default, scale=1.0):
        return t.number(key, default / scale, positive=True) * scale

    std = np.r_[np.full(3, pos("initial_position_mm", d.initial_std[0], 1e-3)),
                np.full(3, pos("initial_velocity_mm_s", d.initial_std[3], 1e-3)),
                np.full(3, pos("initial_attitude_deg", d.initial_std[6], deg)),
                np.full(3, pos("initial_rate_deg_s", d.initial_std[9], deg))]
    out = EstimatorSettings(
        kind=kind, force_noise=pos("force_noise_N_rt_hz", d.force_noise),
        torque_noise=pos("torque_noise_N_m_rt_hz", d.torque_noise), initial_std=std,
        disturbance_force=t.number("disturbance_force_N", 0.0, nonneg=True),
        disturbance_torque=t.number("disturbance_torque_N_m", 0.0, nonneg=True),
        buffer=pos("buffer_s", d.buffer))
    t.finish(ESTIMATOR_KEYS)
    return out


def kinds() -> tuple[str, ...]:
    """Sensor kinds a design file may declare (the ideal ``"states"`` kind is legacy only)."""
    return tuple(k for k in SENSOR_KINDS if k != "states")
