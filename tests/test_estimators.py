"""Estimators: the steady-state filter equals python-control's dlqe, unobservable modes are
named, and the multiplicative EKF is consistent (NEES and NIS inside their 95 % χ² bounds
over Monte Carlo runs) — and shown inconsistent when its model is wrong."""

import dataclasses

import numpy as np
import pytest
from conftest import ROOT
from helpers import truth_step

from fpcontrol import load_design
from fpcontrol.controllers import synthesize
from fpcontrol.controllers.estimators import (
    MultiplicativeEKF,
    _augmented,
    check_observable,
    estimator_model,
    steady_state_kf,
)
from fpcontrol.errors import SynthesisError
from fpcontrol.plant.sensors import SensorSimulator
from fpcontrol.verify.closedloop import simulate_batch, state_from_deviation
from fpcontrol.verify.estimation import chi2_bounds

CUBESAT = ROOT / "designs" / "cubesat_docking.toml"


@pytest.fixture(scope="module")
def cubesat():
    d = load_design(CUBESAT)
    cs = synthesize(d, mpc=False, nmpc=False)
    return d, cs



def test_steady_state_filter_equals_python_control_dlqe(cubesat):
    import control

    _, cs = cubesat
    kf = cs.kalman
    Phi, Q, _, C, R = _augmented(cs.estimator)
    L, P, _ = control.dlqe(Phi, np.eye(Phi.shape[0]), C, Q, np.diag(R))
    from fpcontrol.controllers.riccati import riccati_residual

    # both solve the same filter DARE: ours (scaled) to round-off, slycot's (unscaled, on
    # variances spanning 1e-16..1e-6 of m², T², N², ...) to its own 1e-8
    assert riccati_residual(Phi.T, C.T, Q, np.diag(R), kf.P, discrete=True) < 1e-12
    assert riccati_residual(Phi.T, C.T, Q, np.diag(R), P, discrete=True) < 1e-7
    # and agree where the data determine the answer: the plant and bias states (as
    # correlations, 1e-3) and every gain (in sigma of the state per sigma of the channel);
    # the constant-torque states, seen through a 1e-5 N*m prior only, differ at slycot's
    # residual level
    sd = np.sqrt(np.diag(kf.P))
    assert np.abs((P - kf.P) / np.outer(sd, sd))[:19, :19].max() < 1e-3
    gain = np.abs(L - kf.L) / (sd[:, None] / np.sqrt(R)[None, :])
    assert gain.max() < 1e-3
    assert np.all(np.abs(kf.poles) < 1.0)


def test_without_the_pose_sensor_the_disturbance_and_probe_offsets_are_unobservable(cubesat):
    d, cs = cubesat
    model = estimator_model(cs.plant, d.sensors.without("pose"), d.estimator, d.interface, sample_time=0.01)
    with pytest.raises(SynthesisError) as e:
        check_observable(model, where=str(CUBESAT))
    msg = str(e.value)
    assert "dist_" in msg and "eigenvalue 0 1/s" in msg and "not observable from sensors gyro, hall_ne" in msg
    assert str(CUBESAT) in msg and "pose" in msg
    check_observable(cs.estimator, where="x")  # with the pose sensor: every mode seen


def test_removing_the_pose_sensor_fails_the_design_with_the_modes_named(tmp_path):
    import subprocess
    import sys

    text = CUBESAT.read_text()
    start = text.index("[[sensors]]\nname = \"pose\"")
    end = text.index("[[sensors]]", start + 5)
    bad = tmp_path / "no_pose.toml"
    assert 'feedback = "output"' in text  # the shipped gate flies the estimator
    bad.write_text(text[:start] + text[end:])
    r = subprocess.run([sys.executable, "-m", "fpcontrol.cli", "check", str(bad), "--no-monte-carlo", "-q"],
                       capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 2, r.stdout + r.stderr
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "not observable from sensors gyro, hall_ne, hall_se, hall_nw, hall_sw" in err[0]
    assert "dist_" in err[0] and str(bad) in err[0]


#: A prior inside the linear model's validity envelope (0.40 mm along z at 5 %): the batch
#: EKF keeps its Jacobians at the equilibrium, which is what the consistency test holds.
SMALL_PRIOR = np.r_[np.full(3, 1e-4), np.full(3, 1e-4),
                    np.full(3, np.radians(0.05)), np.full(3, np.radians(0.05))]


def _small(model):
    P0 = model.P0.copy()
    P0[:12] = SMALL_PRIOR ** 2
    return dataclasses.replace(model, P0=P0)


def _consistency_runs(d, cs, model, runs=32, duration=1.0, seed=3, sensors=None):
    """Truth = the filter's own model: nominal interface, white force/torque noise of the
    filter's densities, initial state and biases drawn from the filter's prior."""
    eq = cs.plant.equilibrium
    rng = np.random.default_rng(seed)
    std = np.sqrt(model.P0[:12])
    x0 = np.array([state_from_deviation(rng.standard_normal(12) * std, eq) for _ in range(runs)])
    dt = model.sample_time
    pn = (d.estimator.force_noise / np.sqrt(dt), d.estimator.torque_noise / np.sqrt(dt))
    return simulate_batch([d.interface] * runs, cs.plant, cs["dlqr"], x0, duration=duration,
                          delay_samples=1, estimator=model, process_noise=pn, keep_nees=True,
                          noise_seeds=[np.random.SeedSequence([seed, i]) for i in range(runs)],
                          sensors=sensors)


def test_ekf_nees_and_nis_inside_the_95pct_chi2_bounds(cubesat):
    d, cs = cubesat
    res = _consistency_runs(d, cs, _small(cs.estimator))
    nees = res.nees  # (runs, samples)
    runs = nees.shape[0]
    lo, hi = chi2_bounds(12, runs)
    avg = np.nanmean(nees, axis=0)[10:]  # from 0.1 s: the prior has been replaced by data
    inside = np.mean((avg >= lo) & (avg <= hi))
    # 95 % of the samples expected inside; consecutive samples are correlated, so allow 85 %
    assert inside >= 0.85, (inside, lo, hi, np.percentile(avg, [5, 50, 95]))
    assert lo < np.mean(avg) < hi


def test_nis_of_every_sensor_inside_its_bounds(cubesat):
    """The NIS of each sensor, averaged over independent runs at each update, against the
    two-sided 95 % chi-square bounds of that average (runs x channels degrees of freedom)."""
    d, cs = cubesat
    model = _small(cs.estimator)
    runs = 32
    rng = [np.random.default_rng(i) for i in range(runs)]
    ekf = MultiplicativeEKF(model, jacobians="equilibrium")
    sim = SensorSimulator(model.suite, model.sample_time, rng, draw_biases=True)
    ekf.reset(runs)
    eq = cs.plant.equilibrium
    X = np.tile(np.concatenate([eq.position, np.zeros(3), eq.quaternion, np.zeros(3)]), (runs, 1))
    u = np.zeros((runs, d.interface.n_inputs))
    for k in range(200):  # the truth at rest at the equilibrium: only the sensors move
        ekf.update(sim.sample(k, X, u, d.interface), u)
        ekf.predict(u)
    for i, s in enumerate(model.suite):
        avg = np.nanmean(np.array(ekf.nis[i]), axis=1)  # (updates,): the mean over runs
        lo, hi = chi2_bounds(s.n_channels, runs)
        # 95 % of the updates expected inside, 2.5 % above; successive updates are
        # correlated (slowly converging bias states), so 80 % inside and at most 5 % above.
        # The filter's velocity and rate process noise is not in this still truth: the
        # gyro's NIS may sit low (about 15 % of its updates below), never high
        assert np.mean(avg > hi) <= 0.05, (s.name, np.percentile(avg, [5, 50, 95]), lo, hi)
        assert np.mean((avg >= lo) & (avg <= hi)) >= 0.8, (s.name, np.percentile(avg, [5, 50, 95]), lo, hi)


def test_a_filter_that_believes_its_hall_probes_ten_times_better_fails_the_nis_test(cubesat):
    """The NIS test can fail: the filter told the probes read with 1 uT instead of 10 uT."""
    from fpcontrol.plant.sensors import SensorSuite

    d, cs = cubesat
    truth = cs.estimator.suite
    told = SensorSuite(tuple(dataclasses.replace(s, noise_std=s.noise_std / 10.0) if s.kind == "hall" else s
                             for s in truth))
    model = _small(estimator_model(cs.plant, told, d.estimator, d.interface, sample_time=0.01))
    runs = 16
    ekf = MultiplicativeEKF(model, jacobians="equilibrium")
    sim = SensorSimulator(truth, model.sample_time, [np.random.default_rng(i) for i in range(runs)],
                          draw_biases=True)
    ekf.reset(runs)
    eq = cs.plant.equilibrium
    X = np.tile(np.concatenate([eq.position, np.zeros(3), eq.quaternion, np.zeros(3)]), (runs, 1))
    u = np.zeros((runs, d.interface.n_inputs))
    for k in range(100):
        ekf.update(sim.sample(k, X, u, d.interface), u)
        ekf.predict(u)
    i = [s.name for s in model.suite].index("hall_ne")
    avg = np.nanmean(np.array(ekf.nis[i]), axis=1)
    _, hi = chi2_bounds(1, runs)
    assert np.mean(avg > hi) > 0.9, np.percentile(avg, [5, 50, 95])


def test_a_filter_that_ignores_the_pose_latency_fails_the_nees_test(cubesat):
    """The test can fail: with the pose sensor and the gyro only (the Hall probes would
    make the pose nearly redundant), the filter told the pose arrives without its 50 ms
    latency (the measurement applied as if current) leaves the χ² bounds; the one that
    clones the state at the capture stays inside."""
    from fpcontrol.plant.sensors import SensorSuite

    d, cs = cubesat
    # a 10 um camera: the 50 ms lag (about 60 um of the pinning oscillation) is then far
    # above the noise
    suite = SensorSuite(tuple(
        dataclasses.replace(s, noise_std=s.noise_std / 10.0) if s.name == "pose" else s
        for s in d.sensors if s.name in ("pose", "gyro")))
    truth_model = _small(estimator_model(cs.plant, suite, d.estimator, d.interface, sample_time=0.01))
    wrong_suite = SensorSuite(tuple(dataclasses.replace(s, latency_samples=0) if s.name == "pose" else s
                                    for s in suite))
    wrong = dataclasses.replace(truth_model, suite=wrong_suite)
    # the truth still delays the pose (its own suite); the wrong filter does not know
    res_ok = _consistency_runs(d, cs, truth_model, runs=16)
    res_bad = _consistency_runs(d, cs, wrong, runs=16, sensors=suite)
    lo, hi = chi2_bounds(12, 16)
    good = np.nanmean(res_ok.nees, axis=0)[10:]
    bad = np.nanmean(res_bad.nees, axis=0)[10:]
    # the consistent filter's time-averaged NEES sits inside the bounds (12 expected)...
    assert lo < np.mean(good) < hi, np.percentile(good, [5, 50, 95])
    # ... the latency-blind one above them most of the time
    assert np.mean(bad > hi) > 0.5, np.percentile(bad, [5, 50, 95])


def test_estimate_and_equilibrium_jacobians_agree_near_the_equilibrium(cubesat):
    """Within the station-keeping excursions the EKF relinearized at its estimate and the
    one with the equilibrium's Jacobians give the same estimates (the batch shortcut)."""
    d, cs = cubesat
    model = cs.estimator
    out = {}
    for jac in ("estimate", "equilibrium"):
        rng = [np.random.default_rng(5)]
        ekf = MultiplicativeEKF(model, jacobians=jac)
        sim = SensorSimulator(model.suite, model.sample_time, rng)
        ekf.reset(1)
        eq = cs.plant.equilibrium
        X = state_from_deviation(np.r_[3e-4, -2e-4, 1e-4, np.zeros(3), 0.005, 0, 0, np.zeros(3)], eq)[None]
        u = np.zeros((1, d.interface.n_inputs))
        for k in range(60):
            ekf.update(sim.sample(k, X, u, d.interface), u)
            ekf.predict(u)
            X = X.copy()
        out[jac] = ekf.estimate()[0][0]
    # the 0.4 mm offset is a tenth of the linear model's 5 % bound: the estimates agree to
    # 2 % of it
    assert np.abs(out["estimate"][0:3] - out["equilibrium"][0:3]).max() < 0.02 * 3e-4 + 2e-6


def _fly_ekf_open_loop(d, cs, fast, runs=4, samples=40):
    """The EKF (relinearized at its estimate) on a fixed record: truth off the equilibrium
    under a varying input, sensors with drawn biases, dropouts and the pose latency."""
    model = cs.estimator
    eq = cs.plant.equilibrium
    itf = d.interface
    rng = np.random.default_rng(11)
    std = np.sqrt(model.P0[:12])
    X = np.array([state_from_deviation(rng.standard_normal(12) * std, eq) for _ in range(runs)])
    sim = SensorSimulator(model.suite, model.sample_time, [np.random.default_rng(i) for i in range(runs)],
                          draw_biases=True)
    ekf = MultiplicativeEKF(model, fast=fast)
    ekf.reset(runs)
    u_eq = np.asarray(eq.inputs, dtype=float)
    h = model.sample_time
    up = np.zeros((runs, u_eq.size))
    est, sig = [], []
    for k in range(samples):
        u = 1e-3 * np.sin(0.1 * k + np.arange(runs)[:, None] + np.arange(u_eq.size)[None])
        ekf.update(sim.sample(k, X, up + u_eq, itf), up)
        est.append(ekf.estimate()[1])
        sig.append(np.sqrt(np.diagonal(ekf.covariance(), axis1=1, axis2=2)[:, :12]))
        ekf.predict(u)
        X = truth_step(itf, X, u + u_eq, h)
        up = u
    return np.array(est), np.array(sig), ekf


def test_fast_ekf_equals_the_reference_path_to_round_off(cubesat):
    """The batched, compiled EKF (the default) and the reference path (one interpreted
    CasADi step and one closed-form field Jacobian per run, einsum algebra) give the same
    estimates and covariances over a run with pose updates through their clones."""
    d, cs = cubesat
    ref, sig, _ = _fly_ekf_open_loop(d, cs, fast=False)
    fast, sig_f, ekf = _fly_ekf_open_loop(d, cs, fast=True)
    assert ekf._step is not None and ekf._fields  # the fast path ran
    # round-off, amplified by the update's cancellation (a posterior 50x tighter than the
    # prior: 1e-16 in the products becomes ~1e-11 of the correction) and by the AD-versus-
    # closed-form field Jacobians (equal to 1e-10 relative, tests/test_sensors.py): the
    # estimates agree to 1e-8 of their own standard deviation and 1e-10 of their excursion
    # (measured: 2e-10 and 5e-12; the standard deviations to 2e-12)
    gap = np.abs(fast - ref)
    assert (gap / sig).max() < 1e-8, (gap / sig).max()
    assert (gap.max(axis=(0, 1)) / np.abs(ref - ref[:1]).max(axis=(0, 1))).max() < 1e-10
    np.testing.assert_allclose(sig_f, sig, rtol=1e-10, atol=0)
    # and the difference is round-off, not a different filter: the estimates moved by far more
    assert (np.abs(ref[-1] - ref[0]) / sig[-1]).max() > 1.0


def test_steady_state_kf_refuses_to_fail_silently():
    """A filter whose sensors see nothing of a mode cannot be built: the Riccati solve of an
    undetectable pair is refused with the design's name, not returned."""
    d = load_design(CUBESAT)
    cs = synthesize(d, mpc=False, nmpc=False)
    model = estimator_model(cs.plant, d.sensors.without("pose"), d.estimator, d.interface, sample_time=0.01)
    with pytest.raises(SynthesisError, match="steady-state Kalman filter"):
        steady_state_kf(model, where="probe")


@pytest.mark.slow
def test_output_feedback_gate_fails_on_the_lqg_margin_and_the_estimation_error(tmp_path):
    """A verdict can fail: the same cubesat asked for a 0.6 disk margin (its full-state loop
    has 0.95, its LQG loop 0.53) and a 1 um / 0.001 deg estimate exits 1, and the JUnit file
    names the LQG form's margin and both estimation requirements - not the full-state form."""
    import xml.etree.ElementTree as ET

    from fpcontrol.cli import main

    text = CUBESAT.read_text()
    assert 'feedback = "output"' in text  # the shipped gate is the output-feedback one
    for old, new in (("min_disk_margin = 0.5", "min_disk_margin = 0.6\nmax_estimation_error_mm = 0.001\n"
                      "max_estimation_error_deg = 0.001"),):
        assert old in text, old
        text = text.replace(old, new, 1)
    bad = tmp_path / "tight.toml"
    bad.write_text(text)
    junit = tmp_path / "tight.xml"
    code = main(["check", str(bad), "--no-monte-carlo", "--junit", str(junit)])
    assert code == 1
    failed = {c.get("name") for c in ET.parse(junit).getroot().iter("testcase")
              if c.find("failure") is not None}
    assert {"min_disk_margin[output]", "max_estimation_error_mm", "max_estimation_error_deg"} <= failed
    assert not any(n.endswith("[discrete]") or n.endswith("[continuous]") for n in failed), failed


@pytest.mark.parametrize("old, new, expect", [
    ("rate_hz = 20.0", "rate_hz = 30.0", '"pose" rate_hz = 30.0 must be the control rate 100 Hz divided'),
    ("latency_s = 0.05", "latency_s = 0.055", '"pose" latency_s = 0.055 must be a whole number of control'),
    ("latency_s = 0.05", "latency_s = 5.0", '"pose" latency_s = 5.0 is longer than [estimator] buffer_s'),
    ("noise_uT = 10.0", "noise_uT = -1.0", '"hall_ne" noise_uT = -1.0 must be > 0'),
    ("position_m = [0.04, 0.02, 0.002]", "position_m = [0.04, 0.02, -0.002]",
     "puts sensor 'hall_ne' 2 mm inside superconductor 'puck_east'"),
])
def test_bad_sensor_input_is_one_line_naming_the_sensor_and_key(tmp_path, old, new, expect):
    from fpcontrol.errors import DesignError

    text = CUBESAT.read_text()
    assert old in text
    path = tmp_path / "bad.toml"
    path.write_text(text.replace(old, new, 1))
    with pytest.raises(DesignError) as e:
        load_design(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg and expect in msg, msg


def test_the_loop_closes_once_every_sensor_has_delivered(cubesat):
    """Acquisition: with output feedback the actuators hold the equilibrium inputs until the
    slowest sensor (the pose, 50 ms late) has delivered; from then the law flies on the
    estimate. Before this the first samples flew on an estimate fed by the Hall probes alone
    and asked up to 2.5x the thrust limits (cubesat Monte Carlo)."""
    from fpcontrol.verify.closedloop import Scenario, simulate_closed_loop

    d, cs = cubesat
    req = d.requirements
    ready = max(s.latency_samples for s in cs.estimator.suite)
    assert ready == 5  # 0.05 s at 100 Hz
    x0 = state_from_deviation(np.r_[req.initial_offset, np.zeros(3), req.initial_rotation, np.zeros(3)],
                              cs.plant.equilibrium)
    r = simulate_closed_loop(d.interface, cs.plant, cs["dlqr"], Scenario(duration=0.2, x0=x0),
                             estimator=cs.estimator, integrator="rk4", linear_prediction=False)
    u = np.abs(r.u_command)
    assert np.all(u[:ready] == 0.0)
    assert np.all(u[ready:ready + 10].max(axis=1) > 1e-3)  # the law acts (mN) once acquired
    assert r.metrics.estimation_ready_s == pytest.approx(ready * d.sample_time)


def test_linear_mpc_on_the_ekf_holds_the_equilibrium(cubesat):
    """Output feedback with the linear MPC: released 0.05 mm and 0.05 deg off the
    equilibrium, the MPC flown on the EKF's estimate (sensors with noise, the pose latency)
    holds the chaser within the design's steady-state requirements once the loop has closed,
    without fallbacks or solver failures."""
    from fpcontrol.controllers.mpc import build_mpc
    from fpcontrol.verify.closedloop import (
        Scenario,
        deviation_from_state,
        loop_equilibrium,
        simulate_closed_loop,
    )

    d, cs = cubesat
    mpc = build_mpc(cs.plant, d.control.mpc, cs.weights, interface=d.interface,
                    fallback_gain=cs["dlqr"].K, input_limits=d.interface.input_limits)
    eq = loop_equilibrium(cs.plant)
    x0 = state_from_deviation(np.r_[5e-5, -5e-5, 0, np.zeros(3), np.radians(0.05), 0, 0, np.zeros(3)], eq)
    r = simulate_closed_loop(d.model, cs.plant, mpc,
                             Scenario(duration=0.3, x0=x0, reference=np.zeros(12), delay_samples=1),
                             integrator="rk4", estimator=cs.estimator)
    m = r.metrics
    assert not m.lost_pinning and m.fallbacks == 0 and m.solver_failures == 0
    req = d.requirements.thresholds
    dx = deviation_from_state(r.x, eq)
    after = r.t >= m.estimation_ready_s
    # the requirement's steady-state bounds hold at every sample once the loop has closed
    assert np.abs(dx[after, 0:3]).max() * 1e3 < req["max_steady_state_error_mm"]
    assert np.degrees(np.abs(dx[after, 6:9]).max()) < req["max_steady_state_attitude_error_deg"]
    # and the controller did act on the estimate (not a silent zero input)
    assert np.isfinite(m.estimation_error_mm) and m.max_effort_pct > 0


def test_ekf_model_functions_without_a_compiler_fall_back_to_the_interpreted_map(cubesat, monkeypatch):
    """Without a working C compiler the batched model functions stay interpreted (mapped over
    the batch), say so, and give the compiled twin's numbers."""
    from fpcontrol.controllers import _jit
    from fpcontrol.controllers.estimators import _Batched, _error_functions

    _, cs = cubesat
    model = cs.estimator
    fun = _error_functions(model.interface, model.sample_time, 6)
    shapes = [(13, 1), (6, 18)]
    fast = _Batched(fun, shapes)

    def broken(*a, **k):
        raise _jit.JITError("no C compiler (test)")
    monkeypatch.setattr(_jit, "compile_function", broken)
    slow = _Batched(fun, shapes)
    assert slow.status.startswith("interpreted") and "no C compiler (test)" in slow.status
    eq = cs.plant.equilibrium
    rng = np.random.default_rng(2)
    X = np.array([state_from_deviation(rng.standard_normal(12) * 1e-3, eq) for _ in range(3)])
    U = np.tile(eq.inputs, (3, 1)) + 1e-3 * rng.standard_normal((3, len(eq.inputs)))
    D = 1e-4 * rng.standard_normal((3, 6))
    for a, b, (r, c) in zip(fast(X, U, D), slow(X, U, D), shapes, strict=True):
        assert a.shape == b.shape == ((3, r) if c == 1 else (3, r, c))
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14 * np.abs(b).max())  # same arithmetic
    # one run against the plain call of the Function
    xn, J = fun(X[1], U[1], D[1])
    np.testing.assert_allclose(slow(X, U, D)[1][1], np.asarray(J), rtol=1e-12, atol=0)
    np.testing.assert_allclose(slow(X, U, D)[0][1], np.asarray(xn).ravel(), rtol=1e-14, atol=0)


def test_the_filter_is_initialized_from_the_first_pose_fix(cubesat):
    """Acquisition: released 10 mm out (the manoeuvre's start, 25x the linear envelope) with
    the filter's prior at the equilibrium, the EKF uses no measurement until a valid pose
    fix arrives, then starts from it, propagated over the 50 ms latency by the model. Run 1
    loses its first fix (a dropout): it is initialized a pose period later. Before, the
    Hall probes' innovations taken through the equilibrium linearization put 6 mm of error
    into the estimate (mean NEES 1245 over the manoeuvre)."""
    from fpcontrol.plant.sensors import Delivery

    d, cs = cubesat
    model = cs.estimator
    itf = d.interface
    eq = cs.plant.equilibrium
    x0 = state_from_deviation(np.r_[2e-3, 0, 10e-3, np.zeros(9)], eq)
    X = np.array([x0, x0])
    sim = SensorSimulator(model.suite, model.sample_time, [np.random.default_rng(i) for i in range(2)])
    ekf = MultiplicativeEKF(model)
    ekf.reset(2)
    assert ekf.pose_index == 0 and not ekf.acquired.any()
    u0 = np.tile(np.asarray(eq.inputs, dtype=float), (2, 1))
    h = model.sample_time
    truth = []
    for k in range(16):
        deliveries = sim.sample(k, X, u0, itf)
        if k == 5:  # run 1 loses the fix captured at 0
            deliveries = [dataclasses.replace(dv, valid=np.array([True, False])) if dv.sensor == 0 else dv
                          for dv in deliveries]
            assert any(isinstance(dv, Delivery) and dv.sensor == 0 for dv in deliveries)
        prior = ekf.X.copy()
        ekf.update(deliveries, np.zeros((2, 6)))
        truth.append(X.copy())
        if k < 5:  # no solution yet: the measurements are not used, the estimate is the prior's
            np.testing.assert_array_equal(ekf.X, prior)
        if k == 5:
            assert ekf.acquired.tolist() == [True, False] and ekf.acquired_at[0] == 5
            np.testing.assert_array_equal(ekf.X[1], prior[1])
            # run 0 from its fix: within 4 sigma of the pose noise (0.1 mm) of the truth now
            assert np.linalg.norm(ekf.X[0, 0:3] - X[0, 0:3]) < 4 * 0.1e-3 * np.sqrt(3)
            P = ekf.covariance()[0]
            assert np.sqrt(P[2, 2]) == pytest.approx(0.1e-3, rel=0.2)  # the pose noise, grown over 50 ms
        if k == 10:
            assert ekf.acquired.all() and ekf.acquired_at.tolist() == [5, 10]
            assert np.linalg.norm(ekf.X[1, 0:3] - X[1, 0:3]) < 4 * 0.1e-3 * np.sqrt(3)
        ekf.predict(np.zeros((2, 6)))
        X = truth_step(itf, X, u0, h)
    # the chaser fell 1 mm towards the pucks meanwhile: the estimates follow it
    assert truth[0][0, 2] - X[0, 2] > 1e-3
    assert np.abs(ekf.X[:, 0:3] - X[:, 0:3]).max() < 0.5e-3


def test_without_acquisition_the_filter_updates_from_the_first_sample(cubesat):
    """``acquire=False``: the EKF starts at its prior and folds in the gyro and the Hall
    probes from sample 0 (the behaviour of a suite without a pose sensor)."""
    d, cs = cubesat
    model = cs.estimator
    eq = cs.plant.equilibrium
    X = state_from_deviation(np.r_[0, 0, 1e-3, np.zeros(9)], eq)[None]
    sim = SensorSimulator(model.suite, model.sample_time, [np.random.default_rng(0)])
    ekf = MultiplicativeEKF(model, acquire=False)
    ekf.reset(1)
    assert ekf.pose_index is None and ekf.acquired.all()
    prior = ekf.X.copy()
    ekf.update(sim.sample(0, X, np.asarray(eq.inputs, dtype=float)[None], d.interface), np.zeros((1, 6)))
    # the Hall probes see the 1 mm offset at once (0.55 T/m: 0.55 mT against 10 uT of noise)
    assert ekf.X[0, 2] - prior[0, 2] > 0.1e-3


@pytest.mark.slow
def test_output_feedback_gate_flies_the_manoeuvre_on_the_ekf():
    """With feedback = "output" the manoeuvre (the NMPC from 10 mm out) flies on the EKF,
    not on the true state: its result carries the estimation history, the estimate is
    within a millimetre of the truth from the first pose fix on, and its requirements are
    judged on that run (the shipped cubesat passes them)."""
    from fpcontrol.verify.gate import verify_design

    v = verify_design(load_design(CUBESAT), monte_carlo=False)
    man = v.maneuver
    assert man.estimation is not None and v.nominal.estimation is not None
    m = man.metrics
    assert 0.0 < m.estimation_error_mm < 1.0 and m.estimation_ready_s == pytest.approx(0.05)
    assert 1.0 < m.mean_nees < 36.0  # 12 expected; 1245 when the filter started at the equilibrium
    judged = {r.name: r for r in v.results if r.name.startswith("maneuver.")}
    assert judged["maneuver.max_steady_state_error_mm"].measured == pytest.approx(m.steady_state_error_mm)
    assert all(r.passed for r in judged.values()), [r.sentence for r in judged.values() if not r.passed]


def test_a_tiny_velocity_prior_does_not_hide_modes_from_the_pose_sensor():
    """make fuzz, case 6960 of seed 20: [estimator] initial_velocity_mm_s = 0.001 (against
    1 mm of position prior) made the PBH test, in the prior's scaling alone, call the lateral
    modes unobservable from the pose sensor, and synthesis refused the design with a
    325-character message. A mode must now be unobservable in a balanced scaling too: this
    design builds its filter; without the pose sensor it is still refused, naming the
    constant-force mode, in one line under 300 characters."""
    from fpcontrol.controllers.estimators import unobservable_of
    from fpcontrol.design import loads_design

    text = CUBESAT.read_text()
    assert "initial_velocity_mm_s = 1.0" in text
    d = loads_design(text.replace("initial_velocity_mm_s = 1.0", "initial_velocity_mm_s = 0.001"),
                     where="tiny_prior.toml")
    cs = synthesize(d, mpc=False, nmpc=False)
    assert cs.kalman is not None and cs.unobservable == ()
    model = estimator_model(cs.plant, d.sensors.without("pose"), d.estimator, d.interface, sample_time=0.01)
    modes = unobservable_of(model)
    assert modes and any(abs(m.eigenvalue) < 1e-9 for m in modes)
    with pytest.raises(SynthesisError) as e:
        check_observable(model, where="tiny_prior.toml")
    msg = str(e.value)
    assert "\n" not in msg and len(msg) < 300 and "dist_" in msg and msg.startswith("tiny_prior.toml: ")


def test_an_empty_sensor_array_is_refused_in_one_line(tmp_path):
    """make fuzz, case 28540 of seed 20: ``sensors = []`` in place of the cubesat's
    [[sensors]] tables loaded, and synthesis crashed in numpy (need at least one array to
    concatenate). It is refused at load, naming the key."""
    from fpcontrol.errors import DesignError

    text = CUBESAT.read_text()
    start = text.index("[[sensors]]")
    end = text.index("# The EKF's tuning")
    path = tmp_path / "no_sensors.toml"
    path.write_text("sensors = []\n" + text[:start] + text[end:])  # a top-level key: before any table
    with pytest.raises(DesignError) as e:
        load_design(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg and "sensors = [] declares no sensor" in msg


def test_a_run_that_never_gets_a_pose_fix_fails_its_estimation_requirement(cubesat, tmp_path):
    """A pose outage over the whole run: no run ever holds a navigation solution, so the
    loop never closes (the actuators hold the equilibrium inputs) and the estimation error
    is unbounded (inf), not the 0 of a run that was never judged; a declared
    max_estimation_error_mm fails it."""
    from fpcontrol.verify.closedloop import Scenario, simulate_closed_loop
    from fpcontrol.verify.requirements import check_metrics

    text = CUBESAT.read_text().replace("dropout_pct = 2.0\n",
                                       "dropout_pct = 2.0\noutages_s = [[0.0, 10.0]]\n", 1)
    text = text.replace("min_disk_margin = 0.5", "min_disk_margin = 0.5\nmax_estimation_error_mm = 1.0", 1)
    path = tmp_path / "blind.toml"
    path.write_text(text)
    d = load_design(path)
    cs = synthesize(d, mpc=False, nmpc=False)
    x0 = state_from_deviation(np.r_[2e-4, 0, 0, np.zeros(9)], cs.plant.equilibrium)
    r = simulate_closed_loop(d.interface, cs.plant, cs["dlqr"], Scenario(duration=0.2, x0=x0),
                             estimator=cs.estimator, integrator="rk4", linear_prediction=False)
    assert np.all(r.u_command == 0.0)  # never closed
    m = r.metrics
    assert m.estimation_error_mm == np.inf and m.estimation_error_deg == np.inf
    res = {q.name: q for q in check_metrics(m, d.requirements)}
    assert not res["max_estimation_error_mm"].passed
