"""fpcontrol: control design for docking across flux-pinned interfaces.

The pipeline, one module per stage: design file -> :mod:`fpcontrol.interface` (image model)
-> equilibrium -> linear plant -> controllers -> closed-loop verification -> reports.
"""

from __future__ import annotations

from .design import Design, load_design, loads_design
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
    "Design",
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
    "load_design",
    "loads_design",
    "moment_from_electromagnet",
    "moment_from_surface_field",
]

# issue 3: equilibrium, linear plant, modes, validity envelope
from .envelope import Envelope, validity_envelope  # noqa: E402
from .equilibrium import Equilibrium, find_equilibrium  # noqa: E402
from .errors import EquilibriumError  # noqa: E402
from .linearize import LINEAR_STATE_NAMES, LinearPlant, linearize  # noqa: E402
from .modes import ModalAnalysis, modal_analysis  # noqa: E402

__all__ += [
    "EquilibriumError",
    "Equilibrium",
    "Envelope",
    "LINEAR_STATE_NAMES",
    "LinearPlant",
    "ModalAnalysis",
    "find_equilibrium",
    "linearize",
    "modal_analysis",
    "validity_envelope",
]

# issue 4: designs in code, controller synthesis and export
from .controllers import (  # noqa: E402
    ControllerSet,
    LinearMPC,
    LQRController,
    NonlinearMPC,
    StepResult,
    SynthesisError,
    export_controllers,
    synthesize,
)

__all__ += [
    "ControllerSet",
    "LinearMPC",
    "LQRController",
    "NonlinearMPC",
    "StepResult",
    "SynthesisError",
    "export_controllers",
    "synthesize",
]
