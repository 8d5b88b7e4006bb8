"""The step interface every controller presents to closed-loop verification.

A controller is built once (by :func:`fpcontrol.controllers.synthesis.synthesize` or a
builder such as ``build_mpc``), then driven sample by sample::

    ctrl.reset()
    for k in range(n):
        res = ctrl.step(x_dev, reference)   # -> StepResult
        u = res.u                            # input units (N, N·m, A, V)

``x_dev`` is the state deviation from the plant's equilibrium in the plant's state order
(SI: m, m/s, rad, rad/s); ``reference`` is the commanded deviation (same order, or None
for the origin). A failed solve never returns zeros quietly: it returns a fallback input
and sets ``fallback=True`` with the solver ``status``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import SynthesisError

__all__ = ["StepResult", "Controller", "SynthesisError", "STATUS_OK", "STATUS_FALLBACK"]

#: Status string of a controller step that needed no solver (or whose solver succeeded).
STATUS_OK = "ok"
#: Status prefix used when a controller fell back to its backup law.
STATUS_FALLBACK = "fallback"


@dataclass(frozen=True)
class StepResult:
    """What one controller step produced.

    Attributes
    ----------
    u : (m,) array
        Input to apply, in input units (N, N·m, A or V), deviation from the equilibrium
        input (zero for body force/torque actuators at an unloaded equilibrium).
    status : str
        ``"ok"`` for a closed-form law, else the solver's status (``"solved"``,
        ``"max_iter_reached"``, ``"primal_infeasible"``, ...).
    fallback : bool
        True when ``u`` does not come from the controller's own law (e.g. an MPC whose
        solve failed and returned the LQR input instead).
    iterations : int
        Solver iterations (0 for a closed-form law).
    solve_time : float
        Wall time of the step, s.
    info : dict
        Optional extra diagnostics (free-form; not part of the stable interface).
    """

    u: np.ndarray
    status: str = STATUS_OK
    fallback: bool = False
    iterations: int = 0
    solve_time: float = 0.0
    info: dict = field(default_factory=dict, compare=False, repr=False)


@runtime_checkable
class Controller(Protocol):
    """Structural type of a sampled controller (LQR, LQI, MPC, NMPC)."""

    name: str
    sample_time: float

    def reset(self) -> None:
        """Forget internal state (integrators, warm starts)."""

    def step(self, x: np.ndarray, reference: np.ndarray | None = None) -> StepResult:
        """Return the input for the current state deviation ``x`` (plant state order)."""
