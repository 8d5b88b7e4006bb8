"""EKF update for the cubesat suite against a plain numpy EKF and our reference path; MC with it.

That is: the update, and the Monte Carlo with the estimator against the full-state one.

Ours (batched, compiled) against a plain numpy EKF of the same filter written here, and
against our own reference path; then issue 16's second target as a row: the cubesat's
Monte Carlo flown with the estimator (output feedback) against the same Monte Carlo on the
true state. The plain peer calls the project's CasADi step Function interpreted, so it
gained from that Function's common-subexpression elimination too (58.7k to 23.2k
instructions).

Problem
    ``designs/cubesat_docking.toml``'s estimator: the multiplicative EKF relinearized at its
    estimate (25 error states: 12 plant, 3 gyro and 4 Hall-probe biases, 6 constant
    disturbances; a 12-state clone for the pose sensor's 50 ms latency), fed by the pose
    sensor (20 Hz, 5 samples late), the gyro and four Hall probes (100 Hz). A record of the
    deliveries is made once (truth off the equilibrium under a varying input, drawn biases,
    dropouts); every side runs through the same 10 samples (two pose periods: Hall and gyro
    updates every sample, two captures and one delayed pose update) from the prior, every
    side without acquisition (``acquire=False``: the peer has none; a run's acquisition is
    a one-off at its first pose fix, which the Monte Carlo row below includes).
    "One update" is one control sample: the measurement update with what was delivered, the
    clone bookkeeping, and the prediction over the sample (RK4 of the nominal state, the
    transition at the estimate and the covariance).
Ours
    ``MultiplicativeEKF`` (default ``fast=True``): one compiled CasADi Function per sample
    (common subexpressions eliminated, ``-O2``, cached on disk) for the RK4 step with its
    error-state Jacobian and the field sensors' readings and Jacobians at the predicted
    state, evaluated row by row over the batch; then one numba kernel per measurement update
    (residuals with the pose attitude as a rotation vector, rows, scaled algebra, NIS, fold
    into state, biases and clones) and one for the prediction (Taylor series on the 12
    moving rows of Φ, ``P ← Φ P Φᵀ + Q`` on those rows only; clones in fixed covariance
    slots). Rows for one run and for a batch of runs (the Monte Carlo; time per run and
    sample).
Peer (a), "plain numpy EKF"
    The same filter written the textbook way for one run: the interpreted CasADi step
    Function (built once), ``scipy.linalg.expm`` of the error-state matrix, the closed-form
    measurement Jacobians of ``fpcontrol.plant.sensors.measurement_jacobian`` per sensor,
    the covariance in SI units (no scaling), a loop over runs for a batch.
Peer (b), "reference path"
    ``MultiplicativeEKF(fast=False)``, the code before this benchmark: one interpreted CasADi
    call and one closed-form field Jacobian per run, ``einsum`` algebra.

Accuracy: the plant-state estimates after the 10 samples, max over runs and states of
``|δx̂ − δx̂_ref| / σ`` with the reference path as reference and σ its standard deviation.

Monte Carlo row (``ekf.montecarlo...``)
    ``fpcontrol.verify.montecarlo.monte_carlo_chunk`` on the cubesat's ``[uncertainty]``
    (100 runs of the 6 s ``[requirements]`` run, in process): ours with the design's
    estimator (sensors simulated per run, the EKF relinearized at its estimate as the gate
    flies it), the peer the same task on the true state (the compiled numba kernel). Issue
    16's target is ``cost_ratio`` = ours / peer <= 2 (``ratio`` is peer / ours, as in every
    row). Errors: the share of runs failing a requirement on each side.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from _harness import measure_interleaved, row

DESIGN = Path(__file__).resolve().parents[1] / "designs" / "cubesat_docking.toml"
SAMPLES = 10
PEER_NUMPY = "plain numpy EKF (per run: interpreted CasADi step, scipy expm, SI covariance)"
PEER_REF = "fpcontrol reference path (fast=False: per-run interpreted CasADi, einsum)"


def _setup(runs: int):
    from fpcontrol import load_design
    from fpcontrol.controllers import synthesize
    from fpcontrol.plant.backends import NUMPY
    from fpcontrol.plant.sensors import SensorSimulator
    from fpcontrol.verify.closedloop import state_from_deviation

    d = load_design(DESIGN)
    cs = synthesize(d, mpc=False, nmpc=False)
    model = cs.estimator
    eq = cs.plant.equilibrium
    itf = d.interface
    rng = np.random.default_rng(11)
    std = np.sqrt(model.P0[:12])
    X = np.array([state_from_deviation(rng.standard_normal(12) * std, eq) for _ in range(runs)])
    sim = SensorSimulator(model.suite, model.sample_time, [np.random.default_rng(i) for i in range(runs)],
                          draw_biases=True)
    u_eq = np.asarray(eq.inputs, dtype=float)
    h = model.sample_time
    record = []
    up = np.zeros((runs, u_eq.size))
    for k in range(SAMPLES):
        u = 1e-3 * np.sin(0.1 * k + np.arange(runs)[:, None] + np.arange(u_eq.size)[None])
        record.append((sim.sample(k, X, up + u_eq, itf), up, u))
        Uc = tuple((u + u_eq).T)

        def f(Z, Uc=Uc):
            return np.stack(itf.rhs(tuple(Z.T), Uc, NUMPY), axis=1)
        k1 = f(X)
        k2 = f(X + h / 2 * k1)
        k3 = f(X + h / 2 * k2)
        k4 = f(X + h * k3)
        X = X + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        X[:, 6:10] /= np.linalg.norm(X[:, 6:10], axis=1, keepdims=True)
        up = u
    return model, record


def _ours(model, record, runs, fast):
    from fpcontrol.controllers.estimators import MultiplicativeEKF

    ekf = MultiplicativeEKF(model, fast=fast, acquire=False)

    def go():
        ekf.reset(runs)
        for deliveries, up, u in record:
            ekf.update(deliveries, up)
            ekf.predict(u)
        return ekf
    return go


class _PlainEKF:
    """The multiplicative EKF of one run, written plainly (see the module notes)."""

    def __init__(self, model):
        from fpcontrol.controllers.estimators import _error_functions

        self.m = model
        self.itf = model.interface
        self.step = _error_functions(self.itf, model.sample_time, 0 if model.dist is None else 6)
        eq = model.equilibrium
        self.x_eq = np.concatenate([eq.position, np.zeros(3), eq.quaternion, np.zeros(3)])
        self.u_eq = np.asarray(eq.inputs, dtype=float)

    def reset(self):
        m = self.m
        self.X = self.x_eq.copy()
        self.nb = m.n - 12 - (0 if m.dist is None else 6)
        self.b = np.zeros(self.nb)
        self.dist = np.zeros(6)
        self.P = np.diag(m.P0)
        self.clones = []  # [sensor, captured, X]
        self.k = 0

    def _fold(self, X, e):
        from fpcontrol.plant.rotations import compose_rotation_vector

        out = X.copy()
        out[0:6] += e[0:6]
        out[6:10] = compose_rotation_vector(X[None, 6:10], e[None, 6:9])[0]
        out[10:13] += e[9:12]
        return out

    def _update(self, deliveries, u, clone):
        from fpcontrol.plant.rotations import compose_rotation_vector
        from fpcontrol.plant.sensors import measure, measurement_jacobian, residual

        m = self.m
        N, Na = m.n, self.P.shape[0]
        Xref = self.X if clone is None else clone[2]
        Hs, rs, Rs = [], [], []
        for d in deliveries:
            s = m.suite[d.sensor]
            pred = measure(s, self.itf, Xref[None], u[None])
            bs = m.bias_slices[d.sensor]
            if bs is not None:
                bb = self.b[bs.start - 12:bs.stop - 12]
                if s.kind == "pose":
                    q = compose_rotation_vector(pred[:, 3:7], bb[None, 3:6])
                    pred = np.concatenate([pred[:, 0:3] + bb[0:3], q], axis=1)
                else:
                    pred = pred + bb
            H = np.zeros((s.n_channels, Na))
            Hp = (m.H[d.sensor][:, :12] if s.kind in ("pose", "gyro")
                  else measurement_jacobian(s, self.itf, Xref, u)[0])
            if clone is None:
                H[:, :12] = Hp
            else:
                j = self.clones.index(clone)
                H[:, N + 12 * j:N + 12 * (j + 1)] = Hp
            H[:, 12:N] = m.H[d.sensor][:, 12:N]
            ok = bool(d.valid[0])
            Hs.append(H if ok else 0.0 * H)
            rs.append(residual(s, d.values[:1], pred)[0] if ok else np.zeros(s.n_channels))
            Rs.append(m.R[d.sensor])
        H, r, R = np.vstack(Hs), np.concatenate(rs), np.diag(np.concatenate(Rs))
        PHt = self.P @ H.T
        K = PHt @ np.linalg.inv(H @ PHt + R)
        e = K @ r
        self.P = self.P - K @ PHt.T
        self.P = 0.5 * (self.P + self.P.T)
        self.X = self._fold(self.X, e[:12])
        self.b = self.b + e[12:12 + self.nb]
        if m.dist is not None:
            self.dist = self.dist + e[12 + self.nb:N]
        for j, c in enumerate(self.clones):
            c[2] = self._fold(c[2], e[N + 12 * j:N + 12 * (j + 1)])

    def update(self, deliveries, up):
        m = self.m
        u = up[0] + self.u_eq
        now = [d for d in deliveries if m.suite[d.sensor].latency_samples == 0]
        if now:
            self._update(now, u, None)
        for d in deliveries:
            if m.suite[d.sensor].latency_samples:
                c = next((c for c in self.clones if c[0] == d.sensor and c[1] == d.captured), None)
                if c is not None:
                    self._update([d], u, c)
        for c in list(self.clones):  # expire
            if c[1] + m.suite[c[0]].latency_samples <= self.k:
                j = self.clones.index(c)
                keep = np.r_[0:m.n + 12 * j, m.n + 12 * (j + 1):self.P.shape[0]]
                self.P = self.P[np.ix_(keep, keep)]
                self.clones.pop(j)
        for i, s in enumerate(m.suite):  # capture
            if s.latency_samples and not self.k % s.period_samples:
                Na = self.P.shape[0]
                P = np.zeros((Na + 12, Na + 12))
                P[:Na, :Na] = self.P
                P[Na:, :Na] = self.P[:12]
                P[:Na, Na:] = self.P[:, :12]
                P[Na:, Na:] = self.P[:12, :12]
                self.P = P
                self.clones.append([i, self.k, self.X.copy()])

    def predict(self, u_dev):
        from scipy.linalg import expm

        from fpcontrol.plant.jacobians import skew

        m = self.m
        N, dt = m.n, m.sample_time
        xn, J = self.step(self.X, u_dev[0] + self.u_eq, self.dist)
        J = np.asarray(J)
        cols = list(range(12)) + ([] if m.dist is None else list(range(m.dist.start, m.dist.stop)))
        F = np.zeros((N, N))
        F[0:3, 3:6] = np.eye(3)
        F[np.ix_(range(3, 6), cols)] = J[0:3]
        F[6:9, 6:9] = -skew(self.X[10:13])
        F[6:9, 9:12] = np.eye(3)
        F[np.ix_(range(9, 12), cols)] = J[3:6]
        Phi = expm(F * dt)
        self.X = np.asarray(xn).reshape(13)
        self.X[6:10] /= np.linalg.norm(self.X[6:10])
        P = self.P.copy()
        P[:N, :] = Phi @ P[:N, :]
        P[:, :N] = P[:, :N] @ Phi.T
        P[:N, :N] += m.Qd
        self.P = 0.5 * (P + P.T)
        self.k += 1

    def estimate(self):
        from fpcontrol.plant.rotations import small_rotation

        eq = self.m.equilibrium
        return np.r_[self.X[0:3] - eq.position, self.X[3:6],
                     small_rotation(self.X[None, 6:10], eq.quaternion[None])[0], self.X[10:13]]


def _peer(model, record, runs):
    filters = [_PlainEKF(model) for _ in range(runs)]

    def one(r):
        from fpcontrol.plant.sensors import Delivery

        return [[Delivery(d.sensor, d.captured, d.values[r:r + 1], d.valid[r:r + 1]) for d in dl]
                for dl, _, _ in record]
    per_run = [one(r) for r in range(runs)]

    def go():
        for r, f in enumerate(filters):
            f.reset()
            for (_, up, u), mine in zip(record, per_run[r], strict=True):
                f.update(mine, up[r:r + 1])
                f.predict(u[r:r + 1])
        return filters
    return go


def _error(est, ref_est, ref_sigma):
    return float((np.abs(est - ref_est) / ref_sigma).max())


def _montecarlo(quick: bool) -> dict:
    """The Monte Carlo with the estimator against the full-state one (module notes)."""
    import dataclasses

    from fpcontrol import load_design
    from fpcontrol.controllers import synthesize
    from fpcontrol.verify.montecarlo import MonteCarloTask, monte_carlo_chunk

    d = load_design(DESIGN)
    cs = synthesize(d, mpc=False, nmpc=False)
    from fpcontrol.verify.requirements import design_envelope_bound

    req = d.requirements if not quick else dataclasses.replace(d.requirements, duration=0.5)
    if req.envelope_bound is None:  # as run_monte_carlo: the design's own linear-envelope bound
        req = dataclasses.replace(req, envelope_bound=design_envelope_bound(d, cs.plant))
    runs = 4 if quick else d.uncertainty.runs
    tasks = {k: MonteCarloTask(design=d, plant=cs.plant, controller=cs[req.controller],
                               controller_name=req.controller, requirements=req, uncertainty=d.uncertainty,
                               seed=d.uncertainty.seed, reference=np.zeros(12), estimator=est)
             for k, est in (("output", cs.estimator), ("state", None))}
    fail = {}

    def side(k):
        def go():
            cols = monte_carlo_chunk(tasks[k], 0, runs)
            fail[k] = float(np.mean(~cols["passed"]))
        return go
    t = measure_interleaved({"output": side("output"), "state": side("state")},
                            {"output": 2 if quick else 5, "state": 2 if quick else 5},
                            {"output": 1, "state": 1}, min_sample_s=0.0)
    samples = runs * int(round(req.duration / cs.plant.sample_time))
    per = {k: {**v, **{q: v[q] / samples for q in ("median", "spread", "min", "max")}} for k, v in t.items()}
    return row(f"ekf.montecarlo.cubesat.{runs}runs.output_vs_state", "s/(run*sample)", per["output"],
               "the same Monte Carlo on the true state (compiled numba kernel)", per["state"],
               ours_label=f"Monte Carlo with the estimator: {runs} runs x {req.duration:g} s, sensors + EKF",
               ours_error=fail["output"], peer_error=fail["state"],
               error_reference="share of runs failing a requirement",
               error_kind="fraction of runs", design="cubesat_docking", runs=runs,
               cost_ratio=per["output"]["median"] / per["state"]["median"], target_cost_ratio=2.0)


def run(quick: bool) -> list[dict]:
    """Rows for one run and a batch (4 runs quick, 100 full), and the Monte Carlo row."""
    from fpcontrol.plant.sensors import Delivery

    rows = []
    sizes = [1, 4] if quick else [1, 100]
    model, full = _setup(max(sizes))  # one design, one record: the first runs of it
    for runs in sizes:
        record = [([Delivery(d.sensor, d.captured, d.values[:runs], d.valid[:runs]) for d in dl],
                   up[:runs], u[:runs]) for dl, up, u in full]
        fast = _ours(model, record, runs, True)
        ref = _ours(model, record, runs, False)
        peer = _peer(model, record, runs)
        ekf_ref = ref()
        ref_est = ekf_ref.estimate()[1]
        ref_sigma = np.sqrt(np.diagonal(ekf_ref.covariance(), axis1=1, axis2=2)[:, :12])
        e_ours = _error(fast().estimate()[1], ref_est, ref_sigma)
        e_peer = _error(np.array([f.estimate() for f in peer()]), ref_est, ref_sigma)
        big = runs > 8
        reps = {"fast": 2 if quick else 15, "ref": 1 if quick else (5 if big else 15),
                "peer": 1 if quick else (5 if big else 15)}
        slow_warm = 0 if quick else (1 if big else 2)
        warm = {"fast": 1, "ref": slow_warm, "peer": slow_warm}
        t = measure_interleaved({"fast": fast, "ref": ref, "peer": peer}, reps, warm,
                                min_sample_s=0.002 if quick else 0.05)
        per = SAMPLES * runs  # one update = one run's sample
        t = {k: {**v, "median": v["median"] / per, "spread": v["spread"] / per,
                 "min": v["min"] / per, "max": v["max"] / per} for k, v in t.items()}
        label = "1run" if runs == 1 else f"{runs}runs"
        common = {"design": "cubesat_docking", "runs": runs, "samples": SAMPLES,
                  "error_reference": "reference path (fast=False)",
                  "error_kind": "max |dx_hat - dx_hat_ref| / sigma_ref after 10 samples",
                  "target_s": 5e-5}
        ours_label = f"MultiplicativeEKF, compiled model functions, batch of {runs}"
        rows.append(row(f"ekf.update.cubesat.{label}.fast.vs_plain_numpy", "s/update", t["fast"], PEER_NUMPY,
                        t["peer"], ours_label=ours_label, ours_error=e_ours, peer_error=e_peer, **common))
        rows.append(row(f"ekf.update.cubesat.{label}.fast.vs_reference", "s/update", t["fast"], PEER_REF,
                        t["ref"], ours_label=ours_label, ours_error=e_ours, peer_error=0.0, **common))
    rows.append(_montecarlo(quick))
    return rows


def summary_markdown(rows) -> str:
    """The issue-16 target (<= 50 us per update on this machine) against what was measured."""
    lines = ["| EKF update, cubesat suite | ours (s/update) | target (s) | verdict | row |",
             "|---|---|---|---|---|"]
    for r in rows:
        if "cost_ratio" in r:
            c, t = r["cost_ratio"], r.get("target_cost_ratio", 2.0)
            verdict = "met" if c <= t else f"missed by {c / t:.2g}x"
            lines.append(f"| Monte Carlo with the estimator / full state (cost ratio) | {c:.3g} | <= {t:g} | "
                         f"{verdict} | `{r['name']}` |")
            continue
        if not r["name"].endswith("vs_plain_numpy"):
            continue
        v = r["ours_median"]
        t = r.get("target_s", 5e-5)
        verdict = "met" if v <= t else f"missed by {v / t:.2g}x"
        what = "one run" if r.get("runs") == 1 else f"batch of {r.get('runs')} runs, per run"
        lines.append(f"| {what} | {v:.3g} | {t:.3g} | {verdict} | `{r['name']}` |")
    return "\n".join(lines)


if __name__ == "__main__":
    import json
    import sys

    for r in run(quick="--quick" in sys.argv):
        print(json.dumps({k: r[k] for k in ("name", "ours_median", "peer_median", "ratio", "cost_ratio",
                                            "ours_error", "peer_error") if k in r}))
