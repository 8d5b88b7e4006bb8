"""Linear MPC on the discrete plant: soft state limits, gap and corridor constraints, OSQP/DAQP.

A controller is described separately from its solver: :class:`MPCProblem` is the
optimization (prediction model, weights, terminal cost, input limits, soft state rows,
scaling) and :class:`LinearMPC` solves it each sample with one back end
(``solver="daqp"`` or ``"osqp"``). :func:`build_mpc` builds both from a design's settings;
:meth:`LinearMPC.step` returns a :class:`~fpcontrol.controllers.base.StepResult`.

The QP solved at every step (physical units)
--------------------------------------------
With the current state deviation ``x`` (from the plant's equilibrium), the steady-state
target ``(x_ss, u_ss)`` of the commanded reference (:meth:`MPCProblem.steady_state`) and
horizon ``N``::

    minimize    Σ_{k=0}^{N-1} (x_k − x_ss)ᵀ Q (x_k − x_ss) + (u_k − u_ss)ᵀ R (u_k − u_ss)
                  + (x_N − x_ss)ᵀ P (x_N − x_ss)
                  + ρ Σ_{k,i} s_{k,i} + ρ₂ Σ_{k,i} s_{k,i}²
    subject to  x_{k+1} = A x_k + B u_k,  x_0 = x                      (discrete plant)
                −u_max ≤ u_k ≤ u_max                                   (k = 0..N−1)
                lower_i − σ_i s_{k,i} ≤ G_i x_k ≤ upper_i + σ_i s_{k,i},
                s_{k,i} ≥ 0                                            (k = 1..N)

``P`` is the discrete Riccati (DARE) solution of ``(A, B, Q, R)``
(:func:`~fpcontrol.controllers.riccati.solve_riccati`); the rows ``G`` are the linearized
magnet-to-surface gaps, the approach-corridor faces and the validity-envelope bounds
(:class:`StateConstraints`), each with its slack scale ``σ_i``. The slacks carry an exact
(l1) penalty ``ρ = slack_weight`` plus a small quadratic ``ρ₂`` that keeps the Hessian
positive definite; with ``hard_state_constraints`` there are no slacks. Only the first
input ``u_0`` is applied.

How it is solved
----------------
The weights of this plant span ten decades (1e6 on millimetres, 25 on rad/s, 2.5e7 on
0.2 mN·m torques), so the problem is solved in scaled variables: every state divided by
its characteristic magnitude (the Bryson maxima of the weights) and every input by its
limit, ``x̂ = x / d_x``, ``û = u / d_u``. Then:

* ``solver="osqp"``: OSQP on the sparse formulation (states, inputs and slacks as
  variables, dynamics as equality rows), set up once; each step updates ``l``/``u`` with the
  new initial state and target and warm-starts primal and dual from the previous solution
  shifted one stage (the last stage completed by the LQR law). A small relative tolerance
  (``_qp.OSQP_SETTINGS``) keeps the first input within a few 1e-5 of the range without
  polishing.
* ``solver="daqp"``: the condensed, inputs-and-slacks-only QP (states eliminated through
  the prediction matrices) solved by the dense dual active-set solver DAQP, set up once and
  hot-started from the previous active set. It is exact (an active-set solve) and, on this
  plant, several times faster than OSQP.

When the solve's :class:`~fpcontrol.controllers.status.SolveStatus` is not ``ok``
(infeasible, iteration limit, ...) the step returns the saturated LQR input
``sat(u_ss − K (x − x_ss))`` with ``fallback=True`` and that status.

References
----------
Zhu & Peck (2018), "Linearized Dynamics of General Flux-Pinned Interfaces", IEEE Trans.
Appl. Supercond. 28(6) — the plant. Kerrigan & Maciejowski (2000), "Soft constraints and
exact penalty functions in model predictive control" — the l1 exact penalty. Stellato et
al. (2020), OSQP; Arnström et al. (2022), DAQP.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .._display import Display, displayed
from ..errors import MPCError
from ..plant.states import LINEAR_STATE_NAMES, POSE_STATES
from ._qp import DAQPBackend, OSQPBackend, _ScaledProblem
from .base import StepResult
from .checks import check_decoupled
from .riccati import solve_riccati

__all__ = [
    "MPCError",
    "StateConstraints",
    "SteadyState",
    "MPCProblem",
    "LinearMPC",
    "build_mpc",
    "gap_constraints",
    "corridor_constraints",
    "envelope_constraints",
    "POSE_STATES",
    "CORRIDOR_FACES",
    "SOLVERS",
]

#: Faces of the polyhedral (inscribed) approximation of the approach cone.
CORRIDOR_FACES = 8
#: QP back ends of :class:`LinearMPC`.
SOLVERS = ("osqp", "daqp")


# ---------------------------------------------------------------------------- constraints
@dataclass(frozen=True)
class StateConstraints:
    """Linear state rows ``lower ≤ G δx ≤ upper`` applied at stages 1..N.

    Parameters
    ----------
    G : (r, n) array
        Row coefficients on the state deviation (plant state order and units).
    lower, upper : (r,) arrays
        Bounds in each row's unit (m for gaps and corridor faces, the state's unit for
        envelope rows); ``±inf`` where one-sided.
    scale : (r,) array
        Slack scale ``σ_i`` in the row's unit: a slack of 1 relaxes the row by ``σ_i``.
    names : tuple of str
        One label per row (``"gap m1/sc1"``, ``"corridor face 3"``, ``"envelope z"``).
    """

    G: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    scale: np.ndarray
    names: tuple[str, ...] = ()

    def __post_init__(self):
        G = np.atleast_2d(np.asarray(self.G, dtype=float))
        r = G.shape[0]
        for key in ("lower", "upper", "scale"):
            v = np.asarray(getattr(self, key), dtype=float).reshape(-1)
            if v.size != r:
                raise MPCError(f"StateConstraints {key} has {v.size} entries for {r} rows")
            object.__setattr__(self, key, v)
        if not np.all(np.isfinite(G)):
            raise MPCError("StateConstraints G contains non-finite values")
        if np.any(self.lower > self.upper):
            raise MPCError("StateConstraints lower > upper in some row")
        if np.any(~(self.scale > 0)) or not np.all(np.isfinite(self.scale)):
            raise MPCError("StateConstraints scale must be finite and > 0")
        object.__setattr__(self, "G", G)
        names = tuple(self.names) or tuple(f"row {i}" for i in range(r))
        if len(names) != r:
            raise MPCError(f"StateConstraints has {len(names)} names for {r} rows")
        object.__setattr__(self, "names", names)

    @property
    def n_rows(self) -> int:
        """Number of rows r."""
        return self.G.shape[0]

    @classmethod
    def empty(cls, n: int) -> StateConstraints:
        """No rows, on ``n`` states.

        Parameters
        ----------
        n : int
            Number of states.
        """
        return cls(np.zeros((0, n)), np.zeros(0), np.zeros(0), np.zeros(0), ())

    @classmethod
    def stack(cls, parts, n: int) -> StateConstraints:
        """The rows of several sets, in order.

        Parameters
        ----------
        parts : sequence of StateConstraints or None
            Sets to stack (None and empty sets are skipped).
        n : int
            Number of states (for an empty result).
        """
        parts = [p for p in parts if p is not None and p.n_rows]
        if not parts:
            return cls.empty(n)
        return cls(np.vstack([p.G for p in parts]), np.concatenate([p.lower for p in parts]),
                   np.concatenate([p.upper for p in parts]), np.concatenate([p.scale for p in parts]),
                   sum((p.names for p in parts), ()))

    def to_dict(self) -> dict:
        """JSON-ready rows (``None`` for an absent bound)."""
        def clean(a):
            return [None if not np.isfinite(v) else float(v) for v in np.asarray(a)]

        return {"G": self.G.tolist(), "lower": clean(self.lower), "upper": clean(self.upper),
                "scale": self.scale.tolist(), "names": list(self.names)}


def gap_constraints(interface, equilibrium, min_gap: float, *, scale: float = 1e-3) -> StateConstraints:
    """Linearized gap of every magnet to every superconductor surface, ``≥ min_gap``.

    ``gap_jk = n_kᵀ (r + R(q) b_j) − n_kᵀ O_k``; about the equilibrium ``(r_e, R_e)`` with
    ``R = R_e (1 + [δθ]ₓ)`` (body-axis rotation vector, :mod:`fpcontrol.plant.linearization`)::

        gap_jk ≈ gap_jk,e + n_kᵀ δr + (b_j × R_eᵀ n_k)ᵀ δθ

    Parameters
    ----------
    interface : Interface
        Geometry: magnet positions (body frame) and superconductor planes.
    equilibrium : Equilibrium
        Pose linearized about (``position``, m; ``quaternion``).
    min_gap : float, m
        Smallest allowed magnet-to-surface distance.
    scale : float, m
        Slack scale ``σ`` of every gap row.

    Returns
    -------
    StateConstraints
        ``M·K`` rows ordered magnet-major, on the 12 linear states.
    """
    from ..plant.rotations import rotation_matrix

    if not (np.isfinite(min_gap) and min_gap > 0):
        raise MPCError(f"min_gap = {min_gap!r} m must be finite and > 0")
    Re = rotation_matrix(equilibrium.quaternion)
    gaps_e = np.asarray(interface.gaps(equilibrium.position, equilibrium.quaternion))
    rows, lo, names = [], [], []
    for j, mag in enumerate(interface.magnets):
        for k, sc in enumerate(interface.superconductors):
            g = np.zeros(12)
            g[0:3] = sc.normal
            g[6:9] = np.cross(mag.position, Re.T @ sc.normal)
            rows.append(g)
            lo.append(min_gap - gaps_e[j, k])
            names.append(f"gap {mag.name}/{sc.name}")
    r = len(rows)
    return StateConstraints(np.array(rows), np.array(lo), np.full(r, np.inf), np.full(r, scale),
                            tuple(names))


def corridor_constraints(equilibrium, half_angle: float, axis, apex, *, scale: float = 1e-3,
                         faces: int = CORRIDOR_FACES) -> StateConstraints:
    """Approach cone on the centre of mass, as ``faces`` inscribed planar faces.

    The cone has its apex at ``apex`` (m, inertial), axis ``axis`` and half-angle
    ``half_angle`` (rad). With ``w = r_e + δr − apex`` and ``d_i`` unit vectors normal to the
    axis at ``2π i / faces``, each face is ``(d_i − cos(π/faces) tan(α) e)ᵀ w ≤ 0``: the
    polygon inscribed in the cone's circular section, so the polyhedron lies inside the cone.

    Parameters
    ----------
    equilibrium : Equilibrium
        Pose linearized about (its ``position``, m).
    half_angle : float, rad
        Cone half-angle, in (0, π/2).
    axis : (3,) array
        Cone axis (normalized here), inertial frame.
    apex : (3,) array, m
        Cone apex, inertial frame.
    scale : float, m
        Slack scale ``σ`` of every face.
    faces : int
        Number of planar faces of the inscribed polyhedron.

    Returns
    -------
    StateConstraints
        ``faces`` one-sided rows on δr (m).
    """
    if not (0.0 < half_angle < 0.5 * math.pi):
        raise MPCError(f"corridor half_angle = {half_angle!r} rad must be in (0, pi/2)")
    e = np.asarray(axis, dtype=float)
    e = e / np.linalg.norm(e)
    a = np.asarray(apex, dtype=float)
    e1 = np.cross(e, [1.0, 0.0, 0.0] if abs(e[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(e, e1)
    t = math.cos(math.pi / faces) * math.tan(half_angle)
    w_e = np.asarray(equilibrium.position, dtype=float) - a
    rows, up = [], []
    for i in range(faces):
        phi = 2.0 * math.pi * i / faces
        c = math.cos(phi) * e1 + math.sin(phi) * e2 - t * e
        g = np.zeros(12)
        g[0:3] = c
        rows.append(g)
        up.append(-float(c @ w_e))
    return StateConstraints(np.array(rows), np.full(faces, -np.inf), np.array(up),
                            np.full(faces, scale), tuple(f"corridor face {i}" for i in range(faces)))


def envelope_constraints(envelope, state_scale, *, level: float = 0.05, states=None) -> StateConstraints:
    """Two-sided bounds on position and angle deviations from the linear model's envelope.

    Parameters
    ----------
    envelope : Envelope
        From :func:`fpcontrol.plant.envelope.validity_envelope`.
    state_scale : (12,) array
        Slack scale of each state (its characteristic magnitude, state units).
    level : float
        Error level of the envelope crossings (0.05 = 5 %).
    states : sequence of str, optional
        Names of the 12 states for the row labels (the linear state names by default).

    Returns
    -------
    StateConstraints
        One two-sided row per state with a finite envelope bound.
    """
    lo, hi = envelope.state_bounds(level)
    names = states or LINEAR_STATE_NAMES
    idx = [i for i in range(12) if np.isfinite(lo[i]) or np.isfinite(hi[i])]
    G = np.eye(12)[idx]
    return StateConstraints(G, lo[idx], hi[idx], np.asarray(state_scale, dtype=float)[idx],
                            tuple(f"envelope {names[i]}" for i in idx))


# ---------------------------------------------------------------------------- target
@dataclass(frozen=True)
class SteadyState:
    """Steady-state target of a reference: ``A x_ss + B u_ss = x_ss``, ``C x_ss = r``.

    Parameters
    ----------
    requested : (p,) array
        Commanded pose deviation, :data:`POSE_STATES` units (m, rad), of the kept states.
    achieved : (p,) array
        The pose actually targeted: ``requested`` scaled down by ``ratio`` when holding it
        would need more than an actuator's limit.
    ratio : float
        ``achieved = ratio · requested`` (1 when holdable).
    x : (n,) array
        Target state deviation.
    u : (m,) array
        Input that holds it against the pinning spring, input units.
    holdable : bool
        True when ``requested`` itself is held within the input limits.
    """

    requested: np.ndarray
    achieved: np.ndarray
    ratio: float
    x: np.ndarray
    u: np.ndarray
    holdable: bool


# ---------------------------------------------------------------------------- problem
class MPCProblem:
    """The linear MPC's optimization problem, without a solver (see the module docstring).

    Built once; it checks its data, scales the problem, solves the DARE of the terminal
    cost and forms the condensed prediction matrices that every back end shares.

    Parameters
    ----------
    A : (n, n) array
        Discrete state matrix (plant state order, SI units).
    B : (n, m) array
        Discrete input matrix.
    Q : (n, n) array
        State weight, 1/(state unit)², positive semidefinite.
    R : (m, m) array
        Input weight, 1/(input unit)², positive definite.
    input_limits : (m,) array
        Symmetric input limits, input units (``inf`` for none).
    horizon : int, keyword-only
        Prediction horizon N, samples (≥ 1).
    sample_time : float, s, keyword-only
        Sample time of ``A``, ``B``.
    constraints : StateConstraints, optional
        State rows (gaps, corridor, envelope); none by default.
    hard_state_constraints : bool
        State rows as hard constraints (no slacks).
    slack_weight : float
        Exact-penalty weight ``ρ`` on normalized slacks.
    slack_quadratic_weight : float
        Quadratic weight ``ρ₂`` on normalized slacks (keeps the Hessian definite).
    state_scale : (n,) array, optional
        Characteristic state magnitudes for scaling; default ``1/sqrt(diag Q)`` (1 where
        zero).
    input_scale : (m,) array, optional
        Characteristic input magnitudes; default the input limits (``1/sqrt(diag R)``
        where unlimited).
    fallback_gain : (m, n) array, optional
        LQR gain ``K`` of the fallback ``u = u_ss − K (x − x_ss)``; by default the DARE gain
        of ``(A, B, Q, R)``.
    states : sequence of str, optional
        State names (default ``x0..``).
    inputs : sequence of str, optional
        Input names (default ``u0..``).
    full_states : sequence of str, optional
        The plant's state names when ``states`` is a subset (dropped states): ``step``
        and :meth:`steady_state` then also accept full-length vectors.

    Attributes
    ----------
    P : (n, n) array
        Terminal weight, the DARE solution.
    K : (m, n) array
        Fallback gain.
    riccati : RiccatiSolution
        The checked DARE solution of the scaled problem (residual, poles).
    reference_outputs : tuple of str
        The pose states a reference may set.

    Raises
    ------
    MPCError
        Wrong shapes, non-finite values, R not positive definite, Q not positive
        semidefinite, a bad horizon, sample time, slack weight or input limit.
    SynthesisError
        The terminal-cost Riccati equation has no stabilizing solution.
    """

    def __init__(self, A, B, Q, R, input_limits, *, horizon: int, sample_time: float,
                 constraints: StateConstraints | None = None, hard_state_constraints: bool = False,
                 slack_weight: float = 1e4, slack_quadratic_weight: float = 1.0,
                 state_scale=None, input_scale=None, fallback_gain=None,
                 states=None, inputs=None, full_states=None):
        A = _matrix(A, "A")
        n = A.shape[0]
        if A.shape != (n, n):
            raise MPCError(f"A must be square, got shape {A.shape}")
        B = _matrix(B, "B")
        if B.shape[0] != n:
            raise MPCError(f"B has {B.shape[0]} rows for {n} states")
        m = B.shape[1]
        Q = _matrix(Q, "Q")
        R = _matrix(R, "R")
        if Q.shape != (n, n) or R.shape != (m, m):
            raise MPCError(f"Q must be {n}x{n} and R {m}x{m}, got {Q.shape} and {R.shape}")
        if np.min(np.linalg.eigvalsh(0.5 * (R + R.T))) <= 0.0:
            raise MPCError("R must be positive definite")
        if np.min(np.linalg.eigvalsh(0.5 * (Q + Q.T))) < -1e-12 * max(1.0, np.max(np.abs(Q))):
            raise MPCError("Q must be positive semidefinite")
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer) or horizon < 1:
            raise MPCError(f"horizon = {horizon!r} must be an integer >= 1")
        if not (isinstance(sample_time, int | float) and np.isfinite(sample_time) and sample_time > 0):
            raise MPCError(f"sample_time = {sample_time!r} s must be finite and > 0")
        if not (np.isfinite(slack_weight) and slack_weight > 0):
            raise MPCError(f"slack_weight = {slack_weight!r} must be finite and > 0")
        if not (np.isfinite(slack_quadratic_weight) and slack_quadratic_weight > 0):
            raise MPCError(f"slack_quadratic_weight = {slack_quadratic_weight!r} must be finite and > 0")
        lim = np.asarray(input_limits, dtype=float).reshape(-1)
        if lim.size != m or np.any(~(lim > 0)):
            raise MPCError(f"input_limits must be {m} numbers > 0 (inf for none), got {lim.tolist()}")
        self.states = tuple(states) if states is not None else tuple(f"x{i}" for i in range(n))
        self.inputs = tuple(inputs) if inputs is not None else tuple(f"u{i}" for i in range(m))
        if len(self.states) != n or len(self.inputs) != m:
            raise MPCError(f"{len(self.states)} state and {len(self.inputs)} input names for a "
                           f"{n}-state, {m}-input plant")
        self.sample_time = float(sample_time)
        self.horizon = int(horizon)
        self.hard_state_constraints = bool(hard_state_constraints)
        self.slack_weight = float(slack_weight)
        self.slack_quadratic_weight = float(slack_quadratic_weight)
        self.A, self.B, self.Q, self.R = A, B, 0.5 * (Q + Q.T), 0.5 * (R + R.T)
        self.input_limits = lim
        self.constraints = constraints if constraints is not None else StateConstraints.empty(n)
        if self.constraints.G.shape[1] != n:
            raise MPCError(f"constraints act on {self.constraints.G.shape[1]} states, the plant has {n}")
        # ------------------------------------------------------------ scaling
        qd = np.diag(self.Q)
        dx = (np.where(qd > 0, 1.0 / np.sqrt(np.where(qd > 0, qd, 1.0)), 1.0)
              if state_scale is None else np.asarray(state_scale, dtype=float).reshape(-1))
        rd = np.diag(self.R)
        du = (np.where(np.isfinite(lim), lim, 1.0 / np.sqrt(rd))
              if input_scale is None else np.asarray(input_scale, dtype=float).reshape(-1))
        if dx.size != n or du.size != m or np.any(~(dx > 0)) or np.any(~(du > 0)):
            raise MPCError("state_scale and input_scale must be positive, one per state and input")
        self.state_scale, self.input_scale = dx, du
        Ah = A * (1.0 / dx)[:, None] * dx[None, :]
        Bh = B * (1.0 / dx)[:, None] * du[None, :]
        Qh = self.Q * dx[:, None] * dx[None, :]
        Rh = self.R * du[:, None] * du[None, :]
        # ------------------------------------------------------------ terminal cost (DARE)
        self.riccati = solve_riccati(Ah, Bh, Qh, Rh, discrete=True, where="linear MPC",
                                     name="terminal cost (DARE)")
        Ph, Kh = self.riccati.P, self.riccati.K
        self.P = Ph / dx[:, None] / dx[None, :]
        if fallback_gain is None:
            self.K = Kh * du[:, None] / dx[None, :]
        else:
            K = _matrix(fallback_gain, "fallback_gain")
            if K.shape != (m, n):
                raise MPCError(f"fallback_gain must be {m}x{n}, got {K.shape}")
            self.K = K
        self._Kh = self.K / du[:, None] * dx[None, :]
        # ------------------------------------------------------------ scaled rows
        c = self.constraints
        sig = c.scale
        self._Gh = c.G * dx[None, :] / sig[:, None]
        self._clo = c.lower / sig
        self._chi = c.upper / sig
        self.qp = _ScaledProblem(Ah, Bh, Qh, Rh, Ph, self._Gh, self._clo, self._chi, self.horizon,
                                 self.slack_weight, self.slack_quadratic_weight,
                                 self.hard_state_constraints)
        # ------------------------------------------------------------ steady-state map
        self._full_states = tuple(full_states) if full_states is not None else self.states
        self._keep = np.array([s in self.states for s in self._full_states])
        self.reference_outputs = tuple(s for s in POSE_STATES if s in self.states) or self.states[: n // 2]
        self._pose_idx = np.array([self.states.index(s) for s in self.reference_outputs])
        self._pose_full_idx = np.array([self._full_states.index(s) for s in self.reference_outputs])
        self._rest_full = np.array([i for i in range(len(self._full_states))
                                    if i not in set(self._pose_full_idx.tolist())], dtype=int)
        p = self._pose_idx.size
        Ch = np.zeros((p, n))
        Ch[np.arange(p), self._pose_idx] = 1.0
        M = np.block([[Ah - np.eye(n), Bh], [Ch, np.zeros((p, m))]])
        self._ss_map = np.linalg.pinv(M)[:, n:]  # [x̂; û] = map · (r / d_x,pose)
        self._ss_M = M

    @property
    def n_states(self) -> int:
        """Number of (kept) states n."""
        return self.A.shape[0]

    @property
    def n_inputs(self) -> int:
        """Number of inputs m."""
        return self.B.shape[1]

    @property
    def full_states(self) -> tuple[str, ...]:
        """The plant's state names (``states`` plus any dropped ones)."""
        return self._full_states

    def steady_state(self, reference=None) -> SteadyState:
        """Target ``(x_ss, u_ss)`` holding the commanded pose against the pinning spring.

        Solves ``(A − 1) x + B u = 0, C x = r`` (least squares in scaled units; ``C`` picks
        :attr:`reference_outputs`). When ``u_ss`` exceeds an input limit the reference is
        scaled down along its direction to the largest pose that can be held (``ratio``).

        Parameters
        ----------
        reference : (n,) or (p,) array, optional
            Commanded state deviation in the plant's state order (velocities and rates must
            be zero: a held pose is at rest), or just the pose components
            :attr:`reference_outputs` (m, rad). None: the equilibrium.

        Returns
        -------
        SteadyState

        Raises
        ------
        MPCError
            Wrong shape, non-finite values, a moving reference, or a pose that the inputs
            cannot hold at any magnitude (not an equilibrium of the linear plant).
        """
        n = self.n_states
        p = self._pose_idx.size
        if reference is None:
            r = np.zeros(p)
        else:
            ref = np.asarray(reference, dtype=float).reshape(-1)
            if not np.all(np.isfinite(ref)):
                raise MPCError(f"reference contains non-finite values: {ref.tolist()}")
            if ref.size == len(self._full_states):
                moving = ref[self._rest_full]
                if np.any(moving != 0.0):
                    bad = [self._full_states[i] for i in self._rest_full if ref[i] != 0.0]
                    raise MPCError(f"reference sets {', '.join(bad)} != 0: a held reference is at rest "
                                   f"(command only {', '.join(self.reference_outputs)})")
                r = ref[self._pose_full_idx]
            elif ref.size == p:
                r = ref
            else:
                raise MPCError(f"reference has {ref.size} entries; expected {len(self._full_states)} "
                               f"(state order) or {p} ({', '.join(self.reference_outputs)})")
        dxp = self.state_scale[self._pose_idx]
        sol = self._ss_map @ (r / dxp)
        rhs = np.concatenate([np.zeros(n), r / dxp])
        resid = self._ss_M @ sol - rhs
        if np.linalg.norm(resid) > 1e-8 * max(1.0, np.linalg.norm(rhs)):
            raise MPCError(f"reference {r.tolist()} ({', '.join(self.reference_outputs)}) is not an "
                           f"equilibrium the inputs {', '.join(self.inputs)} can hold")
        xh, uh = sol[:n], sol[n:]
        u = uh * self.input_scale
        with np.errstate(divide="ignore", invalid="ignore"):
            need = np.where(np.isfinite(self.input_limits), np.abs(u) / self.input_limits, 0.0)
        worst = float(np.max(need)) if need.size else 0.0
        ratio = 1.0 if worst <= 1.0 else 1.0 / worst
        return SteadyState(requested=r.copy(), achieved=r * ratio, ratio=ratio,
                           x=xh * self.state_scale * ratio, u=u * ratio, holdable=worst <= 1.0)

    def reduce(self, x) -> np.ndarray:
        """The kept states of ``x`` (the full plant state when states were dropped).

        Parameters
        ----------
        x : (n,) or (n_full,) array
            State deviation, kept or full plant order.

        Raises
        ------
        MPCError
            Wrong length or non-finite entries.
        """
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.size == len(self._full_states) and x.size != self.n_states:
            x = x[self._keep]
        if x.size != self.n_states:
            raise MPCError(f"x_dev has {x.size} entries; the plant has {self.n_states} states")
        if not np.all(np.isfinite(x)):
            raise MPCError(f"x_dev contains non-finite values: {x.tolist()}")
        return x

    def to_dict(self) -> dict:
        """JSON-ready description (names, limits, scales, weights of the slacks, rows)."""
        def clean(a):
            return [None if not np.isfinite(v) else float(v) for v in np.asarray(a).reshape(-1)]

        return {
            "sample_time_s": self.sample_time, "horizon": self.horizon,
            "states": list(self.states), "inputs": list(self.inputs),
            "input_limits": clean(self.input_limits),
            "state_scale": self.state_scale.tolist(), "input_scale": self.input_scale.tolist(),
            "hard_state_constraints": self.hard_state_constraints,
            "slack_weight": self.slack_weight, "slack_quadratic_weight": self.slack_quadratic_weight,
            "state_constraints": self.constraints.to_dict(),
            "reference_outputs": list(self.reference_outputs),
            "terminal_cost": "discrete Riccati solution (DARE) of (A, B, Q, R)",
        }

    def arrays(self) -> dict:
        """Matrices of the QP, physical units: A, B, Q, R, P (terminal), K (fallback), and
        the state rows G, lower, upper, scale."""
        c = self.constraints
        return {"A": self.A, "B": self.B, "Q": self.Q, "R": self.R, "P": self.P, "K": self.K,
                "input_limits": self.input_limits, "G": c.G, "lower": c.lower, "upper": c.upper,
                "scale": c.scale}

    def __repr__(self) -> str:
        return (f"MPCProblem({self.n_states} states, {self.n_inputs} inputs, horizon {self.horizon}, "
                f"sample time {self.sample_time:g} s, {self.constraints.n_rows} state row(s), "
                f"{'hard' if self.hard_state_constraints else 'soft'})")


# ---------------------------------------------------------------------------- controller
def _from_problem(attr: str, doc: str) -> property:
    return property(lambda self: getattr(self.problem, attr), doc=doc)


@displayed
class LinearMPC:
    """A linear MPC: an :class:`MPCProblem` solved each sample by one QP back end.

    Parameters
    ----------
    problem : MPCProblem
        The optimization (model, weights, terminal cost, limits, soft rows, scaling).
    solver : {"osqp", "daqp"}
        QP back end (see the module docstring).
    max_iterations : int, keyword-only
        Solver iteration limit; reaching it falls back to LQR.
    osqp_form : {"sparse", "condensed"}, keyword-only
        OSQP formulation: states as variables with the dynamics as equality rows, or
        inputs only through the prediction matrices (the DAQP form).
    osqp_settings : dict, optional, keyword-only
        OSQP settings replacing ``_qp.OSQP_SETTINGS`` (``max_iter`` is always
        ``max_iterations``).
    name : str, keyword-only
        Controller name (``"mpc"``).

    Attributes
    ----------
    last_solution : dict or None
        Scaled optimal input sequence of the last successful solve and its target.

    Raises
    ------
    MPCError
        ``problem`` is not an :class:`MPCProblem`, or an unknown ``solver``.
    """

    def __init__(self, problem: MPCProblem, solver: str = "osqp", *, max_iterations: int = 4000,
                 osqp_form: str = "sparse", osqp_settings: dict | None = None, name: str = "mpc"):
        if not isinstance(problem, MPCProblem):
            raise MPCError(f"LinearMPC needs an MPCProblem, not {type(problem).__name__}")
        if solver not in SOLVERS:
            raise MPCError(f"solver = {solver!r} must be one of {', '.join(map(repr, SOLVERS))}")
        if isinstance(max_iterations, bool) or int(max_iterations) < 1:
            raise MPCError(f"max_iterations = {max_iterations!r} must be an integer >= 1")
        self.problem = problem
        self.solver = solver
        self.max_iterations = int(max_iterations)
        self.name = name
        if solver == "daqp":
            self._backend = DAQPBackend(problem.qp, self.max_iterations)
        else:
            self._backend = OSQPBackend(problem.qp, self.max_iterations, form=osqp_form,
                                        settings=osqp_settings)
        self._target_key = None
        self._target = None
        self.last_solution = None

    sample_time = _from_problem("sample_time", "Sample time, s.")
    horizon = _from_problem("horizon", "Prediction horizon N, samples.")
    states = _from_problem("states", "Names of the (kept) states.")
    inputs = _from_problem("inputs", "Names of the inputs.")
    input_limits = _from_problem("input_limits", "Symmetric input limits, input units.")
    constraints = _from_problem("constraints", "The state rows (StateConstraints).")
    hard_state_constraints = _from_problem("hard_state_constraints", "State rows without slacks.")
    slack_weight = _from_problem("slack_weight", "Exact-penalty weight ρ on normalized slacks.")
    slack_quadratic_weight = _from_problem("slack_quadratic_weight", "Quadratic slack weight ρ₂.")
    state_scale = _from_problem("state_scale", "Characteristic state magnitudes, state units.")
    input_scale = _from_problem("input_scale", "Characteristic input magnitudes, input units.")
    reference_outputs = _from_problem("reference_outputs", "The pose states a reference may set.")
    n_states = _from_problem("n_states", "Number of (kept) states n.")
    n_inputs = _from_problem("n_inputs", "Number of inputs m.")
    A = _from_problem("A", "Discrete state matrix.")
    B = _from_problem("B", "Discrete input matrix.")
    Q = _from_problem("Q", "State weight.")
    R = _from_problem("R", "Input weight.")
    P = _from_problem("P", "Terminal weight, the DARE solution.")
    K = _from_problem("K", "Fallback gain.")

    def reset(self) -> None:
        """Forget the warm start (the solver is set up again on the same data)."""
        self._backend.reset()
        self.last_solution = None

    def steady_state(self, reference=None) -> SteadyState:
        """The target of a reference: :meth:`MPCProblem.steady_state`.

        Parameters
        ----------
        reference : (n,) or (p,) array, optional
            Commanded deviation (pose components only may be non-zero); None: the
            equilibrium.
        """
        return self.problem.steady_state(reference)

    def step(self, x_dev, reference_dev=None) -> StepResult:
        """One MPC step: solve the QP from ``x_dev`` and return the first input.

        Parameters
        ----------
        x_dev : (n,) array
            State deviation from the equilibrium, plant state order (m, m/s, rad, rad/s);
            the full plant state when states were dropped from the design.
        reference_dev : array, optional
            Commanded deviation, see :meth:`MPCProblem.steady_state`; None for the
            equilibrium.

        Returns
        -------
        StepResult
            ``u`` (input units), the solver's ``status`` (a SolveStatus) and ``message``,
            ``fallback`` (True when the LQR input replaced a failed solve), ``iterations``,
            ``solve_time`` (s, the whole step) and ``info`` (``solver``, ``target``: the
            :class:`SteadyState`).

        Raises
        ------
        MPCError
            A state or reference of the wrong size, non-finite, or not holdable.
        SolverStatusError
            The solver returned a status its table does not map.
        """
        t0 = time.perf_counter()
        p = self.problem
        x = p.reduce(x_dev)
        ss, xh_ss, uh_ss, nu_lo, nu_hi, row_lo, row_hi = self._prepare(reference_dev)
        xi0 = x / p.state_scale - xh_ss
        res = self._backend.solve(xi0, nu_lo, nu_hi, row_lo, row_hi, p._Kh)
        ok = res.status.ok
        if ok:
            nu = res.solution
            u = (nu[:p.n_inputs] + uh_ss) * p.input_scale
            u = np.clip(u, -p.input_limits, p.input_limits)  # round-off at an active bound
            self.last_solution = {"nu": nu, "xi0": xi0, "target": ss}
        else:
            u = np.clip(ss.u - p.K @ (x - ss.x), -p.input_limits, p.input_limits)
            self.last_solution = None
        info = {"solver": self.solver, "target": ss}
        return StepResult(u=u, status=res.status, fallback=not ok, iterations=res.iterations,
                          solve_time=time.perf_counter() - t0, message=res.message, info=info)

    def plan(self):
        """Predicted inputs ``(N, m)`` and states ``(N + 1, n)`` of the last successful solve,
        physical deviation units; None when the last step fell back."""
        s = self.last_solution
        if s is None:
            return None
        N, n, m = self.horizon, self.n_states, self.n_inputs
        nu = s["nu"][:N * m]
        qp = self.problem.qp
        xi = np.concatenate([s["xi0"], qp.Phi @ s["xi0"] + qp.Gam @ nu])
        ss = s["target"]
        xh_ss = ss.x / self.state_scale
        uh_ss = ss.u / self.input_scale
        U = (nu.reshape(N, m) + uh_ss) * self.input_scale
        X = (xi.reshape(N + 1, n) + xh_ss) * self.state_scale
        return U, X

    def to_dict(self) -> dict:
        """JSON-ready settings and names (for ``fpcontrol design`` exports; matrices are in
        :meth:`arrays`)."""
        return {"type": "LinearMPC", "name": self.name, "solver": self.solver,
                "max_iterations": self.max_iterations, **self.problem.to_dict()}

    def arrays(self) -> dict:
        """Matrices of the QP: :meth:`MPCProblem.arrays`."""
        return self.problem.arrays()


    # ------------------------------------------------------------------ private
    def _prepare(self, reference):
        """Target and constraint offsets, cached while the reference does not change."""
        key = None if reference is None else np.asarray(reference, dtype=float).tobytes()
        if self._target is not None and key == self._target_key:
            return self._target
        p = self.problem
        ss = p.steady_state(reference)
        N = p.horizon
        xh_ss = ss.x / p.state_scale
        uh_ss = ss.u / p.input_scale
        lim_h = p.input_limits / p.input_scale
        nu_lo = np.tile(-lim_h - uh_ss, N)
        nu_hi = np.tile(lim_h - uh_ss, N)
        g_ss = p._Gh @ xh_ss
        row_lo = np.tile(p._clo - g_ss, N)
        row_hi = np.tile(p._chi - g_ss, N)
        if self._target is not None:
            self._backend.forget()
        self._target_key = key
        self._target = (ss, xh_ss, uh_ss, nu_lo, nu_hi, row_lo, row_hi)
        return self._target

    def _display(self):
        p = self.problem
        return Display("LinearMPC", [f"horizon {p.horizon}", f"Ts {p.sample_time:g} s",
                                     f"{p.n_states} states", f"{p.n_inputs} inputs", self.solver], [
            ("name", self.name), ("solver", self.solver), ("horizon", p.horizon),
            ("sample time (s)", p.sample_time), ("states", p.n_states), ("inputs", p.n_inputs),
            ("state constraint rows", p.constraints.n_rows),
            ("state constraints", "hard" if p.hard_state_constraints else "soft"),
            ("max iterations", self.max_iterations),
        ])


def _matrix(a, what):
    try:
        arr = np.atleast_2d(np.asarray(a, dtype=float))
    except (TypeError, ValueError) as e:
        raise MPCError(f"{what} must be a numeric matrix") from e
    if not np.all(np.isfinite(arr)):
        raise MPCError(f"{what} contains non-finite values")
    return arr


# ---------------------------------------------------------------------------- builder
def build_mpc(plant, settings, weights, *, interface, fallback_gain=None, equilibrium=None,
              envelope=None, name: str = "mpc", input_limits=None) -> LinearMPC:
    """Build the linear MPC of a design from its discrete plant and settings.

    Parameters
    ----------
    plant : LinearPlant or control.StateSpace
        The linear plant (its ``discrete`` model and ``equilibrium`` are used) or the
        discrete ``StateSpace`` itself (then give ``equilibrium`` or it is found from
        ``interface`` when the gap or corridor constraints need it).
    settings : MPCSettings
        Horizon, solver, gap/corridor/envelope constraints, slack weights, iteration limit.
    weights : Weights
        Q and R (:func:`~fpcontrol.controllers.weights.weight_matrices`); their
        ``state_scale`` / ``input_scale`` scale the QP. Dropped states are removed from the
        plant (they must not drive the kept ones).
    interface : Interface, keyword-only
        The design's model: geometry of the gap rows and the input limits.
    fallback_gain : (m, n) array, optional, keyword-only
        Discrete LQR gain for the fallback (on the kept states); the DARE gain of the
        terminal cost by default.
    equilibrium : Equilibrium, optional, keyword-only
        Pose of the gap and corridor rows; the plant's by default.
    envelope : Envelope, optional, keyword-only
        Validity envelope for ``settings.envelope_bounds``; computed when needed and absent.
    name : str, keyword-only
        Controller name.
    input_limits : (m,) array, optional, keyword-only
        Limits of the plant's inputs in their units; ``interface.input_limits`` by default
        (a free target's thrusters are inputs of the two-body model, not of its interface).

    Returns
    -------
    LinearMPC

    Raises
    ------
    MPCError
        A continuous plant, mismatched names, or a bad setting.
    SynthesisError
        A dropped state that drives a kept one, or a Riccati failure.
    """
    sysd = getattr(plant, "discrete", plant)
    if sysd is None:
        raise MPCError("the plant has no discrete model: give [control] sample_time_s")
    dt = getattr(sysd, "dt", None)
    if dt is None or dt is True or not (isinstance(dt, int | float) and dt > 0):
        raise MPCError(f"build_mpc needs a discrete plant with a sample time, got dt = {dt!r}")
    if settings.solver not in SOLVERS:
        raise MPCError(f"[control.mpc] solver = {settings.solver!r} must be one of "
                       f"{', '.join(map(repr, SOLVERS))}")
    if equilibrium is None:
        equilibrium = getattr(plant, "equilibrium", None)
    A = np.asarray(sysd.A, dtype=float)
    B = np.asarray(sysd.B, dtype=float)
    states = tuple(sysd.state_labels)
    inputs = tuple(sysd.input_labels)
    if tuple(weights.inputs) != inputs:
        raise MPCError(f"weights are on inputs {list(weights.inputs)}, the plant has {list(inputs)}")
    kept = tuple(weights.states)
    missing = [s for s in kept if s not in states]
    if missing:
        raise MPCError(f"weights name states {missing} that the plant does not have")
    keep = np.array([s in kept for s in states])
    if tuple(s for s in states if s in kept) != kept:
        raise MPCError(f"weights list states {list(kept)} in another order than the plant {list(states)}")
    check_decoupled(A, states, keep, where="linear MPC")
    limits = np.asarray(interface.input_limits if input_limits is None else input_limits, dtype=float)
    need_pose = settings.min_gap is not None or settings.corridor_half_angle is not None
    if need_pose and equilibrium is None:
        from ..plant.equilibrium import find_equilibrium

        equilibrium = find_equilibrium(interface)
    xscale_full = np.ones(len(states))
    xscale_full[keep] = weights.state_scale
    pos = [xscale_full[states.index(s)] for s in ("x", "y", "z") if s in states]
    pos_scale = float(np.min(pos)) if pos else 1e-3
    parts = []
    if settings.min_gap is not None:
        parts.append(gap_constraints(interface, equilibrium, settings.min_gap, scale=pos_scale))
    if settings.corridor_half_angle is not None:
        parts.append(corridor_constraints(equilibrium, settings.corridor_half_angle,
                                          settings.corridor_axis, settings.corridor_apex,
                                          scale=pos_scale))
    if settings.envelope_bounds:
        if envelope is None:
            from ..plant.envelope import validity_envelope

            envelope = validity_envelope(interface, equilibrium)
        parts.append(envelope_constraints(envelope, xscale_full, states=states))
    cons = StateConstraints.stack(parts, len(states))
    if cons.n_rows:
        if np.abs(cons.G[:, ~keep]).max(initial=0.0) > 0.0:
            # rows on dropped states (a tilt about a dropped axis): keep them out, say so
            raise MPCError("a state constraint depends on a dropped state; keep that state in the design")
        cons = StateConstraints(cons.G[:, keep], cons.lower, cons.upper, cons.scale, cons.names)
    problem = MPCProblem(
        A[np.ix_(keep, keep)], B[keep], weights.Q, weights.R, limits,
        horizon=settings.horizon, sample_time=float(dt), constraints=cons,
        hard_state_constraints=settings.hard_state_constraints,
        slack_weight=settings.slack_weight,
        slack_quadratic_weight=settings.slack_quadratic_weight,
        state_scale=weights.state_scale, input_scale=None,
        fallback_gain=fallback_gain, states=kept, inputs=inputs, full_states=states,
    )
    return LinearMPC(problem, settings.solver, max_iterations=settings.max_iterations, name=name)
