"""Controller synthesis on the linear plant: LQR/LQI, linear MPC (OSQP, DAQP), NMPC (CasADi).

Controllers consume :class:`~fpcontrol.linearize.LinearPlant` objects and
:mod:`fpcontrol.settings` data; they never import the report stage.
"""

from .weights import Weights, weight_matrices

__all__ = ["Weights", "weight_matrices"]
