"""The EKF's compiled fast path (numba kernels, merged CasADi step, fixed clone slots) held to
the reference path (``fast=False``) on the cubesat suite: multi-rate gyro/Hall/pose updates,
the pose latency through its clones, dropouts, acquisition from a first pose fix, and both
linearizations; and its closed-form quaternion pieces held to the project's rotations."""

import dataclasses

import numpy as np
import pytest
from conftest import ROOT
from helpers import truth_step

from fpcontrol import load_design
from fpcontrol.controllers import estimators, synthesize
from fpcontrol.controllers.estimators import MultiplicativeEKF
from fpcontrol.plant import compiled
from fpcontrol.plant.rotations import compose_rotation_vector, small_rotation
from fpcontrol.plant.sensors import SensorSimulator
from fpcontrol.verify.closedloop import state_from_deviation

CUBESAT = ROOT / "designs" / "cubesat_docking.toml"

pytestmark = pytest.mark.skipif(not compiled.available(), reason="numba is not importable here")


@pytest.fixture(scope="module")
def cubesat():
    d = load_design(CUBESAT)
    cs = synthesize(d, mpc=False, nmpc=False)
    return d, cs



def _fly(d, cs, ekf, x0, samples, lose=()):
    """The filter on a fixed record from truth ``x0 (n, 13)`` under a varying input, drawn
    biases, the suite's own 2 % pose dropouts, and ``lose``: (sample, sensor name, run) whose
    delivery is marked lost. Returns estimates, sigmas (per sample) and the NIS."""
    model = cs.estimator
    itf = d.interface
    n = x0.shape[0]
    names = [s.name for s in model.suite]
    sim = SensorSimulator(model.suite, model.sample_time, [np.random.default_rng(30 + i) for i in range(n)],
                          draw_biases=True)
    ekf.reset(n)
    u_eq = np.asarray(cs.plant.equilibrium.inputs, dtype=float)
    X, up = x0.copy(), np.zeros((n, u_eq.size))
    est, sig = [], []
    for k in range(samples):
        u = 2e-3 * np.sin(0.07 * k + np.arange(n)[:, None] + np.arange(u_eq.size)[None])
        dl = sim.sample(k, X, up + u_eq, itf)
        for kk, name, run in lose:
            if kk == k:
                dl = [dataclasses.replace(v, valid=np.where(np.arange(n) == run, False, v.valid))
                      if names[v.sensor] == name else v for v in dl]
        ekf.update(dl, up)
        est.append(ekf.estimate()[1])
        sig.append(np.sqrt(np.diagonal(ekf.covariance(), axis1=1, axis2=2)[:, :12]))
        ekf.predict(u)
        X = truth_step(itf, X, u + u_eq, model.sample_time)
        up = u
    return np.array(est), np.array(sig), ekf.nis


def _starts(cs, n, far=False):
    eq = cs.plant.equilibrium
    rng = np.random.default_rng(4)
    std = np.sqrt(cs.estimator.P0[:12])
    dx = rng.standard_normal((n, 12)) * std
    if far:  # the manoeuvre's release, 10 mm out: acquisition from the first pose fix matters
        dx[:, 2] += 10e-3
    return np.array([state_from_deviation(v, eq) for v in dx])


def _same_filter(a, b):
    """Estimates and sigmas of two flights agree to round-off.

    Tolerances: the same filter evaluated in another order (compiled loops against BLAS
    products, a Cholesky solve against an inverse, AD against closed-form field Jacobians,
    which agree to 1e-10 relative in tests/test_sensors.py), amplified by the update's
    cancellation (a posterior 50x tighter than the prior); measured here at about 1e-11 of a
    standard deviation, held at 1e-8 (a wrong row, sign or clone slot is O(1))."""
    (ea, sa, na), (eb, sb, nb) = a, b
    assert np.isfinite(ea).all() and np.isfinite(eb).all()
    gap = np.abs(ea - eb) / sb
    assert gap.max() < 1e-8, gap.max()
    np.testing.assert_allclose(sa, sb, rtol=1e-9, atol=0)  # covariance: same products, reordered
    assert na.keys() == nb.keys()
    for i in na:
        x, y = np.array(na[i]), np.array(nb[i])
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y))  # the same updates were lost
        ok = ~np.isnan(y)
        # NIS: the same residuals through S^-1; the Hall probes' residuals are a few noise sigmas of
        # a 1e-3 T field (their relative round-off is 1e-9 there)
        np.testing.assert_allclose(x[ok], y[ok], rtol=1e-7, atol=1e-9)
    # and the flight moved the estimates far more than the gap: a different filter would show
    assert (np.abs(eb[-1] - eb[0]) / sb[-1]).max() > 1.0


@pytest.mark.parametrize("jacobians", ["estimate", "equilibrium"])
def test_compiled_ekf_equals_the_reference_with_acquisition_dropouts_and_latency(cubesat, jacobians):
    """From 10 mm out, runs acquire at their first pose fix (run 1 loses it: a pose period
    later), a Hall probe and the gyro drop out in one run each, the pose updates through its
    clone five samples late, the gyro and probes every sample."""
    d, cs = cubesat
    x0 = _starts(cs, 3, far=True)
    lose = [(5, "pose", 1), (12, "hall_ne", 0), (13, "gyro", 2), (20, "pose", 2)]
    fast = MultiplicativeEKF(cs.estimator, jacobians=jacobians)
    ref = MultiplicativeEKF(cs.estimator, jacobians=jacobians, fast=False)
    a = _fly(d, cs, fast, x0, 36, lose)
    assert fast._nb is not None and fast._plans  # the compiled update ran
    assert fast.acquired_at.tolist() == [5, 10, 5]
    b = _fly(d, cs, ref, x0, 36, lose)
    assert ref.acquired_at.tolist() == [5, 10, 5]
    _same_filter(a, b)


def test_compiled_ekf_from_the_prior_without_acquisition(cubesat):
    """``acquire=False`` (the suite's filter from the prior, every sensor used from sample 0),
    one run: the batch-of-one path of the compiled calls."""
    d, cs = cubesat
    x0 = _starts(cs, 1)
    a = _fly(d, cs, MultiplicativeEKF(cs.estimator, acquire=False), x0, 30)
    b = _fly(d, cs, MultiplicativeEKF(cs.estimator, acquire=False, fast=False), x0, 30)
    _same_filter(a, b)


def test_numpy_fast_path_without_numba_equals_the_reference(cubesat, monkeypatch):
    """Where numba does not import the fast path keeps its numpy algebra (on the same fixed
    clone slots): held to the reference too."""
    d, cs = cubesat
    monkeypatch.setitem(estimators._KERNELS, "k", None)
    fast = MultiplicativeEKF(cs.estimator)
    assert fast._nb is None
    x0 = _starts(cs, 2, far=True)
    a = _fly(d, cs, fast, x0, 24, [(5, "pose", 1)])
    b = _fly(d, cs, MultiplicativeEKF(cs.estimator, fast=False), x0, 24, [(5, "pose", 1)])
    _same_filter(a, b)


def test_a_clone_beyond_the_scheduled_slots_grows_the_layout(cubesat):
    """More clones alive than the schedule allows for (a second capture before the first is
    due): the fixed layout grows by one slot, the clones keep their rows and states."""
    _, cs = cubesat
    ekf = MultiplicativeEKF(cs.estimator, acquire=False)
    ekf.reset(2)
    N = cs.estimator.n
    assert ekf.P.shape[1] == N + 12  # the cubesat: one pose clone alive at a time
    ekf._capture_slot(0)
    first = ekf.clones[0]
    first["X"][:, 0] += 1e-3  # mark the first clone's state
    ekf._capture_slot(0)
    assert ekf.P.shape[1] == N + 24 and len(ekf.clones) == 2
    assert first["X"][0, 0] == pytest.approx(ekf.X[0, 0] + 1e-3)  # its state moved with the slots
    np.testing.assert_array_equal(ekf.P[:, N + 12:, N + 12:], ekf.P[:, :12, :12])  # copied, exact
    ekf._drop(first)
    assert np.all(ekf.P[:, N:N + 12, :] == 0) and np.all(ekf.P[:, :, N:N + 12] == 0)
    assert ekf._slot_on.tolist() == [False, True]


def test_the_kernels_quaternion_residual_and_fold_match_the_rotations_module(cubesat):
    """The pose attitude residual and the multiplicative fold inside the compiled update are
    closed forms of :func:`small_rotation` and :func:`compose_rotation_vector` (scipy's
    ``from_rotvec``): equal to round-off from 1e-9 rad to 2 rad, the series branch below
    1e-3 rad included."""
    _, cs = cubesat
    fold = compiled.compile_kernel(_fold_many, helpers=(estimators._k_fold,))
    rng = np.random.default_rng(8)
    for mag in (1e-9, 1e-5, 9e-4, 1.1e-3, 0.3, 2.0):
        th = rng.standard_normal((20, 3))
        th *= mag / np.linalg.norm(th, axis=1, keepdims=True)
        q = rng.standard_normal((20, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        X = np.zeros((20, 13))
        X[:, 6:10] = q
        e = np.zeros((20, 12))
        e[:, 6:9] = th
        fold(X, e)
        np.testing.assert_allclose(X[:, 6:10], compose_rotation_vector(q, th), rtol=0, atol=1e-15)
        # the residual: the kernel's update of a pose-only plan against small_rotation
        y = compose_rotation_vector(q, th)
        # the quaternion products' round-off, about 1e-16 rad absolute each (small_rotation's
        # own bound): in the kernel's residual and in the read-back through the fold
        np.testing.assert_allclose(_kernel_attitude_residual(cs, y, q), small_rotation(y, q),
                                   rtol=1e-12, atol=4e-16)


def _fold_many(X, e):
    for k in range(X.shape[0]):
        _k_fold(X[k], e[k], 0)


def _k_fold(x, e, off):  # pragma: no cover - compile_kernel binds the compiled estimators._k_fold
    raise NotImplementedError


def _kernel_attitude_residual(cs, y, q):
    """The compiled update's attitude residual of pose fixes ``y`` at predicted attitudes ``q``,
    read back from the correction it makes with an attitude prior 1e12 times the pose noise
    variance and nothing else uncertain (gain ``1e12 / (1e12 + 1)`` on the residual)."""
    model = cs.estimator
    ekf = MultiplicativeEKF(model, acquire=False)
    n = q.shape[0]
    ekf.reset(n)
    X = np.tile(ekf.x_eq, (n, 1))
    X[:, 6:10] = q
    ekf.X = X.copy()
    Na = ekf.P.shape[1]
    ekf.P = np.zeros((n, Na, Na))
    sd = np.sqrt(model.R[0])
    for j in (6, 7, 8):  # prior on the attitude only, 1e12 of the noise: the gain is 1 - 1e-12
        ekf.P[:, j, j] = 1e12 * (sd[3 + j - 6] / ekf.s[j]) ** 2
    from fpcontrol.plant.sensors import Delivery

    vals = np.concatenate([X[:, 0:3], y], axis=1)
    ekf._update([Delivery(0, 0, vals, np.ones(n, bool))], np.tile(ekf.u_eq, (n, 1)), None)
    return small_rotation(ekf.X[:, 6:10], q) / (1.0 - 1e-12)
