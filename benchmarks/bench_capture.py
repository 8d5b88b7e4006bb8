"""A capture sequence flown on the nonlinear two-body model (issue 13).

Problem
    ``designs/cubesat_capture.toml``: the 4 kg CubeSat chaser flown in from 0.5 m on 0.1 N
    thrusters (approach MPC, DAQP), the two pucks of the free 12 kg target field-cooled at
    the cooling pose, then pull-in and hold by the discrete LQR; about 78 s of simulated
    time, 26 states. Quick mode: a ballistic 1 cm approach with a 1 s hold.
Ours
    ``fly_sequence``: DOP853 per ZOH interval on the CasADi Function of the model, every
    guard and timeout an integrator event (the set-up — synthesis, guidance — shared, as the
    capture Monte Carlo shares it).
Peer
    The same sequence, the same solve_ivp calls one run at a time, with the numpy
    right-hand side (``TwoBody.dynamics``) in place of the CasADi Function.
Rows
    ``capture.sequence.*``: seconds per sequence, one at a time; ``sim_time_s`` is the
    simulated time of one sequence. The issue asks for the nominal run under 20 s.

    ``capture.montecarlo.*``: the gate's capture Monte Carlo (``capture_monte_carlo``: the
    design's approach dispersions, each run on its own ``[uncertainty]`` draw of the plant),
    **batched** (``method="batched"``: every run advanced
    together, RK4 at the control rate on the stacked model, guards by root finding inside
    the step, the approach MPC by certified active sets) against the **same runs flown one
    at a time** (``fly_sequence``: DOP853 per ZOH interval, solve_ivp events), in seconds per
    run. Full size: 1000 runs batched (the issue's "1000 runs in under 2 minutes"), the peer
    on the first 3 of them (a one-at-a-time run costs the same whichever it is: ~8 s;
    1000 of them would take over 2 hours); quick size: the ballistic variant, 20 runs
    batched, 2 one at a time. ``wall_s`` is the batched Monte Carlo's whole wall time, with
    its set-up; the error is the largest difference of the final position error (m) over the
    runs flown both ways, their outcomes identical (``outcomes_identical``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from _harness import _summary, measure_interleaved, row

import fpcontrol.verify.capture as capture_mod
from fpcontrol.design.loader import loads_design
from fpcontrol.plant.simulation import EventIntegrator

ROOT = Path(__file__).resolve().parents[1]
CAPTURE = ROOT / "designs" / "cubesat_capture.toml"


class _NumpyRhs:
    """Quacks like the CasADi Function's call: ``f(x, u).full()``."""

    def __init__(self, model):
        self.model = model

    def __call__(self, x, u):
        out = self.model.dynamics(x, u if len(u) else None)
        return _Full(out)


class _Full:
    def __init__(self, a):
        self.a = np.asarray(a, dtype=float)

    def full(self):
        return self.a


class _NumpyIntegrator(EventIntegrator):
    def __init__(self, model, **kw):
        super().__init__(model, **kw)
        self._f = _NumpyRhs(model)


def _design(quick: bool):
    text = CAPTURE.read_text()
    if quick:
        text = text.replace('phase = "approach"\ncontroller = "approach"',
                            'phase = "approach"\ncontroller = "none"')
        text = text.replace("speed_limit_mm_s = 1.5", "speed_limit_mm_s = 10.0")
        text = text.replace("duration_s = 3.0\ntimeout_s = 3.0", "duration_s = 1.0\ntimeout_s = 1.0")
        text = text.replace("position_m = [0.02, 0.0, 0.83]", "position_m = [0.0, 0.0, 0.34]")
    return loads_design(text, where=str(CAPTURE))


def _monte_carlo_row(d, quick: bool) -> dict:
    import time

    setup = capture_mod._Setup(d)
    req = d.requirements.capture
    n, n_peer = (20, 2) if quick else (1000, 3)
    seed = int(req.seed)
    t0 = time.perf_counter()
    # the gate's path: a fresh set-up (cold), the plant perturbed per [uncertainty]
    mc = capture_mod.capture_monte_carlo(d, setup.cs, runs=n, seed=seed, method="batched")
    wall = time.perf_counter() - t0
    X0, NAV, DELAY = capture_mod._dispersions(d, req, n_peer, seed)
    models = (capture_mod.perturbed_plants(d, d.uncertainty, n_peer, seed)
              if mc.plant_perturbed else [None] * n_peer)
    peer_t, runs = [], []
    for i in range(n_peer):
        t1 = time.perf_counter()
        runs.append(capture_mod.fly_sequence(d, x0=X0[i], navigation_error=NAV[i],
                                             cooling_delay=float(DELAY[i]), setup=setup,
                                             model=models[i]))
        peer_t.append(time.perf_counter() - t1)
    same = all(mc.outcomes[i] == r.outcome for i, r in enumerate(runs))
    err = max(abs(float(mc.final_position_errors[i]) - r.final_position_error)
              for i, r in enumerate(runs))
    ours = _summary([wall / n], 1)  # one sample: a 1000-run batch is the measurement
    peer = _summary(peer_t, 1)
    return row(f"capture.montecarlo.{d.name}{'.quick' if quick else ''}.{n}runs.batched.vs_one_at_a_time",
               "s/run", ours, f"the same runs one at a time: fly_sequence (DOP853, solve_ivp events), "
               f"{n_peer} of them", peer, ours_label=f"batched capture Monte Carlo, {n} runs",
               ours_error=err, peer_error=0.0, error_reference="peer",
               error_kind="largest difference of the final position error over the runs flown "
                          "both ways, m",
               runs=n, wall_s=wall, target_wall_s=120.0 if n == 1000 else None,
               outcomes_identical=same, plant_perturbed=mc.plant_perturbed, captured=mc.captured)


def run(quick: bool) -> list[dict]:
    d = _design(quick)
    setup = capture_mod._Setup(d)
    peer_setup = capture_mod._Setup(d, setup.cs)
    peer_setup.warm_integrator = _NumpyIntegrator(peer_setup.warm, rtol=1e-9, atol=1e-12)
    ref = capture_mod.fly_sequence(d, setup=setup)

    def ours():
        return capture_mod.fly_sequence(d, setup=setup)

    def peer():
        saved = capture_mod.EventIntegrator
        capture_mod.EventIntegrator = _NumpyIntegrator
        try:
            return capture_mod.fly_sequence(d, setup=peer_setup)
        finally:
            capture_mod.EventIntegrator = saved

    other = peer()
    reps = 1 if quick else 3
    t = measure_interleaved({"ours": ours, "peer": peer}, reps, 0, min_sample_s=0.0)
    err = float(np.max(np.abs(ref.rel[-1, 0:3] - other.rel[-1, 0:3])))
    return [row(f"capture.sequence.{d.name}{'.quick' if quick else ''}.casadi.vs_numpy_rhs", "s/run",
                t["ours"], "the same sequence, solve_ivp with the numpy TwoBody.dynamics right-hand side",
                t["peer"], ours_label="fly_sequence (DOP853, CasADi Function)",
                ours_error=0.0, peer_error=err, error_reference="ours",
                error_kind="final relative position difference, m",
                sim_time_s=float(ref.t[-1]), outcome=ref.outcome,
                phases=[p.to_dict() for p in ref.records]),
            _monte_carlo_row(d, quick)]
