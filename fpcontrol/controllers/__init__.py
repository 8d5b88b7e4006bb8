"""Controllers on the linear plant: LQR/LQI, linear MPC (DAQP, OSQP), nonlinear MPC (CasADi)."""
from .base import Controller, StepResult
from .export import export_c, export_controllers, load_c_controller, load_controllers
from .lqr import LQRController
from .mpc import LinearMPC, MPCProblem, build_mpc
from .nmpc import NMPCProblem, NonlinearMPC, build_nmpc
from .status import SolveStatus
from .synthesis import ControllerSet, synthesize
from .weights import Weights, weight_matrices

__all__ = ["Controller", "ControllerSet", "LQRController", "LinearMPC", "MPCProblem", "NMPCProblem",
           "NonlinearMPC", "SolveStatus", "StepResult", "Weights", "build_mpc", "build_nmpc",
           "export_c", "export_controllers", "load_c_controller", "load_controllers", "synthesize",
           "weight_matrices"]
