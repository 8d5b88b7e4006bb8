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
