"""Compiled (numba) evaluation of the image model over batches of runs, one run per thread.

The numpy model (:meth:`~fpcontrol.plant.interface.Interface.rhs` on a
:func:`~fpcontrol.plant.batch.stack_interfaces` batch) is the reference; this module
evaluates the same equations run by run in machine code, for the fused closed-loop kernel
of :mod:`fpcontrol.verify.closedloop` and the batched wrench benchmark.

One definition of the maths
---------------------------
The pair formulas are not rewritten here: :func:`fpcontrol.plant.dipole.dipole_force`,
:func:`~fpcontrol.plant.dipole.dipole_field`, ``dot3``, ``cross3`` and
:func:`fpcontrol.plant.rotations.rotation_matrix_components` (written on component tuples
for numpy and CasADi) are compiled by numba *from their own source*: each is re-bound in a
namespace where the names it calls are their compiled twins, and the square root of the
back end is :data:`SCALAR` (a numba type whose ``sqrt`` is ``math.sqrt``). What this module
writes itself is the loop structure that numpy expresses with gathers and block sums
(``Interface._terms``): magnets, their mirror images (eqs. 4–6), every target–source pair,
the sums at the centre of mass, and Newton–Euler with the quaternion kinematics of
``Interface.rhs``. ``tests/test_compiled.py`` holds it to the numpy model on every shipped
design and on random multi-magnet interfaces.

Availability
------------
numba is imported on first use (``import fpcontrol`` stays light). Where it cannot be
imported, :func:`available` is False, :func:`unavailable_reason` says why, and callers fall
back to numpy *visibly* (the closed loop's ``integrator`` text says so). Compiled machine
code is cached on disk (``fpcontrol._cache``: ``$FPCONTROL_CACHE_DIR``, else
``$XDG_CACHE_HOME/fpcontrol``), so only the first process after an install pays the
compilation (about 10–20 s for the closed-loop kernel on this project's 2-core machine).
"""

from __future__ import annotations

import math
import os
import types
from collections import namedtuple

import numpy as np

from ..errors import ModelError
from .dipole import cross3, dipole_field, dipole_force, dot3
from .rotations import rotation_matrix_components

#: ``range`` in plain Python; ``numba.prange`` in the compiled namespace (see :func:`jit`).
numba_prange = range

__all__ = ["available", "unavailable_reason", "Tables", "tables_of", "jit", "compile_kernel", "wrench_batch",
           "dynamics_batch", "SCALAR"]

_STATE: dict = {}

#: Per-run parameter tables of a batch of interfaces (leading axis: run; length 1 means
#: "shared by every run"). Positions m, moments A·m², masses kg, inertias kg·m², damping
#: N·s/m and N·m·s/rad, gravity m/s², loads N and N·m.
Tables = namedtuple("Tables", [
    "b", "mu",            # (n, M, 3) body-frame magnet positions and moments
    "src_n", "src_O",     # (n, S, 3) normal and surface point of the superconductor of source s
    "fpos", "fmom",       # (n, S, 3) frozen-image positions and moments
    "src_magnet",         # (S,) magnet index of source s (sources ordered (k, j))
    "cur_input", "cur_magnet", "cur_per_amp",  # (c,), (c,), (c, 3) electromagnet inputs
    "B_force", "B_torque",  # (3, m) body-frame allocation of the inputs
    "mass", "ct", "cr",   # (n,)
    "I", "Iinv",          # (n, 3, 3)
    "g", "Fe", "Te",      # (n, 3)
])


class _ScalarBackend:
    """The back end of scalar (float) components inside compiled code: ``sqrt`` only."""

    name = "scalar"

    def sqrt(self, a):
        return math.sqrt(a)


#: The scalar back end passed to compiled code (its numba type maps ``sqrt`` to ``math.sqrt``).
SCALAR = _ScalarBackend()


def available() -> bool:
    """Whether numba can be imported here (the compiled paths run)."""
    return _load() is not None


def unavailable_reason() -> str:
    """Why the compiled paths do not run ('' when they do)."""
    _load()
    return _STATE.get("reason", "")


def _load():
    """numba, imported and configured once (None when it cannot be imported)."""
    if "numba" in _STATE:
        return _STATE["numba"]
    if os.environ.get("FPCONTROL_NO_NUMBA", "") not in ("", "0"):
        _STATE["numba"] = None
        _STATE["reason"] = "compiled kernel disabled by FPCONTROL_NO_NUMBA"
        return None
    try:
        from .. import _cache

        # numba's cache checks the time stamp of a function's own file, not of the files
        # of the functions it calls: a folder per content of every compiled source keeps an
        # edited formula from loading a stale kernel
        folder = _cache.cache_dir("numba-" + _sources_key()[:16])
        if folder is not None and not os.environ.get("NUMBA_CACHE_DIR"):
            os.environ["NUMBA_CACHE_DIR"] = str(folder)  # read by numba at import
        import numba
        from numba.core import config

        if folder is not None and not config.CACHE_DIR:
            config.CACHE_DIR = str(folder)
    except Exception as e:  # noqa: BLE001 - ImportError, or a broken llvmlite
        _STATE["numba"] = None
        _STATE["reason"] = f"numba could not be imported ({type(e).__name__}: {e})"[:300]
        return None
    _register_scalar_type(numba)
    _STATE["numba"] = numba
    _STATE["reason"] = ""
    return numba


#: Sources of the compiled code (relative to the package): their content keys the cache.
_SOURCES = ("plant/compiled.py", "plant/_numba_ext.py", "plant/dipole.py", "plant/rotations.py",
            "verify/_fused.py")


def _sources_key() -> str:
    from pathlib import Path

    from .. import _cache

    root = Path(__file__).resolve().parents[1]
    return _cache.content_key(*[(root / f).read_bytes() for f in _SOURCES])


def _register_scalar_type(numba) -> None:
    from . import _numba_ext  # noqa: F401 - registers the numba type of SCALAR


def _nj_arrays(numba, f, ns):
    """Compile ``f``, a function that takes arrays and allocates none, without numba's
    reference counting (``_nrt=False``): at every call the callee's atomic increment and
    decrement of each array argument's count otherwise cost more than a 1x1 right-hand side's
    arithmetic (190 ns against 30 ns per call of ``run_magnets`` on this machine)."""
    return numba.njit(cache=True, nogil=True, _nrt=False)(_rebind(f, ns))


def _rebind(func, ns: dict):
    """``func`` with its globals looked up in ``ns`` (same code, same defaults)."""
    return types.FunctionType(func.__code__, ns, func.__name__, func.__defaults__, func.__closure__)


def jit() -> types.SimpleNamespace:
    """The compiled functions (built once per process; numba compiles each at first call).

    Returns
    -------
    SimpleNamespace
        ``rhs``, ``wrench``, ``magnet_geometry`` and the compiled shared formulas
        (``dipole_force``, ``dipole_field``, ``rotation_matrix_components``,
        ``quaternion_multiply_components``, ...), for :mod:`fpcontrol.verify` kernels.

    Raises
    ------
    ModelError
        numba is not available (check :func:`available` first).
    """
    if "jit" in _STATE:
        return _STATE["jit"]
    numba = _load()
    if numba is None:
        raise ModelError(f"the compiled image model needs numba: {unavailable_reason()}")
    from . import dipole, rotations

    def nj(f, ns):
        return numba.njit(cache=True, nogil=True)(_rebind(f, ns))

    ns_d = dict(vars(dipole))
    for name in ("dot3", "cross3", "_inverse_powers", "dipole_field", "dipole_force"):
        ns_d[name] = nj(getattr(dipole, name), ns_d)
    ns_r = dict(vars(rotations))
    for name in ("quaternion_multiply_components", "quaternion_conjugate_components",
                 "rotation_matrix_components"):
        ns_r[name] = nj(getattr(rotations, name), ns_r)
    ns = dict(globals())
    ns["numba_prange"] = numba.prange
    for name in ("dot3", "cross3", "dipole_field", "dipole_force"):
        ns[name] = ns_d[name]
    for name in ("quaternion_multiply_components", "quaternion_conjugate_components",
                 "rotation_matrix_components"):
        ns[name] = ns_r[name]
    out = types.SimpleNamespace(numba=numba, **{k: ns[k] for k in (
        "dot3", "cross3", "dipole_field", "dipole_force", "quaternion_multiply_components",
        "quaternion_conjugate_components", "rotation_matrix_components")})
    for f in (run_magnets, run_image_terms, run_rhs, run_geometry):
        ns[f.__name__] = _nj_arrays(numba, f, ns)
    out.rhs = ns["run_rhs"]
    out.image_terms = ns["run_image_terms"]
    out.magnet_geometry = ns["run_geometry"]
    out.wrench = numba.njit(cache=True, parallel=True)(_rebind(_wrench_batch, ns))
    out.dynamics = numba.njit(cache=True, parallel=True)(_rebind(_dynamics_batch, ns))
    # the same loop on the calling thread, for a few runs: a parallel launch costs more than
    # their arithmetic (one run of Table I: 4 ms per call on a busy 2-core machine, against
    # microseconds on the calling thread)
    out.dynamics_serial = numba.njit(cache=True, nogil=True)(_rebind(_dynamics_batch, ns))
    out.namespace = ns
    _STATE["jit"] = out
    return out


def compile_kernel(func, *, helpers=(), parallel: bool = False):
    """``func`` compiled (cached on disk) with the names of :func:`jit`'s namespace bound:
    ``rhs`` → ``run_rhs``, ``magnet_geometry``, the shared formulas and ``numba_prange``. For
    kernels of later stages (the fused closed loop) that call the compiled model.

    Parameters
    ----------
    func : function
        Plain Python source written for numba; its own module's globals are kept and the
        compiled names added on top.
    helpers : sequence of functions
        Functions of the same module that ``func`` calls, compiled first (in order) into
        the same namespace, without reference counting: they must not allocate.
    parallel : bool
        Compile with ``parallel=True`` (``numba_prange`` loops run on threads).
    """
    J = jit()
    ns = dict(func.__globals__)
    for name in ("run_rhs", "run_image_terms", "run_magnets", "run_geometry", "dot3", "cross3",
                 "dipole_field", "dipole_force", "quaternion_multiply_components",
                 "quaternion_conjugate_components", "rotation_matrix_components", "numba_prange"):
        ns[name] = J.namespace[name]
    for h in helpers:
        ns[h.__name__] = _nj_arrays(J.numba, h, ns)
    return J.numba.njit(cache=True, parallel=parallel, nogil=True)(_rebind(func, ns))


# ---------------------------------------------------------------------------- tables
def tables_of(interfaces) -> Tables:
    """Per-run parameter tables of interfaces of one structure (as ``stack_interfaces``).

    Parameters
    ----------
    interfaces : sequence of Interface
        One per run (or one shared by a batch of poses).

    Returns
    -------
    Tables
    """
    items = list(interfaces)
    first = items[0]
    M, K = first.n_magnets, first.n_superconductors
    S = M * K

    def stack3(attr, size):
        return np.ascontiguousarray(
            np.stack([np.stack(getattr(i, attr), axis=-1).reshape(size, 3) for i in items]))

    cur = first._current_inputs
    return Tables(
        b=stack3("_b", M), mu=stack3("_mu", M), src_n=stack3("_src_n", S), src_O=stack3("_src_O", S),
        fpos=np.ascontiguousarray(np.stack([i._frozen_positions for i in items])),
        fmom=np.ascontiguousarray(np.stack([i._frozen_moments for i in items])),
        src_magnet=np.ascontiguousarray(first._src_magnet, dtype=np.int64),
        cur_input=np.array([c[0] for c in cur], dtype=np.int64),
        cur_magnet=np.array([c[1] for c in cur], dtype=np.int64),
        cur_per_amp=np.array([c[2] for c in cur], dtype=float).reshape(len(cur), 3),
        B_force=np.ascontiguousarray(first._B_force, dtype=float),
        B_torque=np.ascontiguousarray(first._B_torque, dtype=float),
        mass=np.array([i.body.mass for i in items], dtype=float),
        ct=np.array([i.translational_damping for i in items], dtype=float),
        cr=np.array([i.rotational_damping for i in items], dtype=float),
        I=np.ascontiguousarray(np.array([i._I for i in items], dtype=float)),
        Iinv=np.ascontiguousarray(np.array([i._Iinv for i in items], dtype=float)),
        g=np.array([i._g for i in items], dtype=float),
        Fe=np.array([i._Fe for i in items], dtype=float),
        Te=np.array([i._Te for i in items], dtype=float),
    )


# ---------------------------------------------------------------------------- compiled code
# The functions below are compiled by jit() in a namespace where the formulas they call are
# numba twins of dipole.py and rotations.py. Scratch arrays come from the caller (one set per
# thread), so nothing is allocated per evaluation.
def run_magnets(x, u, tb, i, p, m, arm):
    """Inertial positions ``p``, moments ``m`` and lever arms ``arm`` (M, 3) of run ``i``'s
    magnets at state ``x`` with inputs ``u`` (electromagnet currents add to the moments).
    Returns the rotation matrix (nested tuples)."""
    R = rotation_matrix_components((x[6], x[7], x[8], x[9]))
    M = p.shape[0]
    for j in range(M):
        b0, b1, b2 = tb.b[i, j, 0], tb.b[i, j, 1], tb.b[i, j, 2]
        mu0, mu1, mu2 = tb.mu[i, j, 0], tb.mu[i, j, 1], tb.mu[i, j, 2]
        for c in range(tb.cur_input.shape[0]):
            if tb.cur_magnet[c] == j:
                cu = u[tb.cur_input[c]]
                mu0 = mu0 + cu * tb.cur_per_amp[c, 0]
                mu1 = mu1 + cu * tb.cur_per_amp[c, 1]
                mu2 = mu2 + cu * tb.cur_per_amp[c, 2]
        for c in range(3):
            a = R[c][0] * b0 + R[c][1] * b1 + R[c][2] * b2
            arm[j, c] = a
            p[j, c] = x[c] + a
            m[j, c] = R[c][0] * mu0 + R[c][1] * mu1 + R[c][2] * mu2
    return R


def run_image_terms(x, u, tb, i, be, p, m, arm, mpos, mmom):
    """Net image force and torque (inertial, 3-tuples) of run ``i`` at state ``x``: every
    magnet against the frozen and mobile image of every magnet in every superconductor."""
    R = run_magnets(x, u, tb, i, p, m, arm)
    S = mpos.shape[0]
    for s in range(S):  # mobile images (eqs. 4-6) of magnet j in superconductor k
        j = tb.src_magnet[s]
        nk = (tb.src_n[i, s, 0], tb.src_n[i, s, 1], tb.src_n[i, s, 2])
        d = dot3((p[j, 0] - tb.src_O[i, s, 0], p[j, 1] - tb.src_O[i, s, 1], p[j, 2] - tb.src_O[i, s, 2]), nk)
        mn = dot3((m[j, 0], m[j, 1], m[j, 2]), nk)
        for c in range(3):
            mpos[s, c] = p[j, c] - 2.0 * d * nk[c]
            mmom[s, c] = m[j, c] - 2.0 * mn * nk[c]
    F0 = F1 = F2 = 0.0
    T0 = T1 = T2 = 0.0
    for t in range(p.shape[0]):
        a = (m[t, 0], m[t, 1], m[t, 2])
        f0 = f1 = f2 = 0.0
        bf0 = bf1 = bf2 = 0.0
        bm0 = bm1 = bm2 = 0.0
        for s in range(S):
            fm = (tb.fmom[i, s, 0], tb.fmom[i, s, 1], tb.fmom[i, s, 2])
            rf = (p[t, 0] - tb.fpos[i, s, 0], p[t, 1] - tb.fpos[i, s, 1], p[t, 2] - tb.fpos[i, s, 2])
            mm = (mmom[s, 0], mmom[s, 1], mmom[s, 2])
            rm = (p[t, 0] - mpos[s, 0], p[t, 1] - mpos[s, 1], p[t, 2] - mpos[s, 2])
            Ff = dipole_force(a, fm, rf, be)
            Fm = dipole_force(a, mm, rm, be)
            Bf = dipole_field(fm, rf, be)
            Bm = dipole_field(mm, rm, be)
            f0 += Ff[0] + Fm[0]
            f1 += Ff[1] + Fm[1]
            f2 += Ff[2] + Fm[2]
            bf0 += Bf[0]
            bf1 += Bf[1]
            bf2 += Bf[2]
            bm0 += Bm[0]
            bm1 += Bm[1]
            bm2 += Bm[2]
        Fi = (f0, f1, f2)
        Bi = (bf0 + bm0, bf1 + bm1, bf2 + bm2)
        t1 = cross3((arm[t, 0], arm[t, 1], arm[t, 2]), Fi)
        t2 = cross3(a, Bi)
        F0 += f0
        F1 += f1
        F2 += f2
        T0 += t1[0] + t2[0]
        T1 += t1[1] + t2[1]
        T2 += t1[2] + t2[2]
    return (F0, F1, F2), (T0, T1, T2), R


def run_rhs(x, u, tb, i, be, p, m, arm, mpos, mmom, dacc, out):
    """``out = Interface.rhs(x, u)`` of run ``i`` plus the constant rate ``dacc`` (13,)."""
    F, tau, R = run_image_terms(x, u, tb, i, be, p, m, arm, mpos, mmom)
    nu = u.shape[0]
    Fb0 = Fb1 = Fb2 = 0.0
    Tb0 = Tb1 = Tb2 = 0.0
    for k in range(nu):
        Fb0 += tb.B_force[0, k] * u[k]
        Fb1 += tb.B_force[1, k] * u[k]
        Fb2 += tb.B_force[2, k] * u[k]
        Tb0 += tb.B_torque[0, k] * u[k]
        Tb1 += tb.B_torque[1, k] * u[k]
        Tb2 += tb.B_torque[2, k] * u[k]
    Fb = (Fb0, Fb1, Fb2)
    mass, ct, cr = tb.mass[i], tb.ct[i], tb.cr[i]
    for c in range(3):
        Fn = R[c][0] * Fb[0] + R[c][1] * Fb[1] + R[c][2] * Fb[2]
        out[c] = x[3 + c] + dacc[c]
        out[3 + c] = (F[c] + Fn + tb.Fe[i, c] - ct * x[3 + c]) / mass + tb.g[i, c] + dacc[3 + c]
    qx, qy, qz, qw = x[6], x[7], x[8], x[9]
    wx, wy, wz = x[10], x[11], x[12]
    out[6] = 0.5 * (qw * wx + qy * wz - qz * wy) + dacc[6]
    out[7] = 0.5 * (qw * wy + qz * wx - qx * wz) + dacc[7]
    out[8] = 0.5 * (qw * wz + qx * wy - qy * wx) + dacc[8]
    out[9] = -0.5 * (qx * wx + qy * wy + qz * wz) + dacc[9]
    ta = (tau[0] + tb.Te[i, 0], tau[1] + tb.Te[i, 1], tau[2] + tb.Te[i, 2])
    tbd = (R[0][0] * ta[0] + R[1][0] * ta[1] + R[2][0] * ta[2],
           R[0][1] * ta[0] + R[1][1] * ta[1] + R[2][1] * ta[2],
           R[0][2] * ta[0] + R[1][2] * ta[1] + R[2][2] * ta[2])
    I = tb.I
    Iw = (I[i, 0, 0] * wx + I[i, 0, 1] * wy + I[i, 0, 2] * wz,
          I[i, 1, 0] * wx + I[i, 1, 1] * wy + I[i, 1, 2] * wz,
          I[i, 2, 0] * wx + I[i, 2, 1] * wy + I[i, 2, 2] * wz)
    gyro = cross3((wx, wy, wz), Iw)
    Tb = (Tb0, Tb1, Tb2)
    net = (tbd[0] + Tb[0] - cr * wx - gyro[0],
           tbd[1] + Tb[1] - cr * wy - gyro[1],
           tbd[2] + Tb[2] - cr * wz - gyro[2])
    Ji = tb.Iinv
    for c in range(3):
        out[10 + c] = (Ji[i, c, 0] * net[0] + Ji[i, c, 1] * net[1] + Ji[i, c, 2] * net[2]) + dacc[10 + c]


def run_geometry(x, b, normals, offsets, fc_pos, i):
    """Smallest magnet-to-plane gap (m) and largest magnet excursion from its field-cooled
    position (m) of run ``i`` at state ``x`` (as :meth:`BatchGeometry.measure`)."""
    R = rotation_matrix_components((x[6], x[7], x[8], x[9]))
    gmin = np.inf
    dmax = 0.0
    for j in range(b.shape[1]):
        p0 = x[0] + (R[0][0] * b[i, j, 0] + R[0][1] * b[i, j, 1] + R[0][2] * b[i, j, 2])
        p1 = x[1] + (R[1][0] * b[i, j, 0] + R[1][1] * b[i, j, 1] + R[1][2] * b[i, j, 2])
        p2 = x[2] + (R[2][0] * b[i, j, 0] + R[2][1] * b[i, j, 1] + R[2][2] * b[i, j, 2])
        for k in range(normals.shape[1]):
            gk = (p0 * normals[i, k, 0] + p1 * normals[i, k, 1] + p2 * normals[i, k, 2]) - offsets[i, k]
            if gk < gmin:
                gmin = gk
        e0, e1, e2 = p0 - fc_pos[i, j, 0], p1 - fc_pos[i, j, 1], p2 - fc_pos[i, j, 2]
        dist = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        if dist > dmax:
            dmax = dist
    return gmin, dmax


def _wrench_batch(r, q, tb, be, F, T):
    """Image force ``F`` and torque ``T`` (n, 3) of poses ``(r, q)``; table row ``i`` or 0."""
    n = r.shape[0]
    M = tb.b.shape[1]
    S = tb.src_magnet.shape[0]
    stride = 0 if tb.b.shape[0] == 1 else 1
    u = np.zeros(tb.B_force.shape[1])
    for k in numba_prange(n):
        x = np.zeros(13)
        x[0], x[1], x[2] = r[k, 0], r[k, 1], r[k, 2]
        x[6], x[7], x[8], x[9] = q[k, 0], q[k, 1], q[k, 2], q[k, 3]
        p = np.empty((M, 3))
        m = np.empty((M, 3))
        arm = np.empty((M, 3))
        mpos = np.empty((S, 3))
        mmom = np.empty((S, 3))
        i = np.int64(k) * stride
        Fk, Tk, _ = run_image_terms(x, u, tb, i, be, p, m, arm, mpos, mmom)
        for c in range(3):
            F[k, c] = Fk[c]
            T[k, c] = Tk[c]


def _dynamics_batch(X, U, tb, be, out):
    """``out[k] = Interface.rhs(X[k], U[k])`` (n, 13); table row ``k`` or 0."""
    n = X.shape[0]
    M = tb.b.shape[1]
    S = tb.src_magnet.shape[0]
    stride = 0 if tb.b.shape[0] == 1 else 1
    for k in numba_prange(n):
        p = np.empty((M, 3))
        m = np.empty((M, 3))
        arm = np.empty((M, 3))
        mpos = np.empty((S, 3))
        mmom = np.empty((S, 3))
        dacc = np.zeros(13)
        res = np.empty(13)
        run_rhs(X[k], U[k], tb, np.int64(k) * stride, be, p, m, arm, mpos, mmom, dacc, res)
        for c in range(13):
            out[k, c] = res[c]


def dynamics_batch(interface, states, inputs):
    """Compiled :meth:`Interface.dynamics` of a batch of states (one interface).

    Parameters
    ----------
    interface : Interface
        The model (one body).
    states : (n, 13) array
        ``[r (m), v (m/s), q (scalar last), omega (rad/s, body)]``.
    inputs : (n, n_inputs) array
        Actuator inputs in their units (N, N·m, A).

    Returns
    -------
    (n, 13) array
        Time derivatives of the states.
    """
    J = jit()
    X = np.ascontiguousarray(states, dtype=float).reshape(-1, 13)
    U = np.ascontiguousarray(inputs, dtype=float).reshape(X.shape[0], -1)
    out = np.empty_like(X)
    J.dynamics(X, U, tables_of([interface]), SCALAR, out)
    return out


def wrench_batch(interface, position, quaternion):
    """Compiled :meth:`Interface.wrench` of a batch of poses (one interface), threads over poses.

    Parameters
    ----------
    interface : Interface
        The model (one body; no electromagnet currents).
    position : (n, 3) array, m
    quaternion : (n, 4) array
        Scalar last, non-zero.

    Returns
    -------
    force, torque : (n, 3) arrays, N and N·m
    """
    J = jit()
    r = np.ascontiguousarray(position, dtype=float).reshape(-1, 3)
    q = np.ascontiguousarray(quaternion, dtype=float).reshape(-1, 4)
    F = np.empty_like(r)
    T = np.empty_like(r)
    J.wrench(r, q, tables_of([interface]), SCALAR, F, T)
    return F, T
