"""Two free bodies: right-hand side, closed-form relative Jacobian, batched Monte Carlo.

Problem
    ``designs/cubesat_free_target.toml``: the 4 kg CubeSat chaser (four magnets, six
    thrusters and wheels) pinned to the two pucks of a free 12 kg target with four coils, in
    LEO (Hill terms); 26 states, 10 inputs.
Right-hand side
    Ours: ``TwoBody.dynamics`` (numpy, one state). Peer: the CasADi Function of the same
    definition (``dynamics_function``), evaluated at the same state — what the DOP853 runs
    call.
Relative Jacobian (A, B of the 12-state relative plant)
    Ours: the closed form (the interface's closed-form wrench Jacobian carried to both
    bodies, ``A_rel = H A_abs G``). Peers: (a) CasADi AD of the nonlinear relative deviation
    dynamics (build the graph, ``jacobian``, evaluate), (b) the same with the Jacobian
    Function prebuilt (evaluate only), (c) central finite differences of the numpy model
    (all 2(12 + 10) points in one batched call). Accuracy: max |A − A_AD| / max |A_AD|.
Monte Carlo
    Ours: 1000 runs of the design's discrete LQR on the two-body model, batched RK4
    (``simulate_batch``) with the design's ``[uncertainty]``. Peer: today's one-body run,
    ``designs/cubesat_docking.toml`` (the same chaser over fixed pucks, no coils), the same
    number of runs, duration (1 s) and sample time. Each sample is one whole batch, the
    sides interleaved, three samples each. The row is seconds per run per simulated second;
    ratio = one-body / two-body (issue 12 asks for >= 1/1.5). A second row flies
    the one-body design's chaser and pucks on a free 12 kg target (no coils): the two-body
    overhead alone; the first row adds the four coils' 48 dipole pairs to the 64 of the
    pucks.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from _harness import (
    measure_interleaved,
    optional_import,
    peer_unavailable,
    relative_error,
    row,
)

from fpcontrol import RigidBody
from fpcontrol.controllers.synthesis import synthesize
from fpcontrol.design import Design, load_design
from fpcontrol.plant.relative_plant import two_body_casadi_jacobian_function, two_body_state_matrices
from fpcontrol.plant.symbolic import dynamics_function
from fpcontrol.plant.twobody import TwoBody, find_two_body_equilibrium
from fpcontrol.verify.closedloop import loop_equilibrium, simulate_batch
from fpcontrol.verify.montecarlo import sample_runs

ROOT = Path(__file__).resolve().parents[1]
FREE = ROOT / "designs" / "cubesat_free_target.toml"
FIXED = ROOT / "designs" / "cubesat_docking.toml"


def _rhs_and_jacobian(quick: bool, casadi_ok: bool) -> list[dict]:
    d = load_design(FREE)
    model = d.model
    tgt = d.target.initial_state
    eq = find_two_body_equilibrium(model, target_pose=(tgt[0:3], tgt[6:10]))
    rng = np.random.default_rng(0)
    x = eq.state.copy()
    x[0:3] += rng.normal(0, 3e-4, 3)
    x[10:13] += rng.normal(0, 1e-2, 3)
    u = rng.normal(0, 0.02, model.n_inputs)
    reps, warm, min_s = (3, 1, 0.002) if quick else (15, 2, 0.05)
    rows = []
    fns = {"numpy": lambda: model.dynamics(x, u)}
    if casadi_ok:
        f = dynamics_function(model)
        fns["casadi"] = lambda: f(x, u)
    t = measure_interleaved(fns, reps, warm, min_sample_s=min_s)
    peer = "CasADi Function of the same definition (dynamics_function), evaluate"
    if casadi_ok:
        err = relative_error(model.dynamics(x, u), np.asarray(f(x, u)).ravel())
        rows.append(row("twobody.rhs.cubesat_free_target.numpy.vs_casadi_function", "s/call",
                        t["numpy"], peer, t["casadi"], ours_label="TwoBody.dynamics (numpy)",
                        ours_error=err, peer_error=0.0, error_reference="casadi_function",
                        error_kind="max |xdot - xdot_ref| / max |xdot_ref|", states=26,
                        inputs=model.n_inputs))
    else:
        rows.append(row("twobody.rhs.cubesat_free_target.numpy.vs_casadi_function", "s/call",
                        t["numpy"], peer, peer_unavailable(peer, "casadi could not be imported"),
                        ours_label="TwoBody.dynamics (numpy)"))
    jf = {"closed_form": lambda: two_body_state_matrices(model, eq),
          "fd": lambda: two_body_state_matrices(model, eq, method="finite_difference")}
    if casadi_ok:
        jf["ad"] = lambda: two_body_state_matrices(model, eq, method="casadi")
        prebuilt = two_body_casadi_jacobian_function(model, eq)
        z, zu = np.zeros(12), np.zeros(model.n_inputs)
        jf["ad_eval"] = lambda: prebuilt(z, zu)
    slow = 3 if quick else 5
    tj = measure_interleaved(jf, {k: (slow if k == "ad" else reps) for k in jf},
                             {k: (1 if k == "ad" else warm) for k in jf}, min_sample_s=min_s)
    A = two_body_state_matrices(model, eq)[0]
    A_fd = two_body_state_matrices(model, eq, method="finite_difference")[0]
    common = {"design": "cubesat_free_target", "frame": "relative", "states": 12,
              "inputs": model.n_inputs}
    peers = {"ad": "CasADi AD of the relative deviation dynamics (build graph + jacobian + evaluate)",
             "ad_eval": "CasADi AD, prebuilt Jacobian Function (evaluate only)",
             "fd": "central finite differences of the numpy two-body model (one batched call)"}
    if casadi_ok:
        A_ad = two_body_state_matrices(model, eq, method="casadi")[0]
        e_ours, e_fd = relative_error(A, A_ad), relative_error(A_fd, A_ad)
        ek = {"error_reference": "casadi_ad", "error_kind": "max |A - A_ref| / max |A_ref|"}
        for k in ("ad", "ad_eval"):
            rows.append(row(f"twobody.jacobian.relative.closed_form.vs_{'casadi_' + k}", "s/call",
                            tj["closed_form"], peers[k], tj[k], ours_label="closed form H A_abs G",
                            ours_error=e_ours, peer_error=0.0, **ek, **common))
        rows.append(row("twobody.jacobian.relative.closed_form.vs_central_fd", "s/call",
                        tj["closed_form"], peers["fd"], tj["fd"], ours_label="closed form H A_abs G",
                        ours_error=e_ours, peer_error=e_fd, **ek, **common))
    else:
        na = peer_unavailable(peers["ad"], "casadi could not be imported")
        rows.append(row("twobody.jacobian.relative.closed_form.vs_casadi_ad", "s/call",
                        tj["closed_form"], peers["ad"], na, ours_label="closed form H A_abs G",
                        **common))
        rows.append(row("twobody.jacobian.relative.closed_form.vs_central_fd", "s/call",
                        tj["closed_form"], peers["fd"], tj["fd"], ours_label="closed form H A_abs G",
                        **common))
    return rows


def _monte_carlo(design, n_runs: int, duration: float):
    """A callable flying one batch of the design's Monte Carlo (runs drawn once, outside)."""
    cs = synthesize(design, mpc=False, nmpc=False)
    plant, ctrl = cs.plant, cs["dlqr"]
    req, unc = design.requirements, design.uncertainty
    items, x0, fd, td, noise = sample_runs(design.model, loop_equilibrium(plant), unc, req, n_runs,
                                           seed=1)

    def fly():
        return simulate_batch(items, plant, ctrl, x0, duration=duration, delay_samples=1,
                              noise_std=unc.noise_std, noise_seeds=noise, disturbance_force=fd,
                              disturbance_torque=td, settling_band_pct=req.settling_band_pct,
                              settling_band=req.settling_band, min_gap_required=req.min_gap)

    return fly


def _interleaved_batches(flies: dict, repeats: int, per: float) -> dict:
    """Time each batch ``repeats`` times, the sides interleaved (A, B, C, A, B, C): on a
    shared machine the load drifts alike on every side. Seconds per run per simulated second."""
    samples = {k: [] for k in flies}
    last = {}
    for _ in range(repeats):
        for k, fly in flies.items():
            t0 = time.perf_counter()
            last[k] = fly()
            samples[k].append((time.perf_counter() - t0) / per)
    out = {}
    for k, v in samples.items():
        v = np.asarray(v)
        out[k] = {"median": float(np.median(v)), "spread": float(np.subtract(*np.percentile(v, [75, 25]))),
                  "repeats": len(v), "spread_kind": "iqr",
                  "lost": int(sum(m.lost_pinning for m in last[k].metrics)),
                  "integrator": last[k].integrator}
    return out


def _free_copy_of(fixed: Design) -> Design:
    """The one-body design's chaser and pucks on a free 12 kg target (no coils, no orbit)."""
    model = TwoBody(fixed.interface, RigidBody(12.0, np.diag([0.13, 0.13, 0.08])))
    return Design.from_interface(model, name="cubesat_docking_free", sample_time=fixed.sample_time,
                                 control=fixed.control, requirements=fixed.requirements,
                                 uncertainty=fixed.uncertainty)


def _mc_rows(quick: bool) -> list[dict]:
    n_runs, duration, repeats = (8, 0.05, 1) if quick else (1000, 1.0, 3)
    free, fixed = load_design(FREE), load_design(FIXED)
    flies = {"one": _monte_carlo(fixed, n_runs, duration),
             "two": _monte_carlo(free, n_runs, duration),
             "bare": _monte_carlo(_free_copy_of(fixed), n_runs, duration)}
    t = _interleaved_batches(flies, repeats, n_runs * duration)
    peer = (f"one-body Monte Carlo of cubesat_docking (fixed pucks, no coils), {n_runs} runs, "
            "same duration and sample time")

    def m(r):
        return {k: r[k] for k in ("median", "spread", "repeats", "spread_kind")}

    common = {"runs": n_runs, "duration_s": duration, "sample_time_s": fixed.sample_time,
              "integrator": t["two"]["integrator"],
              "note": "each sample one whole batch, the three sides interleaved; ratio >= 0.667 "
                      "meets issue 12's 1.5x bound"}
    return [
        row(f"twobody.montecarlo.lqr.{n_runs}x{duration:g}s.cubesat_free_target.vs_one_body",
            "s/run/s_simulated", m(t["two"]), peer, m(t["one"]),
            ours_label="simulate_batch, two bodies + 4 coils", lost_pinning_runs=t["two"]["lost"],
            dipole_pairs=112, peer_dipole_pairs=64, **common),
        row(f"twobody.montecarlo.lqr.{n_runs}x{duration:g}s.cubesat_docking_free.vs_one_body",
            "s/run/s_simulated", m(t["bare"]), peer, m(t["one"]),
            ours_label="simulate_batch, two bodies, the one-body design's pucks (no coils)",
            lost_pinning_runs=t["bare"]["lost"], dipole_pairs=64, peer_dipole_pairs=64, **common),
    ]


def run(quick: bool) -> list[dict]:
    casadi_ok = bool(optional_import("casadi"))
    return _rhs_and_jacobian(quick, casadi_ok) + _mc_rows(quick)
