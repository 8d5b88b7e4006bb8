"""Thermal states of the superconductors and the cooling event (issue 13, part 1)."""

import numpy as np
import pytest

from fpcontrol.errors import DesignError
from fpcontrol.plant import Interface, Magnet, RigidBody, Superconductor, find_equilibrium, simulate
from fpcontrol.plant.linearization import state_matrices
from fpcontrol.plant.simulation import EventIntegrator
from fpcontrol.plant.thermal import (
    CoolingGuard,
    cool,
    kordyuk_zfc_height,
    kordyuk_zfc_stiffness,
    simulate_cooling,
)

PLANE = Superconductor((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), name="puck")


def _chaser(states, *, gravity=(0.0, 0.0, 0.0), fc=(0.0, 0.0, 0.02), moment=0.9):
    body = RigidBody(0.2, np.diag([2e-4, 3e-4, 4e-4]))
    mags = [Magnet.from_moment((0.01, 0.0, 0.0), (0.0, 0.2, 1.0), moment, name="m1"),
            Magnet.from_moment((-0.01, 0.004, 0.0), (0.1, 0.0, 1.0), 0.7 * moment, name="m2")]
    return Interface(body, mags, [PLANE], field_cooling_position=fc, gravity=gravity,
                     thermal_states=states)


def test_a_warm_superconductor_exerts_nothing_and_a_zfc_one_only_repels():
    pose = (np.array([0.001, -0.002, 0.015]), np.array([0.02, -0.01, 0.03, 1.0]))
    F, tau = _chaser(("warm",)).wrench(*pose)
    assert np.array_equal(F, np.zeros(3)) and np.array_equal(tau, np.zeros(3))
    # ZFC: the Meissner image of an axial dipole repels it (positive force along the normal)
    zfc = Interface(RigidBody(0.1, np.eye(3) * 1e-4),
                    [Magnet.from_moment((0, 0, 0), (0, 0, 1), 1.0)], [PLANE],
                    field_cooling_position=(0, 0, 0.05), thermal_states=("zero_field_cooled",))
    for z in (0.005, 0.02, 0.08):
        Fz = zfc.wrench((0, 0, z), (0, 0, 0, 1))[0][2]
        assert Fz > 0.0
    # and the ZFC force does not depend on the pose in the design file
    other = zfc.with_thermal_states(("zero_field_cooled",), field_cooling_position=(0, 0, 0.03))
    assert np.array_equal(other.wrench((0, 0, 0.01), (0, 0, 0, 1))[0],
                          zfc.wrench((0, 0, 0.01), (0, 0, 0, 1))[0])


def test_zfc_levitation_height_and_stiffness_are_kordyuks():
    m, M, g = 0.8815, 0.05, 9.81
    itf = Interface(RigidBody(M, np.eye(3) * 1e-5),
                    [Magnet.from_moment((0, 0, 0), (0, 0, 1), m)], [PLANE],
                    field_cooling_position=(0, 0, 0.01), gravity=(0, 0, -g),
                    thermal_states=("zero_field_cooled",))
    z0 = kordyuk_zfc_height(m, M, g)
    eq = find_equilibrium(itf, start=(np.array([0.0, 0.0, 1.3 * z0]), np.array([0, 0, 0, 1.0])),
                          rtol=1e-14, require_stable=False)
    # (a point dipole over a Meissner plane is neutral laterally and unstable in tilt: it
    # would turn flat; Kordyuk's closed forms are for the axial, translational balance)
    # Newton on the image model's force; the closed form is exact for a point dipole
    assert eq.position[2] == pytest.approx(z0, rel=1e-6)
    A, _ = state_matrices(itf, eq, method="closed_form")
    k_model = -A[5, 2] * M  # vertical stiffness from dv_z/dt = -(k/M) dz
    assert k_model == pytest.approx(kordyuk_zfc_stiffness(M, g, z0), rel=1e-6)  # closed form, round-off
    # the closed-form Jacobian of a ZFC interface agrees with CasADi AD
    A_ad, _ = state_matrices(itf, eq, method="casadi")
    np.testing.assert_allclose(A, A_ad, rtol=0, atol=1e-9 * np.abs(A).max())  # AD vs closed form, round-off


def test_cooled_then_released_is_todays_model_about_that_pose():
    """Warm drift into the cooling sphere; after the event the run is the field-cooled model
    built from the analytic cooling pose."""
    warm = _chaser(("warm",))
    p_cool, tol = np.array([0.0, 0.0, 0.018]), 1e-3
    v = np.array([0.0001, -0.00005, -0.004])
    q0 = np.array([0.01, 0.02, -0.01, 1.0]) / np.linalg.norm([0.01, 0.02, -0.01, 1.0])
    r0 = p_cool + np.array([-0.0003, 0.0002, 0.012])
    x0 = np.concatenate([r0, v, q0, np.zeros(3)])
    run = simulate_cooling(warm, x0, 4.0, CoolingGuard(position=p_cool, position_tolerance=tol),
                           sample_time=0.01, rtol=1e-12, atol=1e-15)
    # free drift: |r0 + v t - p| = tol, the earlier root of a quadratic
    d = r0 - p_cool
    a, b, c = v @ v, 2 * d @ v, d @ d - tol**2
    t_c = (-b - np.sqrt(b * b - 4 * a * c)) / (2 * a)
    assert run.t_cool == pytest.approx(t_c, abs=1e-10)  # root finding to the integrator tolerance
    r_c = r0 + v * t_c
    todays = Interface(warm.body, warm.magnets, warm.superconductors, field_cooling_position=r_c,
                       field_cooling_quaternion=q0)
    after = run.phase == 1
    ref = simulate(todays, np.concatenate([r_c, v, q0, np.zeros(3)]), 4.0 - t_c,
                   sample_time=1e-3, rtol=1e-12, atol=1e-15)
    # compare at the run's samples after the event by integrating today's model to them
    seg = EventIntegrator(todays, rtol=1e-12, atol=1e-15).integrate(
        np.concatenate([r_c, v, q0, np.zeros(3)]), (t_c, run.t[-1]), t_eval=run.t[after])
    assert ref.ok and seg.status == "completed" and after.sum() > 100
    scale = np.abs(seg.x).max(axis=0) + 1e-3
    err = np.abs(run.x[after] - seg.x).max(axis=0)
    assert np.all(err <= 1e-10 * scale)  # the 1e-10; DOP853 at rtol 1e-12
    # the frozen images are those of the pose then
    np.testing.assert_allclose(run.models[1].frozen_images[0], todays.frozen_images[0],
                               rtol=0, atol=1e-12)  # event located to 1e-12 s x 4 mm/s


def test_energy_is_conserved_in_each_phase():
    zfc = _chaser(("zero_field_cooled",), gravity=(0.0, 0.0, -9.81))
    x0 = np.concatenate([[0.001, 0.0, 0.03], [0.0, 0.002, -0.01], [0.0, 0.05, 0.0, 1.0],
                         [0.2, -0.1, 0.3]])
    x0[6:10] /= np.linalg.norm(x0[6:10])
    run = simulate_cooling(zfc, x0, 1.0, CoolingGuard(time=0.37), sample_time=0.005,
                           rtol=1e-12, atol=1e-15)
    assert run.t_cool == pytest.approx(0.37, abs=1e-12)  # a time guard is its own root
    assert run.status == "completed"
    for k in (0, 1):
        e = run.energy[run.phase == k]
        fc = run.models[1]
        U_scale = abs(float(fc.potential_energy(fc.fc_position, fc.fc_quaternion)))
        # DOP853 at rtol 1e-12 over ~1 s of tumbling: measured 5.7e-11 (ZFC) and 9.3e-11
        # (field-cooled) of the interaction energy; 1e-9 leaves room for other BLAS/CPUs
        assert np.ptp(e) <= 1e-9 * U_scale, (k, np.ptp(e) / U_scale)
    # field cooling in motion: the frozen pose is the pose at 0.37 s
    xe = run.x[run.phase == 0][-1]
    np.testing.assert_array_equal(run.models[1].fc_position, xe[:3])


def test_cooling_guard_bad_input_is_one_line():
    with pytest.raises(DesignError, match="speed limit"):
        CoolingGuard(position=(0, 0, 0.02), speed_limit=0.0, where="d.toml: [[sequence]] cool")
    g = CoolingGuard(position=(0, 0, -0.01), where="d.toml: [[sequence]] cool")
    with pytest.raises(DesignError, match="inside the superconductor"):
        g.check_against(_chaser(("warm",)))
    with pytest.raises(DesignError, match="thermal state 'cold'"):
        _chaser(("cold",))
    free = Interface(RigidBody(1.0, np.eye(3)), [Magnet.from_moment((0, 0, 0), (0, 0, 1), 1.0)], [],
                     field_cooling_position=(0, 0, 0))
    with pytest.raises(DesignError, match="no superconductor"):
        CoolingGuard(time=1.0).check_against(free)


def test_cool_sets_the_frozen_images_from_the_state():
    warm = _chaser(("warm",))
    x = np.concatenate([[0.002, 0.001, 0.025], np.zeros(3), [0, 0, 0.1, 1.0], np.zeros(3)])
    x[6:10] /= np.linalg.norm(x[6:10])
    fc = cool(warm, x)
    assert fc.thermal_states == ("field_cooled",)
    # at rest at its own cooling pose with no gravity the field-cooled chaser feels nothing
    F, tau = fc.wrench(x[:3], x[6:10])
    assert np.abs(F).max() < 1e-12 and np.abs(tau).max() < 1e-14  # round-off of cancelling images
