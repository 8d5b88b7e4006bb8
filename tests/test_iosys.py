"""Controllers and the model as python-control systems, run through python-control and
compared with fpcontrol's own results."""

from __future__ import annotations

from pathlib import Path

import control as ct
import numpy as np
import pytest

from fpcontrol.controllers import synthesize
from fpcontrol.controllers.iosys import controller_nlsys
from fpcontrol.controllers.mpc import LinearMPC
from fpcontrol.design import load_design
from fpcontrol.plant.simulation import simulate
from fpcontrol.plant.states import LINEAR_STATE_NAMES, STATE_NAMES
from fpcontrol.verify.closedloop import Scenario, simulate_closed_loop, state_from_deviation
from fpcontrol.verify.margins import loop_margins

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def table1():
    d = load_design(ROOT / "designs" / "zhu2018_table1.toml")
    return d, synthesize(d, nmpc=False)


def _sorted(ev):
    ev = np.asarray(ev, dtype=complex)
    return ev[np.lexsort((ev.imag, ev.real))]


@pytest.mark.parametrize("name", ["dlqr", "dlqi", "lqr"])
def test_lqr_statespace_in_feedback_has_the_synthesized_closed_loop_poles(table1, name):
    d, cs = table1
    ctrl = cs[name]
    K = ctrl.to_statespace()
    assert K.isdtime() and K.dt == ctrl.sample_time
    assert K.output_labels == list(cs.plant.inputs)
    assert K.input_labels[:12] == list(cs.plant.states) and K.input_labels[12] == "x_ref"
    assert K.state_labels == [f"int_{s}" for s in ctrl.integrated]
    G = cs.plant.discrete  # outputs = the 12 states (no [sensors])
    loop = ct.feedback(G, K[:, :12], sign=+1)  # the law carries its own minus sign
    got = _sorted(np.linalg.eigvals(loop.A))
    if ctrl.discrete:
        want = _sorted(ctrl.poles)
    else:  # the continuous design flown sampled: its poles are those of Ad - Bd K
        want = _sorted(np.linalg.eigvals(np.asarray(G.A) - np.asarray(G.B) @ ctrl.K))
    # eigenvalues of the same matrix formed two ways: round-off of a 15x15 eigensolve
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-9)


def test_lqr_statespace_equals_step_while_unsaturated(table1):
    d, cs = table1
    ctrl = cs["dlqi"]
    K = ctrl.to_statespace()
    rng = np.random.default_rng(3)
    ref = cs.reference
    xs = rng.normal(size=(40, 12)) * 1e-6
    inputs = np.hstack([xs, np.tile(ref, (40, 1))]).T
    resp = ct.input_output_response(K, np.arange(40) * ctrl.sample_time, inputs)
    ctrl.reset()
    want = np.array([ctrl.step(x, ref).u for x in xs])
    np.testing.assert_allclose(resp.outputs.T, want, rtol=0, atol=1e-14)  # same sums, other order


def test_interface_nlsys_integrates_the_same_model_as_simulate(table1):
    d, cs = table1
    sys = d.interface.to_nlsys()
    assert sys.state_labels == list(STATE_NAMES) and sys.input_labels == list(d.interface.input_names)
    dx0 = np.r_[1e-5, 0, -2e-5, np.zeros(3), 1e-3, 0, 0, np.zeros(3)]
    x0 = state_from_deviation(dx0, cs.plant.equilibrium)
    ref = simulate(d.interface, x0, 0.05, sample_time=1e-3, rtol=1e-11, atol=1e-14)
    t = ref.t
    resp = ct.input_output_response(sys, t, np.zeros((6, t.size)), X0=x0,
                                    solve_ivp_kwargs={"method": "DOP853", "rtol": 1e-11, "atol": 1e-14})
    # two adaptive integrators at rtol 1e-11 on a 20 um oscillation: agreement to 1e-9 m
    np.testing.assert_allclose(resp.states[0:3].T, ref.x[:, 0:3], rtol=0, atol=1e-9)


def test_mpc_as_nlsys_flies_like_fpcontrol_on_the_linear_plant(table1):
    d, cs = table1
    p = cs["mpc"].problem
    mpc = LinearMPC(p, "daqp", max_iterations=cs["mpc"].max_iterations)
    ref = cs.reference
    C = controller_nlsys(mpc, reference=ref)
    assert C.isdtime() and C.output_labels == list(cs.plant.inputs)
    G = cs.plant.discrete
    loop = ct.interconnect([G, C], inplist=[], outlist=list(cs.plant.states),
                           connections=[[f"mpc.{s}", f"{G.name}.{s}"] for s in LINEAR_STATE_NAMES]
                           + [[f"{G.name}.{u}", f"mpc.{u}"] for u in cs.plant.inputs], dt=G.dt)
    n = 60
    dx0 = np.r_[5e-5, -5e-5, 0, np.zeros(3), np.deg2rad(0.2), 0, 0, np.zeros(3)]
    x0 = np.r_[dx0, np.zeros(len(C.state_labels))]
    resp = ct.input_output_response(loop, np.arange(n + 1) * G.dt, 0, X0=x0)
    # fpcontrol's linear prediction of the same loop: one sample of delay, the same MPC
    scen = Scenario(duration=n * G.dt, x0=state_from_deviation(dx0, cs.plant.equilibrium), reference=ref,
                    delay_samples=1)
    run = simulate_closed_loop(d.interface, cs.plant, mpc, scen, integrator="rk4")
    # ZOH models from expm (fpcontrol) and c2d (python-control): round-off of the model only
    np.testing.assert_allclose(resp.outputs.T, run.linear_dx, rtol=0, atol=1e-12)


def test_margins_loops_are_statespace_systems_python_control_agrees_with(table1):
    d, cs = table1
    m = loop_margins(cs.plant, cs["dlqr"], discrete=True, delay_samples=1,
                     input_scale=d.interface.input_limits)
    L = m.loop_system
    assert isinstance(L, ct.StateSpace) and L.dt == m.sample_time
    for j, ch in enumerate(m.channels):
        S = m.channel_system(j)
        # python-control closes the channel's loop under gain: stable just below fpcontrol's
        # gain margin, unstable just above (0.1 dB on either side: fpcontrol's search tolerance)
        for db, stable in ((ch.gain_margin_db - 0.1, True), (ch.gain_margin_db + 0.1, False)):
            if not np.isfinite(ch.gain_margin_db):
                break
            cl = ct.feedback(10 ** (db / 20) * S, 1)
            assert (np.max(np.abs(cl.poles())) < 1.0) == stable, (j, db)
        if np.isfinite(ch.phase_margin_deg):
            # python-control's frequency response at fpcontrol's crossover: |L| = 1 and the
            # phase 180 deg + the margin from -360 (crossover search tolerance 1e-6 relative)
            L = complex(S(np.exp(1j * ch.crossover_rad_s * m.sample_time)))
            assert abs(L) == pytest.approx(1.0, rel=1e-4), j
            pm = (np.degrees(np.angle(L)) + 180.0) % 360.0
            assert min(pm, 360 - pm) == pytest.approx(ch.phase_margin_deg, abs=0.05), j


def test_nmpc_as_nlsys_flies_like_fpcontrol_on_the_linear_plant():
    d = load_design(ROOT / "designs" / "zhu2018_table1.toml")
    cs = synthesize(d, mpc=False)
    nmpc = cs["nmpc"]
    C = controller_nlsys(nmpc, reference=cs.reference, name="nmpc")
    assert len(C.state_labels) == 6 + nmpc._layout.nw  # the input held, then the shooting plan
    G = cs.plant.discrete
    loop = ct.interconnect([G, C], inplist=[], outlist=list(cs.plant.states),
                           connections=[[f"nmpc.{s}", f"{G.name}.{s}"] for s in LINEAR_STATE_NAMES]
                           + [[f"{G.name}.{u}", f"nmpc.{u}"] for u in cs.plant.inputs], dt=G.dt)
    n = 15
    dx0 = np.r_[5e-5, -5e-5, 0, np.zeros(9)]
    resp = ct.input_output_response(loop, np.arange(n + 1) * G.dt, 0,
                                    X0=np.r_[dx0, np.zeros(len(C.state_labels))])
    scen = Scenario(duration=n * G.dt, x0=state_from_deviation(dx0, cs.plant.equilibrium),
                    reference=cs.reference, delay_samples=1)
    run = simulate_closed_loop(d.interface, cs.plant, nmpc, scen, integrator="rk4")
    # the linear prediction feeds the NMPC the 13-state of each deviation, the adapter the
    # deviation (which the NMPC maps to the same state): round-off of that map and the model
    np.testing.assert_allclose(resp.outputs.T, run.linear_dx, rtol=0, atol=1e-11)
