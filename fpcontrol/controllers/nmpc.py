"""Nonlinear MPC on the full image model (CasADi): multiple shooting, RTI-SQP or IPOPT.

The prediction model is the one image model of :mod:`fpcontrol.plant.interface`, reached through
:func:`fpcontrol.plant.symbolic.dynamics_function` (no physics is written here), integrated by
RK4 with ``integrator_steps`` steps per sample. The problem (:class:`NMPCProblem`: model,
horizon, weights, terminal cost, constraints) is described separately from its solver;
:class:`NonlinearMPC` writes the optimal-control problem once and solves it in one of two
ways (``solver``):

* ``"rti"`` — a real-time iteration (Diehl 2005, Gros et al. 2016): each sample solves one
  sparse QP from the Gauss–Newton linearization of the shooting problem about the previous
  plan shifted by one stage, and takes the full step. The QP matrices come from one named
  ``casadi.Function`` (``fpcontrol_nmpc_stage``, mapped over the horizon); the condensed
  dense QP is solved by DAQP (the wrapper the linear MPC uses) or CasADi's ``qrqp``, both
  exact active-set solvers. After :meth:`NonlinearMPC.reset` the first sample iterates the
  same SQP to convergence from an LQR roll-out.
* ``"ipopt"`` — the same NLP solved to convergence by IPOPT (exact Hessian), warm-started
  from the shifted previous primal and dual solution.

Problem
-------
Decision variables, scaled to unit ranges about the equilibrium ``(x_e, u_e)``: the
13-element states ``x_0..x_N``, the inputs ``u_0..u_{N-1}`` and, unless state constraints
are hard, one slack per soft path constraint and stage. The cost is

.. math::

    ½ Σ_{k=1}^{N-1} e_kᵀ Q e_k + ½ Σ_{k=0}^{N-1} (u_k − u_r)ᵀ R (u_k − u_r)
    + ½ e_Nᵀ P e_N + w_s Σ (s + ½ s²)

with ``e = [δr, δv, δθ, δω]`` the 12-element deviation from the reference in the linear
plant's convention (:mod:`fpcontrol.plant.linearization`): ``δθ = 2 vec(q_r* ⊗ q)/|q|``, the small
body-axis rotation vector of ``q = q_r ⊗ exp(δθ/2)``. ``P`` is the discrete Riccati
matrix of the linear plant at the same sample time unless given
(:func:`~fpcontrol.controllers.riccati.solve_riccati`). ``u_r`` holds the body at
rest at the reference pose (least squares, clipped to the limits).

Constraints: the shooting defects; hard input limits; for every magnet i, superconductor k
and stage ``n_k · (r + R(q) b_i − O_k) ≥ min_gap``; optionally the approach cone
``tan(α) c·d ≥ |d − (c·d) c|`` on the centre of mass ``d = r − apex``. The path
constraints are soft (exact penalty ``slack_weight`` on slacks normalized by the position
scale) unless ``hard_state_constraints``.

Quaternions are scalar last as in :class:`scipy.spatial.transform.Rotation`. The measured
quaternion is normalized and its sign chosen in the hemisphere of the reference (``q`` and
``−q`` are the same attitude); the prediction keeps that sign by continuity.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .._display import Display, displayed
from ..design.control import MPCSettings, NMPCSettings
from ..errors import DesignError, ModelError
from ..plant.backends import CASADI
from ..plant.equilibrium import find_equilibrium
from ..plant.interface import Interface
from ..plant.rotations import compose_rotation_vector, rotation_matrix_components, small_rotation_components
from ..plant.states import LINEAR_STATE_NAMES
from ..plant.symbolic import dynamics_function
from ._qp import DAQPSolver
from .base import StepResult
from .riccati import solve_riccati
from .status import SolverResult, SolveStatus, resolve_status
from .weights import DEFAULT_BRYSON_STATE_MAX, Weights, weight_matrices

__all__ = [
    "NMPCProblem",
    "NonlinearMPC",
    "build_nmpc",
    "deviation_function",
    "gap_function",
    "rk4_function",
    "QP_SOLVERS",
    "SOLVERS",
]

#: C compiler used by ``[control.nmpc] jit = true`` (CasADi's "shell" JIT back end).
_JIT_COMPILER = "gcc"

#: Dense QP solvers of the real-time iteration: DAQP (its Python package, the wrapper shared
#: with the linear MPC) or CasADi's qrqp.
QP_SOLVERS = ("daqp", "qrqp")
#: Solvers of the optimal-control problem.
SOLVERS = ("rti", "ipopt")

_N_X = 13
_N_E = 12


# ---------------------------------------------------------------------------- CasADi pieces
def deviation_function():
    """``casadi.Function('fpcontrol_deviation', [x (13), x_ref (13)], [e (12)])``.

    ``e = [r − r_r (m), v − v_r (m/s), δθ (rad), ω − ω_r (rad/s)]`` with
    ``δθ = 2 vec(q_r* ⊗ q) / (|q| |q_r|)``: the body-axis rotation vector of
    ``q = q_r ⊗ exp(δθ/2)`` to first order (the convention of :mod:`fpcontrol.plant.linearization`),
    exact in direction and equal to ``2 sin(|δθ|/2)`` in size. It assumes ``q`` and ``q_r``
    in the same hemisphere (``q · q_r ≥ 0``).
    """
    import casadi as ca

    x = ca.SX.sym("x", _N_X)
    xr = ca.SX.sym("x_ref", _N_X)
    q = [x[6 + i] for i in range(4)]
    qr = [xr[6 + i] for i in range(4)]
    dth = small_rotation_components(q, qr, CASADI)
    e = ca.vertcat(x[0:6] - xr[0:6], *dth, x[10:13] - xr[10:13])
    return ca.Function("fpcontrol_deviation", [x, xr], [e], ["x", "x_ref"], ["e"])


def gap_function(interface: Interface):
    """``casadi.Function('fpcontrol_gaps', [x (13)], [gaps (M·K)])``, m.

    Signed distance of every magnet to every superconductor plane, ordered magnet-major
    (``i * K + k``) like ``Interface.gaps(...).ravel()``; positive in front of the surface.
    Geometry only: ``n_k · (r + R(q) b_i − O_k)``, with the model's own rotation matrix.

    Parameters
    ----------
    interface : Interface
        Magnet positions (body frame) and superconductor planes.
    """
    import casadi as ca

    x = ca.SX.sym("x", _N_X)
    R = rotation_matrix_components(tuple(x[6 + i] for i in range(4)))
    out = []
    for mag in interface.magnets:
        b = [float(c) for c in mag.position]
        p = [x[c] + R[c][0] * b[0] + R[c][1] * b[1] + R[c][2] * b[2] for c in range(3)]
        for sc in interface.superconductors:
            n = [float(c) for c in sc.normal]
            o = [float(c) for c in sc.point]
            out.append(sum(n[c] * (p[c] - o[c]) for c in range(3)))
    return ca.Function("fpcontrol_gaps", [x], [ca.vertcat(*out)], ["x"], ["gaps"])


def rk4_function(interface: Interface, sample_time: float, steps: int = 1):
    """``casadi.Function('fpcontrol_rk4', [x (13), u], [x_next (13)])``: ZOH over one sample.

    Classical fourth-order Runge–Kutta with ``steps`` equal steps on
    :func:`fpcontrol.plant.symbolic.dynamics_function`.

    Parameters
    ----------
    interface : Interface
        The model integrated.
    sample_time : float, s
        The ZOH interval.
    steps : int
        RK4 steps per interval.
    """
    import casadi as ca

    f = dynamics_function(interface)
    x = ca.SX.sym("x", _N_X)
    u = ca.SX.sym("u", interface.n_inputs)
    h = float(sample_time) / int(steps)
    xk = x
    for _ in range(int(steps)):
        k1 = f(xk, u)
        k2 = f(xk + 0.5 * h * k1, u)
        k3 = f(xk + 0.5 * h * k2, u)
        k4 = f(xk + h * k3, u)
        xk = xk + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return ca.Function("fpcontrol_rk4", [x, u], [xk], ["x", "u"], ["x_next"])


# ---------------------------------------------------------------------------- helpers
def _sqrt_psd(M: np.ndarray) -> np.ndarray:
    """``L`` with ``LᵀL = M`` for a symmetric positive semi-definite ``M``."""
    M = 0.5 * (M + M.T)
    w, V = np.linalg.eigh(M)
    w = np.clip(w, 0.0, None)
    return np.sqrt(w)[:, None] * V.T


def _full_state_scale(weights: Weights) -> np.ndarray:
    """Characteristic magnitude of each of the 12 linear states (dropped ones by default)."""

    scale = dict(zip(weights.states, weights.state_scale, strict=True))
    return np.array([scale.get(n, DEFAULT_BRYSON_STATE_MAX[n]) for n in LINEAR_STATE_NAMES])


def _embed(weights: Weights, M_kept: np.ndarray) -> np.ndarray:
    """A matrix on the kept states embedded in the 12 linear states (zeros elsewhere)."""

    idx = [LINEAR_STATE_NAMES.index(n) for n in weights.states]
    out = np.zeros((_N_E, _N_E))
    out[np.ix_(idx, idx)] = M_kept
    return out


def _corridor(x, c, tan_a):
    """Approach cone ``tan(α) c·d − |d − (c·d) c|`` (m, ≥ 0 inside) on the centre of mass."""
    import casadi as ca

    axis = ca.DM(np.asarray(c.corridor_axis, dtype=float))
    d = x[0:3] - ca.DM(np.asarray(c.corridor_apex, dtype=float))
    along = ca.dot(axis, d)
    perp = d - along * axis
    # smooth |perp| (1 µm floor) keeps the constraint differentiable on the axis
    return tan_a * along - ca.sqrt(ca.dot(perp, perp) + 1e-12)


class _DenseQP:
    """Dense convex QP ``min ½zᵀHz + gᵀz, Cz ≥ lba, lbz ≤ z ≤ ubz`` of the RTI.

    ``"daqp"``: the DAQP wrapper shared with the linear MPC (one-shot solves: the matrices
    change every sample); ``"qrqp"``: CasADi's qrqp on the same dense QP. Both map their
    native status through their table in :mod:`fpcontrol.controllers.status`.
    """

    def __init__(self, solver: str, n: int, m: int):
        self.n, self.m = n, m
        self.solver = solver
        if solver == "daqp":
            self._daqp = DAQPSolver()
            self.backend = "daqp"
        else:
            import casadi as ca

            self.backend = f"casadi.conic({solver!r})"
            opts = {"error_on_fail": False, "print_iter": False, "print_header": False,
                    "print_info": False}
            self._conic = ca.conic("fpcontrol_nmpc_dense_qp", solver,
                                   {"h": ca.Sparsity.dense(n, n), "a": ca.Sparsity.dense(m, n)}, opts)

    def solve(self, H, g, C, lba, lbz, ubz) -> SolverResult:
        """Solve the QP; the solution is ``z`` (None unless the status is ok)."""
        if self.solver == "daqp":
            big = 1e30  # DAQP's "no bound"
            bu = np.r_[np.minimum(ubz, big), np.full(self.m, big)]
            bl = np.r_[np.maximum(lbz, -big), np.maximum(lba, -big)]
            return self._daqp.solve(H, g, C, bu, bl)
        sol = self._conic(h=H, g=g, a=C, lba=lba, uba=np.full(self.m, np.inf), lbx=lbz, ubx=ubz)
        st = self._conic.stats()
        status, message = resolve_status(self.solver, st.get("return_status"))
        z = np.asarray(sol["x"], dtype=float).ravel()
        if status.ok and not np.all(np.isfinite(z)):
            status, message = SolveStatus.NUMERICAL_FAILURE, f"{message}, non-finite solution"
        return SolverResult(status, message, int(st.get("iter_count", 0) or 0), z if status.ok else None)


@dataclass(frozen=True)
class _Layout:
    """Index bookkeeping of the stage-structured decision vector and constraints.

    ``w = [x_0, u_0, x_1, u_1, ..., x_{N-1}, u_{N-1}, x_N, s]`` with ``s`` the single slack
    (absent when the path constraints are hard or there are none) shared by every soft
    path constraint of every stage: an ℓ∞ exact penalty, one variable however many
    constraints (the QP's active set stays small). ``g`` holds per stage the 13 shooting
    defects then the ``npath`` path constraints of the next state.
    """

    N: int
    nu: int
    ns: int  # 0 or 1
    npath: int  # path constraints per stage

    @property
    def nb(self) -> int:  # width of a stage block of w
        return _N_X + self.nu

    @property
    def nw(self) -> int:
        return self.N * self.nb + _N_X + self.ns

    @property
    def ngb(self) -> int:  # width of a stage block of g
        return _N_X + self.npath

    @property
    def ng(self) -> int:
        return self.N * self.ngb

    def x(self, k) -> slice:
        return slice(k * self.nb, k * self.nb + _N_X)

    def u(self, k) -> slice:
        return slice(k * self.nb + _N_X, k * self.nb + _N_X + self.nu)

    @property
    def s(self) -> slice:
        o = self.N * self.nb + _N_X
        return slice(o, o + self.ns)

    def shift_w(self) -> np.ndarray:
        """Index map: shifted[i] = old[map[i]] (stage k takes stage k+1; the last repeats)."""
        idx = np.arange(self.nw)
        out = idx.copy()
        for k in range(self.N):
            out[self.x(k)] = idx[self.x(k + 1)]
            out[self.u(k)] = idx[self.u(min(k + 1, self.N - 1))]
        return out

    def shift_g(self) -> np.ndarray:
        idx = np.arange(self.ng)
        out = idx.copy()
        for k in range(self.N - 1):
            out[k * self.ngb:(k + 1) * self.ngb] = idx[(k + 1) * self.ngb:(k + 2) * self.ngb]
        return out


# ---------------------------------------------------------------------------- problem
def _count(value, what: str, exc=DesignError) -> int:
    """A positive integer setting, or a one-line error naming it."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or int(value) < 1:
        raise exc(f"{what} = {value!r} must be >= 1")
    return int(value)


@dataclass(frozen=True)
class NMPCProblem:
    """The nonlinear MPC's optimal-control problem, without a solver (module docstring).

    Parameters
    ----------
    interface : Interface
        The prediction model (the one image model) and its input limits.
    equilibrium : Equilibrium
        Pose and inputs the deviations and returned inputs are measured from.
    sample_time : float, s
        Shooting interval.
    weights : Weights
        Q (on the kept linear states, embedded in the 12 deviation states) and R; their
        scales scale the decision variables.
    terminal_weight : (12, 12) array
        ``P`` on the deviation ``e``, symmetric positive semidefinite.
    lqr_gain : (m, 12) array
        Discrete LQR gain of the initial roll-out and the last-resort fallback.
    horizon : int
        Shooting intervals N (≥ 1).
    integrator_steps : int
        RK4 steps per sample (≥ 1).
    constraints : MPCSettings
        The constraint settings shared with the linear MPC: ``min_gap`` (m), approach
        corridor, ``hard_state_constraints``, ``slack_weight``.

    Raises
    ------
    DesignError
        A bad count, sample time or matrix shape, or a terminal weight that is not
        positive semidefinite.
    """

    interface: Interface
    equilibrium: object
    sample_time: float
    weights: Weights
    terminal_weight: np.ndarray
    lqr_gain: np.ndarray
    horizon: int = 20
    integrator_steps: int = 1
    constraints: MPCSettings = field(default_factory=MPCSettings)

    def __post_init__(self):
        if not isinstance(self.interface, Interface):
            raise DesignError(f"NMPCProblem needs an Interface, not {type(self.interface).__name__}")
        if self.interface.n_inputs == 0:
            raise DesignError("the NMPC needs at least one actuator")
        if not isinstance(self.weights, Weights):
            raise DesignError(
                f"weights must be a fpcontrol Weights object, not {type(self.weights).__name__}")
        dt = self.sample_time
        if isinstance(dt, bool) or not isinstance(dt, int | float) or not (np.isfinite(dt) and dt > 0):
            raise DesignError(f"NMPC sample_time = {dt!r} s must be finite and > 0")
        object.__setattr__(self, "sample_time", float(dt))
        object.__setattr__(self, "horizon", _count(self.horizon, "NMPC horizon"))
        object.__setattr__(self, "integrator_steps", _count(self.integrator_steps, "NMPC integrator_steps"))
        P = np.asarray(self.terminal_weight, dtype=float)
        if P.shape != (_N_E, _N_E) or not np.all(np.isfinite(P)):
            raise DesignError(f"terminal_weight must be a finite (12, 12) array, got shape {P.shape}")
        P = 0.5 * (P + P.T)
        if np.min(np.linalg.eigvalsh(P)) < -1e-12 * max(1.0, np.max(np.abs(P))):
            raise DesignError("terminal_weight must be positive semi-definite")
        object.__setattr__(self, "terminal_weight", P)
        K = np.asarray(self.lqr_gain, dtype=float)
        if K.shape != (self.interface.n_inputs, _N_E) or not np.all(np.isfinite(K)):
            raise DesignError(f"lqr_gain must be a finite ({self.interface.n_inputs}, 12) array, "
                              f"got shape {K.shape}")
        object.__setattr__(self, "lqr_gain", K)


# ---------------------------------------------------------------------------- controller
def _from_problem(attr: str, doc: str) -> property:
    return property(lambda self: getattr(self.problem, attr), doc=doc)


@displayed
class NonlinearMPC:
    """Nonlinear MPC of a flux-pinned body on the full image model: an :class:`NMPCProblem`
    solved each sample by the real-time iteration or IPOPT.

    Build it with :func:`build_nmpc` (or from a problem); then call :meth:`reset` and
    :meth:`step` once per sample.

    Parameters
    ----------
    problem : NMPCProblem
        Model, horizon, weights, terminal cost and constraints.
    solver : {"rti", "ipopt"}
        Real-time iteration (one condensed Gauss–Newton QP per sample) or IPOPT to
        convergence.
    max_iterations : int, keyword-only
        SQP iterations of the cold start (RTI) or IPOPT iterations per sample.
    qp_solver : {"daqp", "qrqp"}, keyword-only
        Dense QP solver of the real-time iteration.
    jit : bool, keyword-only
        Compile the RTI stage function to C at the first step (needs a C compiler; falls
        back visibly to the interpreted function).
    name : str, keyword-only
        Controller name.

    Raises
    ------
    DesignError
        ``problem`` is not an :class:`NMPCProblem`, or a bad solver or iteration limit.
    """

    def __init__(self, problem: NMPCProblem, solver: str = "rti", *, max_iterations: int = 50,
                 qp_solver: str = "daqp", jit: bool = False, name: str = "nmpc"):
        if not isinstance(problem, NMPCProblem):
            raise DesignError(f"NonlinearMPC needs an NMPCProblem, not {type(problem).__name__}")
        if solver not in SOLVERS:
            raise DesignError(f"solver = {solver!r} must be 'rti' or 'ipopt'")
        if qp_solver not in QP_SOLVERS:
            raise DesignError(f"qp_solver = {qp_solver!r} must be one of {', '.join(QP_SOLVERS)}")
        self.problem = problem
        self.solver = solver
        self.max_iterations = _count(max_iterations, "NMPC max_iterations")
        self.qp_solver = qp_solver
        self.jit = bool(jit)
        self.name = name
        nu = problem.interface.n_inputs
        self._nu = nu
        self._limits = problem.interface.input_limits
        self._x_e = problem.equilibrium.state
        self._u_e = np.asarray(problem.equilibrium.inputs, dtype=float).reshape(nu)
        self._build()
        self.reset()

    interface = _from_problem("interface", "The prediction model.")
    equilibrium = _from_problem("equilibrium", "The pose deviations and returned inputs are measured from.")
    sample_time = _from_problem("sample_time", "Shooting interval, s.")
    horizon = _from_problem("horizon", "Shooting intervals N.")
    weights = _from_problem("weights", "Q and R (Weights).")
    terminal_weight = _from_problem("terminal_weight", "P on the deviation e, (12, 12).")
    lqr_gain = _from_problem("lqr_gain", "Discrete LQR gain of the roll-out and last-resort fallback.")
    constraints = _from_problem("constraints", "Constraint settings shared with the linear MPC.")

    @property
    def input_names(self) -> tuple[str, ...]:
        """Names of the inputs."""
        return self.problem.interface.input_names

    @property
    def input_limits(self) -> np.ndarray:
        """Hard input limits, input units (``inf`` where none)."""
        return self._limits

    @property
    def settings(self) -> NMPCSettings:
        """The ``[control.nmpc]`` settings this controller realizes."""
        return NMPCSettings(horizon=self.horizon, solver=self.solver,
                            integrator_steps=self.problem.integrator_steps,
                            max_iterations=self.max_iterations, jit=self.jit)

    @property
    def qp_backend(self) -> str:
        """The dense QP solver the real-time iteration uses (``"daqp"``, ``casadi.conic('qrqp')``)."""
        return self._qp_dense.backend

    # ------------------------------------------------------------------ set-up
    def _scales(self):
        xs12 = _full_state_scale(self.weights)
        # state scale: positions and velocities as the linear states; quaternion vector
        # part by half the rotation scale (q ≈ q_e + ½ δθ); its scalar part likewise
        xs = np.r_[xs12[0:6], 0.5 * xs12[6:9], 0.5 * np.min(xs12[6:9]), xs12[9:12]]
        us = np.asarray(self.weights.input_scale, dtype=float).reshape(self._nu)
        return xs, us, float(np.min(xs12[0:3]))

    def _build(self):
        import casadi as ca

        interface, N, nu = self.interface, self.horizon, self._nu
        c = self.constraints
        xs, us, pos_scale = self._scales()
        self._xs, self._us, self._pos_scale = xs, us, pos_scale
        F = rk4_function(interface, self.sample_time, self.problem.integrator_steps)
        dev = deviation_function()
        gaps = gap_function(interface)
        self._F, self._dev, self._gaps = F, dev, gaps
        n_gap = interface.n_magnets * interface.n_superconductors if c.min_gap is not None else 0
        n_cor = 1 if c.corridor_half_angle is not None else 0
        npath = n_gap + n_cor
        ns = 0 if (c.hard_state_constraints or npath == 0) else 1
        L = _Layout(N=N, nu=nu, ns=ns, npath=npath)
        self._layout = L

        # ---- variables: scaled about the equilibrium, x = x_e + xs x̃, u = u_e + us ũ
        w = ca.SX.sym("w", L.nw)
        p = ca.SX.sym("p", _N_X + nu)  # parameters: reference state, reference input
        x_ref, u_ref = p[0:_N_X], p[_N_X:]

        xe, xsd = ca.DM(self._x_e), ca.DM(xs)
        ue, usd = ca.DM(self._u_e), ca.DM(us)

        def X(k):
            return xe + xsd * w[L.x(k)]

        def U(k):
            return ue + usd * w[L.u(k)]

        # ---- objective: least-squares residuals (Gauss–Newton) plus linear slack penalty
        Lq = _sqrt_psd(_embed(self.weights, self.weights.Q))
        Lr = _sqrt_psd(np.asarray(self.weights.R, dtype=float))
        Lp = _sqrt_psd(self.terminal_weight)
        res, lin = [], 0
        for k in range(N):
            if k > 0:
                res.append(ca.mtimes(ca.DM(Lq), dev(X(k), x_ref)))
            res.append(ca.mtimes(ca.DM(Lr), U(k) - u_ref))
        res.append(ca.mtimes(ca.DM(Lp), dev(X(N), x_ref)))
        ws = float(c.slack_weight)
        if ns:
            res.append(np.sqrt(ws) * w[L.s])
            lin = ws * w[L.s][0]
        r = ca.vertcat(*res)
        f = 0.5 * ca.dot(r, r) + lin

        # ---- dynamics (shooting defects, scaled) and path constraints (stages 1..N)
        g, lbg, ubg = [], [], []
        tan_a = None if not n_cor else float(np.tan(c.corridor_half_angle))
        for k in range(N):
            g.append((F(X(k), U(k)) - X(k + 1)) / xsd)
            lbg += [0.0] * _N_X
            ubg += [0.0] * _N_X
            xk1 = X(k + 1)
            path = []
            if n_gap:
                path.append((gaps(xk1) - float(c.min_gap)) / pos_scale)
            if n_cor:
                path.append(_corridor(xk1, c, tan_a) / pos_scale)
            if path:
                pv = ca.vertcat(*path)
                if ns:
                    pv = pv + w[L.s]
                g.append(pv)
                lbg += [0.0] * npath
                ubg += [np.inf] * npath
        g = ca.vertcat(*g)
        self._lbg, self._ubg = np.array(lbg), np.array(ubg)

        # ---- bounds: hard input limits, slacks >= 0; x̃_0 is fixed per step (boundary)
        lbw = np.full(L.nw, -np.inf)
        ubw = np.full(L.nw, np.inf)
        lim = self.input_limits
        for k in range(N):
            lbw[L.u(k)] = (-lim - self._u_e) / us
            ubw[L.u(k)] = (lim - self._u_e) / us
        lbw[L.s] = 0.0
        self._lbw, self._ubw = lbw, ubw
        self._shift_w, self._shift_g = L.shift_w(), L.shift_g()
        self._f_fun = ca.Function("fpcontrol_nmpc_cost", [w, p], [f], ["w", "p"], ["f"])
        self._g_fun = ca.Function("fpcontrol_nmpc_constraints", [w, p], [g], ["w", "p"], ["g"])

        self._nlp_problem = {"x": w, "p": p, "f": f, "g": g}
        self._nlp = None
        if self.solver == "ipopt":
            opts = {
                "print_time": False,
                "ipopt.print_level": 0,
                "ipopt.sb": "yes",
                "ipopt.max_iter": self.max_iterations,
                "ipopt.tol": 1e-8,
                "ipopt.warm_start_init_point": "yes",
                "ipopt.warm_start_bound_push": 1e-9,
                "ipopt.warm_start_mult_bound_push": 1e-9,
                "ipopt.mu_init": 1e-5,
            }
            self._nlp = ca.nlpsol("fpcontrol_nmpc_ipopt", "ipopt", self._nlp_problem, opts)
        # ---- the real-time iteration: one stage's linearization, mapped over the horizon
        xk, xk1 = ca.SX.sym("xk", _N_X), ca.SX.sym("xk1", _N_X)
        uk = ca.SX.sym("uk", nu)
        Xk, Xk1, Uk = xe + xsd * xk, xe + xsd * xk1, ue + usd * uk
        Fs = (F(Xk, Uk) - xe) / xsd  # next state, scaled
        ek1 = dev(Xk1, x_ref)
        path = []
        if n_gap:
            path.append((gaps(Xk1) - float(c.min_gap)) / pos_scale)
        if n_cor:
            path.append(_corridor(Xk1, c, tan_a) / pos_scale)
        pv = ca.vertcat(*path) if path else ca.SX(0, 1)
        stage_def = (
            [xk, uk, xk1, p],
            [ca.densify(ca.jacobian(Fs, xk)), ca.densify(ca.jacobian(Fs, uk)), Fs - xk1,
             ek1, ca.densify(ca.jacobian(ek1, xk1)), pv, ca.densify(ca.jacobian(pv, xk1))],
            ["x", "u", "x_next", "p"], ["A", "B", "defect", "e", "E", "path", "C"],
        )
        stage = ca.Function("fpcontrol_nmpc_stage", *stage_def)
        self._stage = stage.map(N)
        self._stage_def = stage_def  # kept for the optional JIT build (compiled at first use)
        self._stage_jit_state = "pending" if self.jit else "off"
        self._stage_jit_note = ""
        self._Lq, self._Lp = Lq, Lp
        self._Lru = Lr * us[None, :]  # input residual Jacobian in scaled inputs
        self._Huu = self._Lru.T @ self._Lru
        self._Lx = np.stack([Lq] * (N - 1) + [Lp])  # weights of the deviations of x_1..x_N
        self._Lr = Lr
        self._ws = ws
        self._qp_dense = _DenseQP(self.qp_solver, N * nu + ns, N * npath)

    def _compile_stage(self, N: int) -> None:
        """Replace the mapped stage function by a JIT-compiled one (``[control.nmpc] jit``).

        Compiling takes seconds, so it happens at the first step, not at synthesis. Without a
        working C compiler the interpreted function stays, and the reason is recorded in
        :attr:`jit_status` and every step's ``info["jit"]`` instead of failing the step.
        """
        import casadi as ca

        try:
            fast = ca.Function(
                "fpcontrol_nmpc_stage_jit", *self._stage_def,
                {"jit": True, "compiler": "shell", "jit_cleanup": True,
                 "jit_options": {"compiler": _JIT_COMPILER, "flags": ["-O1"], "verbose": False}},
            ).map(N)
            probe = [np.zeros(fast.size_in(i)) for i in range(fast.n_in())]
            fast(*probe)
        except Exception as e:  # casadi raises RuntimeError for a missing or failing compiler
            self._stage_jit_state = "fallback"
            self._stage_jit_note = f"JIT compilation failed, interpreted stage function kept: {e}"[:300]
            return
        self._stage = fast
        self._stage_jit_state = "compiled"

    @property
    def jit_status(self) -> str:
        """``"off"``, ``"pending"`` (compiled at the first step), ``"compiled"`` or ``"fallback"``."""
        return self._stage_jit_state

    # ------------------------------------------------------------------ public
    def reset(self) -> None:
        """Forget the previous plan: the next :meth:`step` starts cold (LQR roll-out)."""
        self._w = None
        self._lam_g = None
        self._lam_w = None
        self._ref_key = None

    @property
    def plan(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The current plan: states ``(N+1, 13)`` and inputs ``(N, m)`` in SI units, or None."""
        if self._w is None:
            return None
        return self._unpack(self._w)

    def step(self, x, reference=None) -> StepResult:
        """Input for the current state.

        Parameters
        ----------
        x : (13,) or (12,) array
            The full nonlinear state ``[r (m), v (m/s), q (xyzw), ω (rad/s, body)]``, or the
            12-element deviation from the equilibrium in the linear plant's order.
        reference : (12,) or (13,) array, optional
            Commanded deviation from the equilibrium (linear state order), or a full
            13-element target state. The equilibrium at rest when None.

        Returns
        -------
        StepResult
            ``u`` is the input deviation from the equilibrium input (input units), clipped
            to the limits. ``status`` is the QP's (RTI) or IPOPT's outcome as a SolveStatus,
            ``message`` its native wording; when it is not ok ``fallback`` is True and ``u``
            is the first input of the shifted previous plan (or the LQR input when there is
            none). ``info`` holds ``u_absolute``, ``u_reference``, ``cold_start``, ``jit``
            and, with soft constraints, ``slack`` (m).

        Raises
        ------
        ModelError
            A state or reference of the wrong size or with non-finite entries.
        SolverStatusError
            The solver returned a status its table does not map.
        """
        t0 = time.perf_counter()
        x_ref = self._reference_state(reference)
        x0 = self._measured_state(x, x_ref)
        u_ref = self._reference_input(x_ref)
        pval = np.r_[x_ref, u_ref]
        L = self._layout
        x0s = (x0 - self._x_e) / self._xs

        # ---- initial guess: shifted previous plan, or an LQR roll-out after reset
        cold = self._w is None
        if cold:
            w = self._rollout(x0, x_ref, u_ref)
            lam_g = np.zeros(L.ng)
            lam_w = np.zeros(L.nw)
        else:
            w = self._w[self._shift_w]
            w[L.x(0)] = x0s
            lam_g = self._lam_g[self._shift_g]
            lam_w = self._lam_w[self._shift_w]
        backup = self._backup_input(x0, x_ref, u_ref)

        # ---- boundary condition: the measured state
        lbw, ubw = self._lbw.copy(), self._ubw.copy()
        lbw[L.x(0)] = x0s
        ubw[L.x(0)] = x0s

        # ---- solve
        if self.solver == "ipopt":
            res = self._solve_ipopt(w, pval, lbw, ubw, lam_g, lam_w)
        else:
            res = self._solve_rti(w, pval, lbw, ubw, self.max_iterations if cold else 1)
        if res.ok:
            w_new = res.solution
            self._w = w_new
            self._lam_g, self._lam_w = res.multipliers
            u_abs = self._clip(self._u_e + self._us * w_new[L.u(0)])
        else:
            u_abs = backup
            # keep the shifted guess as next warm start (a failed iterate is not kept)
            self._w = w
            self._lam_g, self._lam_w = np.zeros(L.ng), np.zeros(L.nw)
        info = {"u_absolute": u_abs, "u_reference": u_ref, "cold_start": cold,
                "jit": self._stage_jit_state}
        if self._stage_jit_note:
            info["jit_note"] = self._stage_jit_note
        if L.ns and self._w is not None:
            info["slack"] = float(self._w[L.s][0]) * self._pos_scale
        return StepResult(u=u_abs - self._u_e, status=res.status, fallback=not res.ok,
                          iterations=res.iterations, solve_time=time.perf_counter() - t0,
                          message=res.message, info=info)

    # ------------------------------------------------------------------ solvers
    def _solve_rti(self, w, pval, lbw, ubw, n_iter):
        """``n_iter`` Gauss–Newton SQP iterations (one for a real-time iteration).

        Each iteration linearizes the shooting problem about ``w`` (one mapped CasADi
        Function), condenses the state increments out (``Δx = G Δu + t`` from the linearized
        defects and the fixed initial state) and solves the dense QP in the input and slack
        increments; then it takes the full step."""
        L = self._layout
        N, nu, ns, npath, nb = L.N, L.nu, L.ns, L.npath, L.nb
        nU = N * nu
        res = SolverResult(SolveStatus.NOT_RUN, "no SQP iteration", 0)
        iters = 0
        Lru, Huu = self._Lru, self._Huu
        for it in range(n_iter):
            # ---- linearize every stage about the current plan
            blk = w[:N * nb].reshape(N, nb)
            Xw = np.vstack([blk[:, :_N_X], w[N * nb:N * nb + _N_X]])  # (N+1, 13)
            Uw = blk[:, _N_X:_N_X + nu]
            if self._stage_jit_state == "pending":
                self._compile_stage(N)
            out = self._stage(Xw[:N].T, Uw.T, Xw[1:].T, pval)
            A, B, d, e, E, pv, C = (np.asarray(o, dtype=float) for o in out)
            A = A.reshape(_N_X, N, _N_X).transpose(1, 0, 2)  # per stage (13, 13)
            B = B.reshape(_N_X, N, nu).transpose(1, 0, 2)
            E = E.reshape(_N_E, N, _N_X).transpose(1, 0, 2)
            # ---- condense: Δx_{k+1} = A_k Δx_k + B_k Δu_k + d_k with Δx_0 fixed
            G = np.zeros((N, _N_X, nU))
            t = np.zeros((N, _N_X))
            Gk = np.zeros((_N_X, nU))
            tk = lbw[L.x(0)] - w[L.x(0)]
            for k in range(N):
                Gk = A[k] @ Gk
                Gk[:, k * nu:(k + 1) * nu] += B[k]
                tk = A[k] @ tk + d[:, k]
                G[k], t[k] = Gk, tk
            W = np.matmul(self._Lx, E)  # (N, 12, 13) weighted deviation Jacobians
            M = np.matmul(W, G)  # (N, 12, nU)
            r0 = np.matmul(self._Lx, e.T[:, :, None])[:, :, 0] + np.matmul(W, t[:, :, None])[:, :, 0]
            Hc = np.zeros((nU, nU))
            for k in range(N):  # G_k is zero beyond the first (k+1) inputs
                c_k = (k + 1) * nu
                Hc[:c_k, :c_k] += M[k, :, :c_k].T @ M[k, :, :c_k]
            gc = np.einsum("kij,ki->j", M, r0)
            ru = self._Lr @ (self._u_e[:, None] + self._us[:, None] * Uw.T - pval[_N_X:, None])
            gc += (Lru.T @ ru).T.ravel()
            idx = np.arange(N)
            Hc.reshape(N, nu, N, nu)[idx, :, idx, :] += Huu
            lbz = (lbw[:N * nb] - w[:N * nb]).reshape(N, nb)[:, _N_X:_N_X + nu].ravel()
            ubz = (ubw[:N * nb] - w[:N * nb]).reshape(N, nb)[:, _N_X:_N_X + nu].ravel()
            sbar = w[L.s]  # (ns,)
            if ns:
                H = np.zeros((nU + 1, nU + 1))
                H[:nU, :nU] = Hc
                H[nU, nU] = self._ws
                g = np.r_[gc, self._ws * (sbar + 1.0)]
                lbz = np.r_[lbz, -sbar]
                ubz = np.r_[ubz, np.inf]
            else:
                H, g = Hc, gc
            if npath:
                C = C.reshape(npath, N, _N_X).transpose(1, 0, 2)
                Cu = np.matmul(C, G).reshape(N * npath, nU)
                lba = -(pv.T + np.matmul(C, t[:, :, None])[:, :, 0]).ravel()
                if ns:
                    Ca = np.hstack([Cu, np.ones((N * npath, 1))])
                    lba = lba - sbar[0]
                else:
                    Ca = Cu
            else:
                Ca, lba = np.zeros((0, H.shape[0])), np.zeros(0)
            # ---- solve the dense QP
            res = self._qp_dense.solve(H, g, Ca, lba, lbz, ubz)
            iters += res.iterations
            if not res.ok:
                return SolverResult(res.status, res.message, iters)
            z = res.solution
            # ---- full step
            dx = (G.reshape(N * _N_X, nU) @ z[:nU] + t.ravel()).reshape(N, _N_X)
            w = w.copy()
            w[L.x(0)] = lbw[L.x(0)]
            blk = w[:N * nb].reshape(N, nb)  # a view: writes go to w
            blk[:, _N_X:_N_X + nu] += z[:nU].reshape(N, nu)
            blk[1:, :_N_X] += dx[:-1]
            w[N * nb:N * nb + _N_X] += dx[-1]
            if ns:
                w[L.s] += z[nU:]
            if it > 0 and (float(np.max(np.abs(z))) if z.size else 0.0) < 1e-6:  # converged
                break
        self._last_path = pv if npath else None
        return SolverResult(res.status, res.message, iters, w, (np.zeros(L.ng), np.zeros(L.nw)))

    def _solve_ipopt(self, w, pval, lbw, ubw, lam_g, lam_w):
        sol = self._nlp(x0=w, p=pval, lbx=lbw, ubx=ubw, lbg=self._lbg, ubg=self._ubg,
                        lam_g0=lam_g, lam_x0=lam_w)
        stats = self._nlp.stats()
        status, message = resolve_status("ipopt", stats.get("return_status"))
        iters = int(stats.get("iter_count", 0) or 0)
        w_new = np.asarray(sol["x"], dtype=float).ravel()
        if status.ok and not np.all(np.isfinite(w_new)):
            status, message = SolveStatus.NUMERICAL_FAILURE, f"{message}, non-finite solution"
        if not status.ok:
            return SolverResult(status, message, iters)
        return SolverResult(status, message, iters, w_new,
                            (np.asarray(sol["lam_g"], dtype=float).ravel(),
                             np.asarray(sol["lam_x"], dtype=float).ravel()))

    # ------------------------------------------------------------------ pieces
    def _unpack(self, w):
        L = self._layout
        X = np.array([self._x_e + self._xs * w[L.x(k)] for k in range(L.N + 1)])
        U = np.array([self._u_e + self._us * w[L.u(k)] for k in range(L.N)])
        return X, U

    def _clip(self, u):
        return np.clip(u, -self.input_limits, self.input_limits)

    def _error(self, x, x_ref) -> np.ndarray:
        return np.asarray(self._dev(x, x_ref), dtype=float).ravel()

    def _lqr_input(self, x, x_ref, u_ref):
        return self._clip(u_ref - self.lqr_gain @ self._error(x, x_ref))

    def _backup_input(self, x0, x_ref, u_ref):
        """Fallback: first input of the shifted previous plan, else the LQR input."""
        if self._w is not None:
            return self._clip(self._u_e + self._us * self._w[self._layout.u(1)])
        return self._lqr_input(x0, x_ref, u_ref)

    def _rollout(self, x0, x_ref, u_ref):
        """Initial guess after reset: the nonlinear model under saturated LQR feedback."""
        L = self._layout
        w = np.zeros(L.nw)
        x = x0.copy()
        for k in range(L.N):
            u = self._lqr_input(x, x_ref, u_ref)
            w[L.x(k)] = (x - self._x_e) / self._xs
            w[L.u(k)] = (u - self._u_e) / self._us
            x = np.asarray(self._F(x, u), dtype=float).ravel()
            if not np.all(np.isfinite(x)):
                x = w[L.x(k)] * self._xs + self._x_e
        w[L.x(L.N)] = (x - self._x_e) / self._xs
        return w

    def _reference_state(self, reference) -> np.ndarray:
        eq = self.equilibrium
        if reference is None:
            return eq.state.copy()
        ref = np.asarray(reference, dtype=float).ravel()
        if not np.all(np.isfinite(ref)):
            raise ModelError("NMPC reference contains non-finite values")
        if ref.size == _N_E:
            q = compose_rotation_vector(eq.quaternion, ref[6:9])
            return np.r_[eq.position + ref[0:3], ref[3:6], q, ref[9:12]]
        if ref.size == _N_X:
            nq = np.linalg.norm(ref[6:10])
            if nq < 1e-12:
                raise ModelError("NMPC reference quaternion must be non-zero")
            return np.r_[ref[0:6], ref[6:10] / nq, ref[10:13]]
        raise ModelError(f"NMPC reference must have 12 (deviation) or 13 (state) entries, got {ref.size}")

    def _measured_state(self, x, x_ref) -> np.ndarray:
        x = np.asarray(x, dtype=float).ravel()
        if not np.all(np.isfinite(x)):
            raise ModelError("NMPC state contains non-finite values")
        if x.size == _N_E:
            eq = self.equilibrium
            q = compose_rotation_vector(eq.quaternion, x[6:9])
            x = np.r_[eq.position + x[0:3], x[3:6], q, x[9:12]]
        elif x.size != _N_X:
            raise ModelError(f"NMPC state must have 13 (full) or 12 (deviation) entries, got {x.size}")
        x = x.copy()
        nq = np.linalg.norm(x[6:10])
        if nq < 1e-12:
            raise ModelError("NMPC state quaternion must be non-zero")
        q = x[6:10] / nq
        if np.dot(q, x_ref[6:10]) < 0.0:  # q and −q are one attitude: take the near one
            q = -q
        x[6:10] = q
        return x

    def _reference_input(self, x_ref) -> np.ndarray:
        """Inputs that hold the body at rest at the reference pose (least squares, clipped)."""
        key = x_ref.tobytes()
        if self._ref_key == key:
            return self._u_ref
        if not hasattr(self, "_acc_fun"):
            self._acc_fun = self.hold_function()
        xr = x_ref.copy()
        xr[3:6] = 0.0
        xr[10:13] = 0.0
        u = self._u_e.copy()
        for _ in range(3):  # Gauss–Newton; exact in one step for force/torque actuators
            a, J = self._acc_fun(xr, u)
            du, *_ = np.linalg.lstsq(np.asarray(J, dtype=float), -np.asarray(a, dtype=float).ravel(),
                                     rcond=1e-10)
            u = u + du
        u = self._clip(u)
        self._ref_key, self._u_ref = key, u
        return u

    def hold_function(self):
        """``casadi.Function('fpcontrol_nmpc_hold', [x (13), u], [acc (6), J (6, m)])``.

        The translational and angular accelerations of the image model at ``(x, u)`` and
        their Jacobian in ``u``: the Gauss–Newton step of the reference input (the inputs
        that hold the body at rest at the reference pose). Also what the C export
        generates for the same step.
        """
        import casadi as ca

        xs = ca.SX.sym("x", _N_X)
        us = ca.SX.sym("u", self._nu)
        acc = dynamics_function(self.interface)(xs, us)[[3, 4, 5, 10, 11, 12]]
        return ca.Function("fpcontrol_nmpc_hold", [xs, us], [acc, ca.jacobian(acc, us)])

    def _display(self):
        return Display("NonlinearMPC", [f"horizon {self.horizon}", f"Ts {self.sample_time:g} s",
                                        f"solver {self.solver}", f"{self._nu} input(s)"], [
            ("horizon", self.horizon), ("sample time (s)", self.sample_time),
            ("solver", self.solver), ("inputs", self._nu),
        ])


# ---------------------------------------------------------------------------- builder
def build_nmpc(
    design,
    settings: NMPCSettings | None = None,
    weights: Weights | None = None,
    *,
    terminal_weight=None,
    mpc_settings: MPCSettings | None = None,
    qp_solver: str = "daqp",
) -> NonlinearMPC:
    """Build a nonlinear MPC for a design: its :class:`NMPCProblem` and the solver.

    Parameters
    ----------
    design : Design
        The loaded design: its interface (the prediction model), ``sample_time`` (s) and
        ``control`` settings (used for any argument left None).
    settings : NMPCSettings, optional
        Horizon, solver (``"rti"`` or ``"ipopt"``), RK4 steps per sample, iteration limit,
        JIT. Defaults to ``design.control.nmpc`` or :class:`NMPCSettings`.
    weights : Weights, optional
        Q (on the kept linear states) and R; from ``design.control.weights`` by default.
    terminal_weight : (12, 12) or (n_kept, n_kept) array, optional, keyword-only
        Terminal weight ``P`` on the deviation (or on the states ``weights`` keeps); the
        discrete LQR (Riccati) matrix of the linear plant at the sample time by default.
    mpc_settings : MPCSettings, optional, keyword-only
        The constraint settings shared with the linear MPC (``min_gap``, corridor,
        ``hard_state_constraints``, ``slack_weight``). Defaults to ``design.control.mpc``;
        without either there are no state constraints, only the input limits.
    qp_solver : {"daqp", "qrqp"}, keyword-only
        Dense QP solver of the real-time iteration on the condensed QP: DAQP (the wrapper
        shared with the linear MPC) or CasADi's qrqp.

    Returns
    -------
    NonlinearMPC

    Raises
    ------
    DesignError
        No sample time, no inputs, a bad setting, or a terminal cost that cannot be built
        (a :class:`~fpcontrol.errors.SynthesisError` when its Riccati solve fails).
    EquilibriumError
        When the design has no equilibrium inside the pinning well.
    """
    from ..plant.linearization import linearize

    interface = getattr(design, "interface", None)
    if not isinstance(interface, Interface):
        raise DesignError(f"build_nmpc needs a Design, not {type(design).__name__}")
    where = f"{getattr(design, 'source', None) or getattr(design, 'name', 'design')}"
    control = getattr(design, "control", None)
    if settings is None:
        settings = (control.nmpc if control is not None else None) or NMPCSettings()
    if mpc_settings is None:
        mpc_settings = (control.mpc if control is not None else None) or MPCSettings()
    Ts = getattr(design, "sample_time", None)
    if Ts is None:
        raise DesignError(f"{where}: [control] sample_time_s is required for the NMPC")
    if interface.n_inputs == 0:
        raise DesignError(f"{where}: the NMPC needs at least one actuator")
    _count(settings.horizon, f"{where}: [control.nmpc] horizon")
    if settings.solver not in SOLVERS:
        raise DesignError(f"{where}: [control.nmpc] solver = {settings.solver!r} must be 'rti' or 'ipopt'")
    for key in ("integrator_steps", "max_iterations"):
        _count(getattr(settings, key), f"{where}: [control.nmpc] {key}")
    if qp_solver not in QP_SOLVERS:
        raise DesignError(f"qp_solver = {qp_solver!r} must be one of {', '.join(QP_SOLVERS)}")
    eq = find_equilibrium(interface)
    plant = linearize(design, equilibrium=eq, sample_time=Ts, sensors=None)
    if weights is None:
        weights = weight_matrices(plant.states, plant.inputs, interface.input_limits,
                                  control.weights if control is not None else None)
    if not isinstance(weights, Weights):
        raise DesignError(f"weights must be a fpcontrol Weights object, not {type(weights).__name__}")
    keep = [plant.states.index(n) for n in weights.states]
    Ad = np.asarray(plant.discrete.A)[np.ix_(keep, keep)]
    Bd = np.asarray(plant.discrete.B)[keep, :]
    lqr_kept = solve_riccati(Ad, Bd, weights.Q, weights.R, discrete=True,
                             state_scale=_full_state_scale(weights)[keep],
                             input_scale=weights.input_scale, where=where, name="NMPC terminal cost (DARE)")
    K = np.zeros((interface.n_inputs, _N_E))
    K[:, keep] = lqr_kept.K
    if terminal_weight is None:
        P = _embed(weights, lqr_kept.P)
    else:
        P = np.asarray(terminal_weight, dtype=float)
        n_kept = len(weights.states)
        if P.shape == (n_kept, n_kept) and n_kept != _N_E:
            P = _embed(weights, P)  # given on the kept states (a DLQR on the reduced plant)
        if P.shape != (_N_E, _N_E):
            raise DesignError(f"terminal_weight must be a finite (12, 12) array or ({n_kept}, {n_kept}) "
                              f"on the kept states, got shape {P.shape}")
    problem = NMPCProblem(interface=interface, equilibrium=eq, sample_time=Ts, weights=weights,
                          terminal_weight=P, lqr_gain=K, horizon=settings.horizon,
                          integrator_steps=settings.integrator_steps, constraints=mpc_settings)
    return NonlinearMPC(problem, settings.solver, max_iterations=settings.max_iterations,
                        qp_solver=qp_solver, jit=settings.jit)
