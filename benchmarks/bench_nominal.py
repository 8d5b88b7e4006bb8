"""Nominal-run integration (issue 18): the gate's RK4 on the compiled model against DOP853.

Ours
    ``simulate_closed_loop(..., integrator="rk4", substeps=rk4_substeps(plant, T))`` — what
    ``fpcontrol verify``/``check``/``report`` fly for the nominal run and the manoeuvre
    (``fpcontrol.verify.gate.NOMINAL_INTEGRATOR``): fixed-step RK4 with the fewest steps per
    sample that keep ``|λ|max h <= 0.09``, the RK4 stages on the compiled image model.
Baseline (the code before issue 18)
    DOP853 per zero-order-hold interval at rtol 1e-10, atol 1e-13 (CasADi right-hand side).
Accuracy
    Both against DOP853 at rtol 1e-12, atol 1e-15: the largest position error over the run
    as a fraction of the largest position deviation (``error ours`` / ``error peer``).

Designs: Table I and the lab design, the design's own controller, initial offset and
duration (2 s), state feedback, no noise. One timed run each (a run is 2000 samples).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _case(name: str, duration: float):
    from fpcontrol.controllers.synthesis import synthesize
    from fpcontrol.design import load_design
    from fpcontrol.verify.closedloop import (
        Scenario,
        loop_equilibrium,
        simulate_closed_loop,
        state_from_deviation,
    )
    from fpcontrol.verify.gate import _integration

    d = load_design(ROOT / "designs" / f"{name}.toml")
    cs = synthesize(d, mpc=False, nmpc=False)
    req = d.requirements
    ctrl = cs[req.controller]
    x0 = state_from_deviation(np.r_[req.initial_offset, np.zeros(3), req.initial_rotation, np.zeros(3)],
                              loop_equilibrium(cs.plant))
    sc = Scenario(duration=duration, x0=x0, delay_samples=req.delay_samples, reference=cs.reference)
    kw = _integration(cs.plant, ctrl)

    def fly(**k):
        t0 = time.perf_counter()
        r = simulate_closed_loop(d.model, cs.plant, ctrl, sc, linear_prediction=False, **k)
        return r, time.perf_counter() - t0

    warm = Scenario(duration=0.01, x0=x0, delay_samples=req.delay_samples, reference=cs.reference)
    simulate_closed_loop(d.model, cs.plant, ctrl, warm, linear_prediction=False, **kw)  # machine code loaded
    ours, t_ours = fly(**kw)
    base, t_base = fly(integrator="dop853")
    ref, _ = fly(integrator="dop853", rtol=1e-12, atol=1e-15)
    scale = np.abs(ref.dx[:, 0:3]).max()

    def err(r):
        return float(np.abs(r.dx[:, 0:3] - ref.dx[:, 0:3]).max() / scale)

    return dict(ours=ours, t_ours=t_ours, t_base=t_base, e_ours=err(ours), e_base=err(base),
                steps=kw["substeps"], samples=ours.t.size - 1, controller=req.controller)


def run(quick: bool) -> list[dict]:
    from _harness import row

    duration = 0.05 if quick else 2.0
    rows = []
    for name in ("zhu2018_table1",) if quick else ("zhu2018_table1", "lab_gravity"):
        c = _case(name, duration)
        rows.append(row(
            f"nominal.{name}.{c['controller']}.{duration:g}s.rk4_compiled.vs_dop853", "s/run",
            {"median": c["t_ours"], "spread": 0.0, "repeats": 1},
            "simulate_closed_loop DOP853 rtol 1e-10 (the nominal run before issue 18)",
            {"median": c["t_base"], "spread": 0.0, "repeats": 1},
            ours_label=f"simulate_closed_loop RK4, {c['steps']} step(s) per sample, compiled model",
            ours_error=c["e_ours"], peer_error=c["e_base"],
            error_reference="DOP853 rtol 1e-12, atol 1e-15",
            error_kind="max |position deviation - reference| / max |reference position deviation|",
            work=c["samples"], work_unit="samples", design=name, substeps=c["steps"],
            duration_s=duration, note="one timed run each, same process, machine code loaded first"))
    return rows
