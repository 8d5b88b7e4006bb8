"""Sampled-data closed loop on the nonlinear model: integrators, adapters, lost pinning."""

import numpy as np
import pytest
from conftest import ROOT

from fpcontrol.controllers.synthesis import synthesize
from fpcontrol.design import load_design
from fpcontrol.plant.batch import stack_interfaces
from fpcontrol.plant.interface import Interface, Magnet, RigidBody
from fpcontrol.verify.closedloop import (
    RunStatus,
    Scenario,
    as_policy,
    deviation_from_state,
    loop_equilibrium,
    simulate_batch,
    simulate_closed_loop,
    state_from_deviation,
)

TABLE1 = ROOT / "designs" / "zhu2018_table1.toml"


@pytest.fixture(scope="module")
def table1():
    d = load_design(TABLE1)
    cs = synthesize(d, mpc=False, nmpc=False)
    return d, cs


def _x0(cs, offset=(5e-5, -5e-5, 2e-5), rot=(3e-3, 0, 0)):
    return state_from_deviation(np.r_[offset, np.zeros(3), rot, np.zeros(3)], cs.plant.equilibrium)


def test_deviation_map_round_trip(table1):
    _, cs = table1
    rng = np.random.default_rng(0)
    for _ in range(20):
        dx = rng.normal(size=12) * np.r_[[1e-4] * 6, [0.3] * 3, [1.0] * 3]
        back = deviation_from_state(state_from_deviation(dx, cs.plant.equilibrium), cs.plant.equilibrium)
        np.testing.assert_allclose(back, dx, atol=1e-12)  # exp/log of a rotation, round-off only


def test_stack_interfaces_matches_each_interface(table1):
    d, _ = table1
    itf = d.interface
    rng = np.random.default_rng(1)
    items = [Interface(RigidBody(itf.body.mass * (1 + 0.1 * i), itf.body.inertia * (1 + 0.05 * i)),
                       [Magnet(m.position, m.moment * (1 + 0.02 * i), name=m.name) for m in itf.magnets],
                       itf.superconductors, field_cooling_position=itf.fc_position + [0, 0, 1e-4 * i],
                       actuators=itf.actuators) for i in range(4)]
    X = np.tile(itf.field_cooled_state(), (4, 1)) + rng.normal(0, 1e-5, (4, 13))
    U = rng.normal(0, 1e-2, (4, itf.n_inputs))
    batched = stack_interfaces(items).dynamics(X, U)
    each = np.array([it.dynamics(x, u) for it, x, u in zip(items, X, U, strict=True)])
    np.testing.assert_allclose(batched, each, rtol=1e-13, atol=1e-15)  # same arithmetic, reordered


@pytest.mark.slow
def test_rk4_agrees_with_dop853(table1):
    """The Monte Carlo integrator against the tight one: one RK4 step per 1 ms sample."""
    d, cs = table1
    sc = Scenario(duration=0.5, x0=_x0(cs), delay_samples=1, reference=cs.reference)
    ref = simulate_closed_loop(d.interface, cs.plant, cs["dlqr"], sc, integrator="dop853")
    rk = simulate_closed_loop(d.interface, cs.plant, cs["dlqr"], sc, integrator="rk4")
    scale = np.abs(ref.dx[:, 0:3]).max()
    err = np.abs(rk.dx[:, 0:3] - ref.dx[:, 0:3]).max() / scale
    # RK4 local error ~ (omega T)^5/120 with omega T = 0.15 at the fastest mode: ~1e-6
    assert err < 1e-5, f"RK4 position error {err:.3g} of the offset"
    rk2 = simulate_closed_loop(d.interface, cs.plant, cs["dlqr"], sc, integrator="rk4", substeps=2)
    err2 = np.abs(rk2.dx[:, 0:3] - ref.dx[:, 0:3]).max() / scale
    assert err2 < err / 8  # fourth order: halving the step cuts the error ~16x


def test_nonlinear_run_tracks_linear_prediction_and_settles(table1):
    d, cs = table1
    sc = Scenario(duration=0.4, x0=_x0(cs), delay_samples=1, reference=cs.reference)
    r = simulate_closed_loop(d.interface, cs.plant, cs["dlqr"], sc, integrator="rk4")
    assert r.status is RunStatus.COMPLETED and not r.lost_pinning
    assert r.t.shape == (401,) and r.u.shape == (400, 6)
    # well inside the linear envelope: nonlinear and linear differ by a few % of the offset
    assert r.linear_error() < 0.05 * 7e-5
    assert r.metrics.steady_state_error_mm < 1e-3
    assert np.isfinite(r.metrics.settling_time_s)
    # the delay: nothing is applied at the first sample
    np.testing.assert_array_equal(r.u[0], 0.0)
    np.testing.assert_allclose(r.u[1], r.u_command[0])


def test_batch_equals_single_runs_and_is_reproducible(table1):
    d, cs = table1
    n = 3
    X0 = np.array([_x0(cs, offset=(1e-5 * (i + 1), 0, 0)) for i in range(n)])
    kw = dict(duration=0.2, reference=cs.reference, delay_samples=1, noise_std=np.full(12, 1e-7),
              noise_seeds=[11, 12, 13])
    b = simulate_batch([d.interface] * n, cs.plant, cs["dlqr"], X0, **kw)
    b2 = simulate_batch([d.interface] * n, cs.plant, cs["dlqr"], X0, **kw)
    np.testing.assert_array_equal(b.final_state, b2.final_state)
    one = simulate_batch([d.interface], cs.plant, cs["dlqr"], X0[2:], **{**kw, "noise_seeds": [13]})
    np.testing.assert_allclose(one.final_state[0], b.final_state[2], rtol=0, atol=1e-15)


def test_gain_adapter_matches_controller_step(table1):
    """The batched LQI law and the controller's own step give the same inputs."""
    d = load_design(ROOT / "designs" / "lab_gravity.toml")
    cs = synthesize(d, mpc=False, nmpc=False)
    c = cs["dlqi"]
    batched = as_policy(c)
    single = as_policy(c, batched=False)
    assert batched.batched and not single.batched
    batched.reset(1)
    single.reset(1)
    rng = np.random.default_rng(3)
    for _ in range(50):
        dx = rng.normal(0, 2e-5, (1, 12))
        ub, _, _ = batched.step(dx, None, cs.reference)
        us, _, _ = single.step(dx, None, cs.reference)
        np.testing.assert_allclose(ub, us, rtol=1e-12, atol=1e-18)


def test_lost_pinning_is_a_status_not_nan(table1):
    """A 5 N pull (100x the thrust, far beyond the well's grip) tears the magnet away."""
    d, cs = table1
    sc = Scenario(duration=0.5, x0=_x0(cs), disturbance_force=[0.0, 0.0, 5.0])
    r = simulate_closed_loop(d.interface, cs.plant, cs["dlqr"], sc, integrator="dop853")
    assert r.status is RunStatus.LOST_PINNING and r.lost_reason == "escaped"
    assert "lost pinning" in r.message
    assert np.all(np.isfinite(r.x)) and r.t[-1] < 0.5
    assert r.metrics.lost_pinning and r.metrics.settling_time_s == np.inf
    b = simulate_batch([d.interface] * 2, cs.plant, cs["dlqr"], np.tile(sc.x0, (2, 1)), duration=0.5,
                       disturbance_force=[[0, 0, 5.0], [0, 0, 0]])
    assert b.metrics[0].lost_pinning and not b.metrics[1].lost_pinning
    assert np.all(np.isfinite(b.final_state))


def test_flipped_gain_is_caught_on_the_nonlinear_model(table1):
    """u = +K x: saturation bounds the runaway, but the body never settles."""
    d, cs = table1
    sc = Scenario(duration=1.0, x0=_x0(cs), delay_samples=1)
    r = simulate_closed_loop(d.interface, cs.plant, -cs["dlqr"].K, sc, integrator="rk4",
                             settling_band=5e-6)
    m = r.metrics
    assert m.lost_pinning or m.settling_time_s == np.inf
    assert m.steady_state_error_mm > 0.05 or m.steady_state_attitude_error_deg > 1.0


def test_scenario_refuses_bad_input():
    from fpcontrol.errors import SimulationError

    with pytest.raises(SimulationError, match="duration"):
        Scenario(duration=-1.0, x0=np.zeros(13))
    with pytest.raises(SimulationError, match="x0"):
        Scenario(duration=1.0, x0=np.zeros(12))
    with pytest.raises(SimulationError, match="delay_samples"):
        Scenario(duration=1.0, x0=np.zeros(13), delay_samples=-1)


# ---------------------------------------------------------------- the gate's integration (issue 18)
def test_rk4_substeps_hold_the_step_eigenvalue_bound(table1):
    """The step rule: the fewest RK4 steps per sample with |lambda|max h <= the bound."""
    from fpcontrol.verify.closedloop import RK4_MAX_STEP_EIGENVALUE, rk4_substeps

    _, cs = table1
    lam = np.abs(np.linalg.eigvals(cs.plant.A)).max()
    dt = cs["dlqr"].sample_time
    s = rk4_substeps(cs.plant, dt)
    assert lam * dt / s <= RK4_MAX_STEP_EIGENVALUE < lam * dt / (s - 1) if s > 1 else True
    assert s == 2  # Table I: |lambda|max T = 0.146 at 1 ms
    assert rk4_substeps(cs.plant, 10 * dt) == int(np.ceil(lam * 10 * dt / RK4_MAX_STEP_EIGENVALUE))


def test_compiled_truth_of_a_single_run_equals_the_numpy_model(table1):
    """simulate_closed_loop's RK4 on the compiled image model against the numpy model it
    replaces (the reference): same arithmetic in the same order, round-off only."""
    from fpcontrol.plant import compiled

    if not compiled.available():  # the test then checks the refusal instead
        d, cs = table1
        sc = Scenario(duration=0.05, x0=_x0(cs), delay_samples=1, reference=cs.reference)
        with pytest.raises(Exception, match="kernel = 'compiled' cannot run"):
            simulate_closed_loop(d.interface, cs.plant, cs["dlqr"], sc, integrator="rk4", kernel="compiled")
        return
    d, cs = table1
    sc = Scenario(duration=0.3, x0=_x0(cs), delay_samples=1, reference=cs.reference,
                  disturbance_force=[1e-3, 0, 0], disturbance_torque=[0, 1e-6, 0])
    a = simulate_closed_loop(d.interface, cs.plant, cs["dlqr"], sc, integrator="rk4", substeps=2,
                             kernel="compiled", linear_prediction=False)
    b = simulate_closed_loop(d.interface, cs.plant, cs["dlqr"], sc, integrator="rk4", substeps=2,
                             kernel="numpy", linear_prediction=False)
    assert "compiled image model" in a.integrator and "compiled" not in b.integrator
    scale = np.abs(b.dx[:, 0:3]).max()
    # 1e-12 of the motion: the compiled path's contract (tests/test_compiled.py), 300 samples
    assert np.abs(a.dx - b.dx).max() <= 1e-12 * scale
    with pytest.raises(Exception, match="kernel = 'fast'"):
        simulate_closed_loop(d.interface, cs.plant, cs["dlqr"], sc, integrator="rk4", kernel="fast")


def _gate_integration_error(design_path, duration):
    from fpcontrol.verify.gate import _integration

    d = load_design(design_path)
    cs = synthesize(d, mpc=False, nmpc=False)
    name = d.requirements.controller
    ctrl = cs[name]
    req = d.requirements
    x0 = state_from_deviation(np.r_[req.initial_offset, np.zeros(3), req.initial_rotation, np.zeros(3)],
                              loop_equilibrium(cs.plant))
    sc = Scenario(duration=duration, x0=x0, delay_samples=req.delay_samples, reference=cs.reference)
    kw = _integration(cs.plant, ctrl)
    assert kw["integrator"] == "rk4"
    gate = simulate_closed_loop(d.model, cs.plant, ctrl, sc, **kw, linear_prediction=False)
    ref = simulate_closed_loop(d.model, cs.plant, ctrl, sc, integrator="dop853", rtol=1e-12, atol=1e-15,
                               linear_prediction=False)
    scale = np.abs(ref.dx[:, 0:3]).max()
    return np.abs(gate.dx[:, 0:3] - ref.dx[:, 0:3]).max() / scale, kw["substeps"]


def test_the_gate_integration_is_within_1e6_of_dop853_on_table1():
    """The nominal run's RK4 (steps from rk4_substeps) against DOP853 at rtol 1e-12, 0.3 s of
    Table I's nominal run: the bound RK4_MAX_STEP_EIGENVALUE promises 1e-6 of the motion
    (measured 1.8e-7 over 2 s; the first 0.3 s hold the largest transient)."""
    err, steps = _gate_integration_error(TABLE1, 0.3)
    assert steps == 2
    assert err < 1e-6, f"RK4 position error {err:.3g} of the motion"


@pytest.mark.slow
@pytest.mark.parametrize("name", ["zhu2018_table1", "lab_gravity", "cubesat_free_target"])
def test_the_gate_integration_is_within_1e6_of_dop853_on_the_shipped_designs(name):
    """Every shipped design's nominal run as the gate integrates it, over its first 2 s,
    against DOP853 at rtol 1e-12 (the output-feedback cubesat's truth is the same model; its
    run depends on the sensor noise draws, so its own test is the gate's verdict)."""
    d = load_design(ROOT / "designs" / f"{name}.toml")
    err, _ = _gate_integration_error(ROOT / "designs" / f"{name}.toml", min(2.0, d.requirements.duration))
    assert err < 1e-6, f"{name}: RK4 position error {err:.3g} of the motion"
