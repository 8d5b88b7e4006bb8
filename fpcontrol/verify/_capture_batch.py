"""The capture sequence flown for many runs together (the batched capture Monte Carlo).

Private to :mod:`fpcontrol.verify.capture`. :func:`fly_sequences` flies the design's
``[[sequence]]`` for a batch of runs with the state machine of
:func:`~fpcontrol.verify.capture.fly_sequence`, phase for phase and input for input, but
every run's ZOH interval is advanced together:

* **Dynamics**: fixed-step RK4 of the one model definition (``TwoBody.rhs`` /
  ``Interface.rhs`` evaluated on a :func:`~fpcontrol.plant.batch.stack_interfaces` batch,
  per-run parameters on a leading axis), ``substeps`` steps per control interval. Runs whose
  superconductors are warm fly a batch of their models without superconductors (a warm
  superconductor exerts no force: the image model's sum then has no terms, instead of
  terms multiplied by zero); cooled runs fly a batch in which the cooling event replaces
  that run's model (:func:`~fpcontrol.plant.batch.set_run`: its frozen images set from its
  pose at the cooling instant).
* **Events**: a time guard (the cooling event ``delay_s`` after entry, a hold's duration,
  a timeout) ends the interval at its instant. A pose guard (the approach's and the
  capture's exit: pose within a tolerance and speed below a limit), contact (the smallest
  gap reaching 0) and escape (after cooling, a magnet 5 field-cooling gaps from its
  field-cooled position) are evaluated at every RK4 step end; where one falls through zero
  inside a step, the instant of the first is found by the Illinois variant of regula falsi
  on ``θ ↦ g(RK4(x₀, θh))`` (the guards on the RK4 step of length ``θh`` from the step's
  start), to ``1e-9`` of the step, and the interval ends there with the state of that
  partial step (as the integrator's terminal events end a DOP853 segment).
* **Controllers**: the approach MPC through
  :class:`~fpcontrol.controllers.approach.BatchedApproach` (certified active sets, DAQP
  where none certifies: the same QP's optimum), the pinned-phase gain laws batched
  (``_GainPolicy`` with each run's integrator state), the bumpless transfer per run.

The one-at-a-time DOP853 sequence is the reference: ``tests/test_capture.py`` holds the two
together on the nominal design and dispersed runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._format import fmt
from ..errors import SimulationError
from ..plant.batch import BatchGeometry, select_runs, set_run, stack_interfaces
from ..plant.interface import Interface
from ..plant.rotations import attitude_error, small_rotation
from ..plant.simulation import image_interface, pose_in_superconductor_frame
from ..plant.thermal import cool
from ..plant.twobody import TwoBody, relative_states

__all__: list[str] = []

#: Relative width of the bracket at which the guard's root is taken (of the RK4 step).
ROOT_TOLERANCE = 1e-9


@dataclass
class BatchedRuns:
    """Per-run results of :func:`fly_sequences` (arrays over runs)."""

    outcome: np.ndarray
    message: np.ndarray
    records: list
    t_end: np.ndarray
    t_cool: np.ndarray
    speed_at_cooling: np.ndarray
    cooling_position: np.ndarray
    min_gap: np.ndarray
    delta_v: np.ndarray
    time_to_capture: np.ndarray
    final_position_error: np.ndarray
    final_attitude_error: np.ndarray
    final_state: np.ndarray


def _without_superconductors(model):
    """The model with its superconductors removed (what a warm superconductor leaves)."""
    itf = image_interface(model)
    kw = dict(itf._init_kwargs)
    kw["superconductors"] = ()
    bare = Interface(**kw, thermal_states=())
    return model.with_interface(bare) if isinstance(model, TwoBody) else bare


def _rel(X):
    return relative_states(X) if X.shape[-1] == 26 else X


class _Regime:
    """A batch of every run's model in one thermal regime, evaluated on subsets."""

    def __init__(self, models):
        self.stack = stack_interfaces(models)
        self.two_body = isinstance(models[0], TwoBody)

    def f(self, sub, X, U):
        return np.stack(sub.rhs(tuple(X.T), tuple(U.T)), axis=1)

    def rk4(self, sub, X, U, h):
        hh = h[:, None]
        k1 = self.f(sub, X, U)
        k2 = self.f(sub, X + 0.5 * hh * k1, U)
        k3 = self.f(sub, X + 0.5 * hh * k2, U)
        k4 = self.f(sub, X + hh * k3, U)
        return X + (hh / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def _pose_guard(X, p, q, tol_p, tol_a, vmax):
    """``CoolingGuard.function`` on a batch: per-run centre ``p (k, 3)``, attitude ``q (k, 4)``,
    tolerances and speed limits ``(k,)``; (k,) values, <= 0 where the guard holds."""
    rel = _rel(X)
    g = np.linalg.norm(rel[:, 0:3] - p, axis=1) / tol_p - 1.0
    fa = np.isfinite(tol_a)
    if fa.any():
        ang = attitude_error(rel[:, 6:10], q)
        g = np.where(fa, np.maximum(g, ang / np.where(fa, tol_a, 1.0) - 1.0), g)
    fv = np.isfinite(vmax)
    if fv.any():
        sp = np.linalg.norm(rel[:, 3:6], axis=1)
        g = np.where(fv, np.maximum(g, sp / np.where(fv, vmax, 1.0) - 1.0), g)
    return g


def fly_sequences(S, x0, navigation_error, cooling_delay, **kw) -> BatchedRuns:
    """Fly the sequence of set-up ``S`` (``capture._Setup``) for a batch of runs.

    Parameters
    ----------
    S : capture._Setup
        The shared set-up (warm model, guidance, pinned controllers, docked pose).
    x0 : (n, 26) or (n, 13) array
        Initial states.
    navigation_error : (n, 3) array, m
        Each run's navigation error (the approach flies to the cooling pose minus it).
    cooling_delay : (n,) array, s
        Each run's extra cooling delay.
    **kw
        ``models``, ``warm_substeps``, ``pinned_substeps``, ``guidance`` (see
        :func:`_fly`).

    Returns
    -------
    BatchedRuns

    Notes
    -----
    BLAS runs on one thread here: the batch's linear algebra is many small products
    (and the active-set solves of the approach MPC a few hundred wide), which a threaded
    BLAS slows down on a shared machine (a 400-wide solve took 0.29 s threaded under load,
    0.026 s on one thread).
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return _fly(S, x0, navigation_error, cooling_delay, **kw)


def _fly(S, x0, navigation_error, cooling_delay, *, models=None, warm_substeps: int = 1,
         pinned_substeps: int = 2, guidance=None) -> BatchedRuns:
    """Fly the sequence of set-up ``S`` (``capture._Setup``) for a batch of runs.

    Parameters
    ----------
    S : capture._Setup
        The shared set-up (warm model, guidance, pinned controllers, docked pose).
    x0 : (n, 26) or (n, 13) array
        Initial states.
    navigation_error : (n, 3) array, m
        Each run's navigation error (the approach flies to the cooling pose minus it).
    cooling_delay : (n,) array, s
        Each run's extra cooling delay.
    models : sequence of Interface or TwoBody, optional
        Each run's warm model (perturbed plants); ``S.warm`` for every run by default.
    warm_substeps, pinned_substeps : int
        RK4 steps per control interval before cooling (and after a release) and in the
        well.
    guidance : BatchedApproach, optional
        The batched approach MPC; built from ``S.guidance`` by default.

    Returns
    -------
    BatchedRuns
    """
    from ..controllers.approach import BatchedApproach
    from .capture import PhaseRecord, _pinned_equilibrium
    from .closedloop import as_policy

    cap = S.cap
    X = np.array(x0, dtype=float)
    n = X.shape[0]
    nav = np.asarray(navigation_error, dtype=float).reshape(n, 3)
    delay = np.asarray(cooling_delay, dtype=float).reshape(n)
    warm_models = list(models) if models is not None else [S.warm] * n
    if len(warm_models) != n:
        raise SimulationError(f"fly_sequences: {len(warm_models)} models for {n} runs")
    bares = {}  # one model without superconductors per distinct warm model
    for m in warm_models:
        if id(m) not in bares:
            bares[id(m)] = _without_superconductors(m)
    bare = _Regime([bares[id(m)] for m in warm_models])
    well = _Regime(warm_models)  # rows replaced at each run's cooling
    geo = BatchGeometry(warm_models)
    itf0 = image_interface(warm_models[0])
    nu = warm_models[0].n_inputs
    M = itf0.n_magnets
    mass = np.array([float(image_interface(m).body.mass) for m in warm_models])
    guid = guidance if guidance is not None else BatchedApproach(S.guidance)
    policies = {name: as_policy(c) for name, c in S.pinned.items()}
    for name, pol in policies.items():
        if not getattr(pol, "batched", False):
            raise SimulationError(f"the batched capture sequence flies gain laws in its pinned phases; "
                                  f"controller {name!r} steps one run at a time")
    Z = {name: np.zeros((n, np.asarray(pol.idx).size)) for name, pol in policies.items()}
    phases = list(cap.phases)
    index = {p.name: k for k, p in enumerate(phases)}
    dock_p, dock_q = S.docked.position, S.docked.quaternion
    aim_p = dock_p[None, :] - nav
    # per-run state
    t = np.zeros(n)
    active = np.ones(n, dtype=bool)
    cooled = np.zeros(n, dtype=bool)       # the well is formed (regime: the cooled batch)
    has_eq = np.zeros(n, dtype=bool)
    eq_p = np.zeros((n, 3))
    eq_q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    ph = np.zeros(n, dtype=int)
    t_enter = np.zeros(n)
    t_out = np.zeros(n)
    gkind = np.zeros(n, dtype=int)         # 0: pose guard, 1: time guard
    g_p = np.zeros((n, 3))
    g_q = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1))
    g_tp = np.ones(n)
    g_ta = np.full(n, np.inf)
    g_v = np.full(n, np.inf)
    t_fire = np.full(n, np.inf)
    dt = np.zeros(n)
    ctrl = np.empty(n, dtype=object)
    visits = np.zeros(n, dtype=int)
    u_prev = np.zeros((n, nu))
    bump = np.zeros((n, nu))
    bump_t = np.full(n, np.nan)
    bump_set = np.zeros(n, dtype=bool)
    delta_v = np.zeros(n)
    escape = np.full(n, np.inf)
    fc_mag = np.zeros((n, M, 3))
    t_cool = np.full(n, np.nan)
    v_cool = np.full(n, np.nan)
    r_cool = np.full((n, 3), np.nan)
    ttc = np.full(n, np.inf)
    outcome = np.empty(n, dtype=object)
    message = np.empty(n, dtype=object)
    records = [[] for _ in range(n)]
    body_b = geo.body_positions
    normals, offsets = geo.normals, geo.offsets

    def measure(J, XJ):
        """Smallest gap and excursion (from each cooled run's field-cooled magnets)."""
        rel = _rel(XJ)
        from ..plant.rotations import rotation_matrix

        R = rotation_matrix(rel[:, 6:10])  # (k, 3, 3)
        p = rel[:, None, 0:3] + np.einsum("kij,kmj->kmi", R, body_b[J])
        gaps = np.einsum("kmc,ksc->kms", p, normals[J]) - offsets[J][:, None, :]
        exc = np.linalg.norm(p - fc_mag[J], axis=-1).max(axis=1)
        return gaps.reshape(len(J), -1).min(axis=1), np.where(cooled[J], exc, 0.0)

    min_gap = measure(np.arange(n), X)[0]

    def enter(i, p):
        visits[i] += 1
        if visits[i] > 10 * len(phases):
            finish(i, "timeout", "the sequence re-entered its phases too often")
            return
        ph[i] = index[p.name]
        t_enter[i] = t[i]
        t_out[i] = t[i] + p.timeout
        ctrl[i] = p.controller
        if p.kind == "release" and has_eq[i]:
            cooled[i] = False  # warming: the well is gone
            escape[i] = np.inf
        if p.controller == "approach":
            dt[i] = cap.approach_sample_time
        elif p.controller == "none":
            dt[i] = cap.approach_sample_time if not has_eq[i] else S.pinned_dt
        else:
            Z[p.controller][i] = 0.0
            dt[i] = float(policies[p.controller].sample_time or S.pinned_dt)
        t_fire[i] = np.inf
        if p.kind in ("approach", "capture"):
            gkind[i] = 0
            g_p[i] = aim_p[i] if p.kind == "approach" else eq_p[i]
            g_q[i] = dock_q if p.kind == "approach" else eq_q[i]
            g_tp[i], g_ta[i], g_v[i] = p.position_tolerance, p.attitude_tolerance, p.speed_limit
        else:
            gkind[i] = 1
            t_fire[i] = t[i] + (p.delay + float(delay[i]) if p.kind == "cool" else p.duration)

    def finish(i, what, text):
        active[i] = False
        outcome[i] = what
        message[i] = text

    def end_phase(i, ended):
        p = phases[ph[i]]
        records[i].append(PhaseRecord(p.name, p.kind, float(t_enter[i]), float(t[i]), ended))
        if ended in ("contact", "escaped", "failed"):
            finish(i, ended, f"{ended} in phase {p.name!r} at t = {fmt(t[i])} s")
            return
        if ended == "timeout":
            if p.on_timeout == "fail":
                finish(i, "timeout", f"phase {p.name!r} timed out after {fmt(p.timeout)} s")
                return
            enter(i, cap.phase(p.on_timeout))
            return
        if p.kind == "cool":
            x = X[i]
            m = cool(warm_models[i], x)
            rel = _rel(x[None])[0]
            t_cool[i], v_cool[i] = t[i], float(np.linalg.norm(rel[3:6]))
            r_cool[i] = pose_in_superconductor_frame(m, x)[0]
            eq = _pinned_equilibrium(m, x)
            er = getattr(eq, "relative", eq)
            eq_p[i], eq_q[i] = er.position, er.quaternion
            has_eq[i] = cooled[i] = True
            set_run(well.stack, i, m)
            mi = image_interface(m)
            escape[i] = 5.0 * float(mi.gaps(mi.fc_position, mi.fc_quaternion).min())
            fc_mag[i] = mi.magnet_states(mi.fc_position, mi.fc_quaternion)[0]
        if p.kind == "capture":
            ttc[i] = t[i]
        if p.next is None:
            released = any(r.kind == "release" for r in records[i])
            if not has_eq[i]:
                finish(i, "timeout", "the sequence ended without cooling")
            else:
                finish(i, "captured", "captured, then released" if released
                       else "held in the well at the end")
            return
        enter(i, cap.phase(p.next))

    def exit_guard(J, XJ, tJ):
        g = np.empty(len(J))
        pose = gkind[J] == 0
        if pose.any():
            K = J[pose]
            g[pose] = _pose_guard(XJ[pose], g_p[K], g_q[K], g_tp[K], g_ta[K], g_v[K])
        g[~pose] = t_fire[J[~pose]] - tJ[~pose]
        return g

    for i in range(n):
        enter(i, phases[0])
    while active.any():
        # ---- phase transitions at the start of each run's interval (they may cascade)
        while True:
            J = np.flatnonzero(active)
            if J.size == 0:
                break
            g = exit_guard(J, X[J], t[J])
            hold = g <= 0.0
            late = ~hold & (t[J] >= t_out[J])
            if not (hold.any() or late.any()):
                break
            for i in J[hold]:
                end_phase(i, "exit")
            for i in J[late]:
                end_phase(i, "timeout")
        J = np.flatnonzero(active)
        if J.size == 0:
            break
        # ---- the control law of each run at this instant
        U = np.zeros((n, nu))
        kinds = ctrl[J]
        A = J[kinds == "approach"]
        if A.size:
            rel = _rel(X[A])
            dth = small_rotation(rel[:, 6:10], np.broadcast_to(dock_q, (A.size, 4)))
            dx = np.concatenate([rel[:, 0:3] - aim_p[A], rel[:, 3:6], dth, rel[:, 10:13]], axis=1)
            U[np.ix_(A, S.guided)] = guid.step(A, dx)
        for name, pol in policies.items():
            P = J[kinds == name]
            if not P.size:
                continue
            rel = _rel(X[P])
            dth = small_rotation(rel[:, 6:10], eq_q[P])
            dx = np.concatenate([rel[:, 0:3] - eq_p[P], rel[:, 3:6], dth, rel[:, 10:13]], axis=1)
            pol.z = Z[name][P]
            u, _, _ = pol.step(dx, rel, np.zeros(12))
            Z[name][P] = pol.z
            new = P[~bump_set[P] & has_eq[P]]
            if new.size:
                sel = np.isin(P, new)
                bump[new] = u_prev[new] - u[sel]
                bump_t[new] = t[new]
                bump_set[new] = True
            bs = bump_set[P]
            u = u + np.where(bs[:, None], bump[P] * np.exp(-(t[P] - np.where(bs, bump_t[P], 0.0))
                                                          / cap.transfer_time)[:, None], 0.0)
            U[P] = u
        U[J] = np.clip(U[J], -S.limits, S.limits)
        # ---- the interval: to the next sample, the timeout or a time guard
        t1 = np.minimum(np.minimum(t[J] + dt[J], t_out[J]), t_fire[J])
        t_start = t[J].copy()
        status = np.zeros(n, dtype=int)  # 0 running, 1 guard, 2 contact, 3 escaped, 4 failed
        for regime, members, nsub in ((bare, J[~cooled[J]], warm_substeps),
                                      (well, J[cooled[J]], pinned_substeps)):
            if members.size == 0:
                continue
            h = (t1[np.searchsorted(J, members)] - t[members]) / nsub
            for _ in range(nsub):
                K = members[status[members] == 0]
                if K.size == 0:
                    break
                hk = h[np.searchsorted(members, K)]
                sub = select_runs(regime.stack, K)
                with np.errstate(all="ignore"):
                    Xn = regime.rk4(sub, X[K], U[K], hk)
                bad = ~np.all(np.isfinite(Xn), axis=1)
                tn = t[K] + hk
                # events inside the step (a pose guard, contact, escape): located at the
                # root of the first of them to fall through zero
                gn = np.full(K.size, np.inf)
                pose = (gkind[K] == 0) & ~bad
                if pose.any():
                    P = K[pose]
                    gn[pose] = _pose_guard(Xn[pose], g_p[P], g_q[P], g_tp[P], g_ta[P], g_v[P])
                gap, exc = measure(K, np.where(bad[:, None], X[K], Xn))
                fire = ~bad & ((gn <= 0.0) | (gap <= 0.0) | (exc >= escape[K]))
                if fire.any():
                    F = K[fire]

                    def first(XF, F=F):
                        gp = np.full(F.size, np.inf)
                        pk = gkind[F] == 0
                        if pk.any():
                            G = F[pk]
                            gp[pk] = _pose_guard(XF[pk], g_p[G], g_q[G], g_tp[G], g_ta[G], g_v[G])
                        gg, ee = measure(F, XF)
                        return np.minimum(np.minimum(gp, gg), escape[F] - ee)

                    xr, th = _guard_root(regime, select_runs(regime.stack, F), X[F], U[F],
                                         hk[fire], first)
                    Xn[fire] = xr
                    tn[fire] = t[F] + th * hk[fire]
                    gg, ee = measure(F, xr)
                    gap[fire] = gg
                    exc[fire] = ee
                    status[F] = np.where(gg <= 0.0, 2, np.where(ee >= escape[F], 3, 1))
                X[K[~bad]] = Xn[~bad]
                t[K] = np.where(bad, t[K], tn)
                min_gap[K] = np.minimum(min_gap[K], np.where(bad, np.inf, gap))
                min_gap[K[status[K] == 2]] = 0.0
                status[K[bad]] = 4
            # time guards and timeouts end exactly at their instant
            done = members[status[members] == 0]
            t[done] = t1[np.searchsorted(J, done)]
        # ---- bookkeeping of the interval
        F = np.einsum("ij,kj->ki", S.force_alloc, U[J])
        delta_v[J] += np.linalg.norm(F, axis=1) / mass[J] * (t[J] - t_start)
        u_prev[J] = U[J]
        for i in J[status[J] >= 2]:
            end_phase(i, {2: "contact", 3: "escaped", 4: "failed"}[int(status[i])])
    rel = _rel(X)
    captured = outcome == "captured"
    ttc = np.where(captured, ttc, np.inf)
    pos_err = np.linalg.norm(rel[:, 0:3] - dock_p, axis=1)
    att_err = np.array([_angle(q, dock_q) for q in rel[:, 6:10]])
    return BatchedRuns(outcome=outcome, message=message, records=records, t_end=t, t_cool=t_cool,
                       speed_at_cooling=v_cool, cooling_position=r_cool, min_gap=min_gap,
                       delta_v=delta_v, time_to_capture=ttc, final_position_error=pos_err,
                       final_attitude_error=att_err, final_state=X)


def _angle(q1, q2) -> float:
    d = abs(float(np.dot(q1, q2)) / (np.linalg.norm(q1) * np.linalg.norm(q2)))
    return 2.0 * float(np.arccos(min(1.0, d)))


def _guard_root(regime, sub, X0, U, h, guard, max_iter: int = 80):
    """The instant where ``guard`` falls through zero inside RK4 steps ``h (k,)`` from ``X0``.

    Illinois regula falsi on ``θ ↦ guard(RK4(X0, θh))`` over the bracket ``[0, 1]`` (the
    guard is positive at the start and non-positive at the end), until the bracket is
    narrower than :data:`ROOT_TOLERANCE` or the guard's value at its holding end is within
    1e-12 of zero. Returns the states and ``θ`` at the bracket's end where the guard holds
    (so the guard holds there, as at the integrator's event)."""
    k = X0.shape[0]
    a, b = np.zeros(k), np.ones(k)
    with np.errstate(all="ignore"):
        ga = guard(X0)
        Xb = regime.rk4(sub, X0, U, h)
        gb = guard(Xb)
    fb = gb.copy()  # the guard's value at b (gb is Illinois' weighted one)
    side = np.zeros(k, dtype=int)
    for _ in range(max_iter):
        go = (b - a > ROOT_TOLERANCE) & (fb < -1e-12)
        if not go.any():
            break
        c = (a * gb - b * ga) / (gb - ga)
        c = np.where((c <= a) | (c >= b) | ~np.isfinite(c), 0.5 * (a + b), c)
        c = np.where(go, c, b)
        with np.errstate(all="ignore"):
            Xc = regime.rk4(sub, X0, U, c * h)
            gc = guard(Xc)
        left = go & (gc <= 0.0)   # the root is in [a, c]
        right = go & ~left        # the root is in [c, b]
        b = np.where(left, c, b)
        gb = np.where(left, gc, gb)
        fb = np.where(left, gc, fb)
        Xb = np.where(left[:, None], Xc, Xb)
        a = np.where(right, c, a)
        ga = np.where(right, gc, np.where(left & (side == -1), 0.5 * ga, ga))
        gb = np.where(right & (side == 1), 0.5 * gb, gb)
        side = np.where(left, -1, np.where(right, 1, side))
    return Xb, b
