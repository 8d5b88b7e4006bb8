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
        previous active set."""
        self.f[:self.nu] = self.p.F @ xi0
        if self.n_general:
            shift = self.p.GP @ xi0
            row_lo = row_lo - shift
            row_hi = row_hi - shift
        self._bounds(nu_lo, nu_hi, row_lo, row_hi)
        if not self.qp.is_setup:
            self.qp.setup(self._H, self.f, self.Arows, self.bu, self.bl)
        else:
            self.qp.update(self.f, self.bu, self.bl)
        return self.qp.resolve()

    def forget(self):
        """Nothing to drop: the active set stays a valid hot start for a new target."""

    def reset(self):
        """Forget the model and its active set (set up again at the next solve)."""
        self.qp.reset()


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
