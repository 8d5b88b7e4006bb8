"""Sensor models: the image model predicts Hall probes and magnetometers; closed-form
measurement Jacobians equal CasADi AD of the one definition; truth simulation of latency,
schedule, bias, quantization and losses; bad placement refused."""

import numpy as np
import pytest
from conftest import ROOT

from fpcontrol import load_design
from fpcontrol.errors import DesignError
from fpcontrol.plant.backends import CASADI
from fpcontrol.plant.dipole import field_vec
from fpcontrol.plant.equilibrium import find_equilibrium
from fpcontrol.plant.rotations import (
    quaternion_multiply_components,
    small_rotation_quaternion_components,
)
from fpcontrol.plant.sensors import (
    Sensor,
    SensorSimulator,
    SensorSuite,
    check_placement,
    field_at,
    field_jacobian,
    measure,
    measurement_jacobian,
)

CUBESAT = ROOT / "designs" / "cubesat_docking.toml"


@pytest.fixture(scope="module")
def cubesat():
    d = load_design(CUBESAT)
    return d, find_equilibrium(d.interface)


def _direct_field(itf, P, x):
    """The field at P summed source by source with the public image-model accessors."""
    pos, mom = itf.magnet_states(x[0:3], x[6:10])
    fp, fm = itf.frozen_images
    mp, mm = itf.mobile_images(x[0:3], x[6:10])
    return field_vec(np.vstack([mom, fm, mm]), P - np.vstack([pos, fp, mp])).sum(axis=0)


def test_field_at_is_the_sum_over_magnets_and_images(cubesat):
    d, eq = cubesat
    itf = d.interface
    x = d.initial_state.copy()
    x[0:3] += [3e-4, -2e-4, 5e-4]
    P = np.array([[0.04, 0.02, 0.002], [-0.03, 0.01, 0.001]])
    B = field_at(itf, P, tuple(x[0:3]), tuple(x[6:10]))
    got = np.stack(np.broadcast_arrays(*B), axis=-1)
    want = np.array([_direct_field(itf, p, x) for p in P])
    np.testing.assert_allclose(got, want, rtol=1e-12)  # same sums, different order: round-off


def test_images_cancel_at_field_cooling(cubesat):
    """At the field-cooling pose every mobile image sits on its frozen image with the
    opposite moment (eqs. 4-9): a probe reads the magnets alone."""
    d, _ = cubesat
    itf = d.interface
    x = itf.field_cooled_state()
    P = np.array([0.035, -0.01, 0.003])
    pos, mom = itf.magnet_states(x[0:3], x[6:10])
    direct = field_vec(mom, P - pos).sum(axis=0)
    np.testing.assert_allclose(_direct_field(itf, P, x), direct, rtol=1e-9, atol=1e-15)


def _ad_jacobian(itf, eq, points, mount):
    """CasADi AD of field_at through the chart x = x_e ⊕ δx (δθ in body axes)."""
    import casadi as ca

    dx = ca.SX.sym("dx", 12)
    r = tuple(float(eq.position[c]) + dx[c] for c in range(3))
    qe = tuple(float(c) for c in eq.quaternion)
    q = quaternion_multiply_components(
        qe, small_rotation_quaternion_components(tuple(dx[6 + i] for i in range(3))))
    B = field_at(itf, points, r, q, None, CASADI, mount=mount)
    f = ca.Function("f", [dx], [ca.jacobian(ca.vertcat(*[ca.vertcat(*[B[c][i] for c in range(3)])
                                                         for i in range(len(points))]), dx)])
    return np.array(f(np.zeros(12))).reshape(len(points), 3, 12)


@pytest.mark.parametrize("mount", ["target", "chaser"])
def test_closed_form_field_jacobian_equals_casadi_ad(cubesat, mount):
    d, eq = cubesat
    itf = d.interface
    pts = np.array([[0.04, 0.02, 0.002], [-0.05, -0.01, 0.004]]) if mount == "target" else \
        np.array([[0.01, 0.0, -0.16], [0.0, 0.02, -0.155]])
    _, J, _ = field_jacobian(itf, pts, eq.position, eq.quaternion, mount=mount)
    Jad = _ad_jacobian(itf, eq, pts, mount)
    scale = np.abs(Jad).max()
    np.testing.assert_allclose(J, Jad, rtol=0, atol=1e-10 * scale)  # exact derivatives: round-off
    assert np.abs(J[:, :, [3, 4, 5, 9, 10, 11]]).max() == 0.0  # no velocity or rate dependence


def test_closed_form_field_jacobian_off_equilibrium_matches_finite_differences(cubesat):
    """At a displaced, tilted pose (frozen and mobile images apart) central differences
    converge to the closed form with slope 2."""
    d, eq = cubesat
    itf = d.interface
    x0 = d.initial_state.copy()
    x0[0:3] += [1e-3, -5e-4, 2e-3]
    from fpcontrol.plant.rotations import compose_rotation_vector

    x0[6:10] = compose_rotation_vector(x0[6:10], np.array([0.01, -0.02, 0.015]))
    P = np.array([[0.02, -0.03, 0.002]])
    _, J, _ = field_jacobian(itf, P, x0[0:3], x0[6:10])
    errs = []
    for h in (1e-5, 5e-6):
        cols = []
        for i in (0, 1, 2, 6, 7, 8):
            e = np.zeros(3)
            if i < 3:
                xp, xm = x0.copy(), x0.copy()
                xp[i] += h
                xm[i] -= h
            else:
                e[i - 6] = h
                xp, xm = x0.copy(), x0.copy()
                xp[6:10] = compose_rotation_vector(x0[6:10], e)
                xm[6:10] = compose_rotation_vector(x0[6:10], -e)
            cols.append((_direct_field(itf, P[0], xp) - _direct_field(itf, P[0], xm)) / (2 * h))
        errs.append(np.abs(np.array(cols).T - J[0][:, [0, 1, 2, 6, 7, 8]]).max())
    assert errs[1] < errs[0] / 3.0  # second-order convergence (ideal ratio 4)
    assert errs[1] < 1e-6 * np.abs(J).max()


def test_hall_measurement_and_jacobian_along_the_axis(cubesat):
    d, eq = cubesat
    itf = d.interface
    axis = np.array([0.0, 0.6, 0.8])
    s = Sensor("h", "hall", noise_std=[1e-5], position=[0.04, 0.02, 0.002], axis=axis)
    x = np.concatenate([eq.position, np.zeros(3), eq.quaternion, np.zeros(3)])
    y = measure(s, itf, x[None])
    np.testing.assert_allclose(y[0, 0], _direct_field(itf, s.position, x) @ axis, rtol=1e-12)
    H, _ = measurement_jacobian(s, itf, x)
    _, J, _ = field_jacobian(itf, s.position[None], eq.position, eq.quaternion)
    np.testing.assert_allclose(H[0], axis @ J[0], rtol=1e-14)


def test_accelerometer_jacobian_is_the_velocity_rows_of_the_plant(cubesat):
    """Without gravity the specific force is v̇ in body axes: its Jacobian at the
    equilibrium is Rᵀ A[3:6] and its input matrix Rᵀ B[3:6] of the linear plant."""
    from fpcontrol import linearize
    from fpcontrol.plant.rotations import rotation_matrix

    d, eq = cubesat
    plant = linearize(d.interface, equilibrium=eq)
    s = Sensor("acc", "accelerometer", noise_std=1e-4)
    x = np.concatenate([eq.position, np.zeros(3), eq.quaternion, np.zeros(3)])
    H, D = measurement_jacobian(s, d.interface, x, eq.inputs)
    R = rotation_matrix(eq.quaternion)
    np.testing.assert_allclose(H, R.T @ plant.A[3:6], atol=1e-9 * np.abs(plant.A[3:6]).max())
    np.testing.assert_allclose(D, R.T @ plant.B[3:6], atol=1e-12)


def test_simulator_schedule_latency_outage_and_dropout(cubesat):
    d, eq = cubesat
    itf = d.interface
    pose = Sensor("pose", "pose", noise_std=[1e-4] * 3 + [1e-3] * 3, period_samples=5,
                  latency_samples=5, outages=((0.10, 0.15),))
    gyro = Sensor("gyro", "gyro", noise_std=1e-3, dropout=0.5)
    rng = [np.random.default_rng(i) for i in range(200)]
    sim = SensorSimulator(SensorSuite((pose, gyro)), 0.01, rng)
    X = np.tile(itf.field_cooled_state(), (200, 1))
    seen = {}
    for k in range(31):
        for dv in sim.sample(k, X, np.zeros((200, 6)), itf):
            seen.setdefault(dv.sensor, []).append((k, dv.captured, dv.valid.mean()))
    assert [(k, c) for k, c, _ in seen[0]] == [(5, 0), (10, 5), (20, 15), (25, 20), (30, 25)]  # 10 lost
    gy = np.array([v for _, _, v in seen[1]])
    assert len(gy) == 31 and abs(gy.mean() - 0.5) < 0.05  # 6200 Bernoulli(0.5): 4 sigma = 0.028


def test_simulator_noise_bias_and_quantization_statistics(cubesat):
    d, _ = cubesat
    itf = d.interface
    s = Sensor("g", "gyro", noise_std=2e-3, bias_std=5e-3, quantization=1e-3)
    rng = [np.random.default_rng(i) for i in range(4000)]
    sim = SensorSimulator(SensorSuite((s,)), 0.01, rng, draw_biases=True)
    X = np.tile(itf.field_cooled_state(), (4000, 1))
    y = sim.sample(0, X, np.zeros((4000, 6)), itf)[0].values
    assert np.allclose(y / 1e-3, np.round(y / 1e-3))  # quantized to 1e-3 rad/s
    sd = y.std(axis=0)
    want = np.sqrt(2e-3**2 + 5e-3**2 + 1e-3**2 / 12)  # noise, bias, uniform rounding
    assert np.all(np.abs(sd / want - 1) < 0.05)  # 4000 samples: std of the std ~1.1 %


@pytest.mark.parametrize("where, msg", [
    ([0.04, 0.0, -0.001], "inside superconductor"),
    ([0.03, 0.03, 0.032], "inside it"),
])
def test_probe_inside_a_superconductor_or_magnet_is_refused(cubesat, where, msg):
    d, _ = cubesat
    s = Sensor("hall9", "hall", noise_std=1e-5, position=where)
    with pytest.raises(DesignError, match=msg):
        check_placement(s, d.interface, where="x.toml: [[sensors]] #9 \"hall9\"")
