"""The step interface every controller presents to closed-loop verification.

A controller is built once (by :func:`fpcontrol.controllers.synthesis.synthesize` or a
builder such as ``build_mpc``), then driven sample by sample::

    ctrl.reset()
    for k in range(n):
        res = ctrl.step(x_dev, reference)   # -> StepResult
        u = res.u                            # input units (N, N·m, A, V)

``x_dev`` is the state deviation from the plant's equilibrium in the plant's state order
(SI: m, m/s, rad, rad/s); ``reference`` is the commanded deviation (same order, or None
for the origin). A failed solve never returns zeros quietly: it returns a fallback input,
sets ``fallback=True`` and carries the solver's :class:`~fpcontrol.controllers.status.SolveStatus`;
``StepResult.ok`` is the one test of success.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from ..errors import SolverStatusError, SynthesisError
from .status import SolveStatus

__all__ = ["StepResult", "Controller", "SynthesisError"]


@dataclass(frozen=True)
class StepResult:
    """What one controller step produced.

    Parameters
    ----------
    u : (m,) array
        Input to apply, in input units (N, N·m, A or V), deviation from the equilibrium
        input (zero for body force/torque actuators at an unloaded equilibrium).
    status : SolveStatus
        ``CLOSED_FORM`` for a closed-form law, else the solver's outcome mapped through
        its table (:mod:`fpcontrol.controllers.status`). When ``fallback`` is True it is
        the status of the solve that failed.
    fallback : bool
        True when ``u`` does not come from the controller's own law (e.g. an MPC whose
        solve failed and returned the LQR input instead).
    iterations : int
        Solver iterations (0 for a closed-form law).
    solve_time : float
        Wall time of the step, s.
    message : str
        The solver's own words for the outcome (``"daqp: iteration limit (exit flag -4)"``,
        ``"ipopt: Solve_Succeeded"``); empty for a closed-form law.
    info : dict
        Optional extra diagnostics (free-form; not part of the stable interface).

    Raises
    ------
    SolverStatusError
        ``status`` is not a :class:`SolveStatus` (a native code that was not mapped).
    """

    u: np.ndarray
    status: SolveStatus
    fallback: bool = False
    iterations: int = 0
    solve_time: float = 0.0
    message: str = ""
    info: dict = field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        if not isinstance(self.status, SolveStatus):
            raise SolverStatusError(
                f"StepResult status {self.status!r} is not a SolveStatus: map the solver's native "
                "code through its table in fpcontrol.controllers.status")

    @property
    def ok(self) -> bool:
        """True when ``u`` is the controller's own law from a successful solve (or a
        closed-form law): not a fallback, status solved, solved soft or closed form."""
        return self.status.ok and not self.fallback


@runtime_checkable
class Controller(Protocol):
    """Structural type of a sampled controller (LQR, LQI, MPC, NMPC)."""

    name: str
    sample_time: float

    def reset(self) -> None:
        """Forget internal state (integrators, warm starts)."""

    def step(self, x: np.ndarray, reference: np.ndarray | None = None) -> StepResult:
        """Return the input for the current state deviation ``x`` (plant state order).

        Parameters
        ----------
        x : (n,) array
            State deviation from the equilibrium, plant state order (SI).
        reference : (n,) array, optional
            Commanded deviation; None for the equilibrium.
        """
