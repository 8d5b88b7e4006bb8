"""The physical plant: image model, equilibrium, linear plant, modes, envelope, open-loop runs."""
from .dipole import moment_from_electromagnet, moment_from_surface_field
from .envelope import Envelope, validity_envelope
from .equilibrium import Equilibrium, find_equilibrium
from .interface import Actuator, Interface, Magnet, RigidBody, Superconductor, stack_interfaces
from .linearization import LinearPlant, linearize
from .modes import ModalAnalysis, Mode, modal_analysis
from .simulation import Trajectory, simulate
from .states import LINEAR_STATE_NAMES, LINEAR_STATE_UNITS, STATE_NAMES, STATE_UNITS

__all__ = [
    "Actuator", "Envelope", "Equilibrium", "Interface", "LINEAR_STATE_NAMES", "LINEAR_STATE_UNITS",
    "LinearPlant", "Magnet", "ModalAnalysis", "Mode", "RigidBody", "STATE_NAMES", "STATE_UNITS",
    "Superconductor", "Trajectory", "find_equilibrium", "linearize", "modal_analysis",
    "moment_from_electromagnet", "moment_from_surface_field", "simulate", "stack_interfaces",
    "validity_envelope",
]
