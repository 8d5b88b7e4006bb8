"""Validity envelope (paper Figs. 5-9): error growth and 1 %/5 % crossings."""

from __future__ import annotations

import numpy as np
import pytest
from _linear_cases import grid, zhu2018

from fpcontrol.errors import ModelError
from fpcontrol.plant.envelope import validity_envelope


@pytest.fixture(scope="module")
def env():
    return validity_envelope(zhu2018())


def test_symmetry_and_the_free_spin(env):
    x, y = env.axes["x"], env.axes["y"]
    assert x.crossings == y.crossings  # axisymmetric magnet: x and y alike (Figs. 5, 6)
    assert env.axes["theta_x"].crossings == env.axes["theta_y"].crossings
    # no restoring torque about the magnet's own axis: no error defined, no bound
    assert env.axes["theta_z"].crossings[0.05] == (np.inf, np.inf)


def test_z_is_the_most_sensitive_axis(env):
    b = {k: env.axes[k].bound(0.05) for k in ("x", "y", "z")}
    assert b["z"] < b["x"]
    # paper Section V-D: the 5 % z bound is about 1e-4 m, 1 % about 1e-5 m (read off Fig. 7)
    assert 5e-5 < b["z"] < 3e-4
    assert 5e-6 < env.axes["z"].bound(0.01) < 5e-5
    assert env.axes["z"].bound(0.01) < b["z"]


def test_error_is_first_order_in_the_perturbation(env):
    ax = env.axes["x"]
    d, e = ax.perturbations, ax.force_error_plus
    sel = (d > 1e-7) & (d < 1e-5)
    slope = np.polyfit(np.log(d[sel]), np.log(e[sel]), 1)[0]
    assert 0.9 < slope < 1.1  # linearization error of a smooth force: O(δ) relative


def test_state_bounds_for_mpc(env):
    lo, hi = env.state_bounds(0.05)
    assert lo.shape == hi.shape == (12,)
    assert np.all(lo[[0, 1, 2, 6, 7]] < 0) and np.all(hi[[0, 1, 2, 6, 7]] > 0)
    assert np.all(np.isinf(lo[3:6])) and np.all(np.isinf(hi[9:12]))  # rates unbounded
    assert hi[2] == env.axes["z"].crossings[0.05][1]
    with pytest.raises(ModelError, match="level"):
        env.state_bounds(0.02)


def test_general_design_has_finite_bounds_and_dict():
    env = validity_envelope(grid(2, 2), n=41)
    for name, ax in env.axes.items():
        assert np.isfinite(ax.bound(0.05)), name
    d = env.to_dict()
    assert set(d["axes"]) == {"x", "y", "z", "theta_x", "theta_y", "theta_z"}


def test_bad_levels_and_ranges():
    with pytest.raises(ModelError, match="levels"):
        validity_envelope(zhu2018(), levels=(5.0,))
    with pytest.raises(ModelError, match="max_translation_m"):
        validity_envelope(zhu2018(), max_translation_m=0.02)
