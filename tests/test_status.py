"""One status vocabulary (issue 10 §2): every back end's native codes go through its table
into SolveStatus; an unmapped code or a step status that is not a SolveStatus fails loudly,
including inside a closed loop.

The expected meanings are written here from each solver's own documentation and source
(OSQP ``SolverStatus``, DAQP ``include/constants.h``, CasADi's ``ipopt_interface.cpp`` and
``qrqp.cpp``), not read back from the tables; the live tests make each solver fail for real
and check what arrives.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from fpcontrol.controllers.base import StepResult
from fpcontrol.controllers.status import (
    DAQP_STATUS,
    IPOPT_STATUS,
    OSQP_STATUS,
    QRQP_STATUS,
    SolverResult,
    SolveStatus,
    resolve_status,
)
from fpcontrol.errors import FPControlError, SolverStatusError

S = SolveStatus

#: What each native failure means (the solvers' documentation), by back end.
EXPECTED = {
    "osqp": {
        "OSQP_SOLVED": S.SOLVED,
        "OSQP_SOLVED_INACCURATE": S.ITERATION_LIMIT,
        "OSQP_PRIMAL_INFEASIBLE": S.INFEASIBLE,
        "OSQP_PRIMAL_INFEASIBLE_INACCURATE": S.INFEASIBLE,
        "OSQP_DUAL_INFEASIBLE": S.NUMERICAL_FAILURE,
        "OSQP_DUAL_INFEASIBLE_INACCURATE": S.NUMERICAL_FAILURE,
        "OSQP_MAX_ITER_REACHED": S.ITERATION_LIMIT,
        "OSQP_TIME_LIMIT_REACHED": S.ITERATION_LIMIT,
        "OSQP_NON_CVX": S.NUMERICAL_FAILURE,
        "OSQP_SIGINT": S.NOT_RUN,
        "OSQP_UNSOLVED": S.NOT_RUN,
    },
    "daqp": {
        2: S.SOLVED_SOFT, 1: S.SOLVED, -1: S.INFEASIBLE, -2: S.NUMERICAL_FAILURE,
        -3: S.NUMERICAL_FAILURE, -4: S.ITERATION_LIMIT, -5: S.NUMERICAL_FAILURE,
        -6: S.NUMERICAL_FAILURE, -7: S.ITERATION_LIMIT, -8: S.NOT_RUN,
    },
    "ipopt": {
        "Solve_Succeeded": S.SOLVED, "Solved_To_Acceptable_Level": S.SOLVED,
        "Infeasible_Problem_Detected": S.INFEASIBLE,
        "Maximum_Iterations_Exceeded": S.ITERATION_LIMIT, "Maximum_CpuTime_Exceeded": S.ITERATION_LIMIT,
        "Maximum_WallTime_Exceeded": S.ITERATION_LIMIT,
        "Search_Direction_Becomes_Too_Small": S.NUMERICAL_FAILURE, "Diverging_Iterates": S.NUMERICAL_FAILURE,
        "Restoration_Failed": S.NUMERICAL_FAILURE, "Error_In_Step_Computation": S.NUMERICAL_FAILURE,
        "Invalid_Number_Detected": S.NUMERICAL_FAILURE, "Unrecoverable_Exception": S.NUMERICAL_FAILURE,
        "NonIpopt_Exception_Thrown": S.NUMERICAL_FAILURE, "Insufficient_Memory": S.NUMERICAL_FAILURE,
        "Internal_Error": S.NUMERICAL_FAILURE, "Feasible_Point_Found": S.NUMERICAL_FAILURE,
        "User_Requested_Stop": S.NOT_RUN, "Not_Enough_Degrees_Of_Freedom": S.NOT_RUN,
        "Invalid_Problem_Definition": S.NOT_RUN, "Invalid_Option": S.NOT_RUN,
    },
    "qrqp": {
        "success": S.SOLVED, "Maximum number of iterations reached": S.ITERATION_LIMIT,
        "Failed to calculate search direction": S.INFEASIBLE, "Printing error": S.NUMERICAL_FAILURE,
    },
}


# ---------------------------------------------------------------------------- the tables
@pytest.mark.parametrize("backend", sorted(EXPECTED))
def test_every_native_code_maps_to_its_meaning(backend):
    for native, expected in EXPECTED[backend].items():
        status, message = resolve_status(backend, native)
        assert status is expected, (backend, native, status)
        assert status.ok == (expected in (S.SOLVED, S.SOLVED_SOFT)), (backend, native)
        assert message.startswith(f"{backend}: ") and "\n" not in message


def test_tables_cover_exactly_the_documented_codes():
    assert set(OSQP_STATUS) == set(EXPECTED["osqp"])
    assert set(DAQP_STATUS) == set(EXPECTED["daqp"])
    assert set(IPOPT_STATUS) == set(EXPECTED["ipopt"])
    assert set(QRQP_STATUS) == set(EXPECTED["qrqp"])


def test_the_installed_osqp_has_no_code_missing_from_the_table():
    import osqp

    for member in osqp.SolverStatus:
        assert member.name in OSQP_STATUS, f"OSQP {member.name} is not mapped"


@pytest.mark.parametrize("backend, native", [("daqp", 3), ("daqp", "soft"), ("osqp", "OSQP_NEW_CODE"),
                                             ("ipopt", "Unknown"), ("qrqp", ""), ("qrqp", None)])
def test_an_unmapped_code_is_an_error_naming_it(backend, native):
    with pytest.raises(SolverStatusError, match=f"{backend} returned status {native!r}") as info:
        resolve_status(backend, native)
    assert isinstance(info.value, FPControlError) and "\n" not in str(info.value)


def test_an_unknown_backend_is_an_error():
    with pytest.raises(SolverStatusError, match="no status table for solver 'gurobi'"):
        resolve_status("gurobi", 1)


def test_step_result_takes_only_the_enum():
    with pytest.raises(SolverStatusError, match="'solved' is not a SolveStatus"):
        StepResult(u=np.zeros(1), status="solved")
    with pytest.raises(SolverStatusError):
        SolverResult("solved", "osqp: solved")
    assert StepResult(u=np.zeros(1), status=S.CLOSED_FORM).ok
    assert StepResult(u=np.zeros(1), status=S.SOLVED_SOFT).ok
    # a fallback is never ok, whatever status it carries
    assert not StepResult(u=np.zeros(1), status=S.ITERATION_LIMIT, fallback=True).ok
    assert not StepResult(u=np.zeros(1), status=S.SOLVED, fallback=True).ok
    assert not StepResult(u=np.zeros(1), status=S.NOT_RUN).ok


# ---------------------------------------------------------------------------- live failures
def _qp():
    """min ½|z|² − z₁ − z₂ with z₁ + z₂ ≥ 3 and |z| ≤ 1: infeasible (z₁ + z₂ ≤ 2)."""
    H = np.eye(2)
    f = -np.ones(2)
    A = np.array([[1.0, 1.0]])
    return H, f, A


def test_osqp_failures_arrive_as_the_enum():
    import osqp
    import scipy.sparse as sp

    H, f, A = _qp()

    def run(lo, max_iter):
        s = osqp.OSQP()
        s.setup(sp.csc_matrix(H), f, sp.csc_matrix(np.vstack([np.eye(2), A])), np.r_[-1.0, -1.0, lo],
                np.r_[1.0, 1.0, np.inf], verbose=False, max_iter=max_iter, polishing=False,
                check_termination=1)
        r = s.solve(raise_error=False)
        return resolve_status("osqp", osqp.SolverStatus(r.info.status_val).name)[0]

    assert run(1.0, 4000) is S.SOLVED
    assert run(3.0, 4000) is S.INFEASIBLE
    assert run(1.0, 1) is S.ITERATION_LIMIT  # max iter (or "solved inaccurate") after 1 iteration


def test_daqp_failures_arrive_as_the_enum():
    from fpcontrol.controllers._qp import DAQPSolver

    H, f, A = _qp()
    ok = DAQPSolver().solve(H, f, A, np.r_[1.0, 1.0, np.inf], np.r_[-1.0, -1.0, 1.0])
    assert ok.status is S.SOLVED and ok.solution is not None
    np.testing.assert_allclose(ok.solution, [1.0, 1.0], atol=1e-12)  # z = 1 (unconstrained optimum)
    bad = DAQPSolver().solve(H, f, A, np.r_[1.0, 1.0, np.inf], np.r_[-1.0, -1.0, 3.0])
    assert bad.status is S.INFEASIBLE and bad.solution is None and not bad.ok
    assert bad.message == "daqp: primal infeasible (exit flag -1)"
    # a set-up model with a one-iteration budget on a QP that needs several active-set changes
    limited = DAQPSolver(max_iterations=1)
    n = 6
    limited.setup(np.eye(n), -np.arange(1.0, n + 1), np.zeros((0, n)), np.full(n, 0.5), np.full(n, -0.5))
    res = limited.resolve()
    assert res.status is S.ITERATION_LIMIT and res.solution is None


def _nlp(lower):
    import casadi as ca

    x = ca.SX.sym("x", 2)
    return {"x": x, "f": (x[0] - 2) ** 2 + (x[1] + 1) ** 4 + x[0] * x[1], "g": x[0] + x[1]}, lower


def test_ipopt_failures_arrive_as_the_enum():
    import casadi as ca

    def run(max_iter, lbg, ubx):
        prob, _ = _nlp(lbg)
        solver = ca.nlpsol("t", "ipopt", prob, {"print_time": False, "ipopt.print_level": 0,
                                                 "ipopt.sb": "yes", "ipopt.max_iter": max_iter})
        solver(x0=[0.3, 0.2], lbg=lbg, ubg=np.inf, lbx=-ubx, ubx=ubx)
        return resolve_status("ipopt", solver.stats()["return_status"])[0]

    assert run(100, -np.inf, 10.0) is S.SOLVED
    assert run(1, -np.inf, 10.0) is S.ITERATION_LIMIT
    assert run(100, 5.0, 1.0) is S.INFEASIBLE  # x0 + x1 >= 5 with |x| <= 1


def test_qrqp_failures_arrive_as_the_enum():
    import casadi as ca

    H, f, A = _qp()

    def run(lba, max_iter=1000):
        opts = {"error_on_fail": False, "print_iter": False, "print_header": False, "print_info": False,
                "max_iter": max_iter}
        s = ca.conic("t", "qrqp", {"h": ca.Sparsity.dense(2, 2), "a": ca.Sparsity.dense(1, 2)}, opts)
        s(h=H, g=f, a=A, lba=lba, uba=np.inf, lbx=-0.5, ubx=0.5)
        return resolve_status("qrqp", s.stats()["return_status"])[0]

    assert run(0.5) is S.SOLVED
    assert run(3.0) is S.INFEASIBLE
    assert run(0.5, max_iter=1) is S.ITERATION_LIMIT


# ---------------------------------------------------------------------------- closed loop
@pytest.fixture(scope="module")
def table1_set():
    from conftest import DESIGNS

    from fpcontrol import load_design, synthesize

    d = load_design(next(p for p in DESIGNS if p.stem == "zhu2018_table1"))
    return d, synthesize(d, mpc=False, nmpc=False)


class _Scripted:
    """A controller whose steps return a scripted status (zero input)."""

    name = "scripted"

    def __init__(self, status, fallback=False, sample_time=1e-3):
        self.status, self.fallback, self.sample_time = status, fallback, sample_time

    def reset(self):
        pass

    def step(self, x, reference=None):
        if isinstance(self.status, SolveStatus):
            return StepResult(u=np.zeros(6), status=self.status, fallback=self.fallback)
        return SimpleNamespace(u=np.zeros(6), status=self.status, fallback=self.fallback)


def _fly(d, cs, controller, duration=0.01):
    from fpcontrol.verify.closedloop import Scenario, simulate_closed_loop

    sc = Scenario(duration=duration, x0=cs.plant.equilibrium.state)
    return simulate_closed_loop(d.interface, cs.plant, controller, sc, integrator="rk4",
                                linear_prediction=False)


@pytest.mark.parametrize("status", ["solved", "ok", 1, None])
def test_closed_loop_stops_on_a_status_that_is_not_the_enum(table1_set, status):
    d, cs = table1_set
    with pytest.raises(SolverStatusError, match=f"controller 'scripted' returned step status {status!r}"):
        _fly(d, cs, _Scripted(status))


def test_closed_loop_stops_when_a_solver_returns_an_unmapped_code(table1_set, monkeypatch):
    """A real MPC whose DAQP returns an exit flag missing from the table: the run raises
    instead of counting the step as a success or a failure."""
    import daqp

    from fpcontrol.controllers.mpc import build_mpc
    from fpcontrol.design.control import MPCSettings

    d, cs = table1_set
    mpc = build_mpc(cs.plant, MPCSettings(horizon=5, solver="daqp"), cs.weights, interface=d.interface)
    real = daqp.Model.solve

    class Patched(daqp.Model):
        def solve(self):
            x, f, _, info = real(self)
            return x, f, 7, info  # a code DAQP might add one day

    monkeypatch.setattr(daqp, "Model", Patched)
    mpc.reset()
    with pytest.raises(SolverStatusError, match=r"daqp returned status 7"):
        _fly(d, cs, mpc)


@pytest.mark.parametrize(
    "status, fallback, fallbacks, failures",
    [(S.SOLVED, False, 0, 0), (S.CLOSED_FORM, False, 0, 0), (S.SOLVED_SOFT, False, 0, 0),
     (S.ITERATION_LIMIT, True, 10, 0), (S.INFEASIBLE, False, 0, 10), (S.NUMERICAL_FAILURE, False, 0, 10),
     (S.NOT_RUN, False, 0, 10)],
)
def test_closed_loop_counts_fallbacks_and_failures_from_the_enum(table1_set, status, fallback, fallbacks,
                                                                  failures):
    d, cs = table1_set
    r = _fly(d, cs, _Scripted(status, fallback))  # 10 samples of 1 ms
    assert r.metrics.fallbacks == fallbacks and r.metrics.solver_failures == failures
    assert r.controller_statuses == [status] * 10
