"""Controllers on the relative plant flown against the two-body nonlinear model: the loop
measures the chaser relative to the target, momentum changes only by the actuators'
impulse, a very heavy target is the fixed plane, the gate can fail, the target's motion."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from conftest import ROOT

from fpcontrol import RigidBody
from fpcontrol.controllers import synthesize
from fpcontrol.design import load_design
from fpcontrol.errors import SimulationError
from fpcontrol.plant.linearization import linearize
from fpcontrol.plant.rotations import rotation_matrix
from fpcontrol.plant.twobody import TwoBody
from fpcontrol.verify.closedloop import (
    Scenario,
    deviation_from_state,
    loop_equilibrium,
    simulate_closed_loop,
    state_from_deviation,
)
from fpcontrol.verify.montecarlo import run_monte_carlo
from fpcontrol.verify.target import target_motion

FREE = ROOT / "designs" / "cubesat_free_target.toml"
FIXED = ROOT / "designs" / "cubesat_docking.toml"


@pytest.fixture(scope="module")
def free():
    d = load_design(FREE)
    return d, synthesize(d, mpc=False, nmpc=False)


def _dx0(req):
    return np.r_[req.initial_offset, np.zeros(3), req.initial_rotation, np.zeros(3)]


def test_the_loop_measures_the_chaser_relative_to_the_target(free):
    d, cs = free
    req = d.requirements
    eq = loop_equilibrium(cs.plant)
    x0 = state_from_deviation(_dx0(req), eq)
    assert x0.shape == (26,)
    np.testing.assert_allclose(deviation_from_state(x0, eq), _dx0(req), atol=1e-15)
    res = simulate_closed_loop(d.model, cs.plant, cs.dlqr,
                               Scenario(duration=2.0, x0=x0, delay_samples=1), integrator="rk4")
    assert not res.lost_pinning and res.x.shape == (201, 26)
    # the deviations are those of the relative states, whatever the target does
    np.testing.assert_allclose(res.dx, deviation_from_state(d.model.relative_states(res.x), eq.relative),
                               atol=1e-15)
    # the relative plant predicts the nonlinear two-body run (the 0.7 mm release stays inside
    # the linear envelope): within 3 % of the largest excursion
    assert res.linear_error() < 0.03 * np.abs(res.dx[:, 0:3]).max()
    # the target recoils and turns: the pin pulls it toward the displaced chaser
    tm = target_motion(res.t, res.x, d.model.chaser.mass, d.model.target.mass)
    assert tm.peak_displacement_norm > 1e-4 and tm.peak_rotation > 1e-3


def test_momentum_changes_only_by_the_thrusters_impulse(free):
    d, cs = free
    eq = loop_equilibrium(cs.plant)
    x0 = state_from_deviation(_dx0(d.requirements), eq)
    res = simulate_closed_loop(d.model, cs.plant, cs.dlqr,
                               Scenario(duration=1.0, x0=x0, delay_samples=1), integrator="rk4",
                               linear_prediction=False)
    P, _ = d.model.momentum(res.x)
    Fb, _, _, _ = d.model.input_allocation()
    dt = res.t[1] - res.t[0]
    # body-frame thrust held over each sample, turned into the inertial frame with the
    # chaser's attitude at mid-sample (the attitude changes by ~1e-4 rad per sample)
    R0 = rotation_matrix(res.x[:-1, 6:10])
    R1 = rotation_matrix(res.x[1:, 6:10])
    f_body = (Fb @ (res.u + eq.inputs).T).T
    impulse = np.cumsum(np.einsum("nij,nj->ni", 0.5 * (R0 + R1), f_body) * dt, axis=0)
    # the pinning forces are internal: only the chaser's thrust changes the pair's momentum
    scale = np.abs(impulse).max()
    assert scale > 1e-3  # a real impulse (N*s)
    np.testing.assert_allclose(P[1:] - P[0], impulse, rtol=0, atol=1e-3 * scale)


def test_a_very_heavy_target_flies_the_fixed_plane_loop():
    d = load_design(FIXED)
    cs = synthesize(d, mpc=False, nmpc=False)
    # 2.5e8 times the chaser's mass (1e9 kg is the largest number a design accepts)
    heavy = TwoBody(d.interface, RigidBody(1e9, np.diag([1e8, 1e8, 1e8])))
    plant = linearize(heavy, sample_time=d.sample_time)
    dx0 = _dx0(d.requirements)
    fixed = simulate_closed_loop(d.interface, cs.plant, cs.dlqr, Scenario(
        duration=1.0, x0=state_from_deviation(dx0, cs.plant.equilibrium), delay_samples=1),
        integrator="rk4", linear_prediction=False)
    eq = loop_equilibrium(plant)
    free = simulate_closed_loop(heavy, plant, cs.dlqr, Scenario(
        duration=1.0, x0=state_from_deviation(dx0, eq), delay_samples=1), integrator="rk4",
        linear_prediction=False)
    # the same gain on the same (to 4e-9) relative states: the same run, to the target's
    # 4e-9 recoil amplified by the loop
    scale = np.abs(fixed.dx).max(axis=0) + 1e-12
    assert np.max(np.abs(free.dx - fixed.dx) / scale) < 1e-6


@pytest.mark.slow
def test_a_broken_free_target_design_fails_the_gate(tmp_path):
    # thrusters, wheels and coils a hundred times weaker: saturated, the LQR cannot damp the
    # release (with ten times weaker thrusters alone the coils and wheels still hold it)
    text = FREE.read_text()
    for old, new in (("force_limit_N = [0.5, 0.5, 0.5]", "force_limit_N = [0.005, 0.005, 0.005]"),
                     ("torque_limit_N_m = [5e-3, 5e-3, 5e-3]", "torque_limit_N_m = [5e-5, 5e-5, 5e-5]"),
                     ("current_limit_A = 1.0", "current_limit_A = 0.01"),
                     ('name = "cubesat_free_target"', 'name = "weak_free_target"')):
        assert old in text, old
        text = text.replace(old, new)
    bad = tmp_path / "weak_free_target.toml"
    bad.write_text(text)
    junit = tmp_path / "j.xml"
    # the gate's verify, nominal run only (the shipped design's check, Monte Carlo and
    # manoeuvre included, is tests/test_check.py)
    r = subprocess.run([sys.executable, "-m", "fpcontrol.cli", "verify", str(bad), "--runs", "0",
                        "--no-maneuver", "--junit", str(junit)], capture_output=True, text=True,
                       cwd=ROOT, timeout=600)
    assert r.returncode == 1, r.stdout + r.stderr
    failed = {c.get("name") for c in ET.parse(junit).getroot().findall(".//testcase[failure]")}
    assert {"settling_time_s", "max_steady_state_error_mm"} <= failed
    assert "FAIL" in r.stdout


def test_monte_carlo_on_two_bodies(free):
    import dataclasses

    from fpcontrol.plant.envelope import validity_envelope
    from fpcontrol.verify.gate import envelope_bound

    d, cs = free
    # as the gate does: the 5 % validity envelope of the interface (in the target frame)
    # bounds the excursions relative to the target
    bound = envelope_bound(validity_envelope(d.interface, cs.plant.equilibrium))
    req = dataclasses.replace(d.requirements, envelope_bound=bound)
    mc = run_monte_carlo(d, cs.plant, cs.dlqr, req, d.uncertainty, runs=6, seed=3)
    assert mc.runs == 6 and mc.lost_pinning == 0
    # every run flies its own perturbed chaser and target, from its own relative release
    assert mc.pass_rate_pct == 100.0


def test_target_motion_of_a_known_history():
    t = np.linspace(0.0, 2.0, 21)
    x = np.zeros((21, 26))
    x[:, 6:10] = [0, 0, 0, 1]
    x[:, 13] = 1.0 + 0.01 * t  # the target drifts along x at 10 mm/s
    x[:, 16] = 0.01
    ang = 0.05 * t  # and turns about z at 0.05 rad/s
    x[:, 21], x[:, 22] = np.sin(ang / 2), np.cos(ang / 2)
    x[:, 25] = 0.05
    x[:, 0] = -3.0 * x[:, 13]  # a chaser of one third the mass moving the other way
    tm = target_motion(t, x, 1.0, 3.0)
    np.testing.assert_allclose(tm.peak_displacement, [0.02, 0, 0], atol=1e-15)
    assert tm.peak_rotation == pytest.approx(0.1, rel=1e-12)
    assert tm.final_rotation == pytest.approx(0.1, rel=1e-12)
    np.testing.assert_allclose(tm.final_velocity, [0.01, 0, 0])
    np.testing.assert_allclose(tm.final_rate, [0, 0, 0.05])
    assert tm.peak_centre_of_mass_drift == pytest.approx(0.0, abs=1e-15)
    assert tm.to_dict()["peak_displacement_norm_m"] == pytest.approx(0.02)
    with pytest.raises(SimulationError, match=r"\(N, 26\)"):
        target_motion(t, x[:, :13], 1.0, 3.0)


def test_scenario_states_must_match_the_model(free):
    d, cs = free
    with pytest.raises(SimulationError, match="x0 has 13 states; the model flown has 26"):
        simulate_closed_loop(d.model, cs.plant, cs.dlqr,
                             Scenario(duration=0.1, x0=d.interface.field_cooled_state()))
    with pytest.raises(SimulationError, match="13 \\(or 26 for a free target\\)"):
        Scenario(duration=0.1, x0=np.zeros(7))


def test_target_thrusters_are_inputs_of_the_controllers():
    from fpcontrol.design import loads_design

    text = FREE.read_text().replace("[[target.superconductors]]",
                                    "[target.actuators]\nforce_limit_N = [1.0, 1.0, 1.0]\n\n"
                                    "[[target.superconductors]]", 1)
    d = loads_design(text, where="with_target_thrusters.toml")
    assert d.model.input_names[-3:] == ("target_fx", "target_fy", "target_fz")
    cs = synthesize(d, nmpc=False)
    assert cs.plant.inputs == d.model.input_names
    # the MPC's input limits are the model's, the target's thrusters included
    np.testing.assert_array_equal(cs.mpc.problem.input_limits, d.input_limits)
    eq = loop_equilibrium(cs.plant)
    res = simulate_closed_loop(d.model, cs.plant, cs.dlqr, Scenario(
        duration=1.0, x0=state_from_deviation(_dx0(d.requirements), eq), delay_samples=1),
        integrator="rk4", linear_prediction=False)
    j = d.model.input_names.index("target_fy")
    # the LQR pushes the target too, and the loop flies it: the target's thrust changes
    # the pair's momentum along with the chaser's
    assert np.abs(res.u[:, j]).max() > 1e-3
    assert not res.lost_pinning
