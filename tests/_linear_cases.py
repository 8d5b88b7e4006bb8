"""Interfaces built in code for the linearization tests (equilibrium, linearize, modes,
envelope). Not a conftest: import it explicitly."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from fpcontrol import Actuator, Interface, Magnet, RigidBody, Superconductor

#: Zhu & Peck 2018 Table I, with the inertia the authors' code uses (2/5 M (0.01905 m)²).
ZHU_MOMENT_AM2 = 0.8815
ZHU_MASS_KG = 0.0272
ZHU_INERTIA_KG_M2 = 2.0 / 5.0 * ZHU_MASS_KG * 0.01905**2


def six_actuators(force_limit=0.05, torque_limit=2e-4):
    axes = np.eye(3)
    return [Actuator(f"f{c}", "force", force_limit, axes[i]) for i, c in enumerate("xyz")] + [
        Actuator(f"t{c}", "torque", torque_limit, axes[i]) for i, c in enumerate("xyz")
    ]


def zhu2018(gravity_z: float = 0.0, **kw) -> Interface:
    """Table I: one magnet 0.8815 A·m² along +z field-cooled 1 cm above a plane at z = 0."""
    return Interface(
        RigidBody(ZHU_MASS_KG, [ZHU_INERTIA_KG_M2] * 3),
        [Magnet([0.0, 0.0, 0.0], [0.0, 0.0, ZHU_MOMENT_AM2], name="m1")],
        [Superconductor([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], name="sc1")],
        field_cooling_position=[0.0, 0.0, 0.01],
        gravity=[0.0, 0.0, gravity_z],
        actuators=six_actuators(),
        **kw,
    )


def grid(n_side: int = 2, n_sc: int = 2, *, gravity_z: float = -9.80665, tilt_deg=(5, 10, 15),
         coil: bool = False) -> Interface:
    """``n_side²`` magnets on a docking face over ``n_sc`` tilted superconducting pucks,
    field-cooled at a tilted attitude, in gravity, with a constant side load.

    Nothing here is symmetric, so every Jacobian block is populated and the sagged
    equilibrium is a general pose (frozen and mobile images apart)."""
    rng = np.random.default_rng(7)
    xs = np.linspace(-0.03, 0.03, n_side)
    mags = []
    for i, x in enumerate(xs):
        for j, y in enumerate(xs):
            d = np.array([0.2 * rng.normal(), 0.2 * rng.normal(), 1.0 if (i + j) % 2 else -1.0])
            mags.append(Magnet.from_moment([x, y, -0.05 + 0.003 * rng.normal()], d,
                                           0.5 + 0.3 * rng.random(), name=f"m{i}{j}"))
    acts = six_actuators(0.1, 5e-3)
    if coil:
        mags[0] = Magnet.from_electromagnet(mags[0].position, [0.1, 0.0, 1.0], 5.0, 0.002, 200,
                                            2.0, name="coil")
        acts.append(Actuator("i_coil", "current", 1.0, magnet=0))
    scs = []
    for k in range(n_sc):
        ang = 2 * np.pi * k / n_sc
        c = np.array([np.cos(ang), np.sin(ang), 0.0]) * 0.03
        normal = np.array([-np.cos(ang) * 0.3, -np.sin(ang) * 0.3, 1.0])
        scs.append(Superconductor(c, normal, name=f"sc{k}"))
    q_fc = Rotation.from_euler("xyz", tilt_deg, degrees=True).as_quat()
    # field-cooled with the magnets roughly 10-20 mm in front of every plane
    return Interface(
        RigidBody(0.1, [[2e-4, 1e-5, 0.0], [1e-5, 3e-4, 2e-5], [0.0, 2e-5, 4e-4]]),
        mags, scs, field_cooling_position=[0.0, 0.0, 0.07], field_cooling_quaternion=q_fc,
        gravity=[0.0, 0.0, gravity_z], external_force=[0.02, -0.01, 0.0],
        external_torque=[1e-4, 0.0, -5e-5], actuators=acts,
    )
