"""The ``[target]`` and ``[orbit]`` tables: a free (or explicitly fixed) target.

Read by :mod:`fpcontrol.design.loader` into a :class:`TargetSettings`; the physics lives in
:mod:`fpcontrol.plant.twobody`. Schema (``designs/README.md`` is the reference)::

    [target]
    fixed = false                    # true: the superconductors are fixed in the lab
    mass_kg = 12.0
    inertia_kg_m2 = [0.2, 0.2, 0.2]
    position_m = [0.0, 0.0, 0.0]     # initial pose and twist, inertial (LVLH with [orbit])
    quaternion_xyzw = [0.0, 0.0, 0.0, 1.0]
    velocity_m_s = [0.0, 0.0, 0.0]
    angular_rate_rad_s = [0.0, 0.0, 0.0]   # target body axes

    [target.actuators]               # target body frame: inputs target_fx ... target_tz
    force_limit_N = [0.5, 0.5, 0.5]
    torque_limit_N_m = [0.01, 0.01, 0.01]

    [[target.superconductors]]       # target body frame
    name = "puck"
    point_m = [0.0, 0.0, 0.0]
    normal = [0.0, 0.0, 1.0]

    [[target.coils]]                 # target body frame, paper eq. (3)
    name = "coil_px"
    position_m = [0.06, 0.0, 0.005]
    direction = [0.0, 0.0, 1.0]
    turns = 200
    loop_area_m2 = 1e-3
    resistance_ohm = 4.0
    current_limit_A = 1.0            # or voltage_limit_V; neither: a constant current
    field_cooling_current_A = 0.0

    [orbit]
    mean_motion_rad_s = 0.0011       # Hill terms in the LVLH frame (x radial, y along-track)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .. import _checks
from ..errors import DesignError
from ..plant.interface import Actuator, Coil, RigidBody, Superconductor
from ._toml import Table

__all__ = ["TargetSettings", "read_target", "read_orbit"]

_AXES = ("x", "y", "z")

_TARGET_KEYS = ("fixed", "mass_kg", "inertia_kg_m2", "position_m", "quaternion_xyzw", "velocity_m_s",
                "angular_rate_rad_s", "actuators", "superconductors", "coils")
_FREE_ONLY = ("mass_kg", "inertia_kg_m2", "position_m", "quaternion_xyzw", "velocity_m_s",
              "angular_rate_rad_s", "actuators")
_COIL_KEYS = ("name", "position_m", "direction", "turns", "loop_area_m2", "resistance_ohm",
              "current_limit_A", "voltage_limit_V", "field_cooling_current_A")
_SC_KEYS = ("name", "point_m", "normal")
_ACT_KEYS = ("force_limit_N", "torque_limit_N_m")


@dataclass(frozen=True)
class TargetSettings:
    """A validated ``[target]`` table.

    Attributes
    ----------
    fixed : bool
        The superconductors stay fixed in the inertial frame (today's lab bench).
    body : RigidBody or None
        Mass and inertia of a free target.
    actuators : tuple of Actuator
        The target's force and torque inputs (target body frame), ``target_fx``...
    superconductors : tuple of Superconductor
        The target's superconductors, target body frame.
    coils : tuple of Coil
        The target's coils, target body frame.
    coil_actuators : tuple of Actuator
        Current (``i_<coil>``, A) or voltage (``v_<coil>``, V) inputs of the coils.
    initial_state : (13,) array
        The target's initial ``[r (m), v (m/s), q (xyzw), ω (rad/s, body)]``, inertial.
    """

    fixed: bool
    body: RigidBody | None = None
    actuators: tuple = ()
    superconductors: tuple = ()
    coils: tuple = ()
    coil_actuators: tuple = ()
    initial_state: np.ndarray = field(
        default_factory=lambda: np.array([0.0] * 6 + [0.0, 0.0, 0.0, 1.0] + [0.0] * 3))

    @property
    def free(self) -> bool:
        return not self.fixed


def _read_superconductor(t: Table, index: int) -> Superconductor:
    t.check_keys(_SC_KEYS)
    name = t.signal_name("name", f"superconductor{index + 1}")
    point = t.vector("point_m", 3)
    if point is None:
        raise DesignError(f"{t.where}: {t.label} point_m is required (a surface point in the target "
                          "frame, m)")
    normal = t.direction("normal")
    if normal is None:
        raise DesignError(f"{t.where}: {t.label} normal is required (unit normal toward the magnets)")
    t.finish(_SC_KEYS)
    return Superconductor(point, normal, name=name)


def _read_coil(t: Table, index: int) -> tuple[Coil, Actuator | None]:
    t.check_keys(_COIL_KEYS)
    name = t.signal_name("name", f"coil{index + 1}")
    pos = t.vector("position_m", 3)
    if pos is None:
        raise DesignError(f"{t.where}: {t.label} position_m is required (target frame, m)")
    direction = t.direction("direction")
    if direction is None:
        raise DesignError(f"{t.where}: {t.label} direction is required (the coil axis, target frame)")
    missing = [k for k in ("turns", "loop_area_m2", "resistance_ohm") if not t.has(k)]
    if missing:
        raise DesignError(f"{t.where}: {t.label} {', '.join(missing)} required (paper eq. 3: "
                          "moment = current x turns x loop area)")
    turns = t.number("turns", positive=True)
    area = t.number("loop_area_m2", positive=True)
    res = t.number("resistance_ohm", positive=True)
    i_fc = t.number("field_cooling_current_A", 0.0)
    if t.has("current_limit_A") and t.has("voltage_limit_V"):
        raise DesignError(f"{t.where}: {t.label} give current_limit_A or voltage_limit_V, not both "
                          "(the input is the coil current or its voltage)")
    coil = Coil(pos, direction, turns, area, res, field_cooling_current=i_fc, name=name)
    act = None
    if t.has("current_limit_A"):
        act = Actuator(f"i_{name}", "coil_current", t.number("current_limit_A", positive=True),
                       coil=index)
    elif t.has("voltage_limit_V"):
        act = Actuator(f"v_{name}", "coil_voltage", t.number("voltage_limit_V", positive=True),
                       coil=index)
    t.finish(_COIL_KEYS)
    return coil, act


def _read_quaternion(t: Table):
    q = t.vector("quaternion_xyzw", 4)
    if q is None:
        return np.array([0.0, 0.0, 0.0, 1.0])
    n = float(np.linalg.norm(q))
    if abs(n - 1.0) > 1e-6:
        raise t.error("quaternion_xyzw", q, f"must be a unit quaternion (norm is {n:.6g})")
    return q / n


def _prefixed(t: Table, reader, *args):
    try:
        return reader(*args)
    except DesignError as e:
        if str(e).startswith(t.where):
            raise
        raise DesignError(f"{t.where}: {t.label}: {e}") from None


def read_target(t: Table) -> tuple[TargetSettings, tuple[Table, ...]]:
    """Read and validate ``[target]`` (a key-tracking table of the loader).

    Parameters
    ----------
    t : Table
        The ``[target]`` table.

    Returns
    -------
    settings : TargetSettings
    coil_tables : tuple of Table
        Where each coil came from (for the loader's error messages).

    Raises
    ------
    DesignError
        One line naming file, key, value and what is allowed.
    """
    t.check_keys(_TARGET_KEYS)
    fixed = t.boolean("fixed", False)
    scs = tuple(_prefixed(s, _read_superconductor, s, i)
                for i, s in enumerate(t.array_of_tables("superconductors")))
    coil_tables = t.array_of_tables("coils")
    coils, coil_acts = [], []
    for i, ct in enumerate(coil_tables):
        coil, act = _prefixed(ct, _read_coil, ct, i)
        coils.append(coil)
        if act is not None:
            coil_acts.append(act)
    names = [c.name for c in coils]
    if len(set(names)) != len(names):
        raise DesignError(f"{t.where}: [[target.coils]] names {names} must be unique")
    if fixed:
        for key in _FREE_ONLY:
            if t.has(key):
                raise DesignError(
                    f"{t.where}: [target] {key} is given but fixed = true: a fixed target does not "
                    "move (remove the key, or set fixed = false for a free target)"
                )
        t.finish(_TARGET_KEYS)
        return TargetSettings(fixed=True, superconductors=scs, coils=tuple(coils),
                              coil_actuators=tuple(coil_acts)), tuple(coil_tables)
    mass = t.number("mass_kg", positive=True)
    if mass is None:
        raise DesignError(f"{t.where}: [target] mass_kg is required for a free target (kg, > 0; "
                          "or fixed = true for superconductors fixed in the lab)")
    if not t.has("inertia_kg_m2"):
        raise DesignError(f"{t.where}: [target] inertia_kg_m2 is required for a free target (3 "
                          "diagonal entries or 3x3, kg*m^2, positive definite)")
    inertia = _checks.spd_matrix(t.raw("inertia_kg_m2"), t.what("inertia_kg_m2"))
    if not scs:
        raise DesignError(f"{t.where}: a free [target] needs at least one [[target.superconductors]] "
                          "table (target body frame)")
    pos = t.vector("position_m", 3, default=np.zeros(3))
    q = _read_quaternion(t)
    vel = t.vector("velocity_m_s", 3, default=np.zeros(3))
    rate = t.vector("angular_rate_rad_s", 3, default=np.zeros(3))
    acts: list[Actuator] = []
    at = t.table("actuators")
    if at is not None:
        at.check_keys(_ACT_KEYS)
        for key, kind, prefix in (("force_limit_N", "force", "target_f"),
                                  ("torque_limit_N_m", "torque", "target_t")):
            lim = at.vector(key, 3)
            if lim is None:
                continue
            for c, value in enumerate(lim):
                if value < 0:
                    raise at.error(key, lim, "entries must be >= 0 (0 means no actuator on that axis)")
                if value > 0:
                    axis = np.zeros(3)
                    axis[c] = 1.0
                    acts.append(Actuator(f"{prefix}{_AXES[c]}", kind, float(value), axis))
        at.finish(_ACT_KEYS)
    t.finish(_TARGET_KEYS)
    return TargetSettings(
        fixed=False, body=RigidBody(mass, inertia), actuators=tuple(acts), superconductors=scs,
        coils=tuple(coils), coil_actuators=tuple(coil_acts),
        initial_state=np.r_[pos, vel, q, rate],
    ), tuple(coil_tables)


def read_orbit(t: Table) -> float:
    """Read ``[orbit]``: the mean motion of the circular reference orbit, rad/s.

    Parameters
    ----------
    t : Table
        The ``[orbit]`` table.

    Returns
    -------
    float, rad/s
    """
    t.check_keys(("mean_motion_rad_s",))
    n = t.number("mean_motion_rad_s", 0.0, nonneg=True)
    if n > 0.01:
        raise t.error("mean_motion_rad_s", n, "is out of range: a circular orbit has n <= 0.0012 "
                      "rad/s (LEO); allowed 0 to 0.01 rad/s")
    t.finish(("mean_motion_rad_s",))
    return n
