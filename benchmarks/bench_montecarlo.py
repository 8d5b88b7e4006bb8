"""Monte Carlo closed loop: 1000 LQR runs on the nonlinear model, batched, against one at a time.

Problem
    The paper's Table I design (``designs/zhu2018_table1.toml``) with its discrete LQR
    (``dlqr``, 1 kHz, one sample of computation delay, saturation), flown for 2 s on the
    nonlinear image model from the design's ``[requirements]`` start, with the design's
    ``[uncertainty]``: per-run perturbed magnet moment, field-cooling height, mass, inertia,
    superconductor tilt, initial offset, disturbances and sensor noise.
Ours
    ``fpcontrol.verify.simulate_batch`` with ``kernel="compiled"`` (issue 18): one fused
    numba kernel per sample block (measurement, LQR law, delay, saturation, fixed-step RK4
    on the compiled image model, metrics), one run per thread on the machine's two cores;
    the machine code comes from the on-disk cache (loaded untimed on a 2-run batch first).
    Besides the wall clock, ``ours_cpu_s`` / ``baseline_cpu_s`` keep the process CPU time
    of each batch (all threads): on the shared machine the wall clock includes the waits
    for the cores other users hold.
Baseline (the code before issue 18)
    The same call with ``kernel="numpy"``: every run's perturbed interface stacked into one
    batched numpy evaluation (``stack_interfaces``), RK4 vectorized over runs. Row
    ``...compiled.vs_numpy_kernel``; its ``max_state_difference`` is the largest difference
    of the two kernels' final states over all runs and states (the issue's 1e-12; the test
    ``tests/test_compiled.py`` holds it on every shipped design).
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


def _peak_rss_mib() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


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
    simulate_batch(items[:2], plant, ctrl, x0[:2], **{**kw, "disturbance_force": fd[:2]}, kernel="compiled")
    t0, c0 = time.perf_counter(), time.process_time()
    batch = simulate_batch(items, plant, ctrl, x0, **kw, kernel="compiled")
    ours_s, ours_cpu = time.perf_counter() - t0, time.process_time() - c0
    rss_compiled = _peak_rss_mib()
    t0, c0 = time.perf_counter(), time.process_time()
    base = simulate_batch(items, plant, ctrl, x0, **kw, kernel="numpy")
    base_s, base_cpu = time.perf_counter() - t0, time.process_time() - c0
    same = float(np.abs(batch.final_state - base.final_state).max())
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
    common = dict(runs=n_runs, duration_s=duration, sample_time_s=dt, max_state_difference=same,
                  peak_rss_mib=rss_compiled,
                  peak_rss_note="peak RSS of the benchmark process after the compiled batch (ru_maxrss)")
    base_row = row(
        f"montecarlo.lqr.table1.{n_runs}x{duration:g}s.compiled.vs_numpy_kernel", "s/run",
        {"median": ours_s / n_runs, "spread": 0.0, "repeats": 1, "spread_kind": "iqr"},
        "fpcontrol simulate_batch(kernel='numpy'), the batched numpy RK4 (baseline before issue 18)",
        {"median": base_s / n_runs, "spread": 0.0, "repeats": 1},
        ours_label=f"simulate_batch ({batch.integrator})", work=n_steps, work_unit="samples",
        ours_total_s=ours_s, baseline_total_s=base_s, ours_cpu_s=ours_cpu, baseline_cpu_s=base_cpu,
        **common,
        note="one timed batch each, same process; equality: max |final state compiled - numpy|")
    return [base_row, row(
        f"montecarlo.lqr.table1.{n_runs}x{duration:g}s.batched.vs_solve_ivp_loop", "s/run", ours, PEER,
        peer, ours_label=f"simulate_batch ({batch.integrator})", ours_error=ours_err,
        peer_error=peer_err, work=n_steps, work_unit="samples",
        error_reference="DOP853 per ZOH interval, rtol 1e-10 (simulate_closed_loop); final position, "
                        "max over the peer's runs, relative to the initial offset",
        error_kind="relative",
        ours_total_s=ours_s, **common,
        peer_runs_timed=n_peer, lost_pinning_runs=int(sum(m.lost_pinning for m in batch.metrics)),
        note="peer spread is the range of its few runs; ours is one timed batch",
    )]
