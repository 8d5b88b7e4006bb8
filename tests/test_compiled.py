"""The compiled paths equal their references (issue 18).

* the compiled image model (``fpcontrol.plant.compiled``) against ``Interface.wrench`` and
  ``Interface.dynamics`` on random multi-magnet interfaces;
* the fused closed-loop kernel (``simulate_batch(kernel="compiled")``) against the numpy
  loop (``kernel="numpy"``) on every shipped design, with the design's own Monte Carlo
  perturbations, delay, noise, disturbances and saturation: final states, traces and every
  metric to 1e-12;
* the choice of kernel is visible and a refused kernel is an error naming why;
* the on-disk cache's location and key.

Sizes are small (a few runs, a few hundred samples): the compile itself is paid once per
machine (cached on disk), equality does not depend on the run length.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
from helpers import random_interface, six_inputs
from scipy.spatial.transform import Rotation

from fpcontrol import _cache
from fpcontrol.controllers.synthesis import synthesize
from fpcontrol.design import load_design
from fpcontrol.errors import SimulationError
from fpcontrol.plant import compiled
from fpcontrol.verify.closedloop import loop_equilibrium, simulate_batch
from fpcontrol.verify.montecarlo import sample_runs

ROOT = Path(__file__).resolve().parents[1]
DESIGNS = sorted((ROOT / "designs").glob("*.toml"))

#: The issue's tolerance: same operations per run in another order of summation (the pair
#: sums and the gain products are accumulated run by run instead of as numpy reductions),
#: so round-off only, relative to the largest component of each quantity.
RTOL = 1e-12


def _poses(iface, rng, n):
    r = iface.fc_position + rng.normal(0, 1.5e-3, (n, 3))
    turn = Rotation.from_rotvec(rng.normal(0, 0.05, (n, 3)))
    q = (turn * Rotation.from_quat(iface.fc_quaternion)).as_quat()
    return r, q


def _close(got, want, what):
    got, want = np.asarray(got, float), np.asarray(want, float)
    fin = np.isfinite(want)
    np.testing.assert_array_equal(np.isfinite(got), fin, err_msg=f"{what}: finite entries differ")
    if not fin.any():
        return
    scale = max(float(np.abs(want[fin]).max()), 1e-300)
    err = float(np.abs(got[fin] - want[fin]).max()) / scale
    assert err <= RTOL, f"{what}: compiled differs from numpy by {err:.3g} of its largest value {scale:.3g}"


def test_compiled_wrench_is_the_image_models():
    rng = np.random.default_rng(5)
    for seed, (M, S) in enumerate([(1, 1), (3, 2), (5, 4)]):
        iface = random_interface(np.random.default_rng(seed), n_magnets=M, n_sc=S)
        r, q = _poses(iface, rng, 40)
        F, T = compiled.wrench_batch(iface, r, q)
        F_ref, T_ref = iface.wrench(r, q)
        _close(F, F_ref, f"force, {M} magnets x {S} superconductors")
        _close(T, T_ref, f"torque, {M} magnets x {S} superconductors")


def _flown(design_path, controller, kernel, n=4, duration=0.25):
    d = load_design(design_path)
    cs = synthesize(d, mpc=False, nmpc=False)
    req, unc = d.requirements, d.uncertainty
    # as the Monte Carlo flies it: the design's model (both bodies for a free target) about the
    # loop's equilibrium (the chaser relative to the target there)
    items, x0, fd, td, noise = sample_runs(d.model, loop_equilibrium(cs.plant), unc, req, n, 11)
    return simulate_batch(items, cs.plant, cs[controller], x0, duration=duration, reference=cs.reference,
                          delay_samples=req.delay_samples, noise_std=unc.noise_std, noise_seeds=noise,
                          disturbance_force=fd, disturbance_torque=td,
                          settling_band_pct=req.settling_band_pct, settling_band=req.settling_band,
                          min_gap_required=req.min_gap, trace_every=7, kernel=kernel)


#: Shipped designs the compiled kernel does not fly yet, and the reason it must give.
NOT_COMPILED = {"cubesat_free_target": "no compiled kernel for a TwoBody model",
                "cubesat_capture": "no compiled kernel for a TwoBody model"}


@pytest.mark.parametrize("controller", ["dlqr", "dlqi"])
@pytest.mark.parametrize("design_path", DESIGNS, ids=[p.stem for p in DESIGNS])
def test_fused_kernel_equals_the_numpy_loop(design_path, controller):
    if design_path.stem in NOT_COMPILED:
        why = NOT_COMPILED[design_path.stem]
        with pytest.raises(SimulationError, match=f"kernel = 'compiled' cannot run: .*{why}"):
            _flown(design_path, controller, "compiled", n=1, duration=0.02)
        auto = _flown(design_path, controller, "auto", n=1, duration=0.02)
        assert auto.kernel == "numpy" and why in auto.integrator  # visible, never silent
        return
    ref = _flown(design_path, controller, "numpy")
    got = _flown(design_path, controller, "compiled")
    assert ref.kernel == "numpy" and got.kernel == "compiled"
    assert "compiled kernel (numba)" in got.integrator
    where = f"{design_path.stem}/{controller}"
    # the deviation's position part is ~1e-3 m beside a 1e-2 m equilibrium: compare deviations
    _close(got.final_state, ref.final_state, f"{where} final state")
    _close(got.trace["dx"], ref.trace["dx"], f"{where} trace of deviations")
    _close(got.trace["gap"], ref.trace["gap"], f"{where} trace of gaps")
    for i, (mg, mr) in enumerate(zip(got.metrics, ref.metrics, strict=True)):
        for f in dataclasses.fields(mr):
            a, b = getattr(mg, f.name), getattr(mr, f.name)
            if isinstance(b, str | bool) or b is None:
                assert a == b, f"{where} run {i} {f.name}: {a!r} != {b!r}"
            else:
                _close(a, b, f"{where} run {i} {f.name}")


def test_lost_pinning_is_caught_by_the_kernel_at_the_same_sample():
    d = load_design(ROOT / "designs" / "zhu2018_table1.toml")
    cs = synthesize(d, mpc=False, nmpc=False)
    x0 = np.tile(d.interface.field_cooled_state(), (2, 1))
    x0[:, 0:3] = cs.plant.equilibrium.position
    x0[:, 6:10] = cs.plant.equilibrium.quaternion
    kw = dict(duration=0.5, disturbance_force=[[0, 0, 5.0], [0, 0, 0]])  # 5 N: 100x the thrust
    ref = simulate_batch([d.interface] * 2, cs.plant, cs["dlqr"], x0, kernel="numpy", **kw)
    got = simulate_batch([d.interface] * 2, cs.plant, cs["dlqr"], x0, kernel="compiled", **kw)
    assert ref.metrics[0].lost_pinning and not ref.metrics[1].lost_pinning
    assert [m.lost_pinning for m in got.metrics] == [True, False]
    assert got.metrics[0].lost_reason == ref.metrics[0].lost_reason
    assert got.metrics[0].t_end_s == ref.metrics[0].t_end_s  # the same sample: same time


def test_kernel_choice_is_visible_and_a_refused_kernel_names_why():
    d = load_design(ROOT / "designs" / "zhu2018_table1.toml")
    cs = synthesize(d, mpc=False, nmpc=False)
    x0 = np.tile(d.interface.field_cooled_state(), (1, 1))
    with pytest.raises(SimulationError, match=r"kernel = 'fast' must be one of auto, compiled, numpy"):
        simulate_batch([d.interface], cs.plant, cs["dlqr"], x0, duration=0.01, kernel="fast")
    stepped = _StepOnly(cs["dlqr"])
    refused = r"kernel = 'compiled' cannot run: controller .* one run at a time"
    with pytest.raises(SimulationError, match=refused):
        simulate_batch([d.interface], cs.plant, stepped, x0, duration=0.01, kernel="compiled")
    b = simulate_batch([d.interface], cs.plant, stepped, x0, duration=0.01)  # auto: numpy, and says why
    assert b.kernel == "numpy" and "one run at a time" in b.integrator


class _StepOnly:
    """A controller with only ``step`` (no gain matrix): flown run by run."""

    name = "step-only"

    def __init__(self, lqr):
        self._lqr = lqr
        self.sample_time = lqr.sample_time

    def step(self, x_dev, reference_dev=None):
        return self._lqr.step(x_dev, reference_dev)


def test_six_input_random_interface_dynamics_match():
    """The compiled right-hand side through the kernel's own entry: Newton-Euler with loads."""
    iface = random_interface(np.random.default_rng(9), n_magnets=3, n_sc=2, actuators=six_inputs())
    rng = np.random.default_rng(2)
    r, q = _poses(iface, rng, 8)
    X = np.zeros((8, 13))
    X[:, 0:3], X[:, 6:10] = r, q
    X[:, 3:6] = rng.normal(0, 1e-2, (8, 3))
    X[:, 10:13] = rng.normal(0, 0.1, (8, 3))
    U = rng.normal(0, 1e-2, (8, 6))
    got = compiled.dynamics_batch(iface, X, U)
    _close(got, iface.dynamics(X, U), "dynamics of a 3x2 interface with six inputs")


def test_cache_location_and_key(monkeypatch, tmp_path):
    monkeypatch.setenv(_cache.CACHE_ENV, "off")
    assert _cache.cache_root() is None and _cache.cache_dir("numba") is None
    monkeypatch.setenv(_cache.CACHE_ENV, str(tmp_path / "c"))
    d = _cache.cache_dir("nmpc")
    assert d is not None and d.is_dir() and d.parent.parent == tmp_path / "c"
    monkeypatch.delenv(_cache.CACHE_ENV)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert _cache.cache_root() == tmp_path / "xdg" / "fpcontrol"
    # length-prefixed parts: no two part sequences collide by concatenation
    assert _cache.content_key("ab", "c") != _cache.content_key("a", "bc")
    assert _cache.content_key("ab", "c") == _cache.content_key("ab", "c")
    _cache.atomic_write_bytes(d / "x.bin", b"123")
    assert (d / "x.bin").read_bytes() == b"123" and [p.name for p in d.iterdir()] == ["x.bin"]
