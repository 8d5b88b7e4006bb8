"""Approach guidance on thrusters: a linear MPC (DAQP) outside the potential well.

Before cooling no image acts, so the chaser's motion relative to the superconductors is a
double integrator in translation and rotation, plus the Clohessy–Wiltshire terms of a
circular orbit when the design has one (the Hill matrices of
:func:`fpcontrol.plant.twobody.hill_matrices`, rotated into the target frame):

    δρ̈ = R_tᵀ C_r R_t δρ + R_tᵀ C_v R_t δρ̇ + R_c F_b / m_c,    δθ̈ = I⁻¹ τ_b

about the cooling pose (deviation states ``[δρ, δρ̇, δθ, δω]`` as everywhere). The MPC
(:class:`~fpcontrol.controllers.mpc.MPCProblem` + DAQP, the condensed inputs-only QP) has
the thrust and torque limits, an **approach cone** (:func:`~fpcontrol.controllers.mpc.
corridor_constraints`: apex behind the cooling pose, axis the docking axis) and a
**glide slope** that is the terminal speed limit at the cooling pose: the closing speed
along the axis must stay below ``v_T + k·d`` at distance ``d`` from the cooling pose, so it
reaches the pose at no more than ``v_T``. Both are soft rows (exact penalty).
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import expm

from ..errors import MPCError
from .base import StepResult
from .mpc import LinearMPC, MPCProblem, StateConstraints, corridor_constraints

__all__ = ["ApproachGuidance", "BatchedApproach", "approach_plant"]


def approach_plant(mass: float, inertia, force_axes, torque_axes, *, mean_motion: float = 0.0,
                   target_rotation=None, chaser_rotation=None):
    """Continuous ``(A, B)`` of the free relative motion about the cooling pose.

    Parameters
    ----------
    mass : float, kg
        Chaser mass.
    inertia : (3, 3) array, kg·m²
        Chaser inertia (body axes).
    force_axes : (3, m) array
        Body-frame force per unit of each input (N per input unit; zero columns for
        inputs that are not forces).
    torque_axes : (3, m) array
        Body-frame torque per unit of each input.
    mean_motion : float, rad/s
        Orbit mean motion (0: free space).
    target_rotation : (3, 3) array, optional
        Target attitude in the LVLH frame (identity by default).
    chaser_rotation : (3, 3) array, optional
        Chaser attitude relative to the target at the cooling pose (identity by default).

    Returns
    -------
    A : (12, 12) array
    B : (12, m) array
    """
    from ..plant.twobody import hill_matrices

    Rt = np.eye(3) if target_rotation is None else np.asarray(target_rotation, dtype=float)
    Rc = np.eye(3) if chaser_rotation is None else np.asarray(chaser_rotation, dtype=float)
    Cr, Cv = hill_matrices(mean_motion)
    A = np.zeros((12, 12))
    A[0:3, 3:6] = np.eye(3)
    A[3:6, 0:3] = Rt.T @ Cr @ Rt
    A[3:6, 3:6] = Rt.T @ Cv @ Rt
    A[6:9, 9:12] = np.eye(3)
    Fa, Ta = np.asarray(force_axes, dtype=float), np.asarray(torque_axes, dtype=float)
    B = np.zeros((12, Fa.shape[1]))
    B[3:6] = Rc @ Fa / float(mass)
    B[9:12] = np.linalg.solve(np.asarray(inertia, dtype=float), Ta)
    return A, B


def _zoh(A, B, T):
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = expm(M * T)
    return E[:n, :n], E[:n, n:]


class ApproachGuidance:
    """The approach MPC: DAQP on the condensed QP, cone and glide slope as soft rows.

    Parameters
    ----------
    A, B : arrays
        Continuous plant (:func:`approach_plant`), deviation from the cooling pose.
    input_limits : (m,) array
        Symmetric limits of the guidance inputs (N, N·m).
    sample_time : float, s
        Guidance sample time.
    horizon : int
        Prediction horizon, samples.
    state_max : (4,) array
        Bryson maxima: position (m), speed (m/s), attitude (rad), rate (rad/s).
    axis : (3,) array
        Docking axis in the superconductors' frame, pointing from the cooling pose out
        toward the approaching chaser.
    cone_half_angle : float, rad
        Approach cone half-angle.
    apex_behind : float, m
        The cone's apex sits this far behind the cooling pose along ``-axis``.
    terminal_speed : float, m/s
        Closing speed allowed at the cooling pose.
    glide_slope : float, 1/s
        Allowed closing speed grows by this per metre of distance from the cooling pose.
    inputs : sequence of str, optional
        Input names.

    Raises
    ------
    MPCError
        Malformed data (shapes, limits, weights).
    """

    accepts_full_state = False

    def __init__(self, A, B, input_limits, *, sample_time: float, horizon: int, state_max,
                 axis, cone_half_angle: float, apex_behind: float, terminal_speed: float,
                 glide_slope: float, inputs=None):
        A, B = np.asarray(A, dtype=float), np.asarray(B, dtype=float)
        if A.shape != (12, 12) or B.shape[0] != 12:
            raise MPCError(f"approach plant must be 12 states, got A {A.shape}, B {B.shape}")
        if not (terminal_speed > 0 and glide_slope > 0):
            raise MPCError("approach terminal_speed and glide_slope must be > 0")
        e = np.asarray(axis, dtype=float)
        e = e / np.linalg.norm(e)
        self.axis = e
        self.sample_time = float(sample_time)
        Ad, Bd = _zoh(A, B, self.sample_time)
        smax = np.asarray(state_max, dtype=float)
        scale = np.repeat(smax, 3)
        Q = np.diag(1.0 / scale**2)
        lim = np.asarray(input_limits, dtype=float)
        R = np.diag(1.0 / lim**2)

        class _Pose:  # the cone is written about the cooling pose (deviation origin)
            position = np.zeros(3)

        cone = corridor_constraints(_Pose, cone_half_angle, e, -apex_behind * e, scale=1e-3)
        # glide slope: closing speed -e·δv <= v_T + k e·δr  <=>  -k e·δr - e·δv <= v_T
        g = np.zeros((1, 12))
        g[0, 0:3] = -glide_slope * e
        g[0, 3:6] = -e
        glide = StateConstraints(g, np.array([-np.inf]), np.array([terminal_speed]),
                                 np.array([1e-4]), ("closing speed (glide slope)",))
        rows = StateConstraints.stack([cone, glide], 12)
        self.problem = MPCProblem(Ad, Bd, Q, R, lim, horizon=int(horizon),
                                  sample_time=self.sample_time, constraints=rows,
                                  inputs=inputs)
        self.mpc = LinearMPC(self.problem, solver="daqp", name="approach")
        self.name = "approach"
        self.input_limits = lim

    def reset(self) -> None:
        """Forget the warm start."""
        self.mpc.reset()

    def step(self, x_dev, reference=None) -> StepResult:
        """One guidance step from the deviation from the cooling pose.

        Parameters
        ----------
        x_dev : (12,) array
            ``[δρ (m), δρ̇ (m/s), δθ (rad), δω (rad/s)]`` from the cooling pose.
        reference : array, optional
            Ignored: the guidance flies to the cooling pose.

        Returns
        -------
        StepResult
            The MPC's (guidance inputs only).
        """
        return self.mpc.step(x_dev)


class BatchedApproach:
    """The approach MPC stepped for a batch of runs: certified active sets, DAQP otherwise.

    Every run's QP is the one :class:`ApproachGuidance` solves (the same matrices, the same
    bounds; only the scaled initial state ``ξ₀`` differs). The QP is strictly convex, so its
    optimum is unique and is certified by the KKT conditions alone: for an active set ``W``
    the solution and the multipliers are affine in ``p = [ξ₀, 1]`` (``z = Z_W p``,
    ``λ = Λ_W p``, from the Schur complement ``C_W H⁻¹ C_Wᵀ``), and ``W`` is optimal at ``p``
    when every constraint holds (within ``primal_tolerance``) and every multiplier has the
    sign of its bound (within ``dual_tolerance``). Each run first tries the active set of
    its own last step, then that of any run certified at this step; where none certifies,
    DAQP solves the QP (:meth:`LinearMPC.step`, with its fallback) and its active set (the
    non-zero multipliers) joins the cache. The input is the certified optimum's first
    sample, as :meth:`LinearMPC.step` forms it from DAQP's.

    Parameters
    ----------
    guidance : ApproachGuidance
        The one-run guidance (its DAQP problem is reused for the uncertified runs).
    primal_tolerance, dual_tolerance : float
        Certification tolerances on the scaled constraints and multipliers (DAQP's own
        defaults are 1e-6 and 1e-12: the certified optimum is at least as accurate).
    max_regions : int
        Active sets kept (oldest dropped first).
    candidates : int
        The most recently found active sets also tried for a run its own last one does
        not certify.
    """

    def __init__(self, guidance: ApproachGuidance, *, primal_tolerance: float = 1e-9,
                 dual_tolerance: float = 1e-9, max_regions: int = 400, candidates: int = 16):
        self.guidance = guidance
        self.mpc = guidance.mpc
        self.tol_p, self.tol_d = float(primal_tolerance), float(dual_tolerance)
        self.max_regions = int(max_regions)
        self.candidates = int(candidates)
        self._ready = False
        self.regions: dict = {}
        self._order: list = []
        self._last: dict = {}
        #: Steps certified from the cache, and steps DAQP solved.
        self.certified = 0
        self.solved = 0

    # ---- set-up: the QP's data as affine functions of p
    def _setup(self):
        mpc, p = self.mpc, self.mpc.problem
        mpc.step(np.zeros(p.n_states))  # sets DAQP up (and picks its path)
        be = mpc._backend
        self._low_ok = getattr(be, "_low", None) is not None
        ss, xh_ss, uh_ss, nu_lo, nu_hi, row_lo, row_hi = mpc._prepare(None)
        self._xh_ss, self._uh_ss = xh_ss, uh_ss
        if self._low_ok:
            H = be._H
            f_lin, b_lin = be._affine_derivatives()
            be._set_base_arrays((nu_lo, nu_hi, row_lo, row_hi))
            f0, bu0, bl0 = be.f.copy(), be.bu.copy(), be.bl.copy()
            nv = be.nv
            Cm = np.vstack([np.eye(nv), be.Arows])
            Hinv = np.linalg.inv(H)
            Hinv = 0.5 * (Hinv + Hinv.T)
            E = Cm @ Hinv
            self._E, self._G = E, E @ Cm.T
            Fm = np.hstack([f_lin, f0[:, None]])
            self._EF = E @ Fm
            self._HF = (Hinv @ Fm)[:p.n_inputs]
            self._Bu = np.hstack([b_lin, bu0[:, None]])
            self._Bl = np.hstack([b_lin, bl0[:, None]])
            self._fin_u, self._fin_l = np.isfinite(bu0), np.isfinite(bl0)
            self._Bu_f = self._Bu[self._fin_u]
            self._Bl_f = self._Bl[self._fin_l]
            self._lam = be._low._lam
        self._ready = True

    def _region(self, key):
        reg = self.regions.get(key)
        if reg is not None:
            return reg
        W = np.frombuffer(key, dtype=np.int64)
        idx, sign = np.abs(W) - 1, np.sign(W)
        m = self.mpc.problem.n_inputs
        BW = np.where((sign > 0)[:, None], self._Bu[idx], self._Bl[idx])
        from scipy.linalg import LinAlgError, cho_factor, cho_solve

        try:  # C_W H⁻¹ C_Wᵀ is positive definite for independent active rows
            Lam = -cho_solve(cho_factor(self._G[np.ix_(idx, idx)]), BW + self._EF[idx])
        except LinAlgError:
            return None
        Cv = -self._EF - self._G[:, idx] @ Lam
        Z1 = -self._HF - self._E[idx][:, :m].T @ Lam
        # the slack of every finite bound at p: hi(p) - c(p) >= 0 and c(p) - lo(p) >= 0
        reg = (self._Bu_f - Cv[self._fin_u], Cv[self._fin_l] - self._Bl_f, Z1, Lam * sign[:, None])
        self.regions[key] = reg
        self._order.append(key)
        if len(self._order) > self.max_regions:
            old = self._order.pop(0)
            self.regions.pop(old, None)
        return reg

    def _certify(self, reg, P):
        """Which columns of ``P (13, k)`` the region certifies, and their inputs (scaled)."""
        Du, Dl, Z1, SL = reg
        ok = np.all(SL @ P >= -self.tol_d, axis=0) if SL.shape[0] else np.ones(P.shape[1], bool)
        ok &= np.all(Du @ P >= -self.tol_p, axis=0)
        ok &= np.all(Dl @ P >= -self.tol_p, axis=0)
        return ok, Z1 @ P

    def _key_of_solution(self):
        lam = self._lam
        act = np.flatnonzero(lam != 0.0)
        return (np.where(lam[act] > 0, act + 1, -(act + 1))).astype(np.int64).tobytes()

    def step(self, runs, x_dev) -> np.ndarray:
        """Guidance inputs of a batch of runs.

        Parameters
        ----------
        runs : (k,) int array
            Run identifiers (each run's last active set is tried first).
        x_dev : (k, 12) array
            Deviations from each run's cooling pose.

        Returns
        -------
        (k, m) array
            The guidance inputs (N, N·m), as :meth:`ApproachGuidance.step` returns them.
        """
        if not self._ready:
            self._setup()
        mpc, p = self.mpc, self.mpc.problem
        X = np.asarray(x_dev, dtype=float)
        k = X.shape[0]
        out = np.zeros((k, p.n_inputs))
        if k == 0:
            return out
        xr = X if X.shape[1] == p.n_states else X[:, p._keep]
        xi = xr / p.state_scale - self._xh_ss
        P = np.vstack([xi.T, np.ones(k)])
        todo = np.ones(k, dtype=bool)
        if self._low_ok:
            tried = [self._last.get(int(r)) for r in runs]
            for key in dict.fromkeys(t for t in tried if t is not None):
                sel = np.flatnonzero(todo & np.array([t == key for t in tried]))
                self._certified(key, sel, P, out, todo, runs)
            for key in list(dict.fromkeys(self._last.get(int(r)) for r in runs[~todo])) + \
                    self._order[::-1][:self.candidates]:
                if not todo.any():
                    break
                self._certified(key, np.flatnonzero(todo), P, out, todo, runs)
        for j in range(k):
            if not todo[j]:
                continue
            res = mpc.step(X[j])
            out[j] = res.u
            todo[j] = False
            self.solved += 1
            if self._low_ok and res.status.ok:
                key = self._key_of_solution()
                self._last[int(runs[j])] = key
                # the active set DAQP found may be optimal for the other runs too
                self._certified(key, np.flatnonzero(todo), P, out, todo, runs)
        return out

    def _certified(self, key, sel, P, out, todo, runs):
        if key is None or sel.size == 0:
            return
        reg = self._region(key)
        if reg is None:
            return
        ok, nu = self._certify(reg, P[:, sel])
        if not ok.any():
            return
        p = self.mpc.problem
        lim = p.input_limits
        u = (nu[:, ok].T + self._uh_ss) * p.input_scale
        good = sel[ok]
        out[good] = np.minimum(np.maximum(u, -lim), lim)
        todo[good] = False
        self.certified += good.size
        for j in good:
            self._last[int(runs[j])] = key
