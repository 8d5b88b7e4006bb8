"""Nonlinear MPC step: fpcontrol (RTI and IPOPT) against do-mpc on the same model and horizon.

Problem
    The paper's Table I design (``designs/zhu2018_table1.toml``: one magnet, one
    superconductor, six body force/torque inputs, 1 ms sample), horizon 20 (5 in a quick
    run), a 9.3 mm minimum gap, regulating to the equilibrium from a 0.5 mm / 1 mm (x / z)
    offset — ten times the linear model's 0.1 mm z envelope, with saturated inputs.
Ours
    ``fpcontrol.controllers.nmpc.build_nmpc``: multiple shooting with one RK4 step per
    sample on the image model; ``rti`` = one condensed Gauss–Newton QP per sample solved by
    DAQP, warm-started by shifting; ``ipopt`` = the same NLP to convergence (exact Hessian),
    warm-started from the shifted primal and dual solution.
Peer
    do-mpc with a **discrete-time** model whose update is the very same CasADi RK4 Function
    (``rk4_function``, so both sides discretize identically), the same stage cost, terminal
    cost (the discrete LQR matrix), input bounds and the gap as a soft nonlinear constraint;
    do-mpc builds its own multiple-shooting NLP and solves it with IPOPT (MUMPS).
Timing
    The closed-loop states are recorded once by flying our RTI controller against a fine
    RK4 simulation of the image model; both controllers then step through those states in
    order (each warm-starting from its own previous solution), samples interleaved, one
    step per sample. Median and IQR are over the steps.
Accuracy
    First input of every step against our IPOPT solve of the same state to tolerance 1e-10
    (``error_reference``), as the max absolute difference over the input range (2 × limit).
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path

import numpy as np
from _harness import optional_import, peer_unavailable, row

from fpcontrol.controllers.nmpc import build_nmpc, deviation_function, gap_function, rk4_function
from fpcontrol.design import load_design
from fpcontrol.design.control import MPCSettings, NMPCSettings

DESIGN = Path(__file__).resolve().parents[1] / "designs" / "zhu2018_table1.toml"
MIN_GAP_M = 9.3e-3
PEER = "do-mpc (discrete RK4 model, IPOPT)"


def _trajectory(design, ctrl, n_steps):
    """States met in closed loop by our RTI controller against RK4 with 20 substeps."""
    fine = rk4_function(design.interface, design.sample_time, 20)
    x = ctrl.equilibrium.state
    x[0] += 0.5e-3
    x[2] += 1.0e-3
    ctrl.reset()
    states = []
    for _ in range(n_steps):
        states.append(x.copy())
        u = ctrl.step(x).u + ctrl.equilibrium.inputs
        x = np.asarray(fine(x, u), dtype=float).ravel()
    return states


def _do_mpc_controller(do_mpc, design, ctrl, horizon):
    """do-mpc on the same discrete model, cost and constraints as ``ctrl``."""
    import casadi as ca

    interface = design.interface
    nu = interface.n_inputs
    F = rk4_function(interface, design.sample_time, ctrl.settings.integrator_steps)
    dev = deviation_function()
    gaps = gap_function(interface)
    model = do_mpc.model.Model("discrete", "SX")
    x = model.set_variable("_x", "x", shape=(13, 1))
    u = model.set_variable("_u", "u", shape=(nu, 1))
    model.set_rhs("x", F(x, u))
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = horizon
    mpc.settings.t_step = design.sample_time
    mpc.settings.n_robust = 0
    mpc.settings.store_full_solution = False
    mpc.settings.nlpsol_opts = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": 0}
    x_ref = ca.DM(ctrl.equilibrium.state)
    e = dev(x, x_ref)
    Q = ca.DM(ctrl._Lq.T @ ctrl._Lq)
    R = ca.DM(ctrl.weights.R)
    P = ca.DM(ctrl.terminal_weight)
    du = u - ca.DM(ctrl.equilibrium.inputs)
    mpc.set_objective(lterm=0.5 * ca.mtimes([e.T, Q, e]) + 0.5 * ca.mtimes([du.T, R, du]),
                      mterm=0.5 * ca.mtimes([e.T, P, e]))
    mpc.set_rterm(u=np.zeros(nu))
    lim = interface.input_limits
    mpc.bounds["lower", "_u", "u"] = -lim
    mpc.bounds["upper", "_u", "u"] = lim
    mpc.set_nl_cons("gap", MIN_GAP_M - gaps(x), ub=0.0, soft_constraint=True,
                    penalty_term_cons=ctrl.constraints.slack_weight / ctrl._pos_scale)
    mpc.setup()
    return mpc


def run(quick: bool) -> list[dict]:
    design = load_design(DESIGN)
    horizon = 5 if quick else 20
    n_steps = 6 if quick else 80
    settings = dict(mpc_settings=MPCSettings(min_gap=MIN_GAP_M))
    rti = build_nmpc(design, NMPCSettings(horizon=horizon, solver="rti"), None, **settings)
    ipopt = build_nmpc(design, NMPCSettings(horizon=horizon, solver="ipopt"), None, **settings)
    states = _trajectory(design, rti, n_steps)
    span = 2.0 * design.interface.input_limits

    # accuracy reference: a tight IPOPT on each state, cold (no warm start to bias it)
    ref_ctrl = build_nmpc(design, NMPCSettings(horizon=horizon, solver="ipopt", max_iterations=500),
                          None, **settings)
    ref_ctrl._nlp = _tight_ipopt(ref_ctrl)
    u_ref = []
    for x in states:
        ref_ctrl.reset()
        u_ref.append(ref_ctrl.step(x).u)

    do_mpc = optional_import("do_mpc")
    peer_ctrl = None
    peer_reason = None
    if do_mpc:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                peer_ctrl = _do_mpc_controller(do_mpc, design, rti, horizon)
        except Exception as e:  # a peer that fails to build is reported, not fatal
            peer_reason = f"{type(e).__name__}: {e}"
    else:
        peer_reason = do_mpc.reason

    rows = []
    for label, ctrl in (("rti", rti), ("ipopt", ipopt)):
        ours_t, peer_t, ours_err, peer_err = [], [], [], []
        ctrl.reset()
        if peer_ctrl is not None:
            peer_ctrl.reset_history()
            peer_ctrl.x0 = states[0]
            peer_ctrl.set_initial_guess()
        for i, x in enumerate(states):
            t0 = time.perf_counter()
            u = ctrl.step(x).u
            ours_t.append(time.perf_counter() - t0)
            ours_err.append(float(np.max(np.abs(u - u_ref[i]) / span)))
            if peer_ctrl is not None:
                t0 = time.perf_counter()
                up = np.asarray(peer_ctrl.make_step(x.reshape(-1, 1)), dtype=float).ravel()
                peer_t.append(time.perf_counter() - t0)
                peer_err.append(float(np.max(np.abs(up - u_ref[i]) / span)))
        # the first step is a cold start on both sides: report steady warm-started steps
        ours = _summary(ours_t[1:])
        peer = _summary(peer_t[1:]) if peer_ctrl is not None else peer_unavailable(PEER, peer_reason)
        rows.append(row(
            f"nmpc.step.table1.h{horizon}.{label}.vs_do-mpc", "s/step", ours, PEER, peer,
            ours_label=f"fpcontrol NMPC ({label}: " + (
                "1 condensed Gauss-Newton QP per step, DAQP)" if label == "rti"
                else "IPOPT to convergence, warm-started)"),
            ours_error=max(ours_err[1:]), peer_error=max(peer_err[1:]) if peer_err else None,
            error_reference="fpcontrol IPOPT, tol 1e-10, cold start, same state",
            error_kind="max |u - u_ref| / input range over the steps",
            horizon=horizon, steps=len(states) - 1, sample_time_s=design.sample_time,
            min_gap_m=MIN_GAP_M, qp_backend=rti.qp_backend if label == "rti" else None,
            ours_first_step_s=ours_t[0], peer_first_step_s=peer_t[0] if peer_t else None,
            peer_formulation="discrete-time do-mpc model = fpcontrol RK4 Function; multiple "
                             "shooting; IPOPT",
        ))
    return rows + _jit_rows(quick)


CUBESAT = DESIGN.parent / "cubesat_docking.toml"


def _jit_rows(quick: bool) -> list[dict]:
    """Issue 18: the RTI step with the stage function compiled to C (loaded from the
    on-disk cache; the first controller of a design in a fresh cache compiles it) against
    the interpreted CasADi stage function (the default before issue 18), Table I and
    cubesat, horizon 20, each design's own ``[control.mpc]`` constraints; both controllers
    step through the same closed-loop states, interleaved."""
    from dataclasses import replace

    out = []
    # quick (the test suite): Table I only; the cubesat stage function takes minutes to
    # compile on the loaded 2-core machine when the cache is cold
    for label, path in (("table1", DESIGN),) + (() if quick else (("cubesat", CUBESAT),)):
        design = load_design(path)
        base = design.control.nmpc or NMPCSettings()
        horizon = 5 if quick else 20
        n_steps = 6 if quick else 60
        mk = {jit: build_nmpc(design, replace(base, horizon=horizon, solver="rti", jit=jit), None)
              for jit in (True, False)}
        t0 = time.perf_counter()
        states = _trajectory(design, mk[True], n_steps)
        first_s = time.perf_counter() - t0
        span = 2.0 * design.interface.input_limits
        times = {True: [], False: []}
        cpu = {True: [], False: []}  # CPU time of this thread (time.thread_time): no waits
        err = 0.0
        for c in mk.values():
            c.reset()
        for x in states:
            us = {}
            for jit, c in mk.items():
                c0 = time.thread_time()
                t0 = time.perf_counter()
                us[jit] = c.step(x).u
                times[jit].append(time.perf_counter() - t0)
                cpu[jit].append(time.thread_time() - c0)
            err = max(err, float(np.max(np.abs(us[True] - us[False]) / span)))
        out.append(row(
            f"nmpc.step.{label}.h{horizon}.rti_jit.vs_interpreted", "s/step", _summary(times[True][1:]),
            "fpcontrol RTI with the interpreted CasADi stage function (baseline before issue 18)",
            _summary(times[False][1:]),
            ours_label=f"fpcontrol RTI, stage function in C ({mk[True].jit_status})",
            ours_error=err, peer_error=0.0, error_reference="the interpreted controller's input, same state",
            error_kind="max |u - u_ref| / input range over the steps", horizon=horizon,
            steps=len(states) - 1, sample_time_s=design.sample_time, jit_note=mk[True]._stage_jit_note,
            trajectory_with_first_step_s=first_s,
            # the stepping thread's CPU time per warm step: the work without the waits for a
            # core that the wall clock of a loaded machine includes
            ours_cpu_median_s=_summary(cpu[True][1:])["median"],
            peer_cpu_median_s=_summary(cpu[False][1:])["median"],
        ))
    return out


def _tight_ipopt(ctrl):
    """A copy of ``ctrl``'s NLP solver with tolerance 1e-10 (the accuracy reference)."""
    import casadi as ca

    nlp = ctrl._nlp
    return ca.nlpsol("fpcontrol_nmpc_reference", "ipopt", _nlp_dict(ctrl),
                     {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                      "ipopt.tol": 1e-10, "ipopt.max_iter": 500}) if nlp is not None else None


def _nlp_dict(ctrl):
    return ctrl._nlp_problem


def _summary(samples):
    import statistics

    if len(samples) >= 2:
        q = statistics.quantiles(samples, n=4, method="inclusive")
        spread = q[2] - q[0]
    else:
        spread = 0.0
    return {"median": statistics.median(samples), "spread": spread, "spread_kind": "iqr",
            "min": min(samples), "max": max(samples), "repeats": len(samples), "number": 1}
