"""Equilibrium: field-cooled pose, gravity sag, loads, singular directions, failures."""

from __future__ import annotations

import numpy as np
import pytest
from _linear_cases import ZHU_MASS_KG, grid, zhu2018

from fpcontrol.errors import EquilibriumError, FPControlError
from fpcontrol.plant.equilibrium import find_equilibrium
from fpcontrol.plant.rotations import quaternion_multiply, rotvec_to_quaternion


def _net(itf, eq):
    F, T = itf.wrench(eq.position, eq.quaternion)
    return (F + itf.body.mass * itf.gravity + itf.external_force, T + itf.external_torque)


def test_field_cooled_pose_is_the_equilibrium_without_loads():
    itf = zhu2018()
    eq = find_equilibrium(itf)
    assert eq.iterations == 0
    np.testing.assert_array_equal(eq.position, itf.fc_position)
    assert eq.residual == 0.0  # symmetric pose: images cancel exactly


def test_gravity_sags_below_field_cooling_and_balances():
    itf = zhu2018(-9.80665)
    eq = find_equilibrium(itf)
    F, T = _net(itf, eq)
    weight = ZHU_MASS_KG * 9.80665
    # independent check through the public wrench; Newton converges to round-off
    assert np.max(np.abs(F)) < 1e-10 * weight
    assert np.max(np.abs(T)) < 1e-16  # N*m; axisymmetric, no torque arises
    sag = -eq.displacement_m[2]
    k_z = find_equilibrium(zhu2018()).stiffness[2, 2]
    # the spring hardens toward the surface, so the sag is below the linear estimate m g / k
    assert 0.5 * weight / k_z < sag < weight / k_z
    np.testing.assert_allclose(eq.displacement_m[:2], 0.0, atol=1e-15)  # no lateral drift


def test_general_pose_with_loads_and_several_magnets():
    itf = grid(3, 3)
    eq = find_equilibrium(itf)
    F, T = _net(itf, eq)
    assert np.max(np.abs(F)) < 1e-9 * itf.body.mass * 9.80665  # round-off of a 9-magnet sum
    assert np.max(np.abs(T)) < 1e-9 * 1e-4  # relative to the 1e-4 N*m load
    assert np.all(itf.gaps(eq.position, eq.quaternion) > 0)
    assert np.linalg.norm(eq.displacement_m) > 1e-4  # it really moved off the FC pose
    assert eq.zero_stiffness_directions == 0


def test_stiffness_is_symmetric_without_external_torque():
    itf = zhu2018(-9.80665)
    K = find_equilibrium(itf).stiffness
    # a Hessian of the potential: symmetric to round-off of the largest entry
    assert np.max(np.abs(K - K.T)) <= 1e-12 * np.max(np.abs(K))


def test_axisymmetric_spin_is_a_free_direction_and_is_left_alone():
    itf = zhu2018(-9.80665)
    q0 = rotvec_to_quaternion([0.0, 0.0, 0.7])
    start = (itf.fc_position + [2e-4, -1e-4, 0.0],
             quaternion_multiply(q0, rotvec_to_quaternion([0.01, -0.02, 0.0])))
    eq = find_equilibrium(itf, start=start)
    assert eq.zero_stiffness_directions == 1
    # the minimum-norm Newton step never turns the free spin: 0.7 rad about z is kept
    # (the tilt correction adds only second-order spin)
    angle = 2.0 * np.arctan2(eq.quaternion[2], eq.quaternion[3])
    assert abs(angle - 0.7) < 1e-3
    assert eq.residual < 1e-10 * ZHU_MASS_KG * 9.80665


def test_pull_stronger_than_pinning_has_no_equilibrium():
    # gravity away from the surface, 3 g: more than the well's largest restoring force
    itf = zhu2018(+30.0)
    with pytest.raises(EquilibriumError, match="no equilibrium inside the pinning well") as e:
        find_equilibrium(itf)
    assert isinstance(e.value, FPControlError)
    assert "\n" not in str(e.value)


def test_push_past_the_well_is_reported_unstable():
    itf = zhu2018(-100.0)  # presses the magnet until the tilt stiffness turns negative
    with pytest.raises(EquilibriumError, match="unstable"):
        find_equilibrium(itf)
    eq = find_equilibrium(itf, require_stable=False)
    assert np.min(np.linalg.eigvalsh(eq.stiffness)) < 0


def test_moderate_pull_is_found_above_field_cooling():
    eq = find_equilibrium(zhu2018(+9.80665))
    assert eq.displacement_m[2] > 0
