"""Monte Carlo closed loop: 1000 LQR runs on the nonlinear model, batched, against one at a time.

Problem
    The paper's Table I design (``designs/zhu2018_table1.toml``) with its discrete LQR
    (``dlqr``, 1 kHz, one sample of computation delay, saturation), flown for 2 s on the
    nonlinear image model from the design's ``[requirements]`` start, with the design's
    ``[uncertainty]``: per-run perturbed magnet moment, field-cooling height, mass, inertia,
    superconductor tilt, initial offset, disturbances and sensor noise.
Ours
    ``fpcontrol.verify.simulate_batch``: every run's perturbed interface stacked into one
    batched evaluation of the image model (``stack_interfaces``), fixed-step RK4 (one step
    per 1 ms sample) vectorized over runs, the LQR law batched, metrics accumulated on the
    fly, split over the machine's two cores (fork). Timed once for the whole batch (a run of
    1000 takes seconds); the row is seconds per run.
Peer
    The straightforward loop: one run at a time, for each sample the LQR law in numpy and
    ``scipy.integrate.solve_ivp`` (RK45, rtol 1e-8, atol 1e-12) over the ZOH interval on
    that run's ``Interface.dynamics``. Timed on a few runs (it takes seconds per run); the
    row is seconds per run, so the ratio is per run.
Accuracy
    Both sides' final states of the peer's runs against the same runs integrated by DOP853
    at rtol 1e-10 per ZOH interval (``simulate_closed_loop``): max position difference over
    the initial offset.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from _harness import row

from fpcontrol.controllers.synthesis import synthesize
from fpcontrol.design import load_design
from fpcontrol.verify.closedloop import Scenario, deviation_from_state, simulate_batch, simulate_closed_loop
from fpcontrol.verify.montecarlo import sample_runs

DESIGN = Path(__file__).resolve().parents[1] / "designs" / "zhu2018_table1.toml"
PEER = "one run at a time: numpy LQR law + scipy solve_ivp RK45 per ZOH interval"


def _peer_run(itf, plant, K, x0, dist_f, n_steps, dt, limits):
    from scipy.integrate import solve_ivp

    eq = plant.equilibrium
    x = x0.copy()
    u_prev = np.zeros(K.shape[0])
    acc = np.zeros(13)
    acc[3:6] = dist_f / itf.body.mass
    for _ in range(n_steps):
        u_new = -K @ deviation_from_state(x, eq)
        u = np.clip(u_prev, -limits, limits)  # one sample of delay
        u_prev = u_new
        sol = solve_ivp(lambda _t, s, u=u: itf.dynamics(s, u) + acc, (0.0, dt), x, method="RK45",
                        rtol=1e-8, atol=1e-12)
        x = sol.y[:, -1]
        x[6:10] /= np.linalg.norm(x[6:10])
    return x


def run(quick: bool) -> list[dict]:
    design = load_design(DESIGN)
    cs = synthesize(design, mpc=False, nmpc=False)
    plant, ctrl = cs.plant, cs["dlqr"]
    req, unc = design.requirements, design.uncertainty
    dt = ctrl.sample_time
    duration = 0.05 if quick else 2.0
    n_runs = 8 if quick else 1000
    n_peer = 1 if quick else 2
    n_steps = int(round(duration / dt))
    items, x0, fd, td, noise = sample_runs(design.interface, plant.equilibrium, unc, req, n_runs, seed=1)
    # disturbance torque and noise off on both sides so that the peer computes the same runs
    kw = dict(duration=duration, delay_samples=1, disturbance_force=fd, reference=None)
    t0 = time.perf_counter()
    batch = simulate_batch(items, plant, ctrl, x0, **kw)
    ours_s = time.perf_counter() - t0
    limits = design.interface.input_limits
    peer_final, peer_times = [], []
    for i in range(n_peer):
        t0 = time.perf_counter()
        peer_final.append(_peer_run(items[i], plant, ctrl.K, x0[i], fd[i], n_steps, dt, limits))
        peer_times.append(time.perf_counter() - t0)
    ours_err, peer_err = 0.0, 0.0
    for i in range(n_peer):
        sc = Scenario(duration=duration, x0=x0[i], delay_samples=1, disturbance_force=fd[i])
        ref = simulate_closed_loop(items[i], plant, ctrl, sc, integrator="dop853", linear_prediction=False)
        scale = float(np.linalg.norm(x0[i, 0:3] - plant.equilibrium.position))
        ours_err = max(ours_err, float(np.abs(batch.final_state[i, 0:3] - ref.x[-1, 0:3]).max()) / scale)
        peer_err = max(peer_err, float(np.abs(peer_final[i][0:3] - ref.x[-1, 0:3]).max()) / scale)
    ours = {"median": ours_s / n_runs, "spread": 0.0, "repeats": 1, "spread_kind": "iqr"}
    peer = {"median": float(np.median(peer_times)), "spread": float(np.ptp(peer_times)),
            "repeats": n_peer}
    return [row(
        f"montecarlo.lqr.table1.{n_runs}x{duration:g}s.batched.vs_solve_ivp_loop", "s/run", ours, PEER,
        peer, ours_label=f"simulate_batch ({batch.integrator})", ours_error=ours_err,
        peer_error=peer_err, work=n_steps, work_unit="samples",
        error_reference="DOP853 per ZOH interval, rtol 1e-10 (simulate_closed_loop); final position, "
                        "max over the peer's runs, relative to the initial offset",
        error_kind="relative",
        runs=n_runs, duration_s=duration, sample_time_s=dt, ours_total_s=ours_s,
        peer_runs_timed=n_peer, lost_pinning_runs=int(sum(m.lost_pinning for m in batch.metrics)),
        note="peer spread is the range of its few runs; ours is one timed batch",
    )]
