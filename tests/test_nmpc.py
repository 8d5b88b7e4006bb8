"""Nonlinear MPC on the image model (issue 4 §3).

The closed loops here run the controller against the *numpy* image model integrated by
``scipy.integrate.solve_ivp`` between samples (zero-order hold), an independent path from
the CasADi expressions the controller predicts with.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from fpcontrol.controllers.base import StepResult
from fpcontrol.controllers.nmpc import (
    NonlinearMPC,
    build_nmpc,
    deviation_function,
    gap_function,
    rk4_function,
)
from fpcontrol.controllers.status import SolverResult, SolveStatus
from fpcontrol.design import load_design
from fpcontrol.design.control import MPCSettings, NMPCSettings
from fpcontrol.errors import DesignError, FPControlError, ModelError
from fpcontrol.plant.rotations import quaternion_multiply, rotvec_to_quaternion
from fpcontrol.plant.symbolic import dynamics_function

ROOT = Path(__file__).resolve().parents[1]
TABLE1 = ROOT / "designs" / "zhu2018_table1.toml"
CUBESAT = ROOT / "designs" / "cubesat_docking.toml"


@pytest.fixture(scope="module")
def table1():
    return load_design(TABLE1)


@pytest.fixture(scope="module")
def nmpc_gap(table1):
    """RTI NMPC, horizon 20, with a 9.3 mm minimum gap (the equilibrium gap is 10 mm)."""
    return build_nmpc(table1, NMPCSettings(horizon=20), None, mpc_settings=MPCSettings(min_gap=9.3e-3))


def _fly(design, ctrl, x0, duration, reference=None, points_per_sample=4):
    """Closed loop against the numpy model (ZOH). Returns final state, min gap (m) over
    the run (checked at ``points_per_sample`` instants inside every sample) and results."""
    interface = design.interface
    Ts = design.sample_time
    x = np.array(x0, dtype=float)
    results, min_gap = [], np.inf
    ctrl.reset()
    for _ in range(int(round(duration / Ts))):
        res = ctrl.step(x, reference)
        results.append(res)
        u_abs = res.u + ctrl.equilibrium.inputs
        sol = solve_ivp(lambda _t, y, u=u_abs: interface.dynamics(y, u), (0.0, Ts), x, method="DOP853",
                        rtol=1e-10, atol=1e-12, dense_output=True)
        assert sol.success, sol.message
        Y = sol.sol(np.linspace(0.0, Ts, points_per_sample + 1)).T
        min_gap = min(min_gap, float(np.min(interface.gaps(Y[:, 0:3], Y[:, 6:10]))))
        x = sol.y[:, -1]
        x[6:10] /= np.linalg.norm(x[6:10])
    return x, min_gap, results


# ---------------------------------------------------------------------------- CasADi pieces
def test_casadi_functions_are_named_and_match_numpy(table1):
    interface = load_design(CUBESAT).interface  # 4 magnets x 2 superconductors
    rng = np.random.default_rng(4)
    x = interface.field_cooled_state()
    x[0:3] += rng.uniform(-3e-3, 3e-3, 3)
    x[3:6] = rng.normal(0, 1e-2, 3)
    x[6:10] = quaternion_multiply(x[6:10], rotvec_to_quaternion(rng.normal(0, 0.05, 3)))
    x[10:13] = rng.normal(0, 0.1, 3)
    u = rng.uniform(-1, 1, interface.n_inputs) * interface.input_limits
    f = dynamics_function(interface)
    assert f.name() == "fpcontrol_dynamics"
    # same expressions, two back ends: round-off only
    np.testing.assert_allclose(np.asarray(f(x, u)).ravel(), interface.dynamics(x, u), rtol=1e-10,
                               atol=1e-12)
    g = gap_function(interface)
    assert g.name() == "fpcontrol_gaps"
    np.testing.assert_allclose(np.asarray(g(x)).ravel(),
                               interface.gaps(x[0:3], x[6:10]).ravel(), rtol=0, atol=1e-15)  # round-off
    F = rk4_function(interface, 0.01, 4)
    assert F.name() == "fpcontrol_rk4"
    ref = solve_ivp(lambda _t, y: interface.dynamics(y, u), (0, 0.01), x, method="DOP853",
                    rtol=1e-12, atol=1e-14).y[:, -1]
    # RK4 at h = 2.5 ms on modes below 2 Hz: local error ~ (h w)^5 / 120, far below 1e-9
    np.testing.assert_allclose(np.asarray(F(x, u)).ravel(), ref, rtol=0, atol=1e-9)


def test_deviation_is_the_linear_plant_rotation_vector():
    dev = deviation_function()
    assert dev.name() == "fpcontrol_deviation"
    q_ref = rotvec_to_quaternion([0.3, -0.2, 0.1])
    theta = np.array([1e-3, -2e-3, 0.5e-3])
    x_ref = np.r_[0.1, 0.2, 0.3, np.zeros(3), q_ref, np.zeros(3)]
    x = x_ref.copy()
    x[0:3] += [1e-3, 0, -2e-3]
    x[6:10] = 3.0 * quaternion_multiply(q_ref, rotvec_to_quaternion(theta))  # not normalized
    x[10:13] = [0.1, 0.2, 0.3]
    e = np.asarray(dev(x, x_ref)).ravel()
    np.testing.assert_allclose(e[0:3], [1e-3, 0, -2e-3], atol=1e-15)
    # 2 sin(|θ|/2) θ̂ = θ (1 − |θ|²/24): relative 2e-7 at |θ| = 2.3 mrad
    np.testing.assert_allclose(e[6:9], theta, rtol=1e-6)
    np.testing.assert_allclose(e[9:12], [0.1, 0.2, 0.3], atol=1e-15)


# ---------------------------------------------------------------------------- construction
def test_build_gives_stabilizing_terminal_cost(nmpc_gap):
    assert isinstance(nmpc_gap, NonlinearMPC)
    P = nmpc_gap.terminal_weight
    assert P.shape == (12, 12)
    np.testing.assert_allclose(P, P.T, rtol=1e-12)
    assert np.min(np.linalg.eigvalsh(P)) > 0.0
    from fpcontrol.plant.linearization import linearize

    d = load_design(TABLE1)
    plant = linearize(d, sample_time=d.sample_time)
    A, B = np.asarray(plant.discrete.A), np.asarray(plant.discrete.B)
    assert np.max(np.abs(np.linalg.eigvals(A - B @ nmpc_gap.lqr_gain))) < 1.0


@pytest.mark.parametrize(
    "settings, message",
    [
        (NMPCSettings(horizon=0), "horizon = 0 must be >= 1"),
        (NMPCSettings(solver="sqp"), "solver = 'sqp' must be 'rti' or 'ipopt'"),
        (NMPCSettings(integrator_steps=0), "integrator_steps = 0 must be >= 1"),
    ],
)
def test_bad_settings_are_one_line_errors(table1, settings, message):
    with pytest.raises(DesignError, match=message) as info:
        build_nmpc(table1, settings, None)
    assert "\n" not in str(info.value)


def test_bad_state_is_a_model_error(nmpc_gap):
    with pytest.raises(ModelError, match="13 \\(full\\) or 12 \\(deviation\\) entries, got 7"):
        nmpc_gap.step(np.zeros(7))
    x = nmpc_gap.equilibrium.state
    x[2] = np.nan
    with pytest.raises(FPControlError, match="non-finite"):
        nmpc_gap.step(x)


# ---------------------------------------------------------------------------- one step
def test_state_forms_and_quaternion_sign_give_the_same_input(nmpc_gap):
    eq = nmpc_gap.equilibrium
    dx = np.zeros(12)
    dx[[0, 2, 7]] = [2e-4, 5e-4, 0.01]
    x = eq.state
    x[0:3] += dx[0:3]
    x[6:10] = quaternion_multiply(eq.quaternion, rotvec_to_quaternion(dx[6:9]))
    nmpc_gap.reset()
    u13 = nmpc_gap.step(x).u
    nmpc_gap.reset()
    u12 = nmpc_gap.step(dx).u
    x_flip = x.copy()
    x_flip[6:10] *= -2.0  # the same attitude: other sign, other norm
    nmpc_gap.reset()
    res = nmpc_gap.step(x_flip)
    assert isinstance(res, StepResult) and not res.fallback and res.status is SolveStatus.SOLVED
    span = 2 * nmpc_gap.input_limits
    # the cold start iterates the SQP to a 1e-6 (scaled) step: agreement to ~1e-6 of range
    np.testing.assert_allclose(u12 / span, u13 / span, atol=1e-6)
    np.testing.assert_allclose(res.u / span, u13 / span, atol=1e-6)


def test_ipopt_and_rti_solve_the_same_problem(table1, nmpc_gap):
    """The cold-start SQP (Gauss–Newton to convergence) and IPOPT (exact Hessian) meet at
    the same KKT point of the one NLP."""
    ip = build_nmpc(table1, NMPCSettings(horizon=20, solver="ipopt"), None,
                    mpc_settings=MPCSettings(min_gap=9.3e-3))
    x = nmpc_gap.equilibrium.state
    x[0] += 3e-4
    x[2] += 6e-4
    nmpc_gap.reset()
    r1 = nmpc_gap.step(x)
    r2 = ip.step(x)
    assert r2.status is SolveStatus.SOLVED and not r2.fallback
    assert r2.message in ("ipopt: Solve_Succeeded", "ipopt: Solved_To_Acceptable_Level")
    span = 2 * nmpc_gap.input_limits
    # IPOPT tol 1e-8 and the SQP stop at a 1e-6 scaled step: 1e-4 of the range is generous
    np.testing.assert_allclose(r1.u / span, r2.u / span, atol=1e-4)
    X1, _ = nmpc_gap.plan
    X2, _ = ip.plan
    np.testing.assert_allclose(X1[:, 0:3], X2[:, 0:3], atol=1e-8)  # m; ~1e-5 of the offset


def test_solver_failure_falls_back_visibly(table1, monkeypatch):
    ctrl = build_nmpc(table1, NMPCSettings(horizon=8), None)
    x = ctrl.equilibrium.state
    x[2] += 5e-4
    first = ctrl.step(x)
    assert not first.fallback
    _, U = ctrl.plan
    expected = np.clip(U[1], -ctrl.input_limits, ctrl.input_limits)  # the shifted plan's first
    monkeypatch.setattr(ctrl._qp_dense, "solve",
                        lambda *a: SolverResult(SolveStatus.ITERATION_LIMIT, "daqp: iteration limit", 10))
    res = ctrl.step(x)
    assert res.fallback and res.status is SolveStatus.ITERATION_LIMIT and not res.ok
    assert res.message == "daqp: iteration limit"
    np.testing.assert_allclose(res.u, expected - ctrl.equilibrium.inputs, rtol=0, atol=1e-15)
    # without any plan (after reset) the fallback is the saturated LQR input
    ctrl.reset()
    res = ctrl.step(x)
    assert res.fallback and np.all(np.isfinite(res.u))
    assert np.all(np.abs(res.u) <= ctrl.input_limits)


# ---------------------------------------------------------------------------- closed loop
def test_manoeuvre_beyond_the_linear_envelope(table1, nmpc_gap):
    """Table I from a 1 mm / 0.5 mm offset (ten times the 0.1 mm z envelope), against the
    nonlinear model: reaches the equilibrium and keeps every sampled gap above 9.3 mm."""
    eq = nmpc_gap.equilibrium
    x0 = eq.state
    x0[0] += 0.5e-3
    x0[2] += 1.0e-3
    x, min_gap, results = _fly(table1, nmpc_gap, x0, duration=0.25)
    assert not any(r.fallback for r in results), [r.status for r in results if r.fallback][:3]
    # the slow 3.6 Hz lateral mode decays over the run: 5 µm of the 0.5 mm start is reached
    assert np.max(np.abs(x[0:3] - eq.position)) < 5e-6
    assert min_gap >= 9.3e-3 - 1e-6, min_gap  # 1 µm: between-sample checks at 4 points only
    u = np.array([r.u for r in results])
    assert np.all(np.abs(u) <= nmpc_gap.input_limits * (1 + 1e-12))  # hard input limits
    assert np.any(np.isclose(np.abs(u[:, 2]), 0.05))  # saturated: far outside the linear regime


def test_gap_constraint_holds_a_reference_that_violates_it(table1):
    """A commanded offset 0.06 mm toward the superconductor (gap 9.94 mm; holding it takes
    0.035 N of the 0.05 N available) against a 9.96 mm minimum gap: the NMPC settles on the
    constraint instead of the reference."""
    ref = np.zeros(12)
    ref[2] = -0.06e-3
    free = build_nmpc(table1, NMPCSettings(horizon=20), None)
    held = build_nmpc(table1, NMPCSettings(horizon=20), None, mpc_settings=MPCSettings(min_gap=9.96e-3))
    x0 = free.equilibrium.state
    x_free, _, _ = _fly(table1, free, x0, 0.08, reference=ref)
    x_held, min_gap, res = _fly(table1, held, x0, 0.08, reference=ref)
    gap_free = float(table1.interface.gaps(x_free[0:3], x_free[6:10]).min())
    gap_held = float(table1.interface.gaps(x_held[0:3], x_held[6:10]).min())
    assert abs(gap_free - 9.94e-3) < 1e-6  # tracks the reference without the constraint
    assert abs(gap_held - 9.96e-3) < 1e-6  # sits on the constraint
    assert min_gap > 9.96e-3 - 1e-6  # soft constraint, exact penalty: µm-level at most
    assert not any(r.fallback for r in res)


def _jit_pair(table1, dx):
    plain = build_nmpc(table1, NMPCSettings(horizon=20, jit=False), None)
    fast = build_nmpc(table1, NMPCSettings(horizon=20, jit=True), None)
    assert fast.jit_status == "pending"  # compiled at the first step, not at synthesis
    return plain.step(dx), fast.step(dx), fast


def test_jit_stage_function_gives_the_same_input(table1):
    dx = np.zeros(12)
    dx[[0, 2]] = [1e-4, 2e-4]
    a, b, fast = _jit_pair(table1, dx)
    assert fast.jit_status == "compiled" and b.info["jit"] == "compiled"
    span = 2 * fast.input_limits
    # the same expressions compiled to C: agreement to round-off of the converged SQP
    np.testing.assert_allclose(b.u / span, a.u / span, atol=1e-9)
    # compiled once per content: a second controller of the same design loads the library
    again = build_nmpc(table1, NMPCSettings(horizon=20, jit=True), None)
    c = again.step(dx)
    assert again.jit_status == "compiled" and "loaded from the compiled-code cache" in c.info["jit_note"]
    np.testing.assert_array_equal(c.u, b.u)  # the same library on the same data


def test_jit_is_the_default_with_a_compiler_and_flies_the_same_loop(table1):
    """``jit`` omitted: compiled where a C compiler exists (issue 18); ten RTI steps of a
    closed loop on the linear prediction give the interpreted controller's inputs."""
    from fpcontrol.controllers._jit import c_compiler
    from fpcontrol.controllers.nmpc import _JIT_COMPILER

    fast = build_nmpc(table1, NMPCSettings(horizon=20), None)
    plain = build_nmpc(table1, NMPCSettings(horizon=20, jit=False), None)
    assert fast.jit == (c_compiler(_JIT_COMPILER) is not None)
    dx = np.zeros(12)
    dx[[0, 2, 6]] = [3e-4, 5e-4, 2e-3]
    span = 2 * fast.input_limits
    A, B = np.asarray(table1_plant_discrete(table1).A), np.asarray(table1_plant_discrete(table1).B)
    for _ in range(10):
        a, b = plain.step(dx), fast.step(dx)
        # same expressions in C: round-off of the SQP's linearization, relative to the range
        np.testing.assert_allclose(b.u / span, a.u / span, atol=1e-9)
        dx = A @ dx + B @ a.u


def table1_plant_discrete(design):
    import fpcontrol as fp

    return fp.linearize(design, sample_time=design.sample_time).discrete


def test_jit_without_a_compiler_falls_back_visibly(table1, monkeypatch):
    import fpcontrol.controllers.nmpc as nmpc_mod

    monkeypatch.setattr(nmpc_mod, "_JIT_COMPILER", "no-such-c-compiler")
    dx = np.zeros(12)
    dx[2] = 2e-4
    a, b, fast = _jit_pair(table1, dx)
    assert build_nmpc(table1, NMPCSettings(horizon=20), None).jit is False  # no compiler: not the default
    assert fast.jit_status == "fallback" and b.info["jit"] == "fallback"
    assert "JIT compilation failed" in b.info["jit_note"]
    assert b.status is SolveStatus.SOLVED and not b.fallback
    np.testing.assert_allclose(b.u, a.u, rtol=0, atol=0)  # the interpreted function, unchanged
