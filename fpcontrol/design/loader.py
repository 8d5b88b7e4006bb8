"""Design files: TOML in, a validated :class:`Design` out.

The schema is documented in ``designs/README.md``. Every key carries its unit in its name;
only this module converts to SI. Unknown keys, wrong types, non-finite numbers and
physically impossible values raise :class:`~fpcontrol.errors.DesignError` with one line
naming the file, the key, the value and what is allowed, for example::

    designs/cubesat.toml: [body] mass_kg = -3.0 must be > 0
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import _checks
from .._display import Display, displayed
from .._limits import (
    MAX_DESCRIPTION_CHARS,
    MAX_DESIGN_BYTES,
    MAX_MAGNETS,
    MAX_NAME_CHARS,
    MAX_NESTING,
    MAX_SUPERCONDUCTORS,
    RANGES,
)
from ..errors import DesignError
from ..plant.interface import MIN_GAP_M, Actuator, Interface, Magnet, RigidBody, Superconductor
from ..plant.sensors import Sensor, SensorSuite, check_placement
from ..plant.states import LINEAR_STATE_NAMES
from ..plant.twobody import TwoBody
from ._toml import Table
from .basin import BasinSettings, read_basin
from .capture import CaptureSettings, check_sequence, read_capture
from .control import ControlSettings, check_run_samples, read_control
from .requirements import Requirements, Uncertainty, read_requirements, read_uncertainty
from .sensors import EstimatorSettings, read_estimator, read_sensors
from .target import TargetSettings, read_orbit, read_target

__all__ = ["Design", "load_design", "loads_design", "design_from_data", "read_design_data",
           "parse_design_text", "NAME_PATTERN"]

_AXES = ("x", "y", "z")

#: What a design ``name`` may be: letters, digits, ``_``, ``-`` and ``.``, not starting with
#: a dot or a dash, at most 64 characters. The name is a label that also names the default
#: report folder ``reports/<name>/``, so it can never be a path.
NAME_PATTERN = re.compile(rf"[A-Za-z0-9_][A-Za-z0-9_.-]{{0,{MAX_NAME_CHARS - 1}}}")


@displayed
@dataclass(frozen=True)
class Design:
    """A validated design: the interface model plus what the later pipeline stages need.

    Attributes
    ----------
    name : str
        Short identifier (defaults to the file stem).
    description : str
        Free text from the file, shown in reports (escaped there).
    interface : Interface
        The nonlinear image model: the chaser over the superconductors (and coils), in the
        inertial frame for a fixed target, in the target's body frame for a free one.
    initial_state : (13,) or (26,) array
        Initial state ``[r (m), v (m/s), q (xyzw), omega (rad/s)]``; for a free target the
        chaser's then the target's, inertial (:mod:`fpcontrol.plant.twobody`).
    sample_time : float or None
        Controller sample time, s (``[control] sample_time_s``).
    sensors : SensorSuite or None
        The ``[[sensors]]`` models (or, from the legacy ``[sensors] outputs``, one ideal
        selection of linear states); ``None``: no sensors declared (all 12 states are the
        linear plant's outputs).
    estimator : EstimatorSettings
        ``[estimator]``: the tuning of the estimator flown with output feedback.
    control : ControlSettings
        Validated ``[control]`` settings (weights, LQI, MPC, NMPC, reference, manoeuvre).
    requirements : Requirements or None
        Validated ``[requirements]``: the verification scenario and thresholds; None when
        the design declares none.
    uncertainty : Uncertainty or None
        Validated ``[uncertainty]`` (Monte Carlo); None when absent.
    basin : BasinSettings or None
        Validated ``[basin]``: the capture-basin atlas; None when absent.
    source : Path or None
        The file the design was read from.
    target : TargetSettings or None
        The validated ``[target]`` table; None without one (a fixed target).
    model : Interface or TwoBody
        What the nonlinear runs integrate: the interface for a fixed target, the
        :class:`~fpcontrol.plant.twobody.TwoBody` (chaser, free target, orbit) otherwise.
        Its superconductors are field-cooled at ``[field_cooling]``: the pinned plant the
        controllers are designed on.
    capture : CaptureSettings or None
        ``[capture]`` and its ``[[sequence]]``: a capture from a distance, starting at
        ``initial_state`` with the superconductors in ``capture.thermal_states``
        (:mod:`fpcontrol.design.capture`); None without one.
    """

    name: str
    interface: Interface
    initial_state: np.ndarray
    description: str = ""
    sample_time: float | None = None
    sensors: SensorSuite | None = None
    control: ControlSettings = field(default_factory=ControlSettings)
    requirements: Requirements | None = None
    uncertainty: Uncertainty | None = None
    source: Path | None = None
    estimator: EstimatorSettings = field(default_factory=EstimatorSettings)
    target: TargetSettings | None = None
    model: Interface | TwoBody | None = None
    capture: CaptureSettings | None = None

    def __post_init__(self):
        if self.model is None:
            object.__setattr__(self, "model", self.interface)

    @property
    def feedback(self) -> str:
        """``"output"`` when ``[requirements] feedback = "output"``, else ``"state"``."""
        return self.requirements.feedback if self.requirements is not None else "state"

    @property
    def free_target(self) -> bool:
        """Whether the target is a free body (the model is a :class:`TwoBody`)."""
        return isinstance(self.model, TwoBody)

    @property
    def input_limits(self) -> np.ndarray:
        """Saturation limit of every input of the model, in its unit."""
        return self.model.input_limits
    basin: BasinSettings | None = None

    @classmethod
    def from_interface(
        cls, interface: Interface, *, name: str = "design", initial_state=None,
        sample_time: float | None = None, description: str = "",
        sensors=None, control: ControlSettings | None = None,
        requirements: Requirements | None = None, uncertainty: Uncertainty | None = None,
        estimator: EstimatorSettings | None = None,
    ) -> Design:
        """A design built in code. ``initial_state`` defaults to rest at field cooling.

        ``interface`` may be a :class:`~fpcontrol.plant.twobody.TwoBody`: the design then
        has a free target (at rest at the origin by default, the chaser at rest at its
        field-cooling pose relative to it).

        ``sensors`` is a :class:`~fpcontrol.plant.sensors.SensorSuite`, a sequence of
        :class:`~fpcontrol.plant.sensors.Sensor`, or (legacy) a sequence of linear state
        names measured ideally.
        """
        model = interface
        if isinstance(model, TwoBody):
            interface = model.interface
            n = 26
            x0 = initial_state
            if x0 is None:
                x0 = model.absolute_states(interface.field_cooled_state(),
                                           np.r_[np.zeros(6), 0.0, 0.0, 0.0, 1.0, np.zeros(3)])
        else:
            n = 13
            x0 = interface.field_cooled_state() if initial_state is None else initial_state
        x0 = _checks.vector(np.asarray(x0, dtype=float).tolist(), n, "initial_state")
        if sample_time is not None:
            sample_time = _checks.positive(sample_time, "sample_time")
        if sensors is not None and not isinstance(sensors, SensorSuite):
            items = list(sensors)
            if all(isinstance(x, Sensor) for x in items):
                sensors = SensorSuite(tuple(items))
            else:
                for x in items:
                    if x not in LINEAR_STATE_NAMES:
                        raise DesignError(f"sensor {x!r} must be one of {', '.join(LINEAR_STATE_NAMES)}")
                sensors = SensorSuite((Sensor("states", "states", states=tuple(items)),), legacy=True)
        if sensors is not None:
            for x in sensors:
                check_placement(x, interface, where=f"design {name!r}: sensor {x.name!r}")
        control = ControlSettings(sample_time=sample_time) if control is None else control
        if sample_time is None:
            sample_time = control.sample_time
        target = None
        if isinstance(model, TwoBody):
            target = TargetSettings(fixed=False, body=model.target, actuators=model.target_actuators,
                                    superconductors=interface.superconductors, coils=interface.coils,
                                    initial_state=np.asarray(x0[13:], dtype=float))
        return cls(name=name, interface=interface, initial_state=x0, description=description,
                   sample_time=sample_time, sensors=sensors, control=control,
                   requirements=requirements, uncertainty=uncertainty, target=target, model=model,
                   estimator=estimator if estimator is not None else EstimatorSettings())

    def _display(self):
        model = self.model
        body = "free target" if self.target is not None else "fixed target"
        req = self.requirements
        return Display("Design", [repr(self.name), body,
                                  f"{self.interface.n_magnets} magnet(s)",
                                  f"{self.interface.n_superconductors} superconductor(s)",
                                  f"{self.interface.n_inputs} input(s)"], [
            ("name", self.name),
            ("file", str(self.source) if self.source else "(in memory)"),
            ("model", repr(model)),
            ("sample time (s)", self.sample_time if self.sample_time is not None else "none"),
            ("requirements", "none" if req is None else "declared"),
            ("uncertainty (Monte Carlo)", "none" if self.uncertainty is None else "declared"),
            ("feedback", self.feedback),
        ])


# ---------------------------------------------------------------------------- sections
_BODY_KEYS = ("mass_kg", "inertia_kg_m2")
_MAGNET_KEYS = (
    "name", "position_m", "direction", "moment_Am2", "surface_field_T", "center_to_surface_m",
    "voltage_V", "loop_area_m2", "turns", "resistance_ohm", "current_limit_A",
)
_SC_KEYS = ("name", "point_m", "normal")
_POSE_KEYS = ("position_m", "quaternion_xyzw")
_INITIAL_KEYS = ("position_m", "quaternion_xyzw", "velocity_m_s", "angular_rate_rad_s")
_ENV_KEYS = (
    "gravity_m_s2", "translational_damping_N_s_m", "rotational_damping_N_m_s_rad",
    "external_force_N", "external_torque_N_m",
)
_ACT_KEYS = ("force_limit_N", "torque_limit_N_m")
_TOP_KEYS = (
    "name", "description", "body", "magnets", "superconductors", "field_cooling", "initial",
    "environment", "actuators", "sensors", "estimator", "control", "requirements", "uncertainty",
    "target", "orbit", "basin", "capture", "sequence",
)

def _read_inertia(t: Table, key: str = "inertia_kg_m2") -> np.ndarray:
    """A physical inertia: symmetric positive definite, principal moments in range and
    obeying the triangle inequality (no moment exceeds the sum of the other two)."""
    inertia = _checks.spd_matrix(t.raw(key), t.what(key))
    lo, hi, unit = RANGES[key]
    eig = np.linalg.eigvalsh(inertia)
    if eig.min() < lo or eig.max() > hi:
        raise t.error(key, inertia, f"is out of range: principal moments "
                                    f"{eig.min():.3g}..{eig.max():.3g} must be in [{lo:g}, {hi:g}] {unit}")
    if eig[2] > (eig[0] + eig[1]) * (1.0 + 1e-9):  # 1e-9: round-off of the eigenvalues
        raise t.error(key, inertia, f"is not a rigid body's inertia: the principal moment {eig[2]:.4g} "
                                    f"exceeds the sum of the other two ({eig[0] + eig[1]:.4g})")
    return inertia


def _read_body(t: Table) -> RigidBody:
    t.check_keys(_BODY_KEYS)
    mass = t.number("mass_kg", positive=True)
    if mass is None:
        raise DesignError(f"{t.where}: [body] mass_kg is required (kg, > 0)")
    if not t.has("inertia_kg_m2"):
        raise DesignError(f"{t.where}: [body] inertia_kg_m2 is required (3 diagonal entries or 3x3, kg*m^2)")
    inertia = _read_inertia(t)
    t.finish(_BODY_KEYS)
    return RigidBody(mass, inertia)


def _check_moment(t: Table, magnet: Magnet, keys: str) -> None:
    """The moment a surface field or a coil gives must lie in the ``moment_Am2`` range."""
    lo, hi, unit = RANGES["moment_Am2"]
    mag = float(np.linalg.norm(magnet.moment))
    if not (lo <= mag <= hi):
        raise DesignError(f"{t.where}: {t.label} {keys} give a moment of {mag:.4g} {unit}, out of "
                          f"range: it must be in [{lo:g}, {hi:g}] {unit}")


def _read_magnet(t: Table, index: int) -> tuple[Magnet, float | None]:
    t.check_keys(_MAGNET_KEYS)
    name = t.signal_name("name", f"magnet{index + 1}")
    pos = t.vector("position_m", 3)
    if pos is None:
        raise DesignError(f"{t.where}: {t.label} position_m is required (body frame, m)")
    direction = t.direction("direction")
    if direction is None:
        raise DesignError(f"{t.where}: {t.label} direction is required (body-frame moment direction)")
    given = [k for k in ("moment_Am2", "surface_field_T", "voltage_V") if t.has(k)]
    if len(given) != 1:
        raise DesignError(
            f"{t.where}: {t.label} give exactly one of moment_Am2, surface_field_T (with "
            f"center_to_surface_m) or voltage_V (with loop_area_m2, turns, resistance_ohm); got "
            f"{', '.join(given) if given else 'none'}"
        )
    current_limit = None
    if given[0] == "moment_Am2":
        mom = t.number("moment_Am2", positive=True)
        magnet = Magnet.from_moment(pos, direction, mom, name=name)
    elif given[0] == "surface_field_T":
        b0 = t.number("surface_field_T", positive=True)
        d = t.number("center_to_surface_m", positive=True)
        if d is None:
            raise DesignError(f"{t.where}: {t.label} surface_field_T needs center_to_surface_m (m, > 0)")
        magnet = Magnet.from_surface_field(pos, direction, b0, d, name=name)
        _check_moment(t, magnet, "surface_field_T and center_to_surface_m")
    else:
        v = t.number("voltage_V")
        lo, hi, unit = RANGES["voltage_V"]
        if v != 0.0:
            _checks.in_range(v, lo, hi, t.what("voltage_V"), unit)
        missing = [k for k in ("loop_area_m2", "turns", "resistance_ohm") if not t.has(k)]
        if missing:
            raise DesignError(f"{t.where}: {t.label} voltage_V needs {', '.join(missing)}")
        if v == 0.0:
            raise t.error("voltage_V", v, "must be non-zero: the coil needs a moment at field cooling")
        magnet = Magnet.from_electromagnet(
            pos, direction, v, t.number("loop_area_m2", positive=True),
            t.number("turns", positive=True), t.number("resistance_ohm", positive=True), name=name,
        )
        _check_moment(t, magnet, "voltage_V, loop_area_m2, turns and resistance_ohm")
        current_limit = t.number("current_limit_A", positive=True)
    t.finish(_MAGNET_KEYS)
    return magnet, current_limit


def _read_superconductor(t: Table, index: int) -> Superconductor:
    t.check_keys(_SC_KEYS)
    name = t.signal_name("name", f"superconductor{index + 1}")
    point = t.vector("point_m", 3)
    if point is None:
        raise DesignError(f"{t.where}: {t.label} point_m is required (a surface point, m)")
    normal = t.direction("normal")
    if normal is None:
        raise DesignError(f"{t.where}: {t.label} normal is required (unit normal toward the magnets)")
    t.finish(_SC_KEYS)
    return Superconductor(point, normal, name=name)


def _read_quaternion(t: Table):
    q = t.vector("quaternion_xyzw", 4)
    if q is None:
        return None
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 1e-6:
        raise t.error("quaternion_xyzw", q, f"must be a unit quaternion (norm is {n:.6g})")
    return q / n


def _prefixed(t: Table, reader, *args):
    """Run a reader; errors raised by in-code constructors get the file and table prefix."""
    try:
        return reader(*args)
    except DesignError as e:
        if str(e).startswith(t.where):
            raise
        raise DesignError(f"{t.where}: {t.label}: {e}") from None


def _nesting_problem(data) -> str | None:
    """The dotted path of the first value nested deeper than :data:`MAX_NESTING`, or None
    (walked without recursion, so any depth is safe)."""
    stack = [(data, "", 0)]
    while stack:
        v, path, depth = stack.pop()
        if depth > MAX_NESTING:
            return path or "[top]"
        if isinstance(v, dict):
            stack.extend((x, f"{path}.{k}" if path else str(k), depth + 1) for k, x in v.items())
        elif isinstance(v, list):
            stack.extend((x, f"{path}[{i}]", depth + 1) for i, x in enumerate(v))
    return None


def _default_name(where: str) -> str:
    """The file stem when it is a valid design name, else ``"design"``."""
    stem = Path(where).stem if where != "<string>" else "design"
    return stem if NAME_PATTERN.fullmatch(stem) else "design"


def _read(data: dict, where: str, source: Path | None = None) -> Design:
    """Validate parsed design data; ``where`` labels messages (printable), ``source`` is the
    file itself."""
    deep = _nesting_problem(data)
    if deep is not None:
        raise DesignError(f"{where}: {_checks.show(deep, 60)} is nested more than {MAX_NESTING} levels "
                          "deep (tables and arrays); no design key needs that")
    top = Table(data, "[top]", where)
    top.check_keys(_TOP_KEYS)
    name = top.string("name", _default_name(where))
    if not NAME_PATTERN.fullmatch(name):
        raise top.error("name", name, f"must be letters, digits, '_', '-' or '.' (not starting with '.' "
                                      f"or '-', at most {MAX_NAME_CHARS}): it names reports/<name>/")
    description = top.string("description", "", max_chars=MAX_DESCRIPTION_CHARS, multiline=True)
    body_t = top.table("body")
    if body_t is None:
        raise DesignError(f"{where}: [body] table is required (mass_kg, inertia_kg_m2)")
    body = _prefixed(body_t, _read_body, body_t)

    mag_tables = top.array_of_tables("magnets")
    if not mag_tables:
        raise DesignError(f"{where}: at least one [[magnets]] table is required")
    if len(mag_tables) > MAX_MAGNETS:
        raise DesignError(f"{where}: {len(mag_tables)} [[magnets]] tables: at most {MAX_MAGNETS} (the "
                          "image model evaluates magnets^2 x superconductors pairs)")
    magnets, current_limits = [], []
    for i, t in enumerate(mag_tables):
        m, lim = _prefixed(t, _read_magnet, t, i)
        magnets.append(m)
        current_limits.append(lim)
    tgt_t = top.table("target")
    target, coil_tables = (None, ()) if tgt_t is None else read_target(tgt_t)
    free = target is not None and target.free
    sc_tables = top.array_of_tables("superconductors")
    if len(sc_tables) > MAX_SUPERCONDUCTORS:  # before reading them
        raise DesignError(f"{where}: {len(sc_tables)} [[superconductors]] tables: at most "
                          f"{MAX_SUPERCONDUCTORS}")
    if free and sc_tables:
        raise DesignError(
            f"{where}: [[superconductors]] #1 point_m = {_show_vec(sc_tables[0].data.get('point_m'))} "
            "is not on the target: with a free [target] every superconductor belongs to it; "
            "declare them as [[target.superconductors]] (target body frame)"
        )
    scs = [_prefixed(t, _read_superconductor, t, i) for i, t in enumerate(sc_tables)]
    if target is not None:
        scs += list(target.superconductors)
    if not scs:
        raise DesignError(f"{where}: at least one [[superconductors]] table is required"
                          + (" ([[target.superconductors]] for a free target)" if free else ""))
    if len(scs) > MAX_SUPERCONDUCTORS:
        raise DesignError(f"{where}: {len(scs)} superconductors ([[superconductors]] and "
                          f"[[target.superconductors]]): at most {MAX_SUPERCONDUCTORS}")
    orbit_t = top.table("orbit")
    mean_motion = 0.0
    if orbit_t is not None:
        mean_motion = read_orbit(orbit_t)
        if not free:
            raise DesignError(f"{where}: [orbit] mean_motion_rad_s = {mean_motion:g} needs a free "
                              "[target] (the Hill terms act on the relative motion of two free bodies)")

    init_t = top.table("initial")
    fc_t = top.table("field_cooling")
    ipos = iq = fpos = fq = None
    ivel = np.zeros(3)
    irate = np.zeros(3)
    if init_t is not None:
        init_t.check_keys(_INITIAL_KEYS)
        ipos = init_t.vector("position_m", 3)
        iq = _read_quaternion(init_t)
        ivel = init_t.vector("velocity_m_s", 3, default=np.zeros(3))
        irate = init_t.vector("angular_rate_rad_s", 3, default=np.zeros(3))
        init_t.finish(_INITIAL_KEYS)
    if fc_t is not None:
        fc_t.check_keys(_POSE_KEYS)
        fpos = fc_t.vector("position_m", 3)
        fq = _read_quaternion(fc_t)
        fc_t.finish(_POSE_KEYS)
    if fpos is None and ipos is None:
        raise DesignError(
            f"{where}: [field_cooling] position_m or [initial] position_m is required "
            "(the field-cooling pose defaults to the initial pose)"
        )
    fpos = ipos if fpos is None else fpos
    fq = (iq if iq is not None else np.array([0.0, 0.0, 0.0, 1.0])) if fq is None else fq
    ipos = fpos if ipos is None else ipos
    iq = fq if iq is None else iq

    env = top.table("environment")
    gravity = np.zeros(3)
    ct = cr = 0.0
    fext = text = np.zeros(3)
    if env is not None:
        env.check_keys(_ENV_KEYS)
        if free:
            for key in _ENV_KEYS:
                if env.has(key):
                    raise env.error(
                        key, env.raw(key),
                        "is for superconductors fixed in the lab, not a free [target] (remove it or "
                        "set [target] fixed = true)"
                    )
        gravity = env.vector("gravity_m_s2", 3, default=np.zeros(3))
        ct = env.number("translational_damping_N_s_m", 0.0, nonneg=True)
        cr = env.number("rotational_damping_N_m_s_rad", 0.0, nonneg=True)
        fext = env.vector("external_force_N", 3, default=np.zeros(3))
        text = env.vector("external_torque_N_m", 3, default=np.zeros(3))
        env.finish(_ENV_KEYS)

    actuators: list[Actuator] = []
    act = top.table("actuators")
    if act is not None:
        act.check_keys(_ACT_KEYS)
        for key, kind, prefix in (("force_limit_N", "force", "f"), ("torque_limit_N_m", "torque", "t")):
            lim = act.vector(key, 3)
            if lim is None:
                continue
            lo, _, unit = RANGES[key]
            for c, value in enumerate(lim):
                if value < 0 or 0 < value < lo:
                    raise act.error(key, lim, f"entries must be 0 (no actuator on that axis) or >= "
                                              f"{lo:g} {unit}")
                if value > 0:
                    axis = np.zeros(3)
                    axis[c] = 1.0
                    actuators.append(Actuator(f"{prefix}{_AXES[c]}", kind, float(value), axis))
        act.finish(_ACT_KEYS)
    for j, (m, lim) in enumerate(zip(magnets, current_limits, strict=True)):
        if lim is not None:
            actuators.append(Actuator(f"i_{m.name}", "current", lim, magnet=j))
    coils = () if target is None else target.coils
    if target is not None:
        _check_names(where, magnets, coils)
        actuators += list(target.coil_actuators)
    target_actuators = [] if not free else list(target.actuators)
    all_inputs = actuators + target_actuators

    ctrl = top.table("control")
    control = ControlSettings()
    if ctrl is not None:
        control = read_control(ctrl, [a.name for a in all_inputs], [a.unit for a in all_inputs])
        if free and control.nmpc is not None:
            raise DesignError(f"{where}: [control.nmpc] is not available with a free [target]: the NMPC "
                              "predicts with the one-body model; use [control.mpc] on the relative plant")
    sample_time = control.sample_time
    estimator = read_estimator(top.table("estimator"))
    sensors = read_sensors(top, sample_time, estimator.buffer)

    req_t = top.table("requirements")
    requirements = None if req_t is None else read_requirements(req_t)
    if requirements is not None:
        check_run_samples(where, "[requirements] duration_s", requirements.duration, sample_time)
    if requirements is not None and requirements.maneuver is not None:
        if control.maneuver is None:
            raise DesignError(f"{where}: [requirements.maneuver] judges the [control.maneuver] run, "
                              "but the design declares no [control.maneuver] table")
        settle = requirements.maneuver.thresholds.get("settling_time_s")
        if settle is not None and settle > control.maneuver.duration:
            raise DesignError(f"{where}: [requirements.maneuver] settling_time_s = {settle:g} must be <= "
                              f"[control.maneuver] duration_s = {control.maneuver.duration:g}")
    unc_t = top.table("uncertainty")
    uncertainty = None if unc_t is None else read_uncertainty(unc_t)
    basin_t = top.table("basin")
    basin = None if basin_t is None else read_basin(basin_t)
    cap_t = top.table("capture")
    seq_t = top.array_of_tables("sequence")
    capture = None
    if cap_t is not None or seq_t:
        if not seq_t:
            raise DesignError(f"{where}: [capture] needs a [[sequence]] of phases (approach, cool, "
                              "capture, hold)")
        capture = read_capture(cap_t, seq_t, len(scs))
        declared = ["lqr", "dlqr"] + (["lqi", "dlqi"] if control.lqi is not None else []) \
            + (["mpc"] if control.mpc is not None else []) + (["nmpc"] if control.nmpc is not None else [])
        check_sequence(capture, declared, where=where)
    if requirements is not None and requirements.capture is not None and capture is None:
        raise DesignError(f"{where}: [requirements.capture] judges a capture sequence, but the design "
                          "declares no [capture] / [[sequence]]")
    top.finish(_TOP_KEYS)
    if requirements is not None and requirements.feedback == "output":
        if free:
            raise DesignError(f"{where}: [requirements] feedback = 'output' is flown on a fixed target "
                              "only: a free [target]'s relative sensors are not modelled yet")
        if sensors is None or sensors.legacy:
            raise DesignError(f"{where}: [requirements] feedback = 'output' needs [[sensors]] models "
                              "(kind, rate, noise): the legacy [sensors] outputs is an ideal state "
                              "selection" if sensors is not None else
                              f"{where}: [requirements] feedback = 'output' needs [[sensors]] tables")
        if uncertainty is not None:
            for key, v in (("position_noise_mm", uncertainty.position_noise),
                           ("velocity_noise_mm_s", uncertainty.velocity_noise),
                           ("attitude_noise_deg", uncertainty.attitude_noise),
                           ("rate_noise_deg_s", uncertainty.rate_noise)):
                if v > 0:
                    raise DesignError(
                        f"{where}: [uncertainty] {key} is the noise of state feedback; with "
                        "[requirements] feedback = 'output' the [[sensors]] noise is flown: remove it")

    if target is not None:
        _check_coils(where, target, coil_tables, magnets, scs,
                     ((fpos, fq, "field-cooling"), (ipos, iq, "initial")))
    try:
        interface = Interface(
            body, magnets, scs, field_cooling_position=fpos, field_cooling_quaternion=fq,
            gravity=gravity, translational_damping=ct, rotational_damping=cr,
            actuators=actuators, external_force=fext, external_torque=text, coils=coils,
        )
    except DesignError as e:
        raise DesignError(f"{where}: {e}") from None
    gaps = interface.gaps(ipos, iq)
    for i, m in enumerate(magnets):
        for k, s in enumerate(scs):
            if gaps[i, k] <= MIN_GAP_M:
                raise DesignError(
                    f"{where}: [initial] pose puts magnet {m.name!r} {gaps[i, k] * 1e3:.3g} mm from "
                    f"superconductor {s.name!r}: it must be in front of the surface"
                )
    if sensors is not None:
        for i, x in enumerate(sensors):
            check_placement(x, interface, where=f'{where}: [[sensors]] #{i + 1} "{x.name}"')
    x0 = np.concatenate([ipos, ivel, iq, irate])
    with np.errstate(all="ignore"):
        F, T = interface.wrench(ipos, iq)
    if not (np.all(np.isfinite(F)) and np.all(np.isfinite(T))):
        raise DesignError(
            f"{where}: the image force at the initial pose is not finite: magnets, moments or gaps are "
            "out of the range of the dipole model"
        )
    model = interface
    if free:
        try:
            model = TwoBody(interface, target.body, target_actuators=target_actuators,
                            mean_motion=mean_motion)
        except DesignError as e:
            raise DesignError(f"{where}: {e}") from None
        # [initial] is the chaser relative to the target (target frame); [target] is inertial
        x0 = model.absolute_states(x0, target.initial_state)
    if capture is not None:
        from ..plant.thermal import CoolingGuard

        cp = capture.cool_phase
        pos = interface.fc_position if cp.cooling_position is None else cp.cooling_position
        key = "cooling_position_m" if cp.cooling_position is not None else "([field_cooling] position_m)"
        CoolingGuard(position=pos, quaternion=interface.fc_quaternion,
                     where=f"{cp.where} {key}").check_against(interface)
    return Design(
        name=name, description=description, interface=interface, initial_state=x0,
        sample_time=sample_time, sensors=sensors, control=control,
        requirements=requirements, uncertainty=uncertainty,
        source=source if source is not None else (None if where == "<string>" else Path(where)),
        estimator=estimator, target=target, model=model, basin=basin, capture=capture,
    )


def _show_vec(v) -> str:
    from ._toml import show

    return show(v)


def _check_names(where: str, magnets, coils) -> None:
    mnames = {m.name for m in magnets}
    for c in coils:
        if c.name in mnames:
            raise DesignError(f"{where}: [[target.coils]] name = {c.name!r} is also a magnet's name: coil "
                              "and magnet names must differ (their inputs are i_<name>)")


def _check_coils(where: str, target: TargetSettings, coil_tables, magnets, scs, poses) -> None:
    """Coils in front of every superconductor and away from every magnet, with the key."""
    from ..plant.rotations import rotation_matrix

    for coil, t in zip(target.coils, coil_tables, strict=True):
        key = f"{where}: {t.label} position_m = {_show_vec(coil.position)}"
        for s in scs:
            gap = float((coil.position - s.point) @ s.normal)
            if gap <= MIN_GAP_M:
                raise DesignError(
                    f"{key} is {-gap * 1e3:.3g} mm behind the surface of superconductor {s.name!r} "
                    f"(inside it): a coil must be in front of every superconductor surface (on the "
                    f"side its normal points to, by more than {MIN_GAP_M * 1e3:g} mm)"
                )
        for pos, q, label in poses:
            R = rotation_matrix(q)
            for m in magnets:
                p = pos + R @ m.position
                dist = float(np.linalg.norm(p - coil.position))
                if dist <= MIN_GAP_M:
                    raise DesignError(
                        f"{key} coincides with magnet {m.name!r} at the {label} pose ({dist * 1e3:.3g} "
                        f"mm apart): a coil and a magnet must be more than {MIN_GAP_M * 1e3:g} mm apart"
                    )


def parse_design_text(text: str, *, where: str = "<string>") -> dict:
    """The TOML document of a design, checked for size and nesting (not yet validated).

    Parameters
    ----------
    text : str
        The TOML document.
    where : str
        Label of the source in error messages (a file name).

    Returns
    -------
    dict
        What :func:`tomllib.loads` returns.

    Raises
    ------
    DesignError
        Too long, not TOML, or nested too deeply (one line).
    """
    where = _checks.printable(str(where))
    if len(text) > MAX_DESIGN_BYTES:
        raise DesignError(f"{where}: {len(text)} characters: a design file is at most "
                          f"{MAX_DESIGN_BYTES} bytes")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise DesignError(f"{where}: invalid TOML: {_checks.show(str(e), 160)[1:-1]}") from None
    except RecursionError:
        raise DesignError(f"{where}: invalid design: arrays or tables nested too deeply to read "
                          f"(at most {MAX_NESTING} levels)") from None
    deep = _nesting_problem(data)
    if deep is not None:
        raise DesignError(f"{where}: {_checks.show(deep, 60)} is nested more than {MAX_NESTING} levels "
                          "deep (tables and arrays); no design key needs that")
    return data


def read_design_data(path) -> dict:
    """The TOML document of a design file: read, size, UTF-8, TOML and nesting checked.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    dict

    Raises
    ------
    DesignError
        One line naming the file.
    """
    p = Path(path)
    label = _checks.printable(str(p))
    try:
        if p.is_file() and p.stat().st_size > MAX_DESIGN_BYTES:
            raise DesignError(f"{label}: {p.stat().st_size} bytes: a design file is at most "
                              f"{MAX_DESIGN_BYTES} bytes")
        raw = p.read_bytes()
    except FileNotFoundError:
        raise DesignError(f"{label}: no such design file") from None
    except IsADirectoryError:
        raise DesignError(f"{label}: is a directory, not a design file") from None
    except OSError as e:
        raise DesignError(f"{label}: cannot read design file ({e.strerror or e})") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise DesignError(f"{label}: design file is not UTF-8 text") from None
    return parse_design_text(text, where=str(p))


def loads_design(text: str, *, where: str = "<string>") -> Design:
    """Read a design from TOML text.

    Parameters
    ----------
    text : str
        The TOML document.
    where : str
        Label of the source in error messages (a file name).

    Returns
    -------
    Design

    Raises
    ------
    DesignError
        One line naming the source, the key, the value and what is allowed.
    """
    return _read(parse_design_text(text, where=where), _checks.printable(str(where)))


def load_design(path) -> Design:
    """Read and validate a design file.

    Parameters
    ----------
    path : str or Path
        A TOML design file (schema: ``designs/README.md``).

    Returns
    -------
    Design

    Raises
    ------
    DesignError
        One line naming the file, the key, the value and what is allowed.
    """
    return _read(read_design_data(path), _checks.printable(str(Path(path))), source=Path(path))


def design_from_data(data: dict, *, where: str = "<string>") -> Design:
    """Read a design from already-parsed TOML data (a dict, e.g. a sweep's modified file).

    Parameters
    ----------
    data : dict
        What :func:`tomllib.loads` returns for a design file.
    where : str
        Labels error messages (the file it came from).

    Returns
    -------
    Design

    Raises
    ------
    DesignError
    """
    where = _checks.printable(str(where))
    if not isinstance(data, dict):
        raise DesignError(f"{where}: design data must be a table, got {type(data).__name__}")
    return _read(data, where)
