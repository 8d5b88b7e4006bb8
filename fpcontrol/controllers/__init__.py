"""Controller synthesis on the linear plant: LQR/LQI, linear MPC (OSQP, DAQP), NMPC (CasADi).

Controllers consume :class:`~fpcontrol.linearize.LinearPlant` objects and
:mod:`fpcontrol.settings` data; they never import the report stage.
"""

from .weights import Weights, weight_matrices

__all__ = ["Weights", "weight_matrices"]

# issue 4 §1/§4: step interface, LQR/LQI, synthesis of a design's controllers, export.
# (the functions lqr/lqi stay in fpcontrol.controllers.lqr: re-exporting them here would
# shadow the submodule of the same name)
from .base import Controller, StepResult, SynthesisError  # noqa: E402
from .export import ExportError, export_controllers  # noqa: E402
from .lqr import LQRController  # noqa: E402
from .synthesis import ControllerSet, synthesize  # noqa: E402

__all__ += [
    "Controller",
    "ControllerSet",
    "ExportError",
    "LQRController",
    "StepResult",
    "SynthesisError",
    "export_controllers",
    "synthesize",
]

# issue 4 §2/§3: linear MPC (OSQP, DAQP) and nonlinear MPC (CasADi)
from .mpc import LinearMPC, build_mpc  # noqa: E402
from .nmpc import NonlinearMPC, build_nmpc  # noqa: E402

__all__ += ["LinearMPC", "NonlinearMPC", "build_mpc", "build_nmpc"]
