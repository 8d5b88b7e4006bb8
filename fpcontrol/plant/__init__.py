"""The physical plant: image model, equilibrium, linear plant, modes, envelope, open-loop runs."""
from .batch import BatchGeometry, stack_interfaces
from .dipole import moment_from_electromagnet, moment_from_surface_field
from .envelope import Envelope, validity_envelope
from .equilibrium import Equilibrium, find_equilibrium
from .interface import Actuator, Coil, Interface, Magnet, RigidBody, Superconductor
from .linearization import LinearPlant, linearize
from .modes import ModalAnalysis, Mode, modal_analysis
from .simulation import EventIntegrator, Segment, Trajectory, simulate
from .states import LINEAR_STATE_NAMES, LINEAR_STATE_UNITS, STATE_NAMES, STATE_UNITS
from .twobody import TwoBody, TwoBodyEquilibrium, find_two_body_equilibrium

__all__ = [
    "Actuator", "BatchGeometry", "Coil", "Envelope", "Equilibrium", "EventIntegrator",
    "Interface", "LINEAR_STATE_NAMES", "LINEAR_STATE_UNITS", "LinearPlant", "Magnet",
    "ModalAnalysis", "Mode", "RigidBody", "STATE_NAMES", "STATE_UNITS", "Segment",
    "Superconductor", "Trajectory", "TwoBody", "TwoBodyEquilibrium", "find_equilibrium",
    "find_two_body_equilibrium", "linearize", "modal_analysis", "moment_from_electromagnet",
    "moment_from_surface_field", "simulate", "stack_interfaces", "validity_envelope",
]
