"""Linear MPC (issue 4 §2): constraints, exact penalty, tracking, fallback, and the first
input against an independent interior-point solution of the same QP (cvxpy + Clarabel).

The reference QP is written here from its physical statement (module docstring of
:mod:`fpcontrol.controllers.mpc`): physical units, terminal weight from scipy's DARE, gap
rows from the geometry. Nothing of the controller's scaled or condensed data is reused
except the linearized constraint rows, which are themselves checked against finite
differences of the nonlinear gap function.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.transform import Rotation

import fpcontrol as fp
from fpcontrol.controllers.mpc import (
    MPCError,
    MPCProblem,
    StateConstraints,
    build_mpc,
    corridor_constraints,
    gap_constraints,
)
from fpcontrol.controllers.status import SolveStatus
from fpcontrol.controllers.weights import weight_matrices
from fpcontrol.design import load_design
from fpcontrol.design.control import MPCSettings

DESIGNS = Path(__file__).resolve().parents[1] / "designs"
#: Sample time of the accuracy runs, s: the issue's upper bound (≤ 5 ms) with horizon 20.
DT = 5e-3
HORIZON = 20
#: 9.2 mm against a 10 mm equilibrium gap: the 1.5 mm start swings through it, so the gap
#: rows are violated (slacks active) on part of the run while the forces saturate.
MIN_GAP = 9.2e-3


@pytest.fixture(scope="module")
def table1():
    design = load_design(DESIGNS / "zhu2018_table1.toml")
    plant = fp.linearize(design, sample_time=DT)
    weights = weight_matrices(plant.states, plant.inputs, design.interface.input_limits,
                              design.control.weights)
    return SimpleNamespace(design=design, plant=plant, weights=weights,
                           A=np.asarray(plant.discrete.A), B=np.asarray(plant.discrete.B),
                           limits=np.asarray(design.interface.input_limits, dtype=float))


def _x0():
    x = np.zeros(12)
    x[0] = 1.5e-3   # x, m: 0.44 N of spring force against a 0.05 N actuator
    x[2] = 1.5e-3   # z, m
    x[6] = 0.01     # theta_x, rad
    return x


def _mpc(t, solver="osqp", **kw):
    settings = MPCSettings(horizon=HORIZON, solver=solver, min_gap=kw.pop("min_gap", MIN_GAP), **kw)
    return build_mpc(t.plant, settings, t.weights, interface=t.design.interface)


# ---------------------------------------------------------------------------- reference QP
class ClarabelQP:
    """The MPC QP in physical units with cvxpy, solved by Clarabel (interior point)."""

    def __init__(self, A, B, Q, R, limits, G, lower, upper, scale, N, rho, rho2, hard=False):
        import cvxpy as cp

        n, m = B.shape
        # DARE on a diagonally scaled copy (the weights span ten decades), then unscaled
        d = 1.0 / np.sqrt(np.where(np.diag(Q) > 0, np.diag(Q), 1.0))
        e = limits
        Ps = scipy.linalg.solve_discrete_are(A / d[:, None] * d[None, :], B / d[:, None] * e[None, :],
                                             Q * np.outer(d, d), R * np.outer(e, e))
        P = Ps / np.outer(d, d)
        self.P = 0.5 * (P + P.T)
        self.x0 = cp.Parameter(n)  # the regulation problem (target at the equilibrium), DPP
        x = cp.Variable((N + 1, n))
        u = cp.Variable((N, m))
        r = G.shape[0]
        cons = [x[0] == self.x0]
        cost = 0
        for k in range(N):
            cons.append(x[k + 1] == A @ x[k] + B @ u[k])
            cons += [u[k] <= limits, u[k] >= -limits]
            cost += cp.quad_form(x[k], Q) + cp.quad_form(u[k], R)
        cost += cp.quad_form(x[N], cp.psd_wrap(self.P))
        if r:
            if hard:
                for k in range(1, N + 1):
                    g = G @ x[k]
                    cons += [g[i] >= lower[i] for i in range(r) if np.isfinite(lower[i])]
                    cons += [g[i] <= upper[i] for i in range(r) if np.isfinite(upper[i])]
            else:
                s = cp.Variable((N, r), nonneg=True)
                for k in range(1, N + 1):
                    g = G @ x[k]
                    for i in range(r):
                        if np.isfinite(lower[i]):
                            cons.append(g[i] >= lower[i] - scale[i] * s[k - 1, i])
                        if np.isfinite(upper[i]):
                            cons.append(g[i] <= upper[i] + scale[i] * s[k - 1, i])
                cost += rho * cp.sum(s) + rho2 * cp.sum_squares(s)
        self.u = u
        self.problem = cp.Problem(cp.Minimize(cost), cons)

    def first_input(self, x0):
        self.x0.value = x0
        self.problem.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
        assert self.problem.status == "optimal", self.problem.status
        return np.asarray(self.u.value[0])


_QP_CACHE = {}


def clarabel_qp(t, c, rho, rho2):
    """One compiled reference problem per constraint set (both solvers share it)."""
    key = (c.G.tobytes(), c.lower.tobytes(), rho, rho2)
    if key not in _QP_CACHE:
        _QP_CACHE[key] = ClarabelQP(t.A, t.B, t.weights.Q, t.weights.R, t.limits, c.G, c.lower,
                                    c.upper, c.scale, HORIZON, rho, rho2)
    return _QP_CACHE[key]


# ---------------------------------------------------------------------------- geometry
def test_gap_rows_match_finite_differences_with_tilt_and_lever_arms():
    """G from the geometry equals the derivative of the nonlinear gap function, at a tilted
    pose with magnets 15 cm off the centre of mass (the cubesat docking design)."""
    design = load_design(DESIGNS / "cubesat_docking.toml")
    iface = design.interface
    q_e = Rotation.from_rotvec([0.05, -0.08, 0.3]).as_quat()
    pose = SimpleNamespace(position=np.array([0.002, -0.001, 0.18]), quaternion=q_e)
    rows = gap_constraints(iface, pose, 0.02)
    g_e = iface.gaps(pose.position, q_e).reshape(-1)
    np.testing.assert_allclose(rows.lower, 0.02 - g_e, rtol=0, atol=1e-15)  # same expression
    h = 1e-6
    J = np.zeros((g_e.size, 12))
    for i in list(range(3)) + list(range(6, 9)):
        cols = []
        for sgn in (1.0, -1.0):
            dx = np.zeros(12)
            dx[i] = sgn * h
            q = (Rotation.from_quat(q_e) * Rotation.from_rotvec(dx[6:9])).as_quat()  # body axes
            cols.append(iface.gaps(pose.position + dx[0:3], q).reshape(-1))
        J[:, i] = (cols[0] - cols[1]) / (2 * h)
    # central differences: the gap is quadratic in δθ, truncation ~h²·0.15 m ≈ 1e-13
    np.testing.assert_allclose(rows.G, J, rtol=0, atol=1e-8)
    assert np.abs(rows.G[:, 6:9]).max() > 1e-2  # the tilt terms are really exercised


def test_corridor_faces_lie_inside_the_cone():
    eq = SimpleNamespace(position=np.array([0.0, 0.0, 0.01]))
    rows = corridor_constraints(eq, np.deg2rad(20.0), [0.0, 0.0, 1.0], [0.0, 0.0, 0.0])
    rng = np.random.default_rng(1)
    w = rng.normal(size=(2000, 3)) * 0.01
    dr = w - eq.position
    dx = np.zeros((w.shape[0], 12))
    dx[:, 0:3] = dr
    inside_poly = np.all(dx @ rows.G.T <= rows.upper + 1e-15, axis=1)
    angle = np.arccos(np.clip(w[:, 2] / np.linalg.norm(w, axis=1), -1, 1))
    assert inside_poly.any()
    assert np.all(angle[inside_poly] <= np.deg2rad(20.0) + 1e-12)  # inscribed polyhedron
    # and it is not much smaller: points within cos(pi/8)·20° of the axis are all inside
    near_axis = (w[:, 2] > 0) & (np.tan(angle) < np.cos(np.pi / 8) * np.tan(np.deg2rad(20.0)) * 0.999)
    assert near_axis.sum() > 10 and np.all(inside_poly[near_axis])


# ---------------------------------------------------------------------------- accuracy
@pytest.mark.parametrize("solver", ["osqp", "daqp"])
def test_first_input_matches_clarabel_over_a_constrained_closed_loop(table1, solver):
    """Issue 4 §2: within 0.5 % of the input range (2·limit) at every step of a closed-loop
    run where the forces saturate and the soft gap rows are violated."""
    t = table1
    mpc = _mpc(t, solver)
    c = mpc.constraints
    ref = clarabel_qp(t, c, mpc.slack_weight, mpc.slack_quadratic_weight)
    d = t.weights.state_scale
    # DARE solved both ways, compared on unit-range states: round-off of a 1e3-conditioned solve
    np.testing.assert_allclose(mpc.P * np.outer(d, d), ref.P * np.outer(d, d), rtol=1e-7,
                               atol=1e-9 * np.abs(ref.P * np.outer(d, d)).max())
    x = _x0()
    errs, saturated, slack_active = [], 0, 0
    for _ in range(40):
        res = mpc.step(x)
        assert not res.fallback and res.status is SolveStatus.SOLVED, res.status
        u_ref = ref.first_input(x)
        errs.append(np.max(np.abs(res.u - u_ref) / (2 * t.limits)))
        saturated += bool(np.any(np.abs(u_ref) >= t.limits * (1 - 1e-6)))
        sol = mpc.last_solution["nu"]
        slack_active += bool(sol.size > HORIZON * 6 and sol[HORIZON * 6:].max() > 1e-3)
        x = t.A @ x + t.B @ res.u
    assert saturated >= 10 and slack_active >= 5, (saturated, slack_active)  # constraints active
    assert max(errs) < 5e-3, f"max first-input error {max(errs) * 100:.3f} % of range"  # issue 4


def test_exact_penalty_recovers_the_hard_solution(table1):
    """Where the hard problem is feasible, ρ = 1e4 is above the multipliers: the soft QP's
    solution is the hard one, with zero slack."""
    t = table1
    x = np.zeros(12)
    x[5] = -0.005  # closing at 5 mm/s from 10 mm: free swing to 9.966 mm, limit 9.99 mm
    soft = _mpc(t, "daqp", min_gap=9.99e-3)
    hard = _mpc(t, "daqp", min_gap=9.99e-3, hard_state_constraints=True)
    free = _mpc(t, "daqp", min_gap=None)
    rs, rh = soft.step(x), hard.step(x)
    assert rs.status is rh.status is SolveStatus.SOLVED
    assert np.abs(free.step(x).u - rh.u).max() > 1e-3  # the row changes the input ...
    assert np.abs(rh.u).max() < 0.9 * t.limits.max()  # ... which is not saturated
    Uh, Xh = hard.plan()
    Us, _ = soft.plan()
    assert np.min(Xh[1:] @ hard.constraints.G.T - hard.constraints.lower) < 1e-9  # row active
    # the whole planned input sequence agrees: both are active-set solutions (round-off)
    np.testing.assert_allclose(Us / t.limits, Uh / t.limits, rtol=0, atol=1e-8)
    assert soft.last_solution["nu"][HORIZON * 6:].max() < 1e-9


# ---------------------------------------------------------------------------- fallback
@pytest.mark.parametrize("solver", ["osqp", "daqp"])
def test_infeasible_hard_gap_falls_back_to_saturated_lqr(table1, solver):
    t = table1
    mpc = _mpc(t, solver, hard_state_constraints=True, max_iterations=400)
    x = np.zeros(12)
    x[2] = -1.5e-3  # 8.5 mm gap, below the 9.2 mm hard limit at the start
    res = mpc.step(x)
    assert res.fallback
    assert res.status in (SolveStatus.INFEASIBLE, SolveStatus.ITERATION_LIMIT), res.status
    np.testing.assert_allclose(res.u, np.clip(-mpc.K @ x, -t.limits, t.limits), rtol=0, atol=0)
    assert np.all(np.isfinite(res.u)) and mpc.plan() is None
    # the same state is fine with soft limits
    soft = _mpc(t, solver)
    assert not soft.step(x).fallback


# ---------------------------------------------------------------------------- tracking
def test_steady_state_holds_an_offset_against_the_spring(table1):
    """u_ss equals the pinning stiffness times the offset (the equilibrium's stiffness
    matrix, computed independently of the linear plant)."""
    t = table1
    mpc = _mpc(t, "daqp", min_gap=None)
    off = np.array([5e-5, -3e-5, 4e-5])  # m: 15, 9 and 23 mN of spring force, inside 50 mN
    ref = np.zeros(12)
    ref[0:3] = off
    ss = mpc.steady_state(ref)
    assert ss.holdable and ss.ratio == 1.0
    K = t.plant.equilibrium.stiffness  # N/m and N·m/m, restoring wrench = −K δ
    np.testing.assert_allclose(ss.u[0:3], K[0:3, 0:3] @ off, rtol=1e-6)  # ZOH vs continuous: exact at rest
    np.testing.assert_allclose(ss.u[3:6], K[3:6, 0:3] @ off, rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(ss.x[0:3], off, rtol=1e-9)
    # closed loop on the linear plant reaches and holds it
    x = np.zeros(12)
    for _ in range(200):
        res = mpc.step(x, ref)
        assert not res.fallback
        x = t.A @ x + t.B @ res.u
    np.testing.assert_allclose(x[0:3], off, rtol=0, atol=1e-7)  # 0.1 µm after 1 s
    np.testing.assert_allclose(res.u, ss.u, rtol=0, atol=1e-6)


def test_unholdable_reference_is_scaled_to_the_limit(table1):
    t = table1
    mpc = _mpc(t, "daqp", min_gap=None)
    ss = mpc.steady_state(np.array([0.0, 0.0, 1e-3, 0.0, 0.0, 0.0]))  # 0.58 N needed
    assert not ss.holdable
    assert ss.ratio == pytest.approx(0.05 / (t.plant.equilibrium.stiffness[2, 2] * 1e-3), rel=1e-6)
    assert abs(ss.u[2]) == pytest.approx(0.05, rel=1e-9)
    np.testing.assert_allclose(ss.achieved, ss.ratio * ss.requested)


# ---------------------------------------------------------------------------- errors
def test_bad_arguments_raise_one_line_errors(table1):
    t = table1
    mpc = _mpc(t, "daqp")
    with pytest.raises(MPCError, match="12 states"):
        mpc.step(np.zeros(5))
    with pytest.raises(MPCError, match="non-finite"):
        mpc.step(np.full(12, np.nan))
    moving = np.zeros(12)
    moving[3] = 0.1
    with pytest.raises(MPCError, match="at rest"):
        mpc.step(np.zeros(12), moving)
    with pytest.raises(MPCError, match="solver"):
        build_mpc(t.plant, MPCSettings(solver="cplex"), t.weights, interface=t.design.interface)
    with pytest.raises(MPCError, match="discrete"):
        build_mpc(t.plant.continuous, MPCSettings(), t.weights, interface=t.design.interface)
    with pytest.raises(MPCError, match="positive definite"):
        MPCProblem(t.A, t.B, t.weights.Q, -t.weights.R, t.limits, horizon=5, sample_time=DT)
    with pytest.raises(MPCError):
        StateConstraints(np.zeros((2, 12)), [0.0], [1.0], [1.0])
    for e in (MPCError("x"),):
        assert isinstance(e, fp.FPControlError)


def test_state_check_of_the_step_is_exact_at_its_edges(table1):
    """The step's finite check sums the state (one reduction): a single inf or NaN entry is
    refused, a finite state whose sum overflows (two entries of 1e308) is not, and lists,
    integers and a strided view give the same state as a float array."""
    p = _mpc(table1, "daqp").problem
    for bad in (np.inf, -np.inf, np.nan):
        x = np.zeros(12)
        x[7] = bad
        with pytest.raises(MPCError, match="non-finite"):
            p.reduce(x)
    huge = np.zeros(12)
    huge[:2] = 1e308  # the sum overflows to inf, every entry finite
    with np.errstate(over="ignore"):
        assert p.reduce(huge)[0] == 1e308
    x = _x0()
    np.testing.assert_array_equal(p.reduce(list(x)), x)
    np.testing.assert_array_equal(p.reduce(np.zeros(12, dtype=int)), np.zeros(12))
    np.testing.assert_array_equal(p.reduce(np.repeat(x, 2)[::2]), x)
    with pytest.raises(MPCError, match="12 states"):
        p.reduce(np.zeros((2, 12)))


def test_build_from_settings_with_corridor_and_envelope(table1):
    t = table1
    env = fp.validity_envelope(t.design.interface)
    settings = MPCSettings(horizon=10, solver="osqp", min_gap=5e-3, envelope_bounds=True,
                           corridor_half_angle=np.deg2rad(30.0), corridor_axis=np.array([0.0, 0.0, 1.0]),
                           corridor_apex=np.zeros(3))
    mpc = build_mpc(t.plant, settings, t.weights, interface=t.design.interface, envelope=env)
    names = mpc.constraints.names
    assert names[0] == "gap m1/sc1" and sum("corridor" in n for n in names) == 8
    assert any(n == "envelope z" for n in names)
    # terminal cost: Riccati residual and a stable fallback loop
    A, B, Q, R, P, K = (mpc.arrays()[k] for k in ("A", "B", "Q", "R", "P", "K"))
    res = A.T @ P @ A - P - A.T @ P @ B @ np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A) + Q
    assert np.abs(res).max() < 1e-8 * np.abs(P).max()  # DARE residual, round-off
    assert np.max(np.abs(np.linalg.eigvals(A - B @ K))) < 1.0
    out = mpc.step(_x0() * 0.1)
    assert out.status is SolveStatus.SOLVED and out.u.shape == (6,)
    d = mpc.to_dict()
    assert d["horizon"] == 10 and d["state_constraints"]["names"] == list(names)


# ---------------------------------------------------------------------------- DAQP's C interface
@pytest.mark.parametrize("hard", [False, True])
def test_daqp_c_interface_gives_the_models_inputs(table1, monkeypatch, hard):
    """The affine update on DAQP's C interface (issue 18) flies the same closed loop as
    ``daqp.Model``: gap rows active (soft: slacks; hard: at 9.0 mm, reachable), saturated
    forces, and a target change mid-run (new bounds at ξ₀ = 0). Hard rows make some QPs
    infeasible on the way: both paths must say so at the same steps."""
    from fpcontrol.controllers import _qp

    t = table1
    gap = 9.0e-3 if hard else MIN_GAP
    ref = np.zeros(12)
    ref[0] = 4e-5  # m: a held offset from sample 60 on
    runs = {}
    for mode in ("c", "model"):
        if mode == "model":
            monkeypatch.setattr(_qp, "low_level_available", lambda: (False, "forced in the test"))
        mpc = _mpc(t, "daqp", min_gap=gap, hard_state_constraints=hard)
        x, us, status = _x0(), [], []
        for k in range(120):
            res = mpc.step(x, ref if k >= 60 else None)
            status.append(res.status)
            us.append(res.u)
            x = t.A @ x + t.B @ res.u
        runs[mode] = (np.array(us), mpc._backend.path, status)
    assert runs["c"][1] == "C interface, affine update" and runs["model"][1] == "daqp.Model"
    assert runs["c"][2] == runs["model"][2]
    assert sum(s.ok for s in runs["c"][2]) >= 60
    # the same active sets; v and d formed in another order of summation: round-off of
    # the solution relative to the input range
    err = np.abs(runs["c"][0] - runs["model"][0]).max(axis=0) / (2 * t.limits)
    assert err.max() < 1e-9, err


def test_daqp_affine_refuses_bounds_that_move_apart():
    from fpcontrol.controllers._qp import DAQPLowLevel, LowLevelUnavailable

    H = np.eye(2)
    f = np.zeros(2)
    bu, bl = np.array([1.0, 1.0, 1.0]), np.array([-1.0, -1.0, -1.0])
    low = DAQPLowLevel(H, f, np.array([[1.0, 1.0]]), bu, bl)
    ok = np.ones((3, 1))
    low.set_affine(np.ones((2, 1)), ok, ok)  # bounds shift together: allowed
    with pytest.raises(LowLevelUnavailable, match="move apart"):
        low.set_affine(np.ones((2, 1)), ok, 2 * ok)
    x, flag, _ = low.resolve_affine(np.array([0.5]))
    # at p = 0.5: min ½|x|² + 0.5·(x1 + x2) with x1 + x2 ≥ −1 + 0.5 and each x in [−0.5, 1.5]:
    # the unconstrained (−0.5, −0.5) breaks the row, so it is active: x = (−0.25, −0.25)
    assert flag == 1
    np.testing.assert_allclose(x, [-0.25, -0.25], rtol=0, atol=1e-12)  # exact active-set solve
    low.close()
