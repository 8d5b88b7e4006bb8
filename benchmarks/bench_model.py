"""Image-model force/torque and right-hand side: fpcontrol against two peers.

Ours
    ``Interface.wrench`` / ``Interface.dynamics`` (numpy, vectorized over a leading batch
    axis) and the CasADi Functions of :mod:`fpcontrol.plant.symbolic` (single state).
Peer (a), "plain loop"
    The same equations written plainly: loop over magnets i, superconductors k, magnets j,
    frozen and mobile image, numpy 3-vectors. Frozen images are computed once (they are
    fixed at field cooling), as anyone writing this loop would do.
Peer (b), "magpylib"
    magpylib's dipole field with a central-difference gradient of ``m_i · B`` for the force
    (step ``FD_STEP_M``) and ``m_i × B`` for the torque. Single state through the object
    API (``magpylib.misc.Dipole`` sources moved each call, ``magpylib.getB``); batches
    through the vectorized functional API ``magpylib.core.dipole_Hfield``.

Accuracy: every side's force (or right-hand side) is compared with the closed-form image
model evaluated by the plain loop in 80-bit extended precision (``numpy.longdouble``), as
the max absolute difference over the largest reference component.

Designs: the paper's Table I (1 magnet of 0.8815 A·m² along +z, field cooled at
(0, 0, 10) mm over a plane z = 0; 0.0272 kg; isotropic inertia 3.948e-6 kg·m²) and a 4×4
magnet array over 4 tilted superconductor planes (16×4).
"""

from __future__ import annotations

import numpy as np
from _harness import measure_interleaved, optional_import, peer_unavailable, relative_error, row

from fpcontrol import Interface, Magnet, RigidBody, Superconductor
from fpcontrol.plant.dipole import K_MU, MU0

#: Central-difference step for the magpylib force, m. The images are ≥ 10 mm away, so the
#: truncation error is ~(1e-6/1e-2)² = 1e-8 relative and round-off ~1e-16·1e-2/1e-6 = 1e-12.
FD_STEP_M = 1e-6

PEER_LOOP = "plain Python loop"
PEER_MAGPYLIB = "magpylib + central differences"


# ---------------------------------------------------------------------------- designs
def table1_interface() -> Interface:
    """Zhu & Peck 2018, Table I, with the moment read as 0.8815 A·m² (see DESIGN.md)."""
    magnet = Magnet.from_moment((0.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.8815, name="magnet")
    plane = Superconductor(point=(0.0, 0.0, 0.0), normal=(0.0, 0.0, 1.0), name="ybco")
    body = RigidBody(mass=0.0272, inertia=3.948e-6 * np.eye(3))
    return Interface(body, [magnet], [plane], field_cooling_position=(0.0, 0.0, 0.01))


def array16x4_interface() -> Interface:
    """16 magnets (4×4 grid, 30 mm pitch, checkerboard ±z with a 10° tilt) over 4 planes
    tilted 20° inward like a shallow docking cone."""
    magnets = []
    pitch = 0.03
    for a in range(4):
        for b in range(4):
            x, y = (a - 1.5) * pitch, (b - 1.5) * pitch
            sign = 1.0 if (a + b) % 2 == 0 else -1.0
            tilt = np.deg2rad(10.0)
            d = (np.sin(tilt) * np.cos(0.7 * (a + 2 * b)), np.sin(tilt) * np.sin(0.7 * (a + 2 * b)),
                 sign * np.cos(tilt))
            magnets.append(Magnet.from_moment((x, y, 0.0), d, 0.5, name=f"m{a}{b}"))
    planes = []
    t = np.deg2rad(20.0)
    for k in range(4):
        phi = k * np.pi / 2.0
        n = (-np.sin(t) * np.cos(phi), -np.sin(t) * np.sin(phi), np.cos(t))
        O = (0.1 * np.cos(phi), 0.1 * np.sin(phi), -0.005)
        planes.append(Superconductor(point=O, normal=n, name=f"sc{k}"))
    body = RigidBody(mass=0.8, inertia=np.diag([1.2e-3, 1.2e-3, 2.0e-3]))
    return Interface(body, magnets, planes, field_cooling_position=(0.0, 0.0, 0.01))


def _states(iface: Interface, n: int, seed: int = 0) -> np.ndarray:
    """``n`` states near field cooling: ±0.5 mm, ±10 mrad, small rates (13 columns)."""
    rng = np.random.default_rng(seed)
    r = iface.fc_position + rng.uniform(-5e-4, 5e-4, (n, 3))
    v = rng.uniform(-1e-3, 1e-3, (n, 3))
    half = 0.5 * rng.uniform(-1e-2, 1e-2, (n, 3))
    q = np.concatenate([np.sin(half), np.cos(half[:, :1])], axis=1)  # near identity
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w = rng.uniform(-1e-2, 1e-2, (n, 3))
    return np.concatenate([r, v, q, w], axis=1)


def _pairs_per_state(iface: Interface) -> int:
    """Dipole pair interactions per state: every magnet with the frozen and the mobile image
    of every magnet in every superconductor."""
    M, K = iface.n_magnets, iface.n_superconductors
    return 2 * M * M * K


# ---------------------------------------------------------------------------- peer (a)
class LoopModel:
    """The image model written plainly, one pair at a time (peer (a) and, in
    ``numpy.longdouble``, the accuracy reference)."""

    def __init__(self, iface: Interface, dtype=float):
        self.dtype = dtype
        A = lambda v: np.asarray(v, dtype=dtype)  # noqa: E731
        self.b = [A(m.position) for m in iface.magnets]
        self.mu = [A(m.moment) for m in iface.magnets]
        self.O = [A(s.point) for s in iface.superconductors]
        self.n = [A(s.normal) for s in iface.superconductors]
        self.mass = A(iface.body.mass)
        self.I = A(iface.body.inertia)
        self.Iinv = np.linalg.inv(np.asarray(iface.body.inertia, dtype=float)).astype(dtype)
        self.g = A(iface.gravity)
        self.k = A(K_MU)
        R = self.rotation(A(iface.fc_quaternion))
        r_fc = A(iface.fc_position)
        # frozen images: mirror of the field-cooled position, moment -S m_fc (eqs. 7-9)
        self.frozen = []  # frozen[k][j] = (position, moment)
        for O, n in zip(self.O, self.n, strict=True):
            row_k = []
            for b, mu in zip(self.b, self.mu, strict=True):
                p = r_fc + R @ b
                m = R @ mu
                row_k.append((p - 2 * np.dot(p - O, n) * n, -(m - 2 * np.dot(m, n) * n)))
            self.frozen.append(row_k)

    def rotation(self, q):
        x, y, z, w = q
        s = 2 / (x * x + y * y + z * z + w * w)
        return np.array([
            [1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)],
            [s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)],
            [s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)],
        ], dtype=self.dtype)

    def field(self, b, rho):
        """Field of dipole b at offset rho (eq. 1), T."""
        r = np.sqrt(np.dot(rho, rho))
        return self.k * (3 * np.dot(b, rho) * rho / r**5 - b / r**3)

    def force(self, a, b, rho):
        """Force on dipole a from dipole b, rho = r_a - r_b (eq. 10), N."""
        r = np.sqrt(np.dot(rho, rho))
        ar, br, ab = np.dot(a, rho), np.dot(b, rho), np.dot(a, b)
        return 3 * self.k / r**5 * (ar * b + br * a + ab * rho - 5 * ar * br * rho / r**2)

    def wrench(self, r, q):
        r = np.asarray(r, dtype=self.dtype)
        R = self.rotation(np.asarray(q, dtype=self.dtype))
        p = [r + R @ b for b in self.b]
        m = [R @ mu for mu in self.mu]
        F = np.zeros(3, dtype=self.dtype)
        tau = np.zeros(3, dtype=self.dtype)
        for i in range(len(p)):
            Fi = np.zeros(3, dtype=self.dtype)
            Bi = np.zeros(3, dtype=self.dtype)
            for k in range(len(self.n)):
                O, n = self.O[k], self.n[k]
                for j in range(len(p)):
                    fpos, fmom = self.frozen[k][j]
                    rho = p[i] - fpos
                    Fi += self.force(m[i], fmom, rho)
                    Bi += self.field(fmom, rho)
                    mpos = p[j] - 2 * np.dot(p[j] - O, n) * n
                    mmom = m[j] - 2 * np.dot(m[j], n) * n
                    rho = p[i] - mpos
                    Fi += self.force(m[i], mmom, rho)
                    Bi += self.field(mmom, rho)
            F += Fi
            tau += np.cross(p[i] - r, Fi) + np.cross(m[i], Bi)
        return F, tau

    def dynamics(self, x):
        x = np.asarray(x, dtype=self.dtype)
        r, v, q, w = x[0:3], x[3:6], x[6:10], x[10:13]
        F, tau = self.wrench(r, q)
        R = self.rotation(q)
        acc = F / self.mass + self.g
        qx, qy, qz, qw = q
        wx, wy, wz = w
        qdot = 0.5 * np.array([qw * wx + qy * wz - qz * wy, qw * wy + qz * wx - qx * wz,
                               qw * wz + qx * wy - qy * wx, -(qx * wx + qy * wy + qz * wz)],
                              dtype=self.dtype)
        wdot = self.Iinv @ (R.T @ tau - np.cross(w, self.I @ w))
        return np.concatenate([v, acc, qdot, wdot])

    def wrench_batch(self, r, q):
        out = [self.wrench(ri, qi) for ri, qi in zip(r, q, strict=True)]
        return np.array([o[0] for o in out]), np.array([o[1] for o in out])

    def dynamics_batch(self, x):
        return np.array([self.dynamics(xi) for xi in x])


# ---------------------------------------------------------------------------- peer (b)
class MagpylibModel:
    """Force and torque from magpylib's dipole field, force by central differences."""

    def __init__(self, iface: Interface, magpy, h: float = FD_STEP_M):
        self.magpy = magpy
        self.h = h
        self.b = np.array([m.position for m in iface.magnets])  # (M, 3)
        self.mu = np.array([m.moment for m in iface.magnets])
        self.O = np.array([s.point for s in iface.superconductors])  # (K, 3)
        self.n = np.array([s.normal for s in iface.superconductors])
        fpos, fmom = iface.frozen_images  # (K*M, 3), order (k, j)
        self.fpos, self.fmom = fpos, fmom
        Dipole = magpy.misc.Dipole
        self.frozen = [Dipole(position=p, moment=m) for p, m in zip(fpos, fmom, strict=True)]
        self.mobile = [Dipole(position=(0.0, 0.0, 0.0), moment=(0.0, 0.0, 1.0)) for _ in fpos]
        self.sources = self.frozen + self.mobile
        self.steps = np.concatenate([np.zeros((1, 3)), h * np.repeat(np.eye(3), 2, axis=0)
                                     * np.tile([1.0, -1.0], 3)[:, None]])  # (7, 3)
        self._rot = LoopModel(iface).rotation

    def _pose(self, r, q):
        R = self._rot(q)
        p = r + self.b @ R.T  # (M, 3)
        m = self.mu @ R.T
        return p, m

    def _mobile(self, p, m):
        """Mobile images, order (k, j): position and moment (…, K*M, 3)."""
        n = self.n[:, None, :]  # (K, 1, 3)
        d = np.sum((p[..., None, :, :] - self.O[:, None, :]) * n, axis=-1, keepdims=True)
        mn = np.sum(m[..., None, :, :] * n, axis=-1, keepdims=True)
        pos = p[..., None, :, :] - 2.0 * d * n
        mom = m[..., None, :, :] - 2.0 * mn * n
        sh = pos.shape[:-3] + (-1, 3)
        return pos.reshape(sh), mom.reshape(sh)

    def _wrench_from_B(self, r, p, m, B):
        """B: (..., M, 7, 3) at each magnet and its six stencil points."""
        e = np.einsum("...mc,...msc->...ms", m, B)  # m_i · B
        h2 = 2.0 * self.h
        Fi = np.stack([(e[..., 1] - e[..., 2]) / h2, (e[..., 3] - e[..., 4]) / h2,
                       (e[..., 5] - e[..., 6]) / h2], axis=-1)  # (..., M, 3)
        tau_i = np.cross(p - r[..., None, :], Fi) + np.cross(m, B[..., 0, :])
        return Fi.sum(axis=-2), tau_i.sum(axis=-2)

    def wrench(self, r, q):
        """One state through the object API: move the mobile-image Dipoles, call getB."""
        r = np.asarray(r, dtype=float)
        p, m = self._pose(r, q)
        mpos, mmom = self._mobile(p, m)
        for src, pos, mom in zip(self.mobile, mpos, mmom, strict=True):
            src.position = pos
            src.moment = mom
        obs = p[:, None, :] + self.steps  # (M, 7, 3)
        B = self.magpy.getB(self.sources, obs, sumup=True, squeeze=True)
        B = np.asarray(B).reshape(obs.shape)
        return self._wrench_from_B(r, p, m, B)

    def wrench_batch(self, r, q):
        """A batch through the vectorized functional API ``magpylib.core.dipole_Hfield``."""
        r = np.asarray(r, dtype=float)
        R = np.stack([self._rot(qi) for qi in q])  # (N, 3, 3)
        p = r[:, None, :] + np.einsum("nab,mb->nma", R, self.b)  # (N, M, 3)
        m = np.einsum("nab,mb->nma", R, self.mu)
        mpos, mmom = self._mobile(p, m)  # (N, S, 3)
        N, S = r.shape[0], mpos.shape[1]
        spos = np.concatenate([np.broadcast_to(self.fpos, (N, S, 3)), mpos], axis=1)  # (N, 2S, 3)
        smom = np.concatenate([np.broadcast_to(self.fmom, (N, S, 3)), mmom], axis=1)
        obs = p[:, :, None, :] + self.steps  # (N, M, 7, 3)
        off = obs[:, :, :, None, :] - spos[:, None, None, :, :]  # (N, M, 7, 2S, 3)
        mom = np.broadcast_to(smom[:, None, None, :, :], off.shape)
        H = self.magpy.core.dipole_Hfield(off.reshape(-1, 3), mom.reshape(-1, 3))
        B = MU0 * H.reshape(off.shape).sum(axis=-2)  # (N, M, 7, 3)
        return self._wrench_from_B(r, p, m, B)


# ---------------------------------------------------------------------------- rows
def _settings(quick: bool) -> dict:
    if quick:
        return {"repeats": 3, "warmup": 1, "min_sample_s": 0.002, "slow_repeats": 1,
                "batch": {"1x1": 4, "16x4": 2}}
    return {"repeats": 15, "warmup": 3, "min_sample_s": 0.05, "slow_repeats": 5,
            "batch": {"1x1": 1000, "16x4": 64}}


def _force_reference(ref: LoopModel, X: np.ndarray) -> np.ndarray:
    return np.array([ref.wrench(x[0:3], x[6:10])[0] for x in X])


def _bench_design(label: str, iface: Interface, quick: bool, magpy, casadi_ok) -> list[dict]:
    cfg = _settings(quick)
    rep, wu, ms = cfg["repeats"], cfg["warmup"], cfg["min_sample_s"]
    slow = cfg["slow_repeats"]
    N = cfg["batch"][label]
    pairs = _pairs_per_state(iface)
    loop = LoopModel(iface)
    ref = LoopModel(iface, dtype=np.longdouble)
    mp_model = MagpylibModel(iface, magpy) if magpy else None
    no_magpy = None if magpy else peer_unavailable(PEER_MAGPYLIB, magpy.reason)
    X = _states(iface, N)
    x0 = X[0]
    r0, q0 = x0[0:3], x0[6:10]
    Rb, Qb = X[:, 0:3], X[:, 6:10]
    u0, UT = np.zeros(iface.n_inputs), np.zeros((iface.n_inputs, N))
    common = {"design": label, "magnets": iface.n_magnets,
              "superconductors": iface.n_superconductors,
              "error_reference": "closed-form image model, plain loop in numpy.longdouble",
              "error_kind": "max |difference| / max |reference|"}
    F_ref0 = _force_reference(ref, x0[None])[0]
    rhs_ref0 = ref.dynamics(x0)
    F_ref = _force_reference(ref, X)
    rhs_ref = np.array([ref.dynamics(x) for x in X])
    if casadi_ok:
        from fpcontrol.plant.symbolic import dynamics_function, wrench_function

        fw, fd = wrench_function(iface), dynamics_function(iface)
        fmap = fd.map(N)
        XT = X.T.copy()
    slow_single = rep if label == "1x1" else slow
    rows = []

    def timed(fns: dict, reps: dict) -> dict:
        # slow sides (fewer repeats) skip the warm-up: their calibration calls warm them
        warm = {k: (wu if reps.get(k, rep) == rep else 0) for k in fns}
        return measure_interleaved(fns, {k: reps.get(k, rep) for k in fns}, warm, min_sample_s=ms)

    # --- single-state wrench: every side's samples interleaved -----------------------
    fns = {"numpy": lambda: iface.wrench(r0, q0), "loop": lambda: loop.wrench(r0, q0)}
    if casadi_ok:
        fns["casadi"] = lambda: fw(r0, q0, u0)
    if mp_model:
        fns["magpylib"] = lambda: mp_model.wrench(r0, q0)
    t = timed(fns, {"loop": slow_single, "magpylib": slow_single})
    err = {"numpy": relative_error(iface.wrench(r0, q0)[0], F_ref0),
           "loop": relative_error(loop.wrench(r0, q0)[0], F_ref0)}
    if casadi_ok:
        err["casadi"] = relative_error(np.asarray(fw(r0, q0, u0)[0]).ravel(), F_ref0)
    if mp_model:
        err["magpylib"] = relative_error(mp_model.wrench(r0, q0)[0], F_ref0)
    for key, lab in (("numpy", "numpy"), ("casadi", "CasADi Function")):
        if key not in t:
            continue
        for pkey, pname in (("loop", PEER_LOOP), ("magpylib", PEER_MAGPYLIB)):
            rows.append(row(
                f"model.wrench.single.{label}.{key}.vs_{pkey}", "s/call", t[key], pname,
                t.get(pkey, no_magpy), ours_label=lab, ours_error=err[key],
                peer_error=err.get(pkey), work=pairs, work_unit="pair interactions", batch=1,
                **common,
            ))

    # --- single-state right-hand side ----------------------------------------------
    fns = {"numpy": lambda: iface.dynamics(x0), "loop": lambda: loop.dynamics(x0)}
    if casadi_ok:
        fns["casadi"] = lambda: fd(x0, u0)
    t = timed(fns, {"loop": slow_single})
    err = {"numpy": relative_error(iface.dynamics(x0), rhs_ref0),
           "loop": relative_error(loop.dynamics(x0), rhs_ref0)}
    if casadi_ok:
        err["casadi"] = relative_error(np.asarray(fd(x0, u0)).ravel(), rhs_ref0)
    for key, lab in (("numpy", "numpy"), ("casadi", "CasADi Function")):
        if key in t:
            rows.append(row(
                f"model.rhs.single.{label}.{key}.vs_loop", "s/call", t[key], PEER_LOOP, t["loop"],
                ours_label=lab, ours_error=err[key], peer_error=err["loop"], work=pairs,
                work_unit="pair interactions", batch=1, **common,
            ))

    # --- batch wrench --------------------------------------------------------------
    fns = {"numpy": lambda: iface.wrench(Rb, Qb), "loop": lambda: loop.wrench_batch(Rb, Qb)}
    if mp_model:
        fns["magpylib"] = lambda: mp_model.wrench_batch(Rb, Qb)
    t = timed(fns, {"loop": slow})
    err = {"numpy": relative_error(iface.wrench(Rb, Qb)[0], F_ref),
           "loop": relative_error(loop.wrench_batch(Rb, Qb)[0], F_ref)}
    if mp_model:
        err["magpylib"] = relative_error(mp_model.wrench_batch(Rb, Qb)[0], F_ref)
    for pkey, pname in (("loop", PEER_LOOP + ", state by state"),
                        ("magpylib", PEER_MAGPYLIB + " (magpylib.core, batched)")):
        rows.append(row(
            f"model.wrench.batch.{label}.numpy.vs_{pkey}", "s/call", t["numpy"], pname,
            t.get(pkey, no_magpy), ours_label=f"numpy, batch of {N}", ours_error=err["numpy"],
            peer_error=err.get(pkey), work=pairs * N, work_unit="pair interactions", batch=N,
            **common,
        ))

    # --- batch right-hand side -----------------------------------------------------
    fns = {"numpy": lambda: iface.dynamics(X), "loop": lambda: loop.dynamics_batch(X)}
    if casadi_ok:
        fns["casadi"] = lambda: fmap(XT, UT)
    t = timed(fns, {"loop": slow})
    err = {"numpy": relative_error(iface.dynamics(X), rhs_ref),
           "loop": relative_error(loop.dynamics_batch(X), rhs_ref)}
    if casadi_ok:
        err["casadi"] = relative_error(np.asarray(fmap(XT, UT)).T, rhs_ref)
    for key, lab in (("numpy", f"numpy, batch of {N}"), ("casadi", f"CasADi Function.map({N})")):
        if key in t:
            rows.append(row(
                f"model.rhs.batch.{label}.{key}.vs_loop", "s/call", t[key],
                PEER_LOOP + ", state by state", t["loop"], ours_label=lab, ours_error=err[key],
                peer_error=err["loop"], work=pairs * N, work_unit="pair interactions", batch=N,
                **common,
            ))
    return rows


def _per(t: dict, n: int) -> dict:
    """A :func:`measure` result per unit of work (``n`` units per call)."""
    return {**t, "median": t["median"] / n, "spread": t["spread"] / n}


def _cpu_seconds(fn, repeats: int) -> float:
    """Least process CPU time of ``repeats`` calls of ``fn`` (all threads), s."""
    import time

    best = np.inf
    for _ in range(repeats):
        c0 = time.process_time()
        fn()
        best = min(best, time.process_time() - c0)
    return best


def _bench_compiled_wrench(quick: bool) -> list[dict]:
    """Issue 18: the compiled batched wrench (numba, threads over poses) on the 16x4 design
    at 10⁴ poses, against the numpy batch (the baseline it replaces) in the same run.

    The numpy batch is fed in chunks of 64 poses, its best size here: one call on 10⁴ poses
    builds (10⁴, 2048, 3) temporaries and took 114 s on this machine (memory bound). It is
    timed on 2048 poses; the row is per pose. Besides the wall-clock medians, the row keeps
    the CPU time per pose of each side (``*_cpu_s_per_pose``, least of a few calls, every
    thread counted): on the shared, loaded machine the wall clock of a 2-thread kernel
    mostly measures the other users, the CPU time the work."""
    from fpcontrol.plant import compiled

    iface = array16x4_interface()
    N = 8 if quick else 10_000
    n_np = 8 if quick else 2048
    X = _states(iface, N, seed=4)
    Rb, Qb = np.ascontiguousarray(X[:, 0:3]), np.ascontiguousarray(X[:, 6:10])
    pairs = _pairs_per_state(iface)
    m = min(N, 50)
    F_ref = _force_reference(LoopModel(iface, dtype=np.longdouble), X[:m])
    common = {"design": "16x4", "magnets": iface.n_magnets, "superconductors": iface.n_superconductors,
              "batch": N, "numpy_poses_timed": n_np, "numpy_chunk": 64,
              "error_kind": "max |difference| / max |reference|",
              "error_reference": "closed-form image model, plain loop in numpy.longdouble, first 50 poses"}
    compiled.wrench_batch(iface, Rb[:2], Qb[:2])  # load the cached machine code, untimed
    threads = int(compiled.jit().numba.get_num_threads())

    def numpy_chunks():
        for k in range(0, n_np, 64):
            iface.wrench(Rb[k:k + 64], Qb[k:k + 64])

    fns = {"compiled": lambda: compiled.wrench_batch(iface, Rb, Qb), "numpy": numpy_chunks}
    t = measure_interleaved(fns, {"compiled": 3 if quick else 9, "numpy": 3}, {"compiled": 1, "numpy": 0},
                            min_sample_s=0.002 if quick else 0.05)
    cpu_c = _cpu_seconds(fns["compiled"], 3) / N
    cpu_n = _cpu_seconds(numpy_chunks, 1 if not quick else 2) / n_np
    err_c = relative_error(compiled.wrench_batch(iface, Rb[:m], Qb[:m])[0], F_ref)
    err_n = relative_error(iface.wrench(Rb[:m], Qb[:m])[0], F_ref)
    r = row("model.wrench.batch10k.16x4.compiled.vs_numpy", "s/pose", _per(t["compiled"], N),
            "fpcontrol Interface.wrench, numpy batches of 64 (baseline before issue 18)",
            _per(t["numpy"], n_np),
            ours_label=f"compiled (numba, {threads} threads over poses)", ours_error=err_c, peer_error=err_n,
            work=pairs, work_unit="pair interactions", threads=threads,
            ours_cpu_s_per_pose=cpu_c, peer_cpu_s_per_pose=cpu_n,
            ours_pairs_per_cpu_second=pairs / cpu_c, peer_pairs_per_cpu_second=pairs / cpu_n, **common)
    r["ours_throughput_per_core"] = r["ours_throughput"] / threads
    return [r]


def run(quick: bool) -> list[dict]:
    """Rows for the image model; ``quick`` uses tiny batches and few repeats."""
    magpy = optional_import("magpylib")
    casadi = optional_import("casadi")
    rows = []
    for label, build in (("1x1", table1_interface), ("16x4", array16x4_interface)):
        rows += _bench_design(label, build(), quick, magpy, bool(casadi))
    return rows


if __name__ == "__main__":
    import json
    import sys

    for r in run(quick="--quick" in sys.argv):
        print(json.dumps({k: r[k] for k in ("name", "ours_median", "peer_median", "ratio",
                                            "ours_error", "peer_error") if k in r}))
