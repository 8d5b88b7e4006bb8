"""The fused closed-loop kernel: a batched gain law flown on the compiled image model.

Private to :mod:`fpcontrol.verify.closedloop`. One compiled function advances every run of
a group over a block of samples, one run per thread: measurement (deviation + noise), the
gain law with its integrators and clipping (``_GainPolicy``), the delay line, saturation,
``substeps`` RK4 steps of the compiled right-hand side
(:mod:`fpcontrol.plant.compiled`), renormalization, the loss-of-pinning checks, the
metric accumulation (into the arrays of :class:`~fpcontrol.verify.metrics.MetricAccumulator`,
whose ``finish`` then builds the metrics as for the numpy loop) and the trace.

The numpy loop (``closedloop._loop`` with ``_RK4``) is the reference: this is the same
sequence of operations per run, and ``tests/test_compiled.py`` holds the two to 1e-12 on
every shipped design. The attitude formulas are those of
:func:`fpcontrol.plant.rotations.small_rotation` (``2·atan2(|v|, w)``) and
:func:`~fpcontrol.plant.rotations.attitude_error` (the half-angle chord), on one quaternion.
"""

from __future__ import annotations

import math

import numpy as np

from ..plant.compiled import run_geometry, run_rhs
from ..plant.rotations import quaternion_multiply_components

__all__: list[str] = []

#: ``range`` in plain Python; ``numba.prange`` once compiled (the namespace of
#: :func:`fpcontrol.plant.compiled.compile_kernel`).
numba_prange = range

_KERNEL: dict = {}

#: Samples per kernel call: the noise is drawn in blocks of this size (as the numpy loop
#: does), and progress is reported between blocks.
BLOCK = 200


def kernel():
    """The compiled kernel (compiled at first use, cached on disk)."""
    if "k" not in _KERNEL:
        from ..plant import compiled

        _KERNEL["k"] = compiled.compile_kernel(
            _advance, helpers=(_unit4, _small_rotation, _attitude_error, _deviation, _attitude_of,
                               _metric_state, _trace),
            parallel=True)
    return _KERNEL["k"]


# ---------------------------------------------------------------------------- compiled code
# Written for numba (fpcontrol.plant.compiled.compile_kernel binds run_rhs, run_geometry,
# quaternion_multiply_components and numba_prange).
def _unit4(q0, q1, q2, q3):
    n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    return q0 / n, q1 / n, q2 / n, q3 / n


def _small_rotation(q, rn):
    """Body-axis rotation vector of ``q`` from ``rn`` (4-tuples; ``rn`` already through
    ``_unit4``, as ``small_rotation`` normalizes both), rad."""
    qn = _unit4(q[0], q[1], q[2], q[3])
    e = quaternion_multiply_components((-rn[0], -rn[1], -rn[2], rn[3]), qn)
    e = _unit4(e[0], e[1], e[2], e[3])
    if e[3] < 0.0:
        e = (-e[0], -e[1], -e[2], -e[3])
    s = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    angle = 2.0 * math.atan2(s, e[3])
    scale = angle / s if s > 0.0 else 2.0
    return e[0] * scale, e[1] * scale, e[2] * scale


def _attitude_error(q, rn):
    """Rotation angle between ``q`` and ``rn`` (4-tuples, ``rn`` through ``_unit4``), rad:
    ``attitude_error``."""
    qn = _unit4(q[0], q[1], q[2], q[3])
    sign = -1.0 if (qn[0] * rn[0] + qn[1] * rn[1] + qn[2] * rn[2] + qn[3] * rn[3]) < 0.0 else 1.0
    c2 = 0.0
    for c in range(4):
        d = sign * qn[c] - rn[c]
        c2 += d * d
    return 4.0 * math.atan2(math.sqrt(c2), math.sqrt(max(4.0 - c2, 0.0)))


def _deviation(X, i, eq_pos, th, out):
    """The 12-state deviation of run ``i`` with its attitude part ``th`` (3,) already taken."""
    for c in range(3):
        out[c] = X[i, c] - eq_pos[c]
        out[3 + c] = X[i, 3 + c]
        out[6 + c] = th[c]
        out[9 + c] = X[i, 10 + c]


def _attitude_of(X, i, qen, th):
    """``th[:] = small_rotation(q_i, q_eq)`` (``qen``: the unit equilibrium attitude)."""
    t = _small_rotation((X[i, 6], X[i, 7], X[i, 8], X[i, 9]), qen)
    th[0], th[1], th[2] = t[0], t[1], t[2]


def _metric_state(k, X, i, gmin, mt, met, qrn, th):
    """``MetricAccumulator.state`` for run ``i`` (active) at sample ``k``; ``th`` holds the
    attitude deviation from the equilibrium at this state (also the excursion's)."""
    (r_ref, q_ref, band, direc, r_eq, q_eq, steady_start) = mt
    (last_outside, overshoot, peak_err, peak_att, excursion, min_gap, ss_err, ss_att, ss_count,
     effort, saturated, n_seen, impulse, last_sample) = met
    e0, e1, e2 = X[i, 0] - r_ref[i, 0], X[i, 1] - r_ref[i, 1], X[i, 2] - r_ref[i, 2]
    en = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    q = (X[i, 6], X[i, 7], X[i, 8], X[i, 9])
    att = _attitude_error(q, qrn)
    if en > band[i]:
        last_outside[i] = k
    over = -(e0 * direc[i, 0] + e1 * direc[i, 1] + e2 * direc[i, 2])
    overshoot[i] = max(overshoot[i], over)
    peak_err[i] = max(peak_err[i], en)
    peak_att[i] = max(peak_att[i], att)
    for c in range(3):
        excursion[i, c] = max(excursion[i, c], abs(X[i, c] - r_eq[c]))
        excursion[i, 3 + c] = max(excursion[i, 3 + c], abs(th[c]))
    min_gap[i] = min(min_gap[i], gmin)
    if k >= steady_start:
        ss_err[i] += en
        ss_att[i] += att
        ss_count[i] += 1.0
    last_sample[i] = k


def _trace(k, X, i, gmin, every, eq_pos, th, kept_dx, kept_gap, dev):
    if every > 0 and k % every == 0:
        _deviation(X, i, eq_pos, th, dev)
        for c in range(12):
            kept_dx[i, k // every, c] = dev[c]
        kept_gap[i, k // every] = gmin


def _advance(k0, k1, n_steps, noise, X, buf, z, lost, reason, k_loss, final,  # noqa: C901
             tb, be, dacc, geo, law, loop, mt, met, trace):
    """Advance every run that is still pinned from sample ``k0`` to ``k1`` (in place)."""
    (normals, offsets, fc_pos) = geo
    (K, Ki, idx, Nu, pol_lim, pol_sat, T_pol, ref) = law
    (lim, saturate, delay, h, substeps, dt, cg, esc, eq_pos, eq_q, eq_u, noise_on) = loop
    (every, kept_dx, kept_gap) = trace
    (last_outside, overshoot, peak_err, peak_att, excursion, min_gap, ss_err, ss_att, ss_count,
     effort, saturated, n_seen, impulse, last_sample) = met
    inv_lim = mt[7]
    sat_tol = mt[8]
    mt_state = mt[0:7]
    n = X.shape[0]
    m = lim.shape[0]
    nz = idx.shape[0]
    M = tb.b.shape[1]
    S = tb.src_magnet.shape[0]
    for i in numba_prange(n):
        if lost[i]:
            continue
        p = np.empty((M, 3))
        mg = np.empty((M, 3))
        arm = np.empty((M, 3))
        mpos = np.empty((S, 3))
        mmom = np.empty((S, 3))
        dev = np.empty(12)
        u = np.empty(m)
        uraw = np.empty(m)
        ua = np.empty(m)
        x = np.empty(13)
        xs = np.empty(13)
        k1v = np.empty(13)
        k2v = np.empty(13)
        k3v = np.empty(13)
        k4v = np.empty(13)
        th = np.empty(3)
        di = dacc[i]
        # unit reference attitudes, once (the numpy functions normalize them at every call)
        qen = _unit4(eq_q[0], eq_q[1], eq_q[2], eq_q[3])
        qrn = _unit4(mt[1][i, 0], mt[1][i, 1], mt[1][i, 2], mt[1][i, 3])
        _attitude_of(X, i, qen, th)
        if k0 == 0:
            g0, _ = run_geometry(X[i], tb.b, normals, offsets, fc_pos, i)
            _metric_state(0, X, i, g0, mt_state, met, qrn, th)
            _trace(0, X, i, g0, every, eq_pos, th, kept_dx, kept_gap, dev)
        for k in range(k0, k1):
            # ---- measurement and the gain law (u = N_u r − K (x − r) − K_I z)
            _deviation(X, i, eq_pos, th, dev)
            if noise_on:
                for c in range(12):
                    dev[c] = dev[c] + noise[i, k - k0, c]
            for j in range(m):
                a1 = 0.0
                a2 = 0.0
                for c in range(12):
                    a1 += ref[c] * Nu[j, c]
                    a2 += (dev[c] - ref[c]) * K[j, c]
                a3 = 0.0
                for c in range(nz):
                    a3 += z[i, c] * Ki[j, c]
                u[j] = a1 - a2 - a3
                uraw[j] = u[j]
            sat = False
            if pol_sat:
                for j in range(m):
                    uc = min(max(u[j], -pol_lim[j]), pol_lim[j])
                    if uc != u[j]:
                        sat = True
                    u[j] = uc
            if nz > 0:
                for c in range(nz):
                    ic = idx[c]
                    z[i, c] = z[i, c] + (0.0 if sat else T_pol * (dev[ic] - ref[ic]))
            # ---- delay line and saturation
            for d in range(delay, 0, -1):
                for j in range(m):
                    buf[i, d, j] = buf[i, d - 1, j]
            for j in range(m):
                buf[i, 0, j] = u[j]
            for j in range(m):
                v = buf[i, delay, j]
                if saturate:
                    v = min(max(v, -lim[j]), lim[j])
                ua[j] = v
            # ---- MetricAccumulator.inputs
            if m > 0:
                peak = 0.0
                anysat = False
                for j in range(m):
                    r_ = abs(uraw[j]) * inv_lim[j]
                    if j == 0 or r_ > peak:
                        peak = r_
                    if abs(ua[j]) >= lim[j] * (1.0 - sat_tol):
                        anysat = True
                    impulse[i, j] += abs(ua[j]) * dt
                effort[i] = max(effort[i], peak)
                if anysat:
                    saturated[i] += 1.0
                n_seen[i] += 1.0
            for j in range(m):
                ua[j] = ua[j] + eq_u[j]
            # ---- RK4 over the ZOH interval
            for c in range(13):
                x[c] = X[i, c]
            bad = False
            for _ in range(substeps):
                run_rhs(x, ua, tb, i, be, p, mg, arm, mpos, mmom, di, k1v)
                for c in range(13):
                    xs[c] = x[c] + 0.5 * h * k1v[c]
                run_rhs(xs, ua, tb, i, be, p, mg, arm, mpos, mmom, di, k2v)
                for c in range(13):
                    xs[c] = x[c] + 0.5 * h * k2v[c]
                run_rhs(xs, ua, tb, i, be, p, mg, arm, mpos, mmom, di, k3v)
                for c in range(13):
                    xs[c] = x[c] + h * k3v[c]
                run_rhs(xs, ua, tb, i, be, p, mg, arm, mpos, mmom, di, k4v)
                for c in range(13):
                    x[c] = x[c] + (h / 6.0) * (k1v[c] + 2.0 * k2v[c] + 2.0 * k3v[c] + k4v[c])
                for c in range(13):
                    if not math.isfinite(x[c]):
                        bad = True
                if bad:
                    for c in range(13):
                        x[c] = 0.0
                    x[9] = 1.0
            qn = math.sqrt(x[6] * x[6] + x[7] * x[7] + x[8] * x[8] + x[9] * x[9])
            for c in range(6, 10):
                x[c] = x[c] / qn
            # ---- loss of pinning
            gmin, dist = run_geometry(x, tb.b, normals, offsets, fc_pos, i)
            if bad or gmin <= cg or dist >= esc:
                lost[i] = True
                reason[i] = 3 if bad else (1 if gmin <= cg else 2)
                k_loss[i] = k
                for c in range(13):
                    final[i, c] = X[i, c]
                break
            for c in range(13):
                X[i, c] = x[c]
            _attitude_of(X, i, qen, th)
            _metric_state(k + 1, X, i, gmin, mt_state, met, qrn, th)
            _trace(k + 1, X, i, gmin, every, eq_pos, th, kept_dx, kept_gap, dev)


# ---------------------------------------------------------------------------- the driver
def run_group(items, policy, X0, *, eq, dt, n_steps, ref, limits, saturate, delay, substeps,
              Fd, Td, cg, esc, noise_std, rngs, acc, every, progress=None):
    """Fly ``policy`` (a ``_GainPolicy``) on runs ``items`` with the compiled kernel.

    Returns ``(final (n, 13), reason (n,) str, messages (n,) str, kept)`` as the numpy loop;
    the metrics are in ``acc``.
    """
    from ..plant import compiled

    tb = compiled.tables_of(items)
    n = len(items)
    m = limits.size
    X = np.ascontiguousarray(X0, dtype=float).copy()
    normals = np.array([[s.normal for s in itf.superconductors] for itf in items], dtype=float)
    offsets = np.array([[s.point @ s.normal for s in itf.superconductors] for itf in items], dtype=float)
    from ..plant.batch import BatchGeometry

    fc_pos = np.ascontiguousarray(BatchGeometry(items).field_cooled_positions)
    masses = tb.mass
    inertias = np.array([itf.body.inertia for itf in items])
    dacc = np.zeros((n, 13))
    dacc[:, 3:6] = Fd / masses[:, None]
    dacc[:, 10:13] = np.einsum("nij,nj->ni", np.linalg.inv(inertias), Td)
    law = (np.ascontiguousarray(policy.K, dtype=float), np.ascontiguousarray(policy.K_i, dtype=float),
           np.ascontiguousarray(policy.idx, dtype=np.int64), np.ascontiguousarray(policy.Nu, dtype=float),
           np.ascontiguousarray(policy.limits, dtype=float), bool(policy.saturate),
           float(policy.sample_time or 0.0), np.ascontiguousarray(ref, dtype=float))
    noise_on = bool(np.any(noise_std > 0))
    loop = (np.ascontiguousarray(limits, dtype=float), bool(saturate), int(delay), float(dt) / int(substeps),
            int(substeps), float(dt), float(cg), float(esc), np.asarray(eq.position, dtype=float),
            np.asarray(eq.quaternion, dtype=float), np.asarray(eq.inputs, dtype=float).reshape(m),
            noise_on)
    from .metrics import SATURATION_TOLERANCE

    r_eq = acc.r_eq[0] if acc.r_eq.ndim == 2 else acc.r_eq
    q_eq = acc.q_eq[0] if acc.q_eq.ndim == 2 else acc.q_eq
    mt = (np.ascontiguousarray(acc.r_ref), np.ascontiguousarray(acc.q_ref), np.ascontiguousarray(acc.band),
          np.ascontiguousarray(acc.dir), np.ascontiguousarray(r_eq), np.ascontiguousarray(q_eq),
          int(acc.steady_start),
          np.ascontiguousarray(acc.inv_lim, dtype=float), float(SATURATION_TOLERANCE))
    met = (acc.last_outside, acc.overshoot, acc.peak_err, acc.peak_att, acc.excursion, acc.min_gap,
           acc.ss_err, acc.ss_att, acc.ss_count, acc.effort, acc.saturated, acc.n_inputs_seen,
           acc.impulse, acc.last_sample)
    if every:
        kept = (np.full((n, n_steps // every + 1, 12), np.nan), np.full((n, n_steps // every + 1), np.nan))
    else:
        kept = None
    trace = (int(every), kept[0] if kept else np.zeros((n, 0, 12)), kept[1] if kept else np.zeros((n, 0)))
    buf = np.zeros((n, delay + 1, m))
    z = np.zeros((n, np.asarray(policy.idx).size))
    lost = np.zeros(n, dtype=np.bool_)
    reason = np.zeros(n, dtype=np.int8)
    k_loss = np.zeros(n, dtype=np.int64)
    final = np.zeros((n, 13))
    run = kernel()
    empty = np.zeros((n, 0, 12))
    for k0 in range(0, n_steps, BLOCK):
        k1 = min(k0 + BLOCK, n_steps)
        if noise_on:
            noise = np.stack([g.standard_normal((k1 - k0, 12)) for g in rngs], axis=0) * noise_std
        else:
            noise = empty
        run(k0, k1, n_steps, noise, X, buf, z, lost, reason, k_loss, final, tb, compiled.SCALAR, dacc,
            (normals, offsets, fc_pos), law, loop, mt, met, trace)
        if progress is not None:
            progress(k1)
        if lost.all():
            break
    final[~lost] = X[~lost]
    names = np.array(["", "contact", "escaped", "non-finite"], dtype=object)
    why = names[reason]
    what = {"contact": f"a magnet came within {cg * 1e3:.3g} mm of a superconductor",
            "escaped": f"a magnet moved {esc * 1e3:.3g} mm from its field-cooled position",
            "non-finite": "the state became non-finite"}
    messages = np.array([""] * n, dtype=object)
    for i in np.flatnonzero(lost):
        messages[i] = f"lost pinning at t = {(k_loss[i] + 1) * dt:.4g} s: {what[why[i]]}"
    return final, why, messages, kept
