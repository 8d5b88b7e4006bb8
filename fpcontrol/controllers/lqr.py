"""LQR and LQI, continuous and discrete, on the named linear plant (python-control).

The Riccati equations are solved in scaled coordinates: with ``x = Tx x̃`` and ``u = Tu ũ``
(``Tx``, ``Tu`` diagonal, from :attr:`Weights.state_scale` / :attr:`Weights.input_scale`,
the Bryson maxima) the weights become ``Q̃ = Tx Q Tx`` and ``R̃ = Tu R Tu`` — of order one
instead of spanning ten decades — and the gain is unscaled as ``K = Tu K̃ Tx⁻¹``,
``P = Tx⁻¹ P̃ Tx⁻¹``. The closed-loop eigenvalues are always recomputed from the unscaled
gain (``eig(A − B K)``) and must be strictly stable; the relative Riccati residual is
reported.

LQI adds integrators ``ż = y_I − r_I`` of chosen state outputs (holding an offset against
the flux-pinning spring needs them):

* continuous: ``A_a = [[A, 0], [C_I, 0]]``, ``B_a = [[B], [0]]``;
* discrete (the integrator form used by the sampled controller):
  ``z[k+1] = z[k] + T (C_I x[k] − r_I)``, i.e. ``A_a = [[A_d, 0], [T C_I, I]]``,
  ``B_a = [[B_d], [0]]``.

The control law is ``u = u_ff(r) − K (x − r) − K_I z`` with the steady-state feedforward
``u_ff = N_u r`` (least squares: ``B u = −A r``, or ``B_d u = (I − A_d) r``).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .base import StepResult, SynthesisError
from .checks import check_detectable, check_stabilizable

__all__ = [
    "LQRController",
    "lqr",
    "lqi",
    "riccati_residual",
    "augment_integrators",
    "DEFAULT_INTEGRAL_TIME_S",
    "RICCATI_RTOL",
]

#: Default integral time τ (s) when ``[control.lqi]`` gives no integral weights: the
#: integral of the error is allowed to reach ``x_max · τ`` (Bryson), i.e. ``Q_I = Q / τ²``.
DEFAULT_INTEGRAL_TIME_S = 0.1
#: Largest accepted relative Riccati residual (scaled problem). The solvers reach ~1e-13 on
#: the order-one scaled problems; 1e-8 leaves room for the ill-conditioned DARE of a fast
#: sample time without accepting a wrong solution.
RICCATI_RTOL = 1e-8


@dataclass
class LQRController:
    """An LQR or LQI law with its synthesis data; a sampled controller with a step method.

    Attributes
    ----------
    name : str
        ``"lqr"`` (continuous design), ``"dlqr"`` (discrete), ``"lqi"`` or ``"dlqi"``.
    discrete : bool
        Whether the gain was designed on the ZOH-discretized plant.
    sample_time : float or None
        Step period, s (for the continuous design: the emulation period of ``step``).
    states, inputs : tuple of str
        The plant's full state names (order of ``x``) and input names.
    dropped : tuple of str
        States removed before synthesis (``drop_states``); their gain columns are zero.
    integrated : tuple of str
        States with integral action (LQI), empty for LQR.
    K : (m, n) array
        State gain on the full plant state, input unit per state unit.
    K_i : (m, n_i) array
        Integrator gain (LQI), input unit per (state unit·s).
    P : (n + n_i, n + n_i) array
        Riccati solution on the full (augmented) state, zeros for dropped states.
    Q, R : arrays
        Weights on the kept (augmented) states and on the inputs.
    poles : (n_kept + n_i,) complex array
        Closed-loop eigenvalues of the kept (augmented) loop: 1/s (continuous) or z
        (discrete).
    riccati_residual : float
        Relative residual of the Riccati equation in scaled coordinates.
    method : str
        Riccati solver used (``"slycot"`` or ``"scipy"``).
    feedforward : (m, n) array
        ``N_u``: steady-state input per unit reference state deviation.
    input_limits : (m,) array
        Actuator limits, input units (``inf`` = none); ``step`` clips to them when
        ``saturate`` is True.
    """

    name: str
    discrete: bool
    sample_time: float | None
    states: tuple[str, ...]
    inputs: tuple[str, ...]
    dropped: tuple[str, ...]
    integrated: tuple[str, ...]
    K: np.ndarray
    K_i: np.ndarray
    P: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    poles: np.ndarray
    riccati_residual: float
    method: str
    feedforward: np.ndarray
    input_limits: np.ndarray
    saturate: bool = True
    _z: np.ndarray = field(default=None, repr=False)

    def __post_init__(self):
        self.reset()

    @property
    def kind(self) -> str:
        return "lqi" if self.integrated else "lqr"

    @property
    def n_integrators(self) -> int:
        return len(self.integrated)

    @property
    def integrator_state(self) -> np.ndarray:
        """Current integrals of the tracking error, state unit·s."""
        return self._z.copy()

    def reset(self) -> None:
        """Zero the integrators."""
        self._z = np.zeros(len(self.integrated))

    def law(self, x, reference=None, z=None) -> np.ndarray:
        """The unsaturated input ``u_ff − K (x − r) − K_I z`` (no state update)."""
        x = self._vector(x, "x")
        r = np.zeros_like(x) if reference is None else self._vector(reference, "reference")
        z = self._z if z is None else np.asarray(z, dtype=float)
        return self.feedforward @ r - self.K @ (x - r) - self.K_i @ z

    def step(self, x, reference=None) -> StepResult:
        """One sample: input for state deviation ``x`` (plant order, SI) and reference.

        Parameters
        ----------
        x : (n,) array
            State deviation from the equilibrium.
        reference : (n,) array, optional
            Commanded state deviation (zeros when None).

        Returns
        -------
        StepResult
            ``status="ok"``, never a fallback; ``info["saturated"]`` tells whether the input
            was clipped (then the integrators hold: conditional anti-windup).
        """
        t0 = time.perf_counter()
        x = self._vector(x, "x")
        r = np.zeros_like(x) if reference is None else self._vector(reference, "reference")
        u = self.law(x, r)
        saturated = False
        if self.saturate:
            uc = np.clip(u, -self.input_limits, self.input_limits)
            saturated = bool(np.any(uc != u))
            u = uc
        if self.integrated and not saturated:
            if self.sample_time is None:
                raise SynthesisError(f"{self.name}.step: integral action needs a sample time")
            idx = [self.states.index(s) for s in self.integrated]
            self._z = self._z + float(self.sample_time) * (x[idx] - r[idx])
        return StepResult(u=u, status="ok", fallback=False, iterations=0,
                          solve_time=time.perf_counter() - t0, info={"saturated": saturated})

    def _vector(self, v, what) -> np.ndarray:
        v = np.asarray(v, dtype=float).reshape(-1)
        if v.shape != (len(self.states),):
            raise SynthesisError(
                f"{self.name}.step: {what} has {v.size} entries, the plant has {len(self.states)} "
                f"states ({', '.join(self.states)})"
            )
        return v

    # --------------------------------------------------------------- reporting
    @property
    def continuous_poles(self) -> np.ndarray:
        """Closed-loop poles as s-plane eigenvalues, 1/s (``ln z / T`` for discrete)."""
        if not self.discrete:
            return self.poles
        with np.errstate(divide="ignore"):
            return np.log(self.poles.astype(complex)) / float(self.sample_time)

    def pole_table(self) -> list[dict]:
        """Poles with natural frequency (rad/s) and damping ratio, sorted by frequency."""
        s = self.continuous_poles
        rows = []
        for p, sp in zip(self.poles, s, strict=True):
            if abs(p.imag) <= 1e-9 * abs(p):  # round-off imaginary parts of real poles
                p, sp = complex(p.real, 0.0), complex(sp.real, 0.0)
            wn = float(abs(sp))
            zeta = float(-sp.real / wn) if wn > 0 else 1.0
            rows.append({"pole": complex(p), "wn_rad_s": wn, "damping": zeta})
        rows.sort(key=lambda r: (r["wn_rad_s"], r["pole"].imag))
        return rows

    def to_dict(self) -> dict:
        """JSON-ready summary: names, units, gains, poles, settings."""
        return {
            "name": self.name,
            "kind": self.kind,
            "discrete": self.discrete,
            "sample_time_s": self.sample_time,
            "states": list(self.states),
            "inputs": list(self.inputs),
            "dropped_states": list(self.dropped),
            "integrated_states": list(self.integrated),
            "K": self.K.tolist(),
            "K_units": "input unit per state unit (N/m, N/(m/s), N*m/rad, ...)",
            "K_i": self.K_i.tolist(),
            "K_i_units": "input unit per (state unit*s)",
            "feedforward": self.feedforward.tolist(),
            "input_limits": [None if not np.isfinite(v) else float(v) for v in self.input_limits],
            "poles": [[float(p.real), float(p.imag)] for p in self.poles],
            "poles_units": "z (dimensionless)" if self.discrete else "1/s",
            "pole_table": [
                {"pole": [r["pole"].real, r["pole"].imag], "wn_rad_s": r["wn_rad_s"],
                 "damping": r["damping"]} for r in self.pole_table()
            ],
            "riccati_residual_rel": self.riccati_residual,
            "riccati_method": self.method,
            "saturate": self.saturate,
        }

    def arrays(self) -> dict[str, np.ndarray]:
        """Matrices for an ``.npz``."""
        return {"K": self.K, "K_i": self.K_i, "P": self.P, "Q": self.Q, "R": self.R,
                "poles": self.poles, "feedforward": self.feedforward}


# ---------------------------------------------------------------------------- numerics
def riccati_residual(A, B, Q, R, P, *, discrete: bool) -> float:
    """Relative residual of the algebraic Riccati equation.

    ``CARE: AᵀP + PA − PBR⁻¹BᵀP + Q``; ``DARE: AᵀPA − P − AᵀPB (R + BᵀPB)⁻¹ BᵀPA + Q``; the
    Frobenius norm of the residual divided by the sum of the norms of the terms.
    """
    A, B, Q, R, P = (np.asarray(M, dtype=float) for M in (A, B, Q, R, P))
    if discrete:
        G = R + B.T @ P @ B
        terms = [A.T @ P @ A, -P, -A.T @ P @ B @ np.linalg.solve(G, B.T @ P @ A), Q]
    else:
        terms = [A.T @ P, P @ A, -P @ B @ np.linalg.solve(R, B.T @ P), Q]
    res = sum(terms)
    return float(np.linalg.norm(res) / max(sum(np.linalg.norm(t) for t in terms), 1e-300))


def _solve(A, B, Q, R, *, discrete: bool, method: str | None, where: str, name: str):
    """Riccati solve through python-control; retry with scipy if slycot complains."""
    import control

    fn = control.dlqr if discrete else control.lqr
    methods = [method] if method is not None else [None, "scipy"]
    last = None
    for m in methods:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                K, P, _ = fn(A, B, Q, R) if m is None else fn(A, B, Q, R, method=m)
            used = m or ("slycot" if _has_slycot() else "scipy")
            return np.asarray(K, dtype=float), np.asarray(P, dtype=float), used
        except (Warning, ValueError, np.linalg.LinAlgError, ArithmeticError) as e:
            last = e
        except Exception as e:  # slycot raises its own error types
            last = e
    msg = str(last).splitlines()[0] if str(last) else type(last).__name__
    raise SynthesisError(
        f"{where}: {name} Riccati solve failed ({msg}): check that Q and R are positive "
        "(semi)definite and every mode is controllable and weighted"
    ) from last


def _has_slycot() -> bool:
    try:
        import slycot  # noqa: F401
    except ImportError:
        return False
    return True


def augment_integrators(A, B, states, integrated, *, discrete: bool, sample_time=None):
    """The LQI augmented plant.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
    states : sequence of str
        Names of the n states.
    integrated : sequence of str
        States whose error is integrated (n_i of them).
    discrete : bool
        Build the discrete integrator form ``z[k+1] = z[k] + T C_I x[k]``.
    sample_time : float
        T, s (discrete only).

    Returns
    -------
    A_a : (n + n_i, n + n_i) array
    B_a : (n + n_i, m) array
    C_I : (n_i, n) array
        Selects the integrated states.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    states = list(states)
    n, m = B.shape
    ni = len(integrated)
    C_I = np.zeros((ni, n))
    for i, s in enumerate(integrated):
        C_I[i, states.index(s)] = 1.0
    Aa = np.zeros((n + ni, n + ni))
    Aa[:n, :n] = A
    if discrete:
        Aa[n:, :n] = float(sample_time) * C_I
        Aa[n:, n:] = np.eye(ni)
    else:
        Aa[n:, :n] = C_I
    Ba = np.vstack([B, np.zeros((ni, m))])
    return Aa, Ba, C_I


def _check_R(R, where):
    R = np.asarray(R, dtype=float)
    if not np.all(np.isfinite(R)):
        raise SynthesisError(
            f"{where}: [control.weights] input R has non-finite entries: {np.diag(R).tolist()}")
    if not np.allclose(R, R.T, rtol=1e-12, atol=0.0):
        raise SynthesisError(f"{where}: [control.weights] input R must be symmetric")
    ev = np.linalg.eigvalsh(R)
    if ev.size and ev.min() <= 0.0:
        raise SynthesisError(
            f"{where}: [control.weights] input R = diag {np.diag(R).tolist()} must be positive "
            "definite (every input weight > 0)"
        )


def _check_Q(Q, where):
    Q = np.asarray(Q, dtype=float)
    if not np.all(np.isfinite(Q)):
        raise SynthesisError(f"{where}: [control.weights] state Q has non-finite entries")
    ev = np.linalg.eigvalsh(0.5 * (Q + Q.T))
    if ev.size and ev.min() < -1e-12 * max(1.0, float(np.abs(ev).max())):
        raise SynthesisError(f"{where}: [control.weights] state Q must be positive semidefinite "
                             f"(smallest eigenvalue {ev.min():.3g})")


def _design(
    A, B, Q, R, *, states_full, keep, inputs, integrated, discrete, sample_time, xscale,
    uscale, name, where, method, input_limits, saturate, feedforward_A,
) -> LQRController:
    """Synthesis on the kept (and augmented) states; returns a full-state controller."""
    n_full = len(states_full)
    kept = [s for s, k in zip(states_full, keep, strict=True) if k]
    aug_names = kept + [f"int_{s}" for s in integrated]
    _check_R(R, where)
    _check_Q(Q, where)
    check_stabilizable(A, B, aug_names, inputs, discrete=discrete, state_scale=xscale,
                       input_scale=uscale, where=where)
    # Riccati: (A, Q^½) must have no unobservable mode on the boundary
    qd = np.sqrt(np.clip(np.diag(Q), 0.0, None))
    Cq = np.diag(qd)[qd > 0]
    if Cq.shape[0] < Q.shape[0]:
        check_detectable(
            A, Cq, aug_names, discrete=discrete, state_scale=xscale, output_scale=np.ones(Cq.shape[0]),
            where=where, seen_by=f"the {name} state weights Q",
            fix="give those states a weight in [control.weights] state (or use bryson_state_max)",
        )
    Tx = np.diag(xscale)
    Tu = np.diag(uscale)
    Tx_inv = np.diag(1.0 / xscale)
    As = Tx_inv @ A @ Tx
    Bs = Tx_inv @ B @ Tu
    Qs = Tx @ Q @ Tx
    Rs = Tu @ R @ Tu
    Ks, Ps, used = _solve(As, Bs, Qs, Rs, discrete=discrete, method=method, where=where, name=name)
    residual = riccati_residual(As, Bs, Qs, Rs, Ps, discrete=discrete)
    if not np.isfinite(residual) or residual > RICCATI_RTOL:
        raise SynthesisError(
            f"{where}: {name} Riccati residual {residual:.3g} exceeds {RICCATI_RTOL:g}: the "
            "weights are too ill-conditioned; widen the spread of [control.weights]"
        )
    K = Tu @ Ks @ Tx_inv
    P = Tx_inv @ Ps @ Tx_inv
    poles = np.linalg.eigvals(A - B @ K)
    stable = np.all(np.abs(poles) < 1.0) if discrete else np.all(poles.real < 0.0)
    if not stable:
        worst = poles[np.argmax(np.abs(poles) if discrete else poles.real)]
        bound = "|z| < 1" if discrete else "Re < 0"
        raise SynthesisError(
            f"{where}: {name} closed loop is not stable: pole {worst:.6g} violates {bound}; "
            "check the weights and the sample time"
        )
    # back to the full plant state (dropped states get zero gain)
    nk = len(kept)
    ni = len(integrated)
    m = B.shape[1]
    Kfull = np.zeros((m, n_full))
    Kfull[:, keep] = K[:, :nk]
    Ki = K[:, nk:] if ni else np.zeros((m, 0))
    idx = np.r_[np.flatnonzero(keep), n_full + np.arange(ni)].astype(int)
    Pfull = np.zeros((n_full + ni, n_full + ni))
    Pfull[np.ix_(idx, idx)] = P
    # steady-state feedforward on the kept states: B u = -A r  (or B_d u = (I - A_d) r)
    Ak, Bk = feedforward_A
    Nu_k = -np.linalg.pinv(Bk) @ Ak
    Nu = np.zeros((m, n_full))
    Nu[:, keep] = Nu_k
    return LQRController(
        name=name, discrete=discrete, sample_time=sample_time, states=tuple(states_full),
        inputs=tuple(inputs), dropped=tuple(s for s, k in zip(states_full, keep, strict=True) if not k),
        integrated=tuple(integrated), K=Kfull, K_i=Ki, P=Pfull, Q=np.asarray(Q, float),
        R=np.asarray(R, float), poles=poles, riccati_residual=residual, method=used,
        feedforward=Nu, input_limits=np.asarray(input_limits, dtype=float), saturate=saturate,
    )


def _plant_parts(plant, weights, discrete: bool, where: str):
    states = tuple(plant.states)
    if weights.inputs != tuple(plant.inputs):
        raise SynthesisError(
            f"{where}: weights are for inputs {weights.inputs}, the plant has {plant.inputs}")
    keep = np.array([s not in weights.dropped for s in states])
    if discrete:
        if plant.discrete is None:
            raise SynthesisError(f"{where}: [control] sample_time_s is required for a discrete design")
        A = np.asarray(plant.discrete.A, dtype=float)
        B = np.asarray(plant.discrete.B, dtype=float)
        T = float(plant.discrete.dt)
    else:
        A, B, T = plant.A, plant.B, plant.sample_time
    Ac = plant.A
    drop = ~keep
    if drop.any():
        # dropping is exact only when the kept dynamics do not depend on the dropped states
        coupling = np.abs(Ac[np.ix_(keep, drop)]).max() if keep.any() else 0.0
        ref = max(np.abs(Ac).max(), 1e-300)
        if coupling > 1e-9 * ref:
            cols = [s for s, d in zip(states, drop, strict=True) if d]
            raise SynthesisError(
                f"{where}: [control.weights] drop_states = {cols} cannot be dropped: the kept states "
                f"depend on them (|A| coupling {coupling:.3g} against {ref:.3g}); drop only decoupled "
                "modes such as the free rotation about an axisymmetric magnet's axis"
            )
    return states, keep, A[np.ix_(keep, keep)], B[keep], T


def lqr(
    plant, weights, *, discrete: bool = False, method: str | None = None, where: str = "design",
    saturate: bool = True, sample_time: float | None = None, input_limits=None,
) -> LQRController:
    """LQR on a :class:`~fpcontrol.plant.linearization.LinearPlant`.

    Parameters
    ----------
    plant : LinearPlant
        Named plant; ``plant.discrete`` is used when ``discrete``.
    weights : Weights
        Q on the kept states, R on the inputs, scales (:func:`weight_matrices`).
    discrete : bool
        Design on the ZOH plant with ``control.dlqr`` instead of ``control.lqr``.
    method : {None, "slycot", "scipy"}, keyword-only
        Riccati solver; None tries python-control's default and falls back to scipy on a
        warning or failure.
    where : str
        Prefix of error messages (the design file).
    saturate : bool
        Whether ``step`` clips to the actuator limits.
    sample_time : float, optional
        Step period of a continuous design, s (defaults to the plant's).
    input_limits : (m,) array, optional
        Actuator limits in input units for ``step``'s saturation (none when omitted).

    Returns
    -------
    LQRController

    Raises
    ------
    SynthesisError
        Uncontrollable or unweighted boundary modes, R not positive definite, a failed
        Riccati solve, an unstable closed loop.
    """
    states, keep, A, B, T = _plant_parts(plant, weights, discrete, where)
    lim = _limits(plant, input_limits)
    Ac, Bc = plant.A[np.ix_(keep, keep)], plant.B[keep]
    ff = (A - np.eye(A.shape[0]), B) if discrete else (Ac, Bc)
    return _design(
        A, B, weights.Q, weights.R, states_full=states, keep=keep, inputs=plant.inputs,
        integrated=(), discrete=discrete, sample_time=T if discrete else (sample_time or T),
        xscale=np.asarray(weights.state_scale, float), uscale=np.asarray(weights.input_scale, float),
        name="dlqr" if discrete else "lqr", where=where, method=method, input_limits=lim,
        saturate=saturate, feedforward_A=ff,
    )


def _limits(plant, input_limits):
    if input_limits is None:
        return np.full(len(plant.inputs), np.inf)
    lim = np.asarray(input_limits, dtype=float).reshape(-1)
    if lim.shape != (len(plant.inputs),):
        raise SynthesisError(f"input_limits has {lim.size} entries, the plant has {len(plant.inputs)} inputs")
    return lim


def lqi(
    plant, weights, settings, *, discrete: bool = False, method: str | None = None,
    where: str = "design", saturate: bool = True, sample_time: float | None = None,
    input_limits=None,
) -> LQRController:
    """LQR with integral action on chosen states (LQI).

    Parameters
    ----------
    plant : LinearPlant
    weights : Weights
    settings : LQISettings
        ``outputs`` (states to integrate) and ``integral`` (explicit weights, 1/(unit·s)²)
        or ``bryson_integral_max`` (allowed integral, unit·s); by default
        ``Q_I = Q_out / τ²`` with τ = :data:`DEFAULT_INTEGRAL_TIME_S`.
    discrete : bool
        Discrete integrator form ``z[k+1] = z[k] + T (x_I[k] − r_I)`` on the ZOH plant.
    method, where, saturate, sample_time, input_limits
        As for :func:`lqr`.

    Returns
    -------
    LQRController
        With ``integrated`` and ``K_i`` set.

    Raises
    ------
    SynthesisError
        As :func:`lqr`; an integrated state that is dropped; integrators that cannot be
        driven (a transmission zero at 0 / 1).
    """
    states, keep, A, B, T = _plant_parts(plant, weights, discrete, where)
    kept = [s for s, k in zip(states, keep, strict=True) if k]
    outs = tuple(settings.outputs)
    for s in outs:
        if s not in kept:
            raise SynthesisError(
                f"{where}: [control.lqi] outputs names {s!r}, which is "
                f"{'dropped by drop_states' if s in states else 'not a plant state'}"
            )
    Aa, Ba, _ = augment_integrators(A, B, kept, outs, discrete=discrete, sample_time=T)
    qi = np.empty(len(outs))
    zscale = np.empty(len(outs))
    xs = np.asarray(weights.state_scale, dtype=float)
    qdiag = np.diag(weights.Q)
    for i, s in enumerate(outs):
        j = kept.index(s)
        if s in settings.integral:
            qi[i] = settings.integral[s]
        elif s in settings.bryson_integral_max:
            qi[i] = 1.0 / settings.bryson_integral_max[s] ** 2
        else:
            base = qdiag[j] if qdiag[j] > 0 else 1.0 / xs[j] ** 2
            qi[i] = base / DEFAULT_INTEGRAL_TIME_S**2
        zscale[i] = 1.0 / np.sqrt(qi[i])
    Qa = np.zeros((len(kept) + len(outs),) * 2)
    Qa[: len(kept), : len(kept)] = weights.Q
    Qa[len(kept):, len(kept):] = np.diag(qi)
    lim = _limits(plant, input_limits)
    Ac, Bc = plant.A[np.ix_(keep, keep)], plant.B[keep]
    ff = (A - np.eye(A.shape[0]), B) if discrete else (Ac, Bc)
    return _design(
        Aa, Ba, Qa, weights.R, states_full=states, keep=keep, inputs=plant.inputs,
        integrated=outs, discrete=discrete, sample_time=T if discrete else (sample_time or T),
        xscale=np.r_[xs, zscale], uscale=np.asarray(weights.input_scale, float),
        name="dlqi" if discrete else "lqi", where=where, method=method, input_limits=lim,
        saturate=saturate, feedforward_A=ff,
    )
