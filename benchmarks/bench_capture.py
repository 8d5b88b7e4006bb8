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
    Seconds per sequence (a Monte Carlo run costs the same: the runs fly one at a time);
    ``sim_time_s`` is the simulated time of one sequence. The issue asks for the nominal run
    under 20 s and 1000 runs under 2 minutes (0.12 s per run): the second is not met.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from _harness import measure_interleaved, row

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
                phases=[p.to_dict() for p in ref.records])]
