"""LQR and LQI, continuous and discrete, on the named linear plant (python-control).

The Riccati equations are solved by :func:`fpcontrol.controllers.riccati.solve_riccati`
in coordinates scaled by :attr:`Weights.state_scale` / :attr:`Weights.input_scale` (the
Bryson maxima), which checks the residual and that ``eig(A − B K)`` (unscaled) is strictly
stable; the relative Riccati residual is reported.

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
from dataclasses import dataclass, field

import numpy as np

from .._display import Display, displayed
from ..design.control import LQISettings
from .base import StepResult, SynthesisError
from .checks import check_decoupled, check_detectable, check_stabilizable
from .riccati import solve_riccati
from .status import SolveStatus
from .weights import Weights

__all__ = [
    "LQRController",
    "LQRSettings",
    "lqr",
    "lqi",
    "augment_integrators",
    "DEFAULT_INTEGRAL_TIME_S",
]

#: Default integral time τ (s) when ``[control.lqi]`` gives no integral weights: the
#: integral of the error is allowed to reach ``x_max · τ`` (Bryson), i.e. ``Q_I = Q / τ²``.
DEFAULT_INTEGRAL_TIME_S = 0.1


@displayed
@dataclass
class LQRController:
    """An LQR or LQI law with its synthesis data; a sampled controller with a step method.

    Built by :func:`lqr` and :func:`lqi`.

    Parameters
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
    saturate : bool
        Whether ``step`` clips the input to ``input_limits`` (and holds the integrators
        while it does).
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
        """The unsaturated input ``u_ff − K (x − r) − K_I z`` (no state update).

        Parameters
        ----------
        x : (n,) array
            State deviation from the equilibrium, plant order (SI).
        reference : (n,) array, optional
            Commanded state deviation (zeros when None).
        z : (n_i,) array, optional
            Integrator state, state unit·s; the controller's own when None.

        Returns
        -------
        (m,) array
            Input, input units.
        """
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
            ``status=SolveStatus.CLOSED_FORM``, never a fallback; ``info["saturated"]``
            tells whether the input was clipped (then the integrators hold: conditional
            anti-windup).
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
        return StepResult(u=u, status=SolveStatus.CLOSED_FORM, fallback=False, iterations=0,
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

    def to_statespace(self, name: str | None = None):
        """The sampled law as a discrete ``control.StateSpace`` with named signals.

        Inputs: the state deviation (the plant's state names) and the reference
        (``<state>_ref``); outputs: the plant's inputs; states: the integrators
        ``int_<state>``. Equal to :meth:`step` while no input saturates
        (:func:`fpcontrol.controllers.iosys.lqr_statespace`).

        Parameters
        ----------
        name : str, optional
            System name (the controller's by default).
        """
        from .iosys import lqr_statespace

        return lqr_statespace(self, name=name)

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

    def _display(self):
        poles = np.asarray(self.poles)
        if poles.size:
            rho = np.abs(poles).max() if self.discrete else poles.real.max()
            stab = f"{'max |z|' if self.discrete else 'max Re'} {rho:.4g}"
        else:
            stab = "no poles"
        ts = "" if self.sample_time is None else f"Ts {self.sample_time:g} s"
        return Display("LQRController", [repr(self.name), f"K {self.K.shape[0]}x{self.K.shape[1]}",
                                         stab, ts, f"{self.method} Riccati"], [
            ("name", self.name), ("discrete design", self.discrete),
            ("sample time (s)", self.sample_time if self.sample_time is not None else "none"),
            ("gain shape", f"{self.K.shape[0]} × {self.K.shape[1]}"),
            ("integrated states", ", ".join(self.integrated) or "none"),
            ("dropped states", ", ".join(self.dropped) or "none"),
            ("closed-loop poles", poles.size), ("stability", stab),
            ("Riccati solver", self.method), ("Riccati residual", float(self.riccati_residual)),
            ("saturates", self.saturate),
        ])


# ---------------------------------------------------------------------------- numerics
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


# ---------------------------------------------------------------------------- settings
@dataclass(frozen=True)
class LQRSettings:
    """How an LQR or LQI law is synthesized (filled by :func:`synthesize`, not a file section).

    Parameters
    ----------
    discrete : bool
        Design on the ZOH plant with the DARE instead of the CARE.
    method : {None, "slycot", "scipy"}
        Riccati solver (:func:`~fpcontrol.controllers.riccati.solve_riccati`); None tries
        python-control's default and falls back to scipy on a warning or failure.
    saturate : bool
        Whether ``step`` clips to the actuator limits.
    sample_time : float, optional
        Step period of a continuous design, s (defaults to the plant's).
    input_limits : (m,) array, optional
        Actuator limits in input units for ``step``'s saturation (none when omitted).
    """

    discrete: bool = False
    method: str | None = None
    saturate: bool = True
    sample_time: float | None = None
    input_limits: np.ndarray | None = None


@dataclass(frozen=True)
class _Synthesis:
    """One LQR/LQI synthesis problem on the kept (and, for LQI, augmented) states."""

    A: np.ndarray  # kept (augmented) state matrix, continuous or discrete
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    states: tuple[str, ...]  # the plant's full state names
    keep: np.ndarray  # bool over ``states``
    inputs: tuple[str, ...]
    integrated: tuple[str, ...]
    state_scale: np.ndarray  # kept (augmented) states
    input_scale: np.ndarray
    feedforward: tuple[np.ndarray, np.ndarray]  # (A_ff, B_ff): B_ff u = −A_ff r on the kept states
    sample_time: float | None
    input_limits: np.ndarray
    name: str


def _design(prob: _Synthesis, settings: LQRSettings, where: str) -> LQRController:
    """Synthesis on the kept (and augmented) states; returns a full-state controller."""
    discrete, name = settings.discrete, prob.name
    n_full = len(prob.states)
    kept = [s for s, k in zip(prob.states, prob.keep, strict=True) if k]
    aug_names = kept + [f"int_{s}" for s in prob.integrated]
    A, B, Q, R = prob.A, prob.B, prob.Q, prob.R
    _check_R(R, where)
    _check_Q(Q, where)
    check_stabilizable(A, B, aug_names, prob.inputs, discrete=discrete, state_scale=prob.state_scale,
                       input_scale=prob.input_scale, where=where)
    # Riccati: (A, Q^½) must have no unobservable mode on the boundary
    qd = np.sqrt(np.clip(np.diag(Q), 0.0, None))
    Cq = np.diag(qd)[qd > 0]
    if Cq.shape[0] < Q.shape[0]:
        check_detectable(
            A, Cq, aug_names, discrete=discrete, state_scale=prob.state_scale,
            output_scale=np.ones(Cq.shape[0]), where=where, seen_by=f"the {name} state weights Q",
            fix="give those states a weight in [control.weights] state (or use bryson_state_max)",
        )
    sol = solve_riccati(A, B, Q, R, discrete=discrete, state_scale=prob.state_scale,
                        input_scale=prob.input_scale, method=settings.method, where=where, name=name)
    # back to the full plant state (dropped states get zero gain)
    keep = prob.keep
    nk = len(kept)
    ni = len(prob.integrated)
    m = B.shape[1]
    Kfull = np.zeros((m, n_full))
    Kfull[:, keep] = sol.K[:, :nk]
    Ki = sol.K[:, nk:] if ni else np.zeros((m, 0))
    idx = np.r_[np.flatnonzero(keep), n_full + np.arange(ni)].astype(int)
    Pfull = np.zeros((n_full + ni, n_full + ni))
    Pfull[np.ix_(idx, idx)] = sol.P
    # steady-state feedforward on the kept states: B u = -A r  (or B_d u = (I - A_d) r)
    Ak, Bk = prob.feedforward
    Nu = np.zeros((m, n_full))
    Nu[:, keep] = -np.linalg.pinv(Bk) @ Ak
    return LQRController(
        name=name, discrete=discrete, sample_time=prob.sample_time, states=tuple(prob.states),
        inputs=tuple(prob.inputs), dropped=tuple(s for s, k in zip(prob.states, keep, strict=True) if not k),
        integrated=tuple(prob.integrated), K=Kfull, K_i=Ki, P=Pfull, Q=np.asarray(Q, float),
        R=np.asarray(R, float), poles=sol.poles, riccati_residual=sol.residual, method=sol.method,
        feedforward=Nu, input_limits=prob.input_limits, saturate=settings.saturate,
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
    # dropping is exact only when the kept dynamics do not depend on the dropped states
    check_decoupled(plant.A, states, keep, where=where)
    return states, keep, A[np.ix_(keep, keep)], B[keep], T


def _common(plant, settings: LQRSettings, keep, A, B, T):
    """Input limits, feedforward data and step period shared by :func:`lqr` and :func:`lqi`."""
    lim = _limits(plant, settings.input_limits)
    Ac, Bc = plant.A[np.ix_(keep, keep)], plant.B[keep]
    ff = (A - np.eye(A.shape[0]), B) if settings.discrete else (Ac, Bc)
    period = T if settings.discrete else (settings.sample_time or T)
    return lim, ff, period


def lqr(plant, settings: LQRSettings | None, weights: Weights, *, where: str = "design") -> LQRController:
    """LQR on a :class:`~fpcontrol.plant.linearization.LinearPlant`.

    Parameters
    ----------
    plant : LinearPlant
        Named plant; ``plant.discrete`` is used when ``settings.discrete``.
    settings : LQRSettings or None
        Continuous or discrete design, Riccati method, saturation, step period and input
        limits; None for the defaults (continuous, no limits).
    weights : Weights
        Q on the kept states, R on the inputs, scales (:func:`weight_matrices`).
    where : str, keyword-only
        Prefix of error messages (the design file).

    Returns
    -------
    LQRController

    Raises
    ------
    SynthesisError
        Uncontrollable or unweighted boundary modes, R not positive definite, a dropped
        state the kept ones depend on, a failed Riccati solve, an unstable closed loop.
    """
    settings = settings or LQRSettings()
    states, keep, A, B, T = _plant_parts(plant, weights, settings.discrete, where)
    lim, ff, period = _common(plant, settings, keep, A, B, T)
    prob = _Synthesis(
        A=A, B=B, Q=weights.Q, R=weights.R, states=states, keep=keep, inputs=tuple(plant.inputs),
        integrated=(), state_scale=np.asarray(weights.state_scale, float),
        input_scale=np.asarray(weights.input_scale, float), feedforward=ff, sample_time=period,
        input_limits=lim, name="dlqr" if settings.discrete else "lqr",
    )
    return _design(prob, settings, where)


def _limits(plant, input_limits):
    if input_limits is None:
        return np.full(len(plant.inputs), np.inf)
    lim = np.asarray(input_limits, dtype=float).reshape(-1)
    if lim.shape != (len(plant.inputs),):
        raise SynthesisError(f"input_limits has {lim.size} entries, the plant has {len(plant.inputs)} inputs")
    return lim


def lqi(plant, settings: LQISettings, weights: Weights, *, lqr_settings: LQRSettings | None = None,
        where: str = "design") -> LQRController:
    """LQR with integral action on chosen states (LQI).

    Parameters
    ----------
    plant : LinearPlant
        Named plant; ``plant.discrete`` is used for a discrete design.
    settings : LQISettings
        ``outputs`` (states to integrate) and ``integral`` (explicit weights, 1/(unit·s)²)
        or ``bryson_integral_max`` (allowed integral, unit·s); by default
        ``Q_I = Q_out / τ²`` with τ = :data:`DEFAULT_INTEGRAL_TIME_S`.
    weights : Weights
        Q on the kept states, R on the inputs, scales.
    lqr_settings : LQRSettings, optional, keyword-only
        As for :func:`lqr`; with ``discrete`` the integrator is the discrete form
        ``z[k+1] = z[k] + T (x_I[k] − r_I)`` on the ZOH plant.
    where : str, keyword-only
        Prefix of error messages (the design file).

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
    opts = lqr_settings or LQRSettings()
    states, keep, A, B, T = _plant_parts(plant, weights, opts.discrete, where)
    kept = [s for s, k in zip(states, keep, strict=True) if k]
    outs = tuple(settings.outputs)
    for s in outs:
        if s not in kept:
            raise SynthesisError(
                f"{where}: [control.lqi] outputs names {s!r}, which is "
                f"{'dropped by drop_states' if s in states else 'not a plant state'}"
            )
    Aa, Ba, _ = augment_integrators(A, B, kept, outs, discrete=opts.discrete, sample_time=T)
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
    lim, ff, period = _common(plant, opts, keep, A, B, T)
    prob = _Synthesis(
        A=Aa, B=Ba, Q=Qa, R=weights.R, states=states, keep=keep, inputs=tuple(plant.inputs),
        integrated=outs, state_scale=np.r_[xs, zscale], input_scale=np.asarray(weights.input_scale, float),
        feedforward=ff, sample_time=period, input_limits=lim, name="dlqi" if opts.discrete else "lqi",
    )
    return _design(prob, opts, where)
