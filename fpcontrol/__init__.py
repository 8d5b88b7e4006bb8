"""fpcontrol: control design for docking across flux-pinned interfaces.

The pipeline, one module per stage: design file -> :mod:`fpcontrol.interface` (image model)
-> equilibrium -> linear plant -> controllers -> closed-loop verification -> reports.
"""

from __future__ import annotations

from .dipole import moment_from_electromagnet, moment_from_surface_field
from .errors import DesignError, FPControlError, ModelError, SimulationError
from .interface import (
    STATE_NAMES,
    STATE_UNITS,
    Actuator,
    Interface,
    Magnet,
    RigidBody,
    Superconductor,
)

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "Actuator",
    "DesignError",
    "FPControlError",
    "Interface",
    "Magnet",
    "ModelError",
    "RigidBody",
    "STATE_NAMES",
    "STATE_UNITS",
    "SimulationError",
    "Superconductor",
    "moment_from_electromagnet",
    "moment_from_surface_field",
]
