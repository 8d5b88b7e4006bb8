"""Names and units of the states: the one vocabulary of the model, the plants and the reports.

The nonlinear state of one body has 13 entries ``[r (m), v (m/s), q (xyzw), omega (rad/s)]``;
the linear deviation state has 12 ``[δr, δv, δθ, δω]`` (``δθ`` a small body-axis rotation
vector). Weights, sensors, Bryson keys, CSV headers and report tables all use these names;
nothing else in the package spells them out.

Two free bodies (:mod:`fpcontrol.plant.twobody`) have 26 nonlinear states, the chaser's then
the target's, prefixed ``chaser_`` and ``target_``; their absolute linear plant has the 24
prefixed deviation states, and the relative plant the 12 one-body names (the chaser
relative to the target).
"""

from __future__ import annotations

__all__ = [
    "STATE_NAMES",
    "STATE_UNITS",
    "LINEAR_STATE_NAMES",
    "LINEAR_STATE_UNITS",
    "ZHU2018_STATE_NAMES",
    "ZHU2018_STATE_UNITS",
    "POSE_STATES",
    "STATE_UNIT_SUFFIX",
    "LINEAR_STATE_UNIT",
    "RATE_OF",
    "BODIES",
    "TWO_BODY_STATE_NAMES",
    "TWO_BODY_STATE_UNITS",
    "ABSOLUTE_LINEAR_STATE_NAMES",
    "ABSOLUTE_LINEAR_STATE_UNITS",
    "column_name",
]

#: Names of the 13 nonlinear states.
STATE_NAMES = (
    "x", "y", "z", "vx", "vy", "vz", "qx", "qy", "qz", "qw", "omega_x", "omega_y", "omega_z",
)
#: Units of the 13 nonlinear states, for headers and axes.
STATE_UNITS = ("m", "m", "m", "m/s", "m/s", "m/s", "1", "1", "1", "1", "rad/s", "rad/s", "rad/s")

#: Names of the 12 linear deviation states.
LINEAR_STATE_NAMES = (
    "x", "y", "z", "vx", "vy", "vz",
    "theta_x", "theta_y", "theta_z", "omega_x", "omega_y", "omega_z",
)
#: Units of the 12 linear deviation states.
LINEAR_STATE_UNITS = ("m",) * 3 + ("m/s",) * 3 + ("rad",) * 3 + ("rad/s",) * 3
#: Unit of each linear state by name.
LINEAR_STATE_UNIT = dict(zip(LINEAR_STATE_NAMES, LINEAR_STATE_UNITS, strict=True))

#: Names of the 13 states of the paper authors' linearization convention (Table II).
ZHU2018_STATE_NAMES = STATE_NAMES
#: Units of the authors' 13 states.
ZHU2018_STATE_UNITS = ("m",) * 3 + ("m/s",) * 3 + ("1",) * 4 + ("rad/s",) * 3

#: The six pose states (position and small rotation) of the linear state.
POSE_STATES = ("x", "y", "z", "theta_x", "theta_y", "theta_z")

#: Unit suffix used in design-file keys (Bryson maxima) for each linear state name.
STATE_UNIT_SUFFIX = {n: u.replace("/", "_") for n, u in LINEAR_STATE_UNIT.items()}

#: The rate state of each rotation state (a rotation and its rate decouple together).
RATE_OF = {"x": "vx", "y": "vy", "z": "vz",
           "theta_x": "omega_x", "theta_y": "omega_y", "theta_z": "omega_z"}


#: Prefixes of the two bodies' states, in state order.
BODIES = ("chaser_", "target_")
#: Names of the 26 nonlinear states of two free bodies.
TWO_BODY_STATE_NAMES = tuple(b + n for b in BODIES for n in STATE_NAMES)
#: Units of the 26 nonlinear states.
TWO_BODY_STATE_UNITS = STATE_UNITS * 2
#: Names of the 24 deviation states of the absolute two-body plant.
ABSOLUTE_LINEAR_STATE_NAMES = tuple(b + n for b in BODIES for n in LINEAR_STATE_NAMES)
#: Units of the 24 absolute deviation states.
ABSOLUTE_LINEAR_STATE_UNITS = LINEAR_STATE_UNITS * 2


def column_name(name: str, unit: str) -> str:
    """A table or CSV column: the name with its unit (``x_m``, ``vx_m_s``; ``qx`` stays).

    Parameters
    ----------
    name : str
        Signal name.
    unit : str
        Its unit (``"1"`` for dimensionless: no suffix).
    """
    return name if unit == "1" else f"{name}_{unit.replace('/', '_').replace('*', '_')}"
