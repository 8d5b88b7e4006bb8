"""plant/batch.py: a batch of perturbed interfaces evaluated and measured run by run."""

import numpy as np
import pytest
from helpers import random_interface, six_inputs, table1
from scipy.spatial.transform import Rotation

from fpcontrol.errors import ModelError
from fpcontrol.plant.backends import NUMPY
from fpcontrol.plant.batch import BatchGeometry, stack_interfaces


def _batch(n=4):
    # same structure (3 magnets, 2 planes, six inputs), different magnets, planes and bodies
    return [random_interface(np.random.default_rng(seed), actuators=six_inputs()) for seed in range(n)]


def _states(items, rng):
    X = np.array([i.field_cooled_state() for i in items])
    X[:, 0:3] += rng.normal(0, 2e-3, (len(items), 3))
    X[:, 3:6] = rng.normal(0, 1e-2, (len(items), 3))
    X[:, 6:10] = (Rotation.from_rotvec(rng.normal(0, 0.1, (len(items), 3)))
                  * Rotation.from_quat(X[:, 6:10])).as_quat()
    X[:, 10:13] = rng.normal(0, 0.1, (len(items), 3))
    return X


def test_geometry_of_a_batch_is_each_interfaces():
    items = _batch()
    X = _states(items, np.random.default_rng(2))
    gap, excursion = BatchGeometry(items).measure(X)
    for i, itf in enumerate(items):
        fc, _ = itf.magnet_states(itf.fc_position, itf.fc_quaternion)
        p, _ = itf.magnet_states(X[i, 0:3], X[i, 6:10])
        # the same rotation and plane arithmetic, batched: round-off of mm-sized quantities
        np.testing.assert_allclose(gap[i], itf.gaps(X[i, 0:3], X[i, 6:10]).min(), rtol=0, atol=1e-17)
        np.testing.assert_allclose(excursion[i], np.linalg.norm(p - fc, axis=-1).max(), rtol=0,
                                   atol=1e-17)


def test_component_rhs_of_a_stack_is_each_interfaces_dynamics():
    items = _batch()
    rng = np.random.default_rng(3)
    X = _states(items, rng)
    U = rng.normal(0, 1e-2, (len(items), 6))
    stacked = stack_interfaces(items)
    got = np.stack(stacked.rhs(tuple(X.T), tuple(U.T), NUMPY), axis=1)
    each = np.array([it.dynamics(x, u) for it, x, u in zip(items, X, U, strict=True)])
    np.testing.assert_allclose(got, each, rtol=1e-13, atol=1e-15)  # same arithmetic, reordered


def test_different_structures_are_refused():
    with pytest.raises(ModelError, match="BatchGeometry: interface 1 differs"):
        BatchGeometry([table1(), random_interface(np.random.default_rng(0))])
    with pytest.raises(ModelError, match="stack_interfaces needs at least one interface"):
        stack_interfaces([])
    with pytest.raises(ModelError, match="item 0 is a str, not an Interface"):
        BatchGeometry(["table1"])


def test_runs_of_a_stack_are_selected_and_replaced():
    """select_runs: a sub-batch evaluates as its runs did; set_run: a run replaced (a warm
    run cooled at another pose, the event of a capture sequence) evaluates as its new model."""
    from fpcontrol.plant.batch import select_runs, set_run

    items = _batch()
    warm = [it.with_thermal_states(["warm"] * it.n_superconductors) for it in items]
    rng = np.random.default_rng(4)
    X = _states(items, rng)
    U = rng.normal(0, 1e-2, (len(items), 6))

    def rhs(model, rows):
        return np.stack(model.rhs(tuple(X[rows].T), tuple(U[rows].T), NUMPY), axis=1)

    stacked = stack_interfaces(warm)
    sub = select_runs(stacked, [2, 0])
    np.testing.assert_array_equal(rhs(sub, [2, 0]), rhs(stack_interfaces([warm[2], warm[0]]), [2, 0]))
    cooled = warm[1].field_cooled_at(X[1, 0:3] + 1e-3, X[1, 6:10])
    set_run(stacked, 1, cooled)
    each = np.array([m.dynamics(x, u) for m, x, u in
                     zip([warm[0], cooled, warm[2], warm[3]], X, U, strict=True)])
    np.testing.assert_allclose(rhs(stacked, slice(None)), each, rtol=1e-13, atol=1e-15)  # reordered sums
    assert np.any(each[1] != np.array(warm[1].dynamics(X[1], U[1])))  # the event changed run 1
    with pytest.raises(ModelError, match="set_run: the model differs"):
        set_run(stacked, 0, table1())
    with pytest.raises(ModelError, match="no per-run image masks"):
        set_run(stack_interfaces(items), 0, warm[0])
