"""Interfaces built in code for the tests (no design files needed)."""

from __future__ import annotations

import numpy as np

from fpcontrol import Actuator, Interface, Magnet, RigidBody, Superconductor

TABLE1_MOMENT = 0.8815  # A*m^2, Zhu & Peck (2018) Table I read as A*m^2
TABLE1_MASS = 0.0272  # kg, Table I
TABLE1_INERTIA = 3.948e-6  # kg*m^2, 2/5 M (0.01905 m)^2 as in the authors' code


def table1(**kw) -> Interface:
    """The paper's Table I case: one magnet 1 cm above one superconductor."""
    return Interface(
        RigidBody(TABLE1_MASS, [TABLE1_INERTIA] * 3),
        [Magnet.from_moment([0, 0, 0], [0, 0, 1], TABLE1_MOMENT, name="m1")],
        [Superconductor([0, 0, 0], [0, 0, 1], name="sc1")],
        field_cooling_position=[0, 0, 0.01],
        **kw,
    )


def six_inputs(force=0.05, torque=2e-4):
    eye = np.eye(3)
    return [Actuator(f"f{a}", "force", force, eye[i]) for i, a in enumerate("xyz")] + [
        Actuator(f"t{a}", "torque", torque, eye[i]) for i, a in enumerate("xyz")
    ]


def random_interface(rng: np.random.Generator, n_magnets: int = 3, n_sc: int = 2, **kw) -> Interface:
    """Magnets with random positions and moments over randomly tilted planes below them."""
    mags = []
    for i in range(n_magnets):
        pos = rng.uniform(-0.015, 0.015, 3)
        mom = rng.normal(size=3)
        mom *= rng.uniform(0.3, 2.0) / np.linalg.norm(mom)
        mags.append(Magnet(pos, mom, name=f"m{i}"))
    scs = []
    for k in range(n_sc):
        n = np.array([0, 0, 1.0]) + rng.normal(0, 0.2, 3)
        scs.append(Superconductor([rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), -0.06 - 0.01 * k],
                                  n, name=f"s{k}"))
    inertia = np.diag(rng.uniform(1e-5, 3e-5, 3))
    return Interface(RigidBody(rng.uniform(0.05, 0.5), inertia), mags, scs,
                     field_cooling_position=[0, 0, 0.0], **kw)


def truth_step(itf, X, U, h):
    """The truth over one sample for the estimator tests: RK4 of the nominal image model at
    absolute inputs ``U (n, m)``, quaternion renormalized (written here, not the EKF's own
    step that the tests check)."""
    from fpcontrol.plant.backends import NUMPY

    Uc = tuple(np.asarray(U, dtype=float).T)

    def f(Z):
        return np.stack(itf.rhs(tuple(Z.T), Uc, NUMPY), axis=1)
    k1 = f(X)
    k2 = f(X + h / 2 * k1)
    k3 = f(X + h / 2 * k2)
    k4 = f(X + h * k3)
    X = X + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    X[:, 6:10] /= np.linalg.norm(X[:, 6:10], axis=1, keepdims=True)
    return X
