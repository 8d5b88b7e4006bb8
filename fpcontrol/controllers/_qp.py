"""QP back ends of the linear MPC (OSQP sparse or condensed, DAQP dense) and the one DAQP
wrapper that the linear MPC and the NMPC's real-time iteration share.

Private helpers of :mod:`fpcontrol.controllers.mpc` and :mod:`fpcontrol.controllers.nmpc`.
Each MPC back end is built once from the scaled, condensed problem data of
:class:`_ScaledProblem` and then called every step with the current scaled initial
deviation ``xi0`` and the constraint offsets; every back end returns a
:class:`~fpcontrol.controllers.status.SolverResult` whose status went through that
solver's table in :mod:`fpcontrol.controllers.status`.

The QP (scaled variables, see ``mpc.py`` for the physical statement) is::

    minimize    Σ_k ξ_kᵀ Q̂ ξ_k + ν_kᵀ R̂ ν_k  +  ξ_Nᵀ P̂ ξ_N  +  ρ Σ s + ρ₂ Σ s²
    subject to  ξ_{k+1} = Â ξ_k + B̂ ν_k,               ξ_0 given
                ν_lo ≤ ν_k ≤ ν_hi                          (input limits)
                c_lo − s_k ≤ Ĝ ξ_k ≤ c_hi + s_k,  s_k ≥ 0  (k = 1..N, soft state rows)
"""

from __future__ import annotations

from ctypes import c_int

import numpy as np
import scipy.sparse as sp

from .status import SolverResult, SolveStatus, resolve_status

__all__: list[str] = []  # private module

#: OSQP settings of our formulation (the scaled problem, states and inputs of unit range).
#: ``eps_abs = 1e-5`` on unit-range variables; ``eps_rel`` is small (1e-7) because the
#: exact-penalty weight (1e4) in ``q`` sets the scale of the relative dual tolerance: the
#: usual 1e-3..1e-5 would stop with first inputs tenths of a percent off. Polishing is off:
#: with the shifted warm start ADMM stops at that accuracy in a few tens of iterations, and
#: the polish factorization would cost more than the solve.
OSQP_SETTINGS = dict(
    verbose=False,
    eps_abs=1e-5,
    eps_rel=1e-7,
    eps_prim_inf=1e-6,
    eps_dual_inf=1e-6,
    polishing=False,
    warm_starting=True,
    adaptive_rho=True,
    check_termination=5,
    scaling=10,
)


class DAQPSolver:
    """The one DAQP wrapper: ``min ½ zᵀHz + fᵀz`` s.t. ``blower ≤ [z; A z] ≤ bupper``.

    Two ways to use it, one result: :meth:`setup` once and :meth:`resolve` after
    :meth:`update` of the vectors (the linear MPC, whose matrices never change: DAQP keeps
    its factorization and hot-starts from the previous active set), or :meth:`solve` with
    new matrices every call (the NMPC's real-time iteration). The first ``n`` bounds are
    simple bounds on ``z``; the rest apply to the rows of ``A``.

    Parameters
    ----------
    max_iterations : int, optional
        DAQP ``iter_limit`` of the set-up model; DAQP's default (1000) when None.
    """

    name = "daqp"

    def __init__(self, max_iterations: int | None = None):
        import daqp

        self._daqp = daqp
        self.max_iterations = max_iterations
        self._model = None

    def setup(self, H, f, A, bupper, blower) -> None:
        """Set up the persistent model (matrices fixed from now on).

        Parameters
        ----------
        H : (n, n) array
            Positive definite cost matrix.
        f : (n,) array
            Cost vector.
        A : (r, n) array
            General constraint rows.
        bupper, blower : (n + r,) arrays
            Bounds: simple bounds on ``z`` first, then the rows of ``A`` (``±inf`` for none).
        """
        self._model = self._daqp.Model()
        sense = np.zeros(len(bupper), dtype=np.int32)
        self._model.setup(H, f, A, bupper, blower, sense)
        if self.max_iterations is not None:
            s = self._model.settings
            s["iter_limit"] = int(self.max_iterations)
            self._model.settings = s

    def update(self, f, bupper, blower) -> None:
        """New cost vector and bounds for the set-up model (same shapes as :meth:`setup`).

        Parameters
        ----------
        f : (n,) array
        bupper, blower : (n + r,) arrays
        """
        self._model.update(f=f, bupper=bupper, blower=blower)

    def resolve(self) -> SolverResult:
        """Solve the set-up model with its current data (hot start from the last active set).

        The set-up data are the caller's validated, finite matrices (the linear MPC checks
        them once and every state it is given), so an optimal exit flag is a finite
        solution and is not re-checked here.
        """
        x, _, flag, info = self._model.solve()
        return self._result(x, flag, info, check_finite=False)

    def solve(self, H, f, A, bupper, blower) -> SolverResult:
        """One-shot solve with new matrices (no persistent model).

        Parameters
        ----------
        H, f, A, bupper, blower
            As :meth:`setup`.
        """
        sense = np.zeros(len(bupper), dtype=c_int)
        x, _, flag, info = self._daqp.solve(H, f, A, bupper, blower, sense)
        return self._result(x, flag, info, check_finite=True)

    def reset(self) -> None:
        """Forget the set-up model (the next use must call :meth:`setup` again)."""
        self._model = None

    @property
    def is_setup(self) -> bool:
        """Whether :meth:`setup` has been called since the last :meth:`reset`."""
        return self._model is not None

    @staticmethod
    def _result(x, flag, info, *, check_finite: bool) -> SolverResult:
        status, message = resolve_status("daqp", flag)
        iters = int(info.get("iterations", 0)) if isinstance(info, dict) else 0
        z = np.asarray(x, dtype=float)
        if check_finite and status.ok and not np.isfinite(z).all():
            status, message = SolveStatus.NUMERICAL_FAILURE, f"{message}, non-finite solution"
        return SolverResult(status, message, iters, z if status.ok else None)


class DAQPLowLevel:
    """DAQP's C interface on one persistent workspace, through ctypes (the linear MPC's path).

    The Python ``daqp.Model.update`` re-forms the whole LDP (bound checks, normalization,
    the unconstrained candidate) at every call: about twice the solve itself on the Table I
    MPC. When only the cost vector and the bounds change, the LDP needs exactly
    ``v = R⁻ᵀ f`` and ``d = b + M v``, which are DAQP's own ``daqp_update_v`` and
    ``daqp_update_d``: this class calls those two and ``daqp_solve`` on arrays bound once,
    so a step allocates nothing and the working set of the last solve is the hot start.

    The structs are those of DAQP 0.11 (``types.h``, ``api.h``); :func:`low_level_available`
    accepts only that series, and :meth:`setup` checks the layout it reads back (dimensions
    and settings where the struct puts them) before the first use; any mismatch raises
    :class:`LowLevelUnavailable` and the caller keeps the ``daqp.Model`` path.

    Parameters
    ----------
    H : (n, n) array
        Positive definite cost matrix (copied).
    f : (n,) array
        Cost vector, bound: the caller rewrites it in place before :meth:`resolve`.
    A : (r, n) array
        General constraint rows (copied).
    bupper, blower : (n + r,) arrays
        Bounds, bound like ``f`` (DAQP's ``±1e30`` for none).
    max_iterations : int or None
        DAQP ``iter_limit``; its default (1000) when None.
    """

    #: Offsets in DAQPWorkspace of DAQP 0.11 on x86-64 (``offsetof`` against its types.h):
    #: n, m, ms (int), dupper, dlower, v (pointers), reuse_ind (int), settings (pointer).
    _OFF_N, _OFF_M, _OFF_MS, _OFF_DU, _OFF_DL = 8, 12, 16, 32, 40
    _OFF_V, _OFF_REUSE, _OFF_SETTINGS = 56, 168, 224
    _WORKSPACE_BYTES = 4096  # sizeof(DAQPWorkspace) is 328 in 0.11; zeroed spare room

    def __init__(self, H, f, A, bupper, blower, max_iterations=None):
        import ctypes as C

        import daqp

        self._C = C
        lib = C.CDLL(daqp.__file__)
        self._lib = lib
        dp = C.POINTER(C.c_double)

        class Problem(C.Structure):
            _fields_ = [("n", C.c_int), ("m", C.c_int), ("ms", C.c_int), ("H", dp), ("f", dp), ("A", dp),
                        ("bupper", dp), ("blower", dp), ("sense", C.POINTER(C.c_int)),
                        ("break_points", C.POINTER(C.c_int)), ("nh", C.c_int), ("problem_type", C.c_int)]

        class Settings(C.Structure):
            _fields_ = [("primal_tol", C.c_double), ("dual_tol", C.c_double), ("zero_tol", C.c_double),
                        ("pivot_tol", C.c_double), ("progress_tol", C.c_double), ("cycle_tol", C.c_int),
                        ("iter_limit", C.c_int), ("fval_bound", C.c_double), ("eps_prox", C.c_double),
                        ("eta_prox", C.c_double), ("rho_soft", C.c_double), ("rel_subopt", C.c_double),
                        ("abs_subopt", C.c_double), ("sing_tol", C.c_double), ("refactor_tol", C.c_double),
                        ("time_limit", C.c_double), ("w_soft", C.c_double), ("eq_reduction", C.c_int),
                        ("presolve", C.c_int)]

        class Result(C.Structure):
            _fields_ = [("x", dp), ("lam", dp), ("fval", C.c_double), ("soft_slack", C.c_double),
                        ("exitflag", C.c_int), ("iter", C.c_int), ("nodes", C.c_int),
                        ("solve_time", C.c_double), ("setup_time", C.c_double)]

        n = int(np.shape(H)[0])
        r = int(np.shape(A)[0])
        m = int(np.size(bupper))
        self.n, self.m = n, m
        self._H = np.ascontiguousarray(H, dtype=float).copy()
        self._A = np.ascontiguousarray(A, dtype=float).reshape(r, n).copy()
        for name, a, size in (("f", f, n), ("bupper", bupper, m), ("blower", blower, m)):
            if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous
                    and a.size == size):
                raise LowLevelUnavailable(f"{name} must be a contiguous float64 array of {size}")
        self._f, self._bu, self._bl = f, bupper, blower
        self._sense = np.zeros(m, dtype=np.intc)
        self.x = np.zeros(n)
        self._lam = np.zeros(max(m, 1))

        def ptr(a, t=C.c_double):
            return a.ctypes.data_as(C.POINTER(t))

        self._qp = Problem(n, m, m - r, ptr(self._H), ptr(f), ptr(self._A) if r else None, ptr(bupper),
                           ptr(blower), ptr(self._sense, C.c_int), None, 0, 0)
        self._settings = Settings()
        lib.daqp_default_settings(C.byref(self._settings))
        if max_iterations is not None:
            self._settings.iter_limit = int(max_iterations)
        self._work = C.create_string_buffer(self._WORKSPACE_BYTES)
        waddr = C.addressof(self._work)
        C.c_void_p.from_address(waddr + self._OFF_SETTINGS).value = C.addressof(self._settings)
        self._res = Result(ptr(self.x), ptr(self._lam), 0.0, 0.0, 0, 0, 0, 0.0, 0.0)
        t = C.c_double(0.0)
        lib.setup_daqp.restype = C.c_int
        flag = lib.setup_daqp(C.byref(self._qp), self._work, C.byref(t))
        self._live = flag >= 0
        dims = tuple(C.c_int.from_address(waddr + o).value for o in (self._OFF_N, self._OFF_M, self._OFF_MS))
        own = C.c_void_p.from_address(waddr + self._OFF_SETTINGS).value
        if flag < 0 or dims != (n, m, m - r) or own != C.addressof(self._settings):
            self.close()
            raise LowLevelUnavailable(f"DAQP workspace layout not as expected (setup flag {flag}, "
                                      f"dimensions {dims} for {(n, m, m - r)})")
        self._update_v = lib.daqp_update_v
        self._update_v.restype = None
        self._update_v.argtypes = [C.c_void_p, C.c_void_p]
        self._update_d = lib.daqp_update_d
        self._update_d.restype = C.c_int
        self._update_d.argtypes = [C.c_void_p, C.c_void_p, C.c_void_p]
        self._solve = lib.daqp_solve
        self._solve.restype = None
        self._solve.argtypes = [C.c_void_p, C.c_void_p]
        self._args_v = (f.ctypes.data, waddr)
        self._args_d = (waddr, bupper.ctypes.data, blower.ctypes.data)
        self._args_s = (C.addressof(self._res), waddr)

        def view(off, size):
            addr = C.c_void_p.from_address(waddr + off).value
            if not addr:
                raise LowLevelUnavailable("DAQP workspace without LDP arrays")
            return np.ctypeslib.as_array((C.c_double * size).from_address(addr))

        self._v, self._du, self._dl = view(self._OFF_V, n), view(self._OFF_DU, m), view(self._OFF_DL, m)
        self._reuse = C.c_int.from_address(waddr + self._OFF_REUSE)
        self._affine = None

    # ---- the LDP's right-hand side as an affine function of a parameter p
    def set_affine(self, f_lin, bu_lin, bl_lin) -> None:
        """Declare ``f``, ``bupper``, ``blower`` affine in a parameter ``p``: the bound arrays
        hold the values at ``p = 0`` and ``f_lin (n, k)``, ``bu_lin``, ``bl_lin (m, k)`` the
        derivatives. DAQP's ``v`` and ``d`` are then affine in ``p`` too, and
        :meth:`resolve_affine` forms them with three small matrix-vector products instead
        of DAQP's O(n·m) updates.

        The derivatives of ``v`` and ``d`` are taken as differences of DAQP's own updates
        at ``p = 0`` and ``p = e_j``: both are real data points (never a derivative fed in
        as if it were a bound, which DAQP's ``update_d`` would judge as infeasible or as an
        equality), so ``bu_lin`` and ``bl_lin`` must be equal wherever both bounds of a
        row are finite (the gap ``bupper − blower`` does not depend on ``p``). Entries
        whose value at ``p = 0`` is infinite stay infinite.

        Parameters
        ----------
        f_lin : (n, k) array
            Derivative of the cost vector.
        bu_lin, bl_lin : (m, k) arrays
            Derivatives of the bounds (finite).
        """
        k = f_lin.shape[1]
        both = np.isfinite(self._bu) & np.isfinite(self._bl)
        if not np.array_equal(bu_lin[both], bl_lin[both]):
            raise LowLevelUnavailable("set_affine: a two-sided row's bounds move apart with p")
        f0, bu0, bl0 = self._f.copy(), self._bu.copy(), self._bl.copy()
        V = np.zeros((self.n, k + 1))
        DU = np.zeros((self.m, k + 1))
        DL = np.zeros((self.m, k + 1))
        self._affine = (V, DU, DL, np.zeros(k + 1))
        self.set_base()
        v0, du0, dl0 = V[:, -1].copy(), DU[:, -1].copy(), DL[:, -1].copy()
        fin_u, fin_l = np.isfinite(du0), np.isfinite(dl0)
        try:
            for j in range(k):
                self._f[:] = f0 + f_lin[:, j]
                self._bu[:] = bu0 + bu_lin[:, j]
                self._bl[:] = bl0 + bl_lin[:, j]
                self._update_v(*self._args_v)
                self._update_d(*self._args_d)
                V[:, j] = self._v - v0
                DU[fin_u, j] = self._du[fin_u] - du0[fin_u]
                DL[fin_l, j] = self._dl[fin_l] - dl0[fin_l]
        finally:
            self._f[:], self._bu[:], self._bl[:] = f0, bu0, bl0
        self._update_v(*self._args_v)
        self._update_d(*self._args_d)

    def set_base(self) -> None:
        """Take ``v`` and ``d`` at ``p = 0`` from the bound arrays (after a target change)."""
        V, DU, DL, _ = self._affine
        self._update_v(*self._args_v)
        self._update_d(*self._args_d)
        V[:, -1], DU[:, -1], DL[:, -1] = self._v, self._du, self._dl

    def resolve_affine(self, p):
        """Solve at parameter ``p`` (``(k,)``) from the affine ``v`` and ``d``; as :meth:`resolve`.

        Parameters
        ----------
        p : (k,) array
            The parameter (the MPC's scaled initial state).
        """
        V, DU, DL, pa = self._affine
        pa[:-1] = p
        pa[-1] = 1.0
        np.dot(V, pa, out=self._v)
        np.dot(DU, pa, out=self._du)  # infinite bounds stay infinite (inf·1 + 0·p)
        np.dot(DL, pa, out=self._dl)
        self._reuse.value = 0  # the right-hand side changed: no reuse of the last factor solves
        self._solve(*self._args_s)
        res = self._res
        return self.x, res.exitflag, res.iter

    def check_affine(self, p) -> float:
        """Largest difference (relative to each array's largest finite entry) between the
        affine ``v``, ``d`` at ``p`` and DAQP's own update of the bound arrays, which must
        hold the data at ``p``; ``inf`` when their infinite entries differ.

        Parameters
        ----------
        p : (k,) array
            The parameter the bound arrays were written for.
        """
        V, DU, DL, pa = self._affine
        pa[:-1] = p
        pa[-1] = 1.0
        mine = [V @ pa, DU @ pa, DL @ pa]
        self._update_v(*self._args_v)
        self._update_d(*self._args_d)
        worst = 0.0
        for a, b in zip(mine, (self._v, self._du, self._dl), strict=True):
            fin = np.isfinite(b)
            if not np.array_equal(fin, np.isfinite(a)):
                return np.inf
            if fin.any():
                scale = max(1.0, float(np.abs(b[fin]).max()))
                worst = max(worst, float(np.abs(a[fin] - b[fin]).max()) / scale)
        return worst

    def resolve(self):
        """Form ``v`` and ``d`` from the bound ``f`` and bounds, solve; ``(x, flag, iterations)``
        (``x`` is the bound solution array: copy it to keep it)."""
        self._update_v(*self._args_v)
        self._update_d(*self._args_d)
        self._solve(*self._args_s)
        res = self._res
        return self.x, res.exitflag, res.iter

    def close(self) -> None:
        """Free DAQP's allocations (the settings are ours: detached first)."""
        if getattr(self, "_work", None) is None:
            return
        C = self._C
        waddr = C.addressof(self._work)
        C.c_void_p.from_address(waddr + self._OFF_SETTINGS).value = None
        if getattr(self, "_live", False):
            self._lib.free_daqp_workspace(self._work)
            self._lib.free_daqp_ldp(self._work)
        self._live = False
        self._work = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


class LowLevelUnavailable(RuntimeError):
    """DAQP's C interface cannot be used here (another DAQP series, or a layout check failed)."""


def low_level_available() -> tuple[bool, str]:
    """Whether :class:`DAQPLowLevel` may be used: DAQP 0.11.x (the struct layout it knows)."""
    try:
        from importlib.metadata import version

        v = version("daqp")
    except Exception as e:  # noqa: BLE001
        return False, f"daqp version unknown ({e})"
    if not v.startswith("0.11."):
        return False, f"daqp {v}: the C structs are those of 0.11.x"
    return True, ""


class _ScaledProblem:
    """Condensed and sparse data of the scaled MPC QP (built once)."""

    def __init__(self, A, B, Q, R, P, G, c_lo, c_hi, N, rho, rho2, hard):
        n, m = B.shape
        r = G.shape[0]
        self.n, self.m, self.r, self.N = n, m, r, N
        self.A, self.B, self.Q, self.R, self.P, self.G = A, B, Q, R, P, G
        self.c_lo, self.c_hi = c_lo, c_hi
        self.rho, self.rho2, self.hard = rho, rho2, hard
        self.has_lo = np.isfinite(c_lo)
        self.has_hi = np.isfinite(c_hi)
        # prediction ξ_{1..N} = Φ ξ_0 + Γ ν
        Phi = np.zeros((N * n, n))
        Gam = np.zeros((N * n, N * m))
        Ak = np.eye(n)
        AkB = [B]
        for k in range(N):
            Ak = A @ Ak
            Phi[k * n:(k + 1) * n] = Ak
            if k > 0:
                AkB.append(A @ AkB[-1])
        for k in range(N):
            for j in range(k + 1):
                Gam[k * n:(k + 1) * n, j * m:(j + 1) * m] = AkB[k - j]
        self.Phi, self.Gam = Phi, Gam
        Qbar = np.kron(np.eye(N), Q)
        Qbar[-n:, -n:] = P
        Rbar = np.kron(np.eye(N), R)
        QG = Qbar @ Gam
        Hu = 2.0 * (Gam.T @ QG + Rbar)
        self.Hu = 0.5 * (Hu + Hu.T)
        self.F = 2.0 * QG.T @ Phi  # f_u = F ξ_0
        Gbar = np.kron(np.eye(N), G) if r else np.zeros((0, N * n))
        self.GG = Gbar @ Gam  # soft rows on ν
        self.GP = Gbar @ Phi  # ... and on ξ_0
        self.Qbar, self.Rbar, self.Gbar = Qbar, Rbar, Gbar


def _shift(v, block, n_blocks, tail=None):
    """Shift a stacked vector of ``n_blocks`` blocks of size ``block`` one block forward."""
    out = np.empty_like(v)
    out[: (n_blocks - 1) * block] = v[block:n_blocks * block]
    out[(n_blocks - 1) * block:n_blocks * block] = (
        v[(n_blocks - 1) * block:n_blocks * block] if tail is None else tail
    )
    return out


class DAQPBackend:
    """Dense active-set solve of the condensed (inputs and slacks only) QP with DAQP."""

    name = "daqp"

    def __init__(self, prob: _ScaledProblem, max_iterations: int):
        self.p = prob
        N, m, r = prob.N, prob.m, prob.r
        nu = N * m
        self.nu = nu
        soft = (not prob.hard) and r > 0
        self.ns = N * r if soft else 0
        nv = nu + self.ns
        H = np.zeros((nv, nv))
        H[:nu, :nu] = prob.Hu
        if self.ns:
            H[nu:, nu:] = 2.0 * prob.rho2 * np.eye(self.ns)
        self.f = np.zeros(nv)
        self.f[nu:] = prob.rho
        lo_rows = np.tile(prob.has_lo, N)
        hi_rows = np.tile(prob.has_hi, N)
        if soft:
            # one-sided rows: G ν + s ≥ lo (lower) and G ν − s ≤ hi (upper)
            Il = np.eye(self.ns)
            A_lo = np.hstack([prob.GG, Il])[lo_rows]
            A_hi = np.hstack([prob.GG, -Il])[hi_rows]
            self.Arows = np.vstack([A_lo, A_hi])
            self.sel_lo, self.sel_hi = lo_rows, hi_rows
        else:
            keep = lo_rows | hi_rows
            self.Arows = prob.GG[keep]
            self.sel = keep
        self.n_general = self.Arows.shape[0]
        self.bu = np.full(nv + self.n_general, np.inf)
        self.bl = np.full(nv + self.n_general, -np.inf)
        if self.ns:
            self.bl[nu:nv] = 0.0
        self.soft = soft
        self.nv = nv
        self._H = H
        self.qp = DAQPSolver(max_iterations)
        self._f_u = self.f[:nu]  # a view: F ξ₀ is written into f in place
        self._shift = np.zeros(prob.GP.shape[0])
        self._low = None
        self._affine_ok = False
        self._base = (None, None, None, None)
        #: Whether to call DAQP through :class:`DAQPLowLevel` where it may be used (False:
        #: always ``daqp.Model``, the path before issue 18, kept for the benchmarks).
        self.use_c_interface = True
        #: How DAQP is called: ``"C interface, affine update"``, ``"C interface"``
        #: (DAQPLowLevel) or ``"daqp.Model"``.
        self.path = "unset"
        #: Why not the C interface ('' when it is used).
        self.path_note = ""

    def _bounds(self, nu_lo, nu_hi, row_lo, row_hi):
        nu, nv = self.nu, self.nv
        self.bl[:nu] = nu_lo
        self.bu[:nu] = nu_hi
        if self.soft:
            nl = int(self.sel_lo.sum())
            self.bl[nv:nv + nl] = row_lo[self.sel_lo]
            self.bu[nv + nl:] = row_hi[self.sel_hi]
        else:
            self.bl[nv:] = row_lo[self.sel]
            self.bu[nv:] = row_hi[self.sel]

    def solve(self, xi0, nu_lo, nu_hi, row_lo, row_hi, K=None) -> SolverResult:
        """Solve from ``xi0``; the solution is the scaled inputs ν (N·m) followed by the
        slacks. ``K`` (the warm-start tail of OSQP) is not used: DAQP hot-starts from its
        previous active set.

        Only what depends on ``xi0`` is recomputed. On the C interface the LDP's ``v`` and
        ``d`` are affine in ``xi0`` (through ``f_u = F ξ₀`` and the shift ``GP ξ₀`` of the
        soft rows' bounds): they are formed by :meth:`DAQPLowLevel.resolve_affine`, and
        their part at ``ξ₀ = 0`` is recomputed only when the target's bounds change. On
        ``daqp.Model`` (:attr:`path` says which is used, :attr:`path_note` why) ``f`` and
        the bounds are written in place and the Model updated.

        Parameters
        ----------
        xi0 : (n,) array
            Scaled initial state relative to the target.
        nu_lo, nu_hi : (N·m,) arrays
            Bounds of the scaled inputs.
        row_lo, row_hi : (N·r,) arrays
            Bounds of the state rows at ``ξ₀ = 0``.
        K : array, optional
            Unused (OSQP's warm-start tail).
        """
        if self._low is None and not self.qp.is_setup:
            self._data_at(xi0, nu_lo, nu_hi, row_lo, row_hi)
            self._first_setup(xi0, (nu_lo, nu_hi, row_lo, row_hi))
            return self._first_result
        if self._low is not None:
            if self._affine_ok:
                base = self._base
                if not (nu_lo is base[0] and nu_hi is base[1] and row_lo is base[2] and row_hi is base[3]):
                    self._set_base(nu_lo, nu_hi, row_lo, row_hi)
                x, flag, iters = self._low.resolve_affine(xi0)
            else:
                self._data_at(xi0, nu_lo, nu_hi, row_lo, row_hi)
                x, flag, iters = self._low.resolve()
            return DAQPSolver._result(x.copy(), flag, {"iterations": iters}, check_finite=False)
        self._data_at(xi0, nu_lo, nu_hi, row_lo, row_hi)
        self.qp.update(self.f, self.bu, self.bl)
        return self.qp.resolve()

    def _data_at(self, xi0, nu_lo, nu_hi, row_lo, row_hi) -> None:
        """Write ``f`` and the bounds of the QP at ``xi0`` into the bound arrays."""
        np.dot(self.p.F, xi0, out=self._f_u)
        if self.n_general:
            np.dot(self.p.GP, xi0, out=self._shift)
            row_lo = row_lo - self._shift
            row_hi = row_hi - self._shift
        self._bounds(nu_lo, nu_hi, row_lo, row_hi)

    def _set_base(self, nu_lo, nu_hi, row_lo, row_hi) -> None:
        """The affine part at ``ξ₀ = 0`` for new target bounds."""
        self._f_u[:] = 0.0
        self._bounds(nu_lo, nu_hi, row_lo, row_hi)
        self._low.set_base()
        self._base = (nu_lo, nu_hi, row_lo, row_hi)

    def _affine_derivatives(self):
        """d f / d ξ₀ and d bounds / d ξ₀ of the QP (constant)."""
        n = self.p.F.shape[1]
        f_lin = np.zeros((self.nv, n))
        f_lin[:self.nu] = self.p.F
        b_lin = np.zeros((self.nv + self.n_general, n))
        if self.n_general:
            GP = self.p.GP
            if self.soft:
                b_lin[self.nv:] = -np.vstack([GP[self.sel_lo], GP[self.sel_hi]])
            else:
                b_lin[self.nv:] = -GP[self.sel]
        return f_lin, b_lin

    def _first_setup(self, xi0, bounds) -> None:
        """Set up DAQP; use the C interface when it gives the Model's solution of this QP,
        and its affine form when that reproduces DAQP's own update at ``xi0``."""
        self.qp.setup(self._H, self.f, self.Arows, self.bu, self.bl)
        ref = self.qp.resolve()
        self._first_result = ref
        self._affine_ok = False
        ok, why = low_level_available()
        if ok and not self.use_c_interface:
            ok, why = False, "use_c_interface is False"
        if not ok:
            self.path, self.path_note = "daqp.Model", why
            return
        try:
            low = DAQPLowLevel(self._H, self.f, self.Arows, self.bu, self.bl, self.qp.max_iterations)
            x, flag, iters = low.resolve()
        except (LowLevelUnavailable, OSError, AttributeError) as e:
            self.path, self.path_note = "daqp.Model", str(e)
            return
        mine = DAQPSolver._result(x, flag, {}, check_finite=True)
        # the same status, and where solved the same solution: both run DAQP's one solver
        # on the same data (round-off of the LDP's forming only)
        same = mine.status is ref.status and (
            not ref.status.ok or np.allclose(x, ref.solution, rtol=1e-9, atol=1e-9))
        if not same:
            low.close()
            self.path, self.path_note = "daqp.Model", (
                f"the C interface disagreed with daqp.Model on the first QP ({mine.status.value} "
                f"against {ref.status.value})")
            return
        self._low = low
        self.path, self.path_note = "C interface", ""
        try:
            f_lin, b_lin = self._affine_derivatives()
            self._set_base_arrays(bounds)
            low.set_affine(f_lin, b_lin, b_lin)
            self._base = bounds
            self._data_at(xi0, *bounds)
            # v and d are linear in the data: round-off of O(n) sums, relative to their size
            err = low.check_affine(xi0)
        except LowLevelUnavailable as e:
            err, self.path_note = np.inf, str(e)
        self._affine_ok = bool(err <= 1e-10)
        if self._affine_ok:
            self.path = "C interface, affine update"
        elif not self.path_note:
            self.path_note = f"affine update differs from DAQP's own by {err:.3g}: full update each step"

    def _set_base_arrays(self, bounds) -> None:
        self._f_u[:] = 0.0
        self._bounds(*bounds)

    def forget(self):
        """Nothing to drop: the active set stays a valid hot start for a new target."""

    def reset(self):
        """Forget the model and its active set (set up again at the next solve)."""
        self.qp.reset()
        if self._low is not None:
            self._low.close()
        self._low = None
        self._affine_ok = False
        self._base = (None, None, None, None)


class OSQPBackend:
    """OSQP on the sparse (states, inputs and slacks) or the condensed QP, set up once."""

    name = "osqp"

    def __init__(self, prob: _ScaledProblem, max_iterations: int, *, form: str = "sparse",
                 settings: dict | None = None, shift: bool = True):
        import osqp

        self._osqp = osqp
        self.p = prob
        self.form = form
        self.shift = shift
        N, n, m, r = prob.N, prob.n, prob.m, prob.r
        soft = (not prob.hard) and r > 0
        self.soft = soft
        ns = N * r if soft else 0
        self.ns = ns
        lo_rows = np.tile(prob.has_lo, N)
        hi_rows = np.tile(prob.has_hi, N)
        self.sel_lo, self.sel_hi = lo_rows, hi_rows
        if soft:
            nrow_soft = int(lo_rows.sum() + hi_rows.sum())
        else:
            self.sel = lo_rows | hi_rows
            nrow_soft = int(self.sel.sum())
        self.nrow_soft = nrow_soft
        nu = N * m
        self.nu = nu
        if form == "sparse":
            nx = N * n
            self.nx = nx
            nz = nx + nu + ns
            Pm = sp.block_diag([sp.kron(sp.eye(N - 1), prob.Q), prob.P, sp.kron(sp.eye(N), prob.R),
                                sp.eye(ns) * prob.rho2] if ns else
                               [sp.kron(sp.eye(N - 1), prob.Q), prob.P, sp.kron(sp.eye(N), prob.R)],
                               format="csc") * 2.0
            q = np.zeros(nz)
            q[nx + nu:] = prob.rho
            # dynamics: ξ_{k+1} − Â ξ_k − B̂ ν_k = 0 (k ≥ 1);  ξ_1 − B̂ ν_0 = Â ξ_0
            Ax = sp.eye(nx) - sp.kron(sp.eye(N, k=-1), prob.A)
            Bu = sp.kron(sp.eye(N), prob.B)
            Aeq = sp.hstack([Ax, -Bu, sp.csc_matrix((nx, ns))])
            Ain = sp.hstack([sp.csc_matrix((nu, nx)), sp.eye(nu), sp.csc_matrix((nu, ns))])
            Gb = sp.csc_matrix(prob.Gbar)
            blocks = [Aeq, Ain]
            if soft:
                Is = sp.eye(ns, format="csc")
                blocks.append(sp.hstack([Gb[lo_rows], sp.csc_matrix((int(lo_rows.sum()), nu)), Is[lo_rows]]))
                blocks.append(sp.hstack([Gb[hi_rows], sp.csc_matrix((int(hi_rows.sum()), nu)), -Is[hi_rows]]))
                blocks.append(sp.hstack([sp.csc_matrix((ns, nx + nu)), Is]))
            elif nrow_soft:
                blocks.append(sp.hstack([Gb[self.sel], sp.csc_matrix((nrow_soft, nu))]))
            Acon = sp.vstack(blocks, format="csc")
            self.i_eq, self.i_in = 0, nx
            self.i_soft = nx + nu
        elif form == "condensed":
            self.nx = 0
            nz = nu + ns
            H = np.zeros((nz, nz))
            H[:nu, :nu] = prob.Hu
            if ns:
                H[nu:, nu:] = 2.0 * prob.rho2 * np.eye(ns)
            Pm = sp.csc_matrix(np.triu(H))
            q = np.zeros(nz)
            q[nu:] = prob.rho
            blocks = [sp.hstack([sp.eye(nu), sp.csc_matrix((nu, ns))])]
            if soft:
                Is = np.eye(ns)
                blocks.append(sp.csc_matrix(np.hstack([prob.GG, Is])[lo_rows]))
                blocks.append(sp.csc_matrix(np.hstack([prob.GG, -Is])[hi_rows]))
                blocks.append(sp.hstack([sp.csc_matrix((ns, nu)), sp.eye(ns)]))
            elif nrow_soft:
                blocks.append(sp.csc_matrix(prob.GG[self.sel]))
            Acon = sp.vstack(blocks, format="csc")
            self.i_eq = None
            self.i_in = 0
            self.i_soft = nu
        else:
            raise ValueError(f"form = {form!r} must be 'sparse' or 'condensed'")
        self.nz = nz
        self.q = q
        # soft-row dual blocks per stage: lower rows, upper rows, slack >= 0 (soft) or the
        # hard rows
        if soft:
            self._soft_blocks = (int(prob.has_lo.sum()), int(prob.has_hi.sum()), r)
        else:
            self._soft_blocks = (int((prob.has_lo | prob.has_hi).sum()),)
        self.l = np.full(Acon.shape[0], -np.inf)
        self.u = np.full(Acon.shape[0], np.inf)
        if soft:
            self.l[self.i_soft + nrow_soft:] = 0.0
        if form == "sparse":
            self.l[:self.nx] = 0.0
            self.u[:self.nx] = 0.0
        opts = dict(OSQP_SETTINGS if settings is None else settings)
        opts["max_iter"] = int(max_iterations)
        self._P, self._A, self._opts = Pm, Acon, opts
        self.nrows = Acon.shape[0]
        self.reset()

    def forget(self):
        """Drop the stored solution (the target moved: the shifted guess is stale)."""
        self._z = None
        self._y = None

    def reset(self):
        self.solver = self._osqp.OSQP()
        self.solver.setup(self._P, self.q, self._A, self.l, self.u, **self._opts)
        self._z = None
        self._y = None

    def _fill(self, xi0, nu_lo, nu_hi, row_lo, row_hi):
        p = self.p
        if self.form == "sparse":
            b0 = p.A @ xi0
            self.l[:p.n] = b0
            self.u[:p.n] = b0
            off_lo, off_hi = row_lo, row_hi
        else:
            self.q[:self.nu] = p.F @ xi0
            if self.nrow_soft:
                shift = p.GP @ xi0
                off_lo, off_hi = row_lo - shift, row_hi - shift
            else:
                off_lo, off_hi = row_lo, row_hi
        self.l[self.i_in:self.i_in + self.nu] = nu_lo
        self.u[self.i_in:self.i_in + self.nu] = nu_hi
        i = self.i_soft
        if self.soft:
            nl = int(self.sel_lo.sum())
            self.l[i:i + nl] = off_lo[self.sel_lo]
            nh = int(self.sel_hi.sum())
            self.u[i + nl:i + nl + nh] = off_hi[self.sel_hi]
        elif self.nrow_soft:
            self.l[i:i + self.nrow_soft] = off_lo[self.sel]
            self.u[i:i + self.nrow_soft] = off_hi[self.sel]

    def _warm(self, K):
        """Primal and dual warm start shifted one stage (tail from the LQR law)."""
        z, y = self._z, self._y
        p = self.p
        N, n, m, r = p.N, p.n, p.m, p.r
        zs = np.empty_like(z)
        ys = np.empty_like(y)
        nu = self.nu
        if self.form == "sparse":
            nx = self.nx
            xi = z[:nx]
            xN = xi[-n:]
            u_tail = -K @ xN
            zs[:nx] = _shift(xi, n, N, p.A @ xN + p.B @ u_tail)
            zs[nx:nx + nu] = _shift(z[nx:nx + nu], m, N, u_tail)
            if self.ns:
                zs[nx + nu:] = _shift(z[nx + nu:], r, N)
            ys[:nx] = _shift(y[:nx], n, N)
        else:
            nx = 0
            zs[:nu] = _shift(z[:nu], m, N)
            if self.ns:
                zs[nu:] = _shift(z[nu:], r, N)
        i = self.i_in
        ys[i:i + nu] = _shift(y[i:i + nu], m, N)
        i = self.i_soft
        for blk in self._soft_blocks:
            if blk:
                ys[i:i + N * blk] = _shift(y[i:i + N * blk], blk, N)
            i += N * blk
        return zs, ys

    def solve(self, xi0, nu_lo, nu_hi, row_lo, row_hi, K=None) -> SolverResult:
        """Solve from ``xi0``; the solution is the scaled inputs ν (N·m) followed by the
        slacks. ``K`` (scaled LQR gain) completes the last stage of the shifted warm start."""
        self._fill(xi0, nu_lo, nu_hi, row_lo, row_hi)
        if self.form == "sparse":
            self.solver.update(l=self.l, u=self.u)
        else:
            self.solver.update(q=self.q, l=self.l, u=self.u)
        if self.shift and self._z is not None:
            zs, ys = self._warm(K)
            self.solver.warm_start(x=zs, y=ys)
        res = self.solver.solve(raise_error=False)
        status, message = resolve_status("osqp", self._osqp.SolverStatus(res.info.status_val).name)
        if status.ok:
            self._z = np.array(res.x)
            self._y = np.array(res.y)
            nu = self._z[self.nx:]
        else:
            self._z = None
            nu = None
        return SolverResult(status, message, int(res.info.iter), nu)
