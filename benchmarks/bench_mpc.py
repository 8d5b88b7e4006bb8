"""Linear MPC step: ours (OSQP, DAQP) against cvxpy+Clarabel and a straightforward OSQP set-up.

Problem
    The paper's Table I design (``designs/zhu2018_table1.toml``: one magnet over one
    superconductor, six body force/torque inputs limited to 0.05 N and 0.2 mN·m), linearized
    and discretized (ZOH) at 5 ms (the issue's bound) and at the design's own 1 ms, horizon
    20, Bryson weights of the design, a soft 9.2 mm minimum gap (exact penalty 1e4). A closed
    loop started 1.5 mm off in x and z and 10 mrad in theta_x saturates the forces and
    violates the gap rows (slacks active); its states are recorded once (with ours, DAQP)
    and every side steps through the same sequence of states in order, so warm starts see
    what they would see in a real loop.
Ours
    ``LinearMPC.step`` with ``solver="osqp"`` (scaled sparse QP, set up once, shifted primal
    and dual warm start) and ``solver="daqp"`` (condensed dense QP, hot-started active set):
    the whole step (argument checks, target, solve, result).
Peer (a), "cvxpy+Clarabel"
    The same QP written in cvxpy in physical units with the initial state as a parameter
    (compiled once, DPP), solved by Clarabel (interior point, tolerances 1e-10). It is also
    the accuracy reference.
Peer (b), "naive OSQP"
    The same QP written the straightforward way: sparse, physical units, OSQP default
    settings, set up once and updated with the initial state; OSQP's own warm start from
    the previous (unshifted) solution.

Timing: every step of the run is timed on its own (the issue asks for the median *step*);
each pass starts from a reset solver, passes of all sides are interleaved, and the median
and IQR are over all timed steps.

Accuracy: the first input against the Clarabel reference, max over the run and over inputs
of ``|u − u_ref| / (2 · limit)`` (fraction of the input range; issue 4 asks < 0.5 %).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from _harness import optional_import, peer_unavailable, row

import fpcontrol as fp
from fpcontrol.controllers.mpc import build_mpc
from fpcontrol.controllers.weights import weight_matrices
from fpcontrol.design import load_design
from fpcontrol.design.control import MPCSettings

DESIGN = Path(__file__).resolve().parents[1] / "designs" / "zhu2018_table1.toml"
HORIZON = 20
MIN_GAP_M = 9.2e-3
PEER_CLARABEL = "cvxpy+Clarabel (same QP, parameterized, interior point)"
PEER_NAIVE = "naive OSQP (unscaled sparse QP, default settings, unshifted warm start)"


def _problem(dt):
    design = load_design(DESIGN)
    plant = fp.linearize(design, sample_time=dt)
    weights = weight_matrices(plant.states, plant.inputs, design.interface.input_limits,
                              design.control.weights)
    return design, plant, weights


def _trajectory(plant, design, weights, steps):
    mpc = build_mpc(plant, MPCSettings(horizon=HORIZON, solver="daqp", min_gap=MIN_GAP_M), weights,
                    interface=design.interface)
    A, B = np.asarray(plant.discrete.A), np.asarray(plant.discrete.B)
    x = np.zeros(12)
    x[0], x[2], x[6] = 1.5e-3, 1.5e-3, 0.01
    xs = []
    for _ in range(steps):
        xs.append(x.copy())
        x = A @ x + B @ mpc.step(x).u
    return xs, mpc


def _clarabel(cp, mpc, limits):
    """The QP in physical units (cvxpy), initial state as a parameter."""
    A, B, Q, R, P = mpc.A, mpc.B, mpc.Q, mpc.R, mpc.P
    c = mpc.constraints
    n, m = B.shape
    N = HORIZON
    x0 = cp.Parameter(n)
    x = cp.Variable((N + 1, n))
    u = cp.Variable((N, m))
    s = cp.Variable((N, c.n_rows), nonneg=True)
    cons = [x[0] == x0]
    cost = 0
    for k in range(N):
        cons += [x[k + 1] == A @ x[k] + B @ u[k], cp.abs(u[k]) <= limits]
        cost += cp.quad_form(x[k], Q) + cp.quad_form(u[k], R)
        g = c.G @ x[k + 1]
        cons += [g >= c.lower - cp.multiply(c.scale, s[k])]
    cost += cp.quad_form(x[N], cp.psd_wrap(P)) + mpc.slack_weight * cp.sum(s) \
        + mpc.slack_quadratic_weight * cp.sum_squares(s)
    prob = cp.Problem(cp.Minimize(cost), cons)

    def solve(x_now):
        x0.value = x_now
        prob.solve(solver="CLARABEL", tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
        return np.asarray(u.value[0])

    return (lambda: None), solve


def _naive_osqp(osqp, mpc, limits):
    """The straightforward sparse OSQP formulation, physical units, default settings."""
    import scipy.sparse as sp

    A, B, Q, R, P = mpc.A, mpc.B, mpc.Q, mpc.R, mpc.P
    c = mpc.constraints
    n, m = B.shape
    N = HORIZON
    r = c.n_rows
    nx, nu, ns = (N + 1) * n, N * m, N * r
    Pm = sp.block_diag([sp.kron(sp.eye(N), Q), P, sp.kron(sp.eye(N), R),
                        mpc.slack_quadratic_weight * sp.eye(ns)], format="csc") * 2.0
    q = np.r_[np.zeros(nx + nu), np.full(ns, mpc.slack_weight)]
    Ax = sp.kron(sp.eye(N + 1), -sp.eye(n)) + sp.kron(sp.eye(N + 1, k=-1), A)
    Bu = sp.kron(sp.vstack([sp.csc_matrix((1, N)), sp.eye(N)]), B)
    Aeq = sp.hstack([Ax, Bu, sp.csc_matrix((nx, ns))])
    Ain = sp.hstack([sp.csc_matrix((nu, nx)), sp.eye(nu), sp.csc_matrix((nu, ns))])
    Gx = sp.hstack([sp.csc_matrix((ns, n)), sp.kron(sp.eye(N), c.G)])
    Asoft = sp.hstack([Gx, sp.csc_matrix((ns, nu)), sp.kron(sp.eye(N), sp.diags(c.scale))])
    Aslk = sp.hstack([sp.csc_matrix((ns, nx + nu)), sp.eye(ns)])
    Acon = sp.vstack([Aeq, Ain, Asoft, Aslk], format="csc")
    lo = np.r_[np.zeros(nx), np.tile(-limits, N), np.tile(c.lower, N), np.zeros(ns)]
    hi = np.r_[np.zeros(nx), np.tile(limits, N), np.full(ns, np.inf), np.full(ns, np.inf)]
    solver = osqp.OSQP()
    solver.setup(Pm, q, Acon, lo, hi, verbose=False)

    def reset():
        pass  # set up once; OSQP keeps its previous solution as the (unshifted) warm start

    def solve(x_now):
        lo[:n] = -x_now
        hi[:n] = -x_now
        solver.update(l=lo, u=hi)
        res = solver.solve(raise_error=False)
        return np.asarray(res.x[nx:nx + m])

    return reset, solve


def _time_passes(sides, xs, passes):
    """Time every step of ``passes`` closed-loop passes over ``xs`` per side, interleaved.

    Each pass starts from a reset solver (untimed) and steps through the states in order;
    every step is timed on its own. Returns :func:`_harness.measure`-style dicts whose
    median and IQR are over all timed steps (``repeats`` = number of steps timed)."""
    import statistics
    import time

    samples = {k: [] for k in sides}
    cpu = {k: [] for k in sides}
    for _ in range(passes):
        for k, (reset, fn) in sides.items():
            reset()
            for x in xs:
                c0 = time.thread_time()
                t0 = time.perf_counter()
                fn(x)
                samples[k].append(time.perf_counter() - t0)
                cpu[k].append(time.thread_time() - c0)
    out = {}
    for k, v in samples.items():
        q = statistics.quantiles(v, n=4, method="inclusive")
        out[k] = {"median": statistics.median(v), "spread": q[2] - q[0], "spread_kind": "iqr",
                  "min": min(v), "max": max(v), "repeats": len(v), "number": 1,
                  "cpu_median": statistics.median(cpu[k])}
    return out


def _bench(dt, quick):
    design, plant, weights = _problem(dt)
    limits = np.asarray(design.interface.input_limits, dtype=float)
    steps = 20 if quick else 60
    xs, daqp_mpc = _trajectory(plant, design, weights, steps)
    ours = {s: build_mpc(plant, MPCSettings(horizon=HORIZON, solver=s, min_gap=MIN_GAP_M), weights,
                         interface=design.interface)
            for s in ("osqp", "daqp")}
    # the DAQP step before issue 18: daqp.Model updated with the whole f and bounds each step
    baseline = build_mpc(plant, MPCSettings(horizon=HORIZON, solver="daqp", min_gap=MIN_GAP_M), weights,
                         interface=design.interface)
    baseline._backend.use_c_interface = False
    cp = optional_import("cvxpy")
    clar = optional_import("clarabel")
    osqp = optional_import("osqp")
    if not bool(optional_import("daqp")):
        ours.pop("daqp")
    peers = {}
    if cp and clar:
        peers["clarabel"] = _clarabel(cp, ours["osqp"], limits)
    if osqp:
        peers["naive"] = _naive_osqp(osqp, ours["osqp"], limits)
    # accuracy: every side along the same states, in order (warm starts as in a loop)
    u_ref = [peers["clarabel"][1](x) for x in xs] if "clarabel" in peers else None

    def err(fn):
        if u_ref is None:
            return None
        return float(max(np.max(np.abs(fn(x) - ur) / (2 * limits)) for x, ur in zip(xs, u_ref, strict=True)))

    errors = {f"ours_{s}": err(lambda x, m=m: m.step(x).u) for s, m in ours.items()}
    for m in ours.values():
        m.reset()
    if "naive" in peers:
        errors["naive"] = err(peers["naive"][1])
    if "clarabel" in peers:
        errors["clarabel"] = 0.0
    sides = {f"ours_{s}": (m.reset, m.step) for s, m in ours.items()}
    if "daqp" in ours:
        sides["baseline_daqp"] = (baseline.reset, baseline.step)
        errors["baseline_daqp"] = err(lambda x: baseline.step(x).u)
        baseline.reset()
    for k, (reset, f) in peers.items():
        sides[k] = (reset, f)
    t = _time_passes(sides, xs, 1 if quick else 5)
    label = f"table1.N{HORIZON}.dt{dt * 1e3:g}ms"
    rows = []
    why = "; ".join(str(getattr(m, "reason", "")) for m in (cp, clar) if not m) or "not measured"
    for s in ours:
        for peer_key, peer_name in (("clarabel", PEER_CLARABEL), ("naive", PEER_NAIVE)):
            pr = t.get(peer_key) or peer_unavailable(
                peer_name, why if peer_key == "clarabel" else getattr(osqp, "reason", "osqp missing"))
            rows.append(row(
                f"mpc.step.{label}.{s}.vs_{peer_key}", "s/call", t[f"ours_{s}"], peer_name, pr,
                ours_label=f"LinearMPC.step, solver={s!r}",
                ours_error=errors.get(f"ours_{s}"),
                peer_error=errors.get(peer_key),
                error_reference="cvxpy+Clarabel first input (tol 1e-10)",
                error_kind="max over the run of |u - u_ref| / (2 limit)",
                sample_time_s=dt, horizon=HORIZON, steps=steps,
            ))
    if "daqp" in ours:
        m = ours["daqp"]
        split = _split(m, xs, 1 if quick else 5)
        rows.append(row(
            f"mpc.step.{label}.daqp.vs_daqp_model", "s/call", t["ours_daqp"],
            "fpcontrol LinearMPC.step, daqp.Model updated each step (baseline before issue 18)",
            t["baseline_daqp"], ours_label=f"LinearMPC.step, solver='daqp' ({m._backend.path})",
            ours_error=errors.get("ours_daqp"), peer_error=errors.get("baseline_daqp"),
            error_reference="cvxpy+Clarabel first input (tol 1e-10)",
            error_kind="max over the run of |u - u_ref| / (2 limit)",
            sample_time_s=dt, horizon=HORIZON, steps=steps, **split,
            # CPU time of the stepping thread (time.thread_time): the work of a step without
            # the waits for a core that the wall clock of a loaded machine includes
            ours_cpu_median_s=t["ours_daqp"]["cpu_median"],
            peer_cpu_median_s=t["baseline_daqp"]["cpu_median"],
            split_note="medians over the run's steps: DAQP's solve (the C call), the update of v "
                       "and d (rest of the backend's solve), the rest of LinearMPC.step (reduce, "
                       "target, result)",
        ))
    return rows


def _split(mpc, xs, passes):
    """Median step, update and solve times of ``mpc`` (DAQP on its C interface) over ``xs``:
    the backend's solve and DAQP's C call are wrapped in timers; the first step of a pass
    (set-up) is left out."""
    import time

    be = mpc._backend
    inner = be.solve
    clock = {}

    def timed_backend(*a, **k):
        t0 = time.perf_counter()
        out = inner(*a, **k)
        clock["backend"] = time.perf_counter() - t0
        return out

    def wrap(raw):
        def timed_solve(*a):
            t0 = time.perf_counter()
            raw(*a)
            clock["solve"] = time.perf_counter() - t0
        return timed_solve

    rows = []
    be.solve = timed_backend
    try:
        for _ in range(passes):
            mpc.reset()
            for x in xs:
                clock.clear()
                t0 = time.perf_counter()
                mpc.step(x)
                step = time.perf_counter() - t0
                if "solve" in clock:
                    rows.append((step, clock["backend"], clock["solve"]))
                elif be._low is not None:
                    be._low._solve = wrap(be._low._solve)
    finally:
        be.solve = inner
    if not rows:
        return {"split_note_missing": "DAQP's C interface not used: no split"}
    st, bk, so = (np.asarray(c) for c in zip(*rows, strict=True))
    return {"split_step_s": float(np.median(st)), "split_solve_s": float(np.median(so)),
            "split_update_s": float(np.median(bk - so)), "split_rest_s": float(np.median(st - bk))}


def run(quick: bool) -> list[dict]:
    """Rows at 5 ms (quick and full) and at the design's 1 ms (full only)."""
    rows = _bench(5e-3, quick)
    if not quick:
        rows += _bench(1e-3, quick)
    return rows


if __name__ == "__main__":
    import json
    import sys

    for r in run(quick="--quick" in sys.argv):
        print(json.dumps({k: r[k] for k in ("name", "ours_median", "peer_median", "ratio",
                                            "ours_error", "peer_error") if k in r}))
