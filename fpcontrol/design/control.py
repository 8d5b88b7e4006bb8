"""Controller settings read from a design file's ``[control]`` table.

Plain, validated data (SI inside) for the controller stage; no controller logic lives here.
The loader in :mod:`fpcontrol.design` calls :func:`read_control`; a bad value raises a
one-line :class:`~fpcontrol.errors.DesignError` naming file, key, value and what is allowed.
Checks that need the plant (for example a sample time too long for the fastest mode) are
made at synthesis time, with the same kind of message.

Schema (all sub-tables optional)::

    [control]
    sample_time_s = 0.001

    [control.weights]               # shared by LQR, LQI and MPC
    # either explicit diagonal weights per state / input name ...
    state = { x = 1e6, z = 1e8 }    # Q entries, 1/(state unit)^2; unnamed states get 0
    input = { fx = 400.0 }          # R entries, 1/(input unit)^2; unnamed inputs get 1/limit^2
    # ... or Bryson's rule from allowed deviations (units in the key names):
    bryson_state_max = { x_m = 1e-3, z_m = 1e-4, theta_x_rad = 0.02, vx_m_s = 0.05 }
    bryson_input_max = { fx_N = 0.05 }  # defaults to the actuator limits
    drop_states = ["theta_z"]        # remove uncontrollable / unobservable states explicitly

    [control.lqi]
    outputs = ["x", "y", "z"]        # integral action on these states
    bryson_integral_max = { x_m_s = 1e-4 }   # allowed integral of the error, (unit)*s
    integral = { x = 1e8 }           # or explicit weights

    [control.mpc]
    horizon = 20
    solver = "osqp"                  # or "daqp"
    min_gap_mm = 2.0                 # every magnet above every superconductor surface
    hard_state_constraints = false   # state limits are soft (exact penalty) unless true
    slack_weight = 1e4               # exact-penalty weight on normalized slacks
    slack_quadratic_weight = 1.0     # small quadratic slack weight (keeps the QP strictly convex)
    envelope_bounds = false          # bound states by the linear model's 5 % envelope
    max_iterations = 4000
    corridor_half_angle_deg = 20.0   # optional approach cone about corridor_axis
    corridor_axis = [0.0, 0.0, 1.0]
    corridor_apex_m = [0.0, 0.0, 0.0]

    [control.nmpc]
    horizon = 20
    solver = "rti"                   # "rti" (real-time iteration SQP) or "ipopt"
    integrator_steps = 1             # RK4 steps per sample
    max_iterations = 50
    jit = true                       # RTI stage function compiled to C (cached; default: with a C compiler)

    [control.reference]
    offset_mm = [0.0, 0.0, 1.0]      # commanded offset of the centre of mass from equilibrium
    rotation_deg = [0.0, 0.0, 0.0]

    [control.maneuver]               # a manoeuvre that a controller flies (docking approach)
    controller = "mpc"               # "lqr", "lqi", "mpc" or "nmpc"
    initial_offset_mm = [0.0, 0.0, 10.0]
    duration_s = 5.0
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import _checks
from .._limits import (
    MAX_DURATION_S,
    MAX_MPC_HORIZON,
    MAX_MPC_ITERATIONS,
    MAX_NMPC_HORIZON,
    MAX_NMPC_INTEGRATOR_STEPS,
    MAX_NMPC_ITERATIONS,
    MAX_RUN_SAMPLES,
)
from ..errors import DesignError
from ..plant.states import LINEAR_STATE_NAMES, STATE_UNIT_SUFFIX
from ._toml import listed, show

__all__ = [
    "ControlSettings",
    "WeightSettings",
    "LQISettings",
    "MPCSettings",
    "NMPCSettings",
    "ReferenceSettings",
    "ManeuverSettings",
    "read_control",
]

_STATES = LINEAR_STATE_NAMES


@dataclass(frozen=True)
class WeightSettings:
    """Quadratic weights of ``[control.weights]``, shared by LQR, LQI and MPC.

    Attributes
    ----------
    state : dict of str to float
        Explicit diagonal Q entries by linear state name, 1/(state unit)².
    input : dict of str to float
        Explicit diagonal R entries by input name, 1/(input unit)².
    bryson_state_max : dict of str to float
        Bryson's rule: allowed deviation of each named state, SI units (Q = 1/x_max²).
    bryson_input_max : dict of str to float
        Bryson's rule: allowed input by name, input units (defaults: the actuator limits).
    drop_states : tuple of str
        States removed before synthesis (decoupled, uncontrolled).
    """

    state: dict[str, float] = field(default_factory=dict)
    input: dict[str, float] = field(default_factory=dict)
    bryson_state_max: dict[str, float] = field(default_factory=dict)
    bryson_input_max: dict[str, float] = field(default_factory=dict)
    drop_states: tuple[str, ...] = ()


@dataclass(frozen=True)
class LQISettings:
    """Integral action of ``[control.lqi]``.

    Attributes
    ----------
    outputs : tuple of str
        Linear states whose error is integrated.
    integral : dict of str to float
        Explicit integrator weights by state name, 1/(state unit·s)².
    bryson_integral_max : dict of str to float
        Allowed integral of the error by state name, (state unit)·s.
    """

    outputs: tuple[str, ...] = ()
    integral: dict[str, float] = field(default_factory=dict)
    bryson_integral_max: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class MPCSettings:
    """Linear MPC of ``[control.mpc]`` on the discrete plant (OSQP or DAQP).

    Attributes
    ----------
    horizon : int
        Prediction horizon, samples.
    solver : {"osqp", "daqp"}
        QP back end.
    min_gap : float or None
        Smallest magnet-to-surface gap kept by the gap rows, m.
    hard_state_constraints : bool
        State limits are hard instead of soft (exact penalty on slacks).
    slack_weight : float
        Exact-penalty weight on the normalized slacks.
    envelope_bounds : bool
        Bound the states by the linear model's 5 % validity envelope.
    max_iterations : int
        Solver iteration limit per step.
    corridor_half_angle : float or None
        Half angle of the approach cone, rad.
    corridor_axis : (3,) array or None
        Axis of the approach cone.
    corridor_apex : (3,) array or None
        Apex of the approach cone, m.
    slack_quadratic_weight : float
        Small quadratic slack weight that keeps the QP strictly convex.
    """

    horizon: int = 20
    solver: str = "osqp"
    min_gap: float | None = None  # m
    hard_state_constraints: bool = False
    slack_weight: float = 1e4
    envelope_bounds: bool = False
    max_iterations: int = 4000
    corridor_half_angle: float | None = None  # rad
    corridor_axis: np.ndarray | None = None
    corridor_apex: np.ndarray | None = None  # m
    slack_quadratic_weight: float = 1.0


@dataclass(frozen=True)
class NMPCSettings:
    """Nonlinear MPC of ``[control.nmpc]`` on the image model (CasADi).

    Attributes
    ----------
    horizon : int
        Prediction horizon, samples.
    solver : {"rti", "ipopt"}
        Real-time-iteration SQP or a converged IPOPT solve per step.
    integrator_steps : int
        RK4 steps per sample in the prediction.
    max_iterations : int
        Iteration limit per step.
    jit : bool or None
        Compile the RTI stage function to C at the first step (cached on disk per design);
        None (the key omitted): where a C compiler exists.
    """

    horizon: int = 20
    solver: str = "rti"
    integrator_steps: int = 1
    max_iterations: int = 50
    jit: bool | None = None  # compile the RTI stage linearization to C; None: where a C compiler exists


@dataclass(frozen=True)
class ReferenceSettings:
    """Commanded pose of ``[control.reference]`` as an offset from the equilibrium.

    Attributes
    ----------
    offset : (3,) array
        Centre-of-mass offset, m.
    rotation : (3,) array
        Body-axis rotation vector, rad.
    """

    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True)
class ManeuverSettings:
    """A manoeuvre of ``[control.maneuver]`` flown in closed loop.

    Attributes
    ----------
    controller : str
        The controller that flies it (``"lqr"``, ``"lqi"``, ``"mpc"``, ``"nmpc"``).
    initial_offset : (3,) array
        Start offset of the centre of mass from the equilibrium, m.
    initial_rotation : (3,) array
        Start rotation vector from the equilibrium attitude, rad.
    duration : float
        Length of the run, s.
    """

    controller: str = "lqr"
    initial_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    initial_rotation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    duration: float = 1.0


@dataclass(frozen=True)
class ControlSettings:
    """Everything in ``[control]``; sub-settings are None when their table is absent.

    Attributes
    ----------
    sample_time : float or None
        Controller sample time, s.
    weights : WeightSettings
    lqi : LQISettings or None
    mpc : MPCSettings or None
    nmpc : NMPCSettings or None
    reference : ReferenceSettings
    maneuver : ManeuverSettings or None
    """

    sample_time: float | None = None
    weights: WeightSettings = field(default_factory=WeightSettings)
    lqi: LQISettings | None = None
    mpc: MPCSettings | None = None
    nmpc: NMPCSettings | None = None
    reference: ReferenceSettings = field(default_factory=ReferenceSettings)
    maneuver: ManeuverSettings | None = None


# ---------------------------------------------------------------------------- reading
def _name_map(t, key: str, allowed: tuple[str, ...], *, positive=True, nonneg=False) -> dict[str, float]:
    if not t.has(key):
        return {}
    raw = t.raw(key)
    if not isinstance(raw, dict):
        raise t.error(key, raw, "must be an inline table of name = number")
    out = {}
    for name, value in raw.items():
        if name not in allowed:
            raise DesignError(
                f"{t.what(key)}: unknown name {show(name, 40)} (allowed: {listed(allowed)})"
            )
        what = f"{t.what(key)}.{name}"
        if positive:
            out[name] = _checks.positive(value, what)
        elif nonneg:
            out[name] = _checks.nonnegative(value, what)
        else:
            out[name] = _checks.finite_scalar(value, what)
    return out


def _bryson_keys(names, suffix_of) -> tuple[str, ...]:
    return tuple(f"{n}_{suffix_of(n)}" for n in names)


def _strip_units(d: dict[str, float], suffix_of, names) -> dict[str, float]:
    back = {f"{n}_{suffix_of(n)}": n for n in names}
    return {back[k]: v for k, v in d.items()}


def _read_weights(t, input_names, input_units) -> WeightSettings:
    t.check_keys(("state", "input", "bryson_state_max", "bryson_input_max", "drop_states"))
    unit_of_input = dict(zip(input_names, input_units, strict=True))

    def in_suffix(n):
        return unit_of_input[n].replace("*", "_")

    state = _name_map(t, "state", _STATES, positive=False, nonneg=True)
    inputs = _name_map(t, "input", tuple(input_names))
    bs_keys = _bryson_keys(_STATES, STATE_UNIT_SUFFIX.get)
    bs = _strip_units(_name_map(t, "bryson_state_max", bs_keys), STATE_UNIT_SUFFIX.get, _STATES)
    bi_keys = _bryson_keys(input_names, in_suffix)
    bi = _strip_units(_name_map(t, "bryson_input_max", bi_keys), in_suffix, input_names)
    if state and bs:
        raise DesignError(f"{t.where}: {t.label} give either state or bryson_state_max, not both")
    drop = t.names("drop_states", _STATES, ()) or ()
    return WeightSettings(state=state, input=inputs, bryson_state_max=bs, bryson_input_max=bi,
                          drop_states=tuple(drop))


def _read_lqi(t) -> LQISettings:
    t.check_keys(("outputs", "integral", "bryson_integral_max"))
    outputs = t.names("outputs", _STATES, None)
    if not outputs:
        raise DesignError(f"{t.where}: {t.label} outputs is required: the states to integrate, e.g. [\"x\"]")
    integral = _name_map(t, "integral", _STATES)
    keys = tuple(f"{n}_{STATE_UNIT_SUFFIX[n]}_s" for n in _STATES)
    raw = _name_map(t, "bryson_integral_max", keys)
    back = {f"{n}_{STATE_UNIT_SUFFIX[n]}_s": n for n in _STATES}
    bim = {back[k]: v for k, v in raw.items()}
    for n in list(integral) + list(bim):
        if n not in outputs:
            raise DesignError(f"{t.where}: {t.label} weight on {n!r}, not in outputs {list(outputs)}")
    return LQISettings(outputs=tuple(outputs), integral=integral, bryson_integral_max=bim)


def _choice(t, key, options, default):
    v = t.string(key, default)
    if v not in options:
        raise t.error(key, v, f"must be one of {', '.join(repr(o) for o in options)}")
    return v


def _read_mpc(t) -> MPCSettings:
    keys = ("horizon", "solver", "min_gap_mm", "hard_state_constraints", "slack_weight", "envelope_bounds",
            "max_iterations", "corridor_half_angle_deg", "corridor_axis", "corridor_apex_m",
            "slack_quadratic_weight")
    t.check_keys(keys)
    horizon = t.integer("horizon", 20, minimum=1, maximum=MAX_MPC_HORIZON)
    solver = _choice(t, "solver", ("osqp", "daqp"), "osqp")
    gap = t.number("min_gap_mm", None, positive=True)
    angle = t.number("corridor_half_angle_deg", None, positive=True)
    if angle is not None and angle >= 90.0:
        raise t.error("corridor_half_angle_deg", angle, "must be < 90")
    axis = t.direction("corridor_axis")
    apex = t.vector("corridor_apex_m", 3)
    if angle is None and (axis is not None or apex is not None):
        raise DesignError(f"{t.where}: {t.label} corridor_axis/corridor_apex_m need corridor_half_angle_deg")
    return MPCSettings(
        horizon=horizon, solver=solver, min_gap=None if gap is None else gap * 1e-3,
        hard_state_constraints=t.boolean("hard_state_constraints", False),
        slack_weight=t.number("slack_weight", 1e4, positive=True),
        envelope_bounds=t.boolean("envelope_bounds", False),
        max_iterations=t.integer("max_iterations", 4000, minimum=1, maximum=MAX_MPC_ITERATIONS),
        corridor_half_angle=None if angle is None else np.deg2rad(angle),
        corridor_axis=(np.array([0.0, 0.0, 1.0]) if axis is None else axis) if angle is not None else None,
        corridor_apex=(np.zeros(3) if apex is None else apex) if angle is not None else None,
        slack_quadratic_weight=t.number("slack_quadratic_weight", 1.0, positive=True),
    )


def _read_nmpc(t) -> NMPCSettings:
    t.check_keys(("horizon", "solver", "integrator_steps", "max_iterations", "jit"))
    return NMPCSettings(
        horizon=t.integer("horizon", 20, minimum=1, maximum=MAX_NMPC_HORIZON),
        solver=_choice(t, "solver", ("rti", "ipopt"), "rti"),
        integrator_steps=t.integer("integrator_steps", 1, minimum=1, maximum=MAX_NMPC_INTEGRATOR_STEPS),
        max_iterations=t.integer("max_iterations", 50, minimum=1, maximum=MAX_NMPC_ITERATIONS),
        jit=t.boolean("jit", None),
    )


def _read_reference(t) -> ReferenceSettings:
    t.check_keys(("offset_mm", "rotation_deg"))
    off = t.vector("offset_mm", 3, default=np.zeros(3))
    rot = t.vector("rotation_deg", 3, default=np.zeros(3))
    return ReferenceSettings(offset=off * 1e-3, rotation=np.deg2rad(rot))


def _read_maneuver(t) -> ManeuverSettings:
    t.check_keys(("controller", "initial_offset_mm", "initial_rotation_deg", "duration_s"))
    return ManeuverSettings(
        controller=_choice(t, "controller", ("lqr", "lqi", "mpc", "nmpc"), "lqr"),
        initial_offset=t.vector("initial_offset_mm", 3, default=np.zeros(3)) * 1e-3,
        initial_rotation=np.deg2rad(t.vector("initial_rotation_deg", 3, default=np.zeros(3))),
        duration=read_duration(t, "duration_s", 1.0),
    )


def read_duration(t, key: str, default: float) -> float:
    """A run length in s: > 0 and at most :data:`~fpcontrol._limits.MAX_DURATION_S`.

    Parameters
    ----------
    t : Table
        The key-tracking table holding ``key``.
    key : str
    default : float
        s, when the key is absent.
    """
    v = t.number(key, default, positive=True)
    if v > MAX_DURATION_S:
        raise t.error(key, v, f"must be <= {MAX_DURATION_S:g} s (the stated maximum, designs/README.md)")
    return v


def check_run_samples(where: str, what: str, duration: float, sample_time: float | None) -> None:
    """Refuse a run of more than :data:`~fpcontrol._limits.MAX_RUN_SAMPLES` controller samples.

    Parameters
    ----------
    where : str
        The file, for the message.
    what : str
        The duration's table and key.
    duration : float
        s.
    sample_time : float or None
        s; None skips the check (the closed loop checks again with the sample time it uses).
    """
    if sample_time is None:
        return
    n = duration / sample_time
    if n > MAX_RUN_SAMPLES:
        raise DesignError(f"{where}: {what} = {duration:g} s at [control] sample_time_s = {sample_time:g} s "
                          f"is {n:.3g} samples: at most {MAX_RUN_SAMPLES} per run")


_CONTROL_KEYS = ("sample_time_s", "weights", "lqi", "mpc", "nmpc", "reference", "maneuver")


def read_control(t, input_names, input_units) -> ControlSettings:
    """Read the ``[control]`` table.

    Parameters
    ----------
    t : Table
        The key-tracking ``[control]`` table of the design loader.
    input_names : sequence of str
        The design's input names, in input order.
    input_units : sequence of str
        Their units (``N``, ``N*m``, ``A``), for the Bryson key suffixes.

    Returns
    -------
    ControlSettings
    """
    t.check_keys(_CONTROL_KEYS)
    sample_time = t.number("sample_time_s", None, positive=True)  # its range: _limits.RANGES

    def sub(key, reader, *args):
        tt = t.table(key)
        return None if tt is None else reader(tt, *args)

    weights = sub("weights", _read_weights, input_names, input_units) or WeightSettings()
    if not input_names and t.has("weights"):
        raise DesignError(f"{t.where}: [control.weights] given but the design declares no actuators")
    settings = ControlSettings(
        sample_time=sample_time,
        weights=weights,
        lqi=sub("lqi", _read_lqi),
        mpc=sub("mpc", _read_mpc),
        nmpc=sub("nmpc", _read_nmpc),
        reference=sub("reference", _read_reference) or ReferenceSettings(),
        maneuver=sub("maneuver", _read_maneuver),
    )
    if settings.maneuver is not None:
        check_run_samples(t.where, "[control.maneuver] duration_s", settings.maneuver.duration, sample_time)
        needs = {"lqi": settings.lqi, "mpc": settings.mpc, "nmpc": settings.nmpc}
        c = settings.maneuver.controller
        if c in needs and needs[c] is None:
            raise DesignError(f"{t.where}: [control.maneuver] controller = {c!r} needs a [control.{c}] table")
    return settings
