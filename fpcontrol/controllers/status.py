"""One status vocabulary for every controller step and every solver back end.

Each back end reports its outcome in its own words: OSQP an enum, DAQP an integer exit
flag, IPOPT (through CasADi) a string, CasADi's qrqp another string. Each has ONE table
here that maps its native codes into :class:`SolveStatus`; nothing else in fpcontrol reads
a native code or compares a status by its wording. A native code missing from its table is
an error (:class:`~fpcontrol.errors.SolverStatusError`), never a silent success or failure:
a new solver version with a new code must be added here, with its meaning.

A solve's outcome travels as a :class:`SolverResult` (status, native message, iterations,
solution); a controller step's as a :class:`~fpcontrol.controllers.base.StepResult` whose
``ok`` is the only test of success anywhere else.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from ..errors import SolverStatusError

__all__ = [
    "SolveStatus",
    "SolverResult",
    "resolve_status",
    "OSQP_STATUS",
    "DAQP_STATUS",
    "IPOPT_STATUS",
    "QRQP_STATUS",
    "STATUS_TABLES",
    "SolverStatusError",
]


class SolveStatus(str, Enum):  # noqa: UP042 - str mixin: JSON-friendly values, like RunStatus
    """Outcome of one controller step or one solve.

    Members
    -------
    SOLVED
        The solver met its optimality tolerances.
    SOLVED_SOFT
        Solved after the solver itself relaxed constraints it was given as hard (DAQP's
        soft optimum). The controller's own soft rows (exact-penalty slacks) being active
        is still ``SOLVED``: that is the optimum of the problem as posed.
    CLOSED_FORM
        No solver ran: a closed-form law (LQR, LQI) produced the input.
    ITERATION_LIMIT
        Stopped by its iteration (or time) budget before meeting its tolerances, including
        OSQP's "solved inaccurate" (met only the relaxed tolerances at the budget).
    INFEASIBLE
        The constraints admit no solution (primal infeasibility certificate).
    NUMERICAL_FAILURE
        Cycling, a failed search direction or restoration, non-finite values, a problem the
        solver judged non-convex or unbounded (numerically: every QP posed here is strictly
        convex), or an internal error.
    NOT_RUN
        No solve took place (set up only, interrupted, or invalid input or options).
    """

    SOLVED = "solved"
    SOLVED_SOFT = "solved_soft"
    CLOSED_FORM = "closed_form"
    ITERATION_LIMIT = "iteration_limit"
    INFEASIBLE = "infeasible"
    NUMERICAL_FAILURE = "numerical_failure"
    NOT_RUN = "not_run"

    @property
    def ok(self) -> bool:
        """True when the result is a usable solution (solved, solved soft, closed form)."""
        return self._ok


for _member in SolveStatus:  # set once: ``ok`` runs several times per controller step
    _member._ok = _member in (SolveStatus.SOLVED, SolveStatus.SOLVED_SOFT, SolveStatus.CLOSED_FORM)
del _member

S = SolveStatus

#: OSQP (>= 1.0), keyed by the names of ``osqp.SolverStatus`` (its ``info.status_val``).
OSQP_STATUS: dict[str, SolveStatus] = {
    "OSQP_SOLVED": S.SOLVED,
    "OSQP_SOLVED_INACCURATE": S.ITERATION_LIMIT,  # budget reached, relaxed tolerances only
    "OSQP_PRIMAL_INFEASIBLE": S.INFEASIBLE,
    "OSQP_PRIMAL_INFEASIBLE_INACCURATE": S.INFEASIBLE,
    "OSQP_DUAL_INFEASIBLE": S.NUMERICAL_FAILURE,  # unbounded: impossible for our strictly convex QP
    "OSQP_DUAL_INFEASIBLE_INACCURATE": S.NUMERICAL_FAILURE,
    "OSQP_MAX_ITER_REACHED": S.ITERATION_LIMIT,
    "OSQP_TIME_LIMIT_REACHED": S.ITERATION_LIMIT,
    "OSQP_NON_CVX": S.NUMERICAL_FAILURE,
    "OSQP_SIGINT": S.NOT_RUN,  # interrupted by the user
    "OSQP_UNSOLVED": S.NOT_RUN,  # set up, never solved
}

#: DAQP exit flags (``include/constants.h``, ``DAQP_EXIT_*``) with DAQP's own wording.
DAQP_STATUS: dict[int, tuple[SolveStatus, str]] = {
    2: (S.SOLVED_SOFT, "soft optimal"),
    1: (S.SOLVED, "optimal"),
    -1: (S.INFEASIBLE, "primal infeasible"),
    -2: (S.NUMERICAL_FAILURE, "cycling"),
    -3: (S.NUMERICAL_FAILURE, "unbounded"),
    -4: (S.ITERATION_LIMIT, "iteration limit"),
    -5: (S.NUMERICAL_FAILURE, "nonconvex"),
    -6: (S.NUMERICAL_FAILURE, "overdetermined initial active set"),
    -7: (S.ITERATION_LIMIT, "time limit"),
    -8: (S.NOT_RUN, "unsupported problem"),
}

#: IPOPT's ``ApplicationReturnStatus`` as CasADi words it (``stats()["return_status"]``).
IPOPT_STATUS: dict[str, SolveStatus] = {
    "Solve_Succeeded": S.SOLVED,
    "Solved_To_Acceptable_Level": S.SOLVED,  # IPOPT's acceptable tolerances, accepted as before
    "Feasible_Point_Found": S.NUMERICAL_FAILURE,  # square-problem mode only; not optimal
    "Infeasible_Problem_Detected": S.INFEASIBLE,
    "Search_Direction_Becomes_Too_Small": S.NUMERICAL_FAILURE,
    "Diverging_Iterates": S.NUMERICAL_FAILURE,
    "User_Requested_Stop": S.NOT_RUN,
    "Maximum_Iterations_Exceeded": S.ITERATION_LIMIT,
    "Maximum_CpuTime_Exceeded": S.ITERATION_LIMIT,
    "Maximum_WallTime_Exceeded": S.ITERATION_LIMIT,
    "Restoration_Failed": S.NUMERICAL_FAILURE,
    "Error_In_Step_Computation": S.NUMERICAL_FAILURE,
    "Not_Enough_Degrees_Of_Freedom": S.NOT_RUN,
    "Invalid_Problem_Definition": S.NOT_RUN,
    "Invalid_Option": S.NOT_RUN,
    "Invalid_Number_Detected": S.NUMERICAL_FAILURE,
    "Unrecoverable_Exception": S.NUMERICAL_FAILURE,
    "NonIpopt_Exception_Thrown": S.NUMERICAL_FAILURE,
    "Insufficient_Memory": S.NUMERICAL_FAILURE,
    "Internal_Error": S.NUMERICAL_FAILURE,
}

#: CasADi's qrqp (``casadi/solvers/qrqp.cpp``), ``stats()["return_status"]``.
QRQP_STATUS: dict[str, SolveStatus] = {
    "success": S.SOLVED,
    "Maximum number of iterations reached": S.ITERATION_LIMIT,
    "Failed to calculate search direction": S.INFEASIBLE,  # CasADi: SOLVER_RET_INFEASIBLE
    "Printing error": S.NUMERICAL_FAILURE,
}

#: Every back end's table, by back-end name.
STATUS_TABLES: dict[str, dict] = {
    "osqp": OSQP_STATUS,
    "daqp": DAQP_STATUS,
    "ipopt": IPOPT_STATUS,
    "qrqp": QRQP_STATUS,
}

del S

#: DAQP's outcome in words, formatted once.
_DAQP_MESSAGES = {flag: f"daqp: {words} (exit flag {flag})" for flag, (_, words) in DAQP_STATUS.items()}


def resolve_status(backend: str, native) -> tuple[SolveStatus, str]:
    """Map a back end's native status code through its table.

    Parameters
    ----------
    backend : {"osqp", "daqp", "ipopt", "qrqp"}
        The solver that produced ``native``.
    native : str or int
        Its native code: the ``osqp.SolverStatus`` name, the DAQP exit flag, or the CasADi
        ``return_status`` string of IPOPT or qrqp.

    Returns
    -------
    status : SolveStatus
    message : str
        The native outcome in the solver's words, for people (``"daqp: iteration limit
        (exit flag -4)"``, ``"ipopt: Maximum_Iterations_Exceeded"``).

    Raises
    ------
    SolverStatusError
        ``backend`` is unknown, or ``native`` is not in its table.
    """
    table = STATUS_TABLES.get(backend)
    if table is None:
        raise SolverStatusError(f"no status table for solver {backend!r}; known: {', '.join(STATUS_TABLES)}")
    try:
        key = int(native) if backend == "daqp" else native
        entry = table[key]
    except (KeyError, TypeError, ValueError):
        raise SolverStatusError(
            f"{backend} returned status {native!r}, which fpcontrol/controllers/status.py does not "
            f"map (known: {', '.join(map(repr, table))}); add it to that table with its meaning"
        ) from None
    if backend == "daqp":
        return entry[0], _DAQP_MESSAGES[key]
    return entry, f"{backend}: {native}"


@dataclass(slots=True)
class SolverResult:
    """What one solve returned, the same shape for every back end.

    Parameters
    ----------
    status : SolveStatus
        Mapped through the back end's table (:func:`resolve_status`).
    message : str
        The native outcome in the solver's words.
    iterations : int
        Solver iterations (QP iterations summed over an SQP's QPs).
    solution : array or None
        The primal solution; None unless ``status.ok``.
    multipliers : tuple of arrays, optional
        Dual solutions the caller warm-starts from (IPOPT: constraint and bound
        multipliers); None when the back end does not return them.
    """

    status: SolveStatus
    message: str
    iterations: int = 0
    solution: np.ndarray | None = None
    multipliers: tuple | None = None

    def __post_init__(self):
        if not isinstance(self.status, SolveStatus):
            raise SolverStatusError(f"SolverResult status must be a SolveStatus, got {self.status!r}")

    @property
    def ok(self) -> bool:
        """True when ``status`` is a usable solution."""
        return self.status.ok
