"""Stability margins of the loop broken at the plant input, continuous and sampled-data.

The loop transfer ``L`` maps an input injected at the plant input to minus the
controller's output, so that the closed loop is ``u = −L u`` (negative unity feedback):

* **discrete** (sampled-data, what flies): ZOH plant ``(A_d, B_d)`` at the controller's
  sample time, the computation delay as ``z⁻ᵈ`` per input, the discrete controller;
* **continuous**: the analog plant ``(A, B)`` with the same gains (integrators as ``1/s``),
  the computation delay ``d·T`` as a third-order Padé approximant, sampling itself ignored.

Margins:

* **loop-at-a-time** per input channel ``j`` (channel ``j`` broken, the others closed):
  the gain margin is the smallest gain change (up or down) of that channel that makes the
  closed loop unstable, found on the closed-loop eigenvalues (bisection), because the
  undamped pinning modes put open-loop poles on the stability boundary where crossover
  formulas report spurious zero margins; the phase margin is python-control's
  :func:`control.stability_margins` at every gain crossover (the smallest);
* **MIMO disk margin** (balanced, skew 0): ``α = 1 / max_ω μ(S − I/2)`` with
  ``S = (I + L)⁻¹`` and ``μ`` the structured singular value over independent complex
  scalar perturbations per channel, upper bound by slycot's ``ab13md`` — the quantity of
  python-control's :func:`control.disk_margins` (which calls slycot's ``ab13md`` for
  the μ upper bound). Here the same upper bound ``min_D σ̄(D M D⁻¹)`` is minimized
  directly (:func:`_mu`) on the channel-scaled loop: on these stiff, badly scaled loops
  ``ab13md`` takes seconds per frequency (a minute per design); the tests hold the two
  against each other. Disk-based gain and phase margins follow from α.

References
----------
Seiler, Packard & Gahinet, "An introduction to disk margins", IEEE Control Systems
Magazine 40(5), 2020 (eqs. for α, the disk gain and phase margins).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .._json import jsonable
from ..errors import SimulationError

__all__ = [
    "ChannelMargins",
    "LoopMargins",
    "loop_at_input",
    "loop_margins",
    "controller_state_space",
    "disk_margin",
    "gain_margin_by_eigenvalues",
    "GAIN_SEARCH_MAX",
]

#: Largest gain change searched for instability, 1000× = 60 dB either way.
GAIN_SEARCH_MAX = 1000.0


@dataclass(frozen=True)
class ControllerSS:
    """Linear controller ``x_c⁺ = A x_c + B x``, ``u = C x_c + D x`` (input: plant state)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


@dataclass(frozen=True)
class ChannelMargins:
    """Loop-at-a-time margins of one input channel.

    Attributes
    ----------
    channel : str
    gain_margin_db : float
        ``min(upward, downward)``; ``inf`` when no gain change up to 60 dB destabilizes.
    gain_margin_up_db, gain_margin_down_db : float
    phase_margin_deg : float
        Smallest over gain crossovers; ``inf`` without a crossover.
    crossover_rad_s : float
        Frequency of the phase margin (nan without one).
    """

    channel: str
    gain_margin_db: float
    gain_margin_up_db: float
    gain_margin_down_db: float
    phase_margin_deg: float
    crossover_rad_s: float


@dataclass(frozen=True)
class LoopMargins:
    """Margins of one loop form (``"discrete"`` or ``"continuous"``).

    Attributes
    ----------
    form : str
    stable : bool
        Closed-loop stability of the nominal linear loop.
    spectral_abscissa : float
        Largest real part (continuous, 1/s) or spectral radius (discrete) of the closed loop.
    channels : list of ChannelMargins
    disk_margin : float
        Balanced MIMO disk margin α (dimensionless); 0 when unstable.
    disk_gain_margin_db, disk_phase_margin_deg : float
    disk_frequency_rad_s : float
    delay_samples : int
    loop : tuple of arrays or None
        ``(A_L, B_L, C_L, D_L)`` of the loop broken at the input (:func:`loop_at_input`),
        kept for :meth:`channel_response`.
    sample_time : float or None, s
        Sample time of the discrete form (and of the continuous form's delay).
    """

    form: str
    stable: bool
    spectral_abscissa: float
    channels: list = field(default_factory=list)
    disk_margin: float = 0.0
    disk_gain_margin_db: float = 0.0
    disk_phase_margin_deg: float = 0.0
    disk_frequency_rad_s: float = float("nan")
    delay_samples: int = 0
    loop: tuple | None = field(default=None, repr=False, compare=False)
    sample_time: float | None = None

    @property
    def loop_system(self):
        """The loop broken at the plant input as a ``control.StateSpace`` (input ``u_i`` →
        ``−`` controller output ``y_i``; discrete with ``dt = sample_time`` or continuous),
        for python-control's ``stability_margins``, ``feedback`` and ``interconnect``;
        None when not kept."""
        if self.loop is None:
            return None
        import control

        AL, BL, CL, DL = self.loop
        m = BL.shape[1]
        dt = float(self.sample_time) if self.form == "discrete" else 0
        return control.ss(AL, BL, CL, DL, dt, inputs=[f"u{i}" for i in range(m)],
                          outputs=[f"y{i}" for i in range(m)], name=f"loop_at_input_{self.form}")

    def channel_system(self, j: int):
        """Channel ``j``'s SISO loop with the other channels closed, a ``control.StateSpace``
        (what the loop-at-a-time margins of :attr:`channels` are taken on).

        Parameters
        ----------
        j : int
            Input channel.
        """
        import control

        A, B, C, D = _close_others(*self.loop, j)
        dt = float(self.sample_time) if self.form == "discrete" else 0
        return control.ss(A, B, C, D, dt, name=f"channel_{j}_{self.form}")

    @property
    def gain_margin_db(self) -> float:
        return min((c.gain_margin_db for c in self.channels), default=math.inf) if self.stable else 0.0

    @property
    def phase_margin_deg(self) -> float:
        return min((c.phase_margin_deg for c in self.channels), default=math.inf) if self.stable else 0.0

    def requirement_value(self, key: str) -> tuple[float, str]:
        """Worst value for a margin requirement key and where it came from."""
        if not self.stable:
            return 0.0, f"closed loop unstable ({self._abscissa_text()})"
        if key == "min_gain_margin_db":
            c = min(self.channels, key=lambda c: c.gain_margin_db)
            return c.gain_margin_db, f"channel {c.channel}"
        if key == "min_phase_margin_deg":
            c = min(self.channels, key=lambda c: c.phase_margin_deg)
            return c.phase_margin_deg, f"channel {c.channel} at {c.crossover_rad_s:.4g} rad/s"
        if key == "min_disk_margin":
            return self.disk_margin, (f"at {self.disk_frequency_rad_s:.4g} rad/s (disk gain "
                                      f"{self.disk_gain_margin_db:.3g} dB, phase "
                                      f"{self.disk_phase_margin_deg:.3g} deg)")
        raise KeyError(key)

    def frequency_grid(self, points: int = 400) -> np.ndarray:
        """Log-spaced frequencies spanning the loop's dynamics, rad/s.

        From a hundredth of its slowest pole to the Nyquist frequency (discrete) or a
        hundred times its fastest pole (continuous), with the phase-crossover and
        disk-margin frequencies added so that they lie on the curve.
        """
        if self.loop is None:
            raise SimulationError("these margins keep no loop (made without loop_margins)")
        AL = self.loop[0]
        w = _frequency_grid(AL, self.form == "discrete", self.sample_time, points=2)
        lo, hi = float(w.min()), float(w.max())
        extra = [c.crossover_rad_s for c in self.channels] + [self.disk_frequency_rad_s]
        extra = [x for x in extra if math.isfinite(x) and lo <= x <= hi]
        return np.unique(np.r_[np.logspace(math.log10(lo), math.log10(hi), points), extra])

    def channel_response(self, omega=None) -> tuple[np.ndarray, np.ndarray]:
        """Frequency response of each channel's loop, the one its margins are taken on.

        Channel ``j``'s loop is broken at input ``j`` with the other channels closed
        (loop-at-a-time), in this form (``z = e^{jωT}`` for the discrete form).

        Parameters
        ----------
        omega : array, rad/s, optional
            Frequencies; :meth:`frequency_grid` by default.

        Returns
        -------
        omega : (K,) array, rad/s
        response : (m, K) complex array
            ``ℓ_j(jω)``, dimensionless (input units cancel around the loop).
        """
        w = self.frequency_grid() if omega is None else np.asarray(omega, dtype=float)
        if self.loop is None:
            raise SimulationError("these margins keep no loop (made without loop_margins)")
        AL, BL, CL, DL = self.loop
        disc = self.form == "discrete"
        out = np.empty((BL.shape[1], w.size), dtype=complex)
        for j in range(BL.shape[1]):
            a, b, c, d = _close_others(AL, BL, CL, DL, j)
            out[j] = _freqresp(a, b, c, d, w, disc, self.sample_time)[:, 0, 0]
        return w, out

    def _abscissa_text(self) -> str:
        what = "spectral radius" if self.form == "discrete" else "largest real part"
        return f"{what} {self.spectral_abscissa:.6g}"

    def to_dict(self) -> dict:
        return jsonable({
            "form": self.form, "stable": self.stable,
            "spectral_abscissa": self.spectral_abscissa, "delay_samples": self.delay_samples,
            "gain_margin_db": self.gain_margin_db, "phase_margin_deg": self.phase_margin_deg,
            "disk_margin": self.disk_margin, "disk_gain_margin_db": self.disk_gain_margin_db,
            "disk_phase_margin_deg": self.disk_phase_margin_deg,
            "disk_frequency_rad_s": self.disk_frequency_rad_s,
            "channels": [dict(c.__dict__) for c in self.channels],
        })


# ---------------------------------------------------------------------------- the loop
def controller_state_space(controller, *, discrete: bool, sample_time: float | None = None,
                           n_states: int = 12, scales=None) -> ControllerSS:
    """Linear state-space of a controller acting on the plant state.

    LQR/LQI controllers (``K``, ``K_i``, ``integrated``) give their gains and integrators;
    a gain matrix ``K`` means ``u = −K x``; any other controller with ``step`` is
    linearized by central differences of its first step from rest (its unconstrained local
    gain, e.g. an MPC away from its constraints), with perturbations ``1e-3 · scales``.
    """
    if isinstance(controller, np.ndarray):
        K = np.asarray(controller, dtype=float)
        return ControllerSS(np.zeros((0, 0)), np.zeros((0, K.shape[1])), np.zeros((K.shape[0], 0)), -K)
    if all(hasattr(controller, a) for a in ("K", "K_i", "integrated", "states")):
        K = np.asarray(controller.K, dtype=float)
        Ki = np.asarray(controller.K_i, dtype=float).reshape(K.shape[0], -1)
        idx = [list(controller.states).index(s) for s in controller.integrated]
        ni = len(idx)
        CI = np.zeros((ni, K.shape[1]))
        CI[np.arange(ni), idx] = 1.0
        if discrete:
            T = float(sample_time if sample_time is not None else controller.sample_time)
            return ControllerSS(np.eye(ni), T * CI, -Ki, -K)
        return ControllerSS(np.zeros((ni, ni)), CI, -Ki, -K)
    if not hasattr(controller, "step"):
        raise SimulationError(f"{type(controller).__name__} has no linear form: give K or step()")
    s = np.ones(n_states) if scales is None else np.asarray(scales, dtype=float)
    h = 1e-3 * s
    K = np.zeros((0, n_states))
    cols = []
    for i in range(n_states):
        e = np.zeros(n_states)
        e[i] = h[i]
        controller.reset()
        up = np.asarray(controller.step(e).u, dtype=float)
        controller.reset()
        dn = np.asarray(controller.step(-e).u, dtype=float)
        cols.append((up - dn) / (2.0 * h[i]))
    controller.reset()
    K = np.array(cols).T
    return ControllerSS(np.zeros((0, 0)), np.zeros((0, n_states)), np.zeros((K.shape[0], 0)), K)


def loop_at_input(A, B, ctrl: ControllerSS, *, discrete: bool, delay_samples: int = 0,
                  sample_time: float | None = None):
    """State-space ``(A_L, B_L, C_L, D_L)`` of ``L`` (input → −controller output).

    States: plant, controller, then the delay (``d`` samples per input in discrete form,
    a third-order Padé approximant of ``d·T`` per input in continuous form).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n, m = B.shape
    nc = ctrl.A.shape[0]
    # delay block: v -> u_p, per channel
    if delay_samples > 0 and discrete:
        d = int(delay_samples)
        Ad_ = np.zeros((d, d))
        Ad_[1:, :-1] = np.eye(d - 1)
        Bd_ = np.zeros((d, 1))
        Bd_[0, 0] = 1.0
        Cd_ = np.zeros((1, d))
        Cd_[0, -1] = 1.0
        Dd_ = np.zeros((1, 1))
    elif delay_samples > 0:
        import control

        if sample_time is None:
            raise SimulationError("a continuous loop with a delay needs the sample time")
        num, den = control.pade(delay_samples * float(sample_time), 3)
        ss = control.tf2ss(control.tf(num, den))
        Ad_, Bd_, Cd_, Dd_ = (np.asarray(M, dtype=float) for M in (ss.A, ss.B, ss.C, ss.D))
    else:
        Ad_ = np.zeros((0, 0))
        Bd_ = np.zeros((0, 1))
        Cd_ = np.zeros((1, 0))
        Dd_ = np.ones((1, 1))
    nd = Ad_.shape[0]
    Adel = np.kron(np.eye(m), Ad_)
    Bdel = np.kron(np.eye(m), Bd_)
    Cdel = np.kron(np.eye(m), Cd_)
    Ddel = np.kron(np.eye(m), Dd_)
    N = n + nc + m * nd
    AL = np.zeros((N, N))
    BL = np.zeros((N, m))
    ip, ic, idl = slice(0, n), slice(n, n + nc), slice(n + nc, N)
    # plant driven by the delayed input u_p = Cdel w + Ddel v
    AL[ip, ip] = A
    AL[ip, idl] = B @ Cdel
    BL[ip] = B @ Ddel
    AL[ic, ip] = ctrl.B
    AL[ic, ic] = ctrl.A
    AL[idl, idl] = Adel
    BL[idl] = Bdel
    CL = np.zeros((m, N))
    CL[:, ip] = -ctrl.D
    CL[:, ic] = -ctrl.C
    DL = np.zeros((m, m))
    return AL, BL, CL, DL


def _stability(Acl, discrete: bool) -> float:
    ev = np.linalg.eigvals(Acl) if Acl.size else np.zeros(0)
    if discrete:
        return float(np.max(np.abs(ev))) if ev.size else 0.0
    return float(np.max(ev.real)) if ev.size else -np.inf


def _is_stable(Acl, discrete: bool) -> bool:
    v = _stability(Acl, discrete)
    return v < 1.0 if discrete else v < 0.0


def _close_others(AL, BL, CL, DL, j):
    """SISO loop of channel j with the other channels closed (negative unity feedback)."""
    m = BL.shape[1]
    r = [i for i in range(m) if i != j]
    if not r:
        return AL, BL[:, [j]], CL[[j]], DL[np.ix_([j], [j])]
    Drr = DL[np.ix_(r, r)]
    E = np.linalg.inv(np.eye(len(r)) + Drr)
    A = AL - BL[:, r] @ E @ CL[r]
    B = BL[:, [j]] - BL[:, r] @ E @ DL[np.ix_(r, [j])]
    C = CL[[j]] - DL[np.ix_([j], r)] @ E @ CL[r]
    D = DL[np.ix_([j], [j])] - DL[np.ix_([j], r)] @ E @ DL[np.ix_(r, [j])]
    return A, B, C, D


def gain_margin_by_eigenvalues(A, B, C, D, *, discrete: bool, kmax: float = GAIN_SEARCH_MAX):
    """Upward and downward gain margins (ratios ≥ 1) of a SISO loop from closed-loop eigenvalues.

    The loop gain ``k`` multiplies the channel: ``A_cl(k) = A − k B (1 + k D)⁻¹ C``. Returns
    ``(k_up, 1/k_down)``: the smallest ``k > 1`` and the largest ``k < 1`` at which the closed
    loop is unstable, each to 1e-4 relative; ``inf`` when none within ``[1/kmax, kmax]``.
    """
    d = float(np.asarray(D).reshape(-1)[0]) if np.size(D) else 0.0

    def stable(k):
        den = 1.0 + k * d
        if abs(den) < 1e-14:
            return False
        return _is_stable(A - (k / den) * (B @ C), discrete)

    out = []
    for sign in (1, -1):
        grid = np.logspace(0, sign * np.log10(kmax), 241)[1:]
        prev = 1.0
        found = math.inf
        for k in grid:
            if not stable(k):
                lo, hi = prev, k  # stable at lo, unstable at hi
                while abs(np.log(hi / lo)) > 1e-4:
                    mid = math.sqrt(lo * hi)
                    if stable(mid):
                        lo = mid
                    else:
                        hi = mid
                found = math.sqrt(lo * hi)
                break
            prev = k
        out.append(found if sign > 0 else (1.0 / found if math.isfinite(found) and found > 0 else math.inf))
    return out[0], out[1]


def _phase_margin(A, B, C, D, *, discrete: bool, dt, omega=None):
    """Smallest phase margin over the gain crossovers ``|ℓ(jω)| = 1`` of a SISO loop (deg).

    Crossovers are bracketed on a dense grid (which includes every pole frequency) and
    refined by Brent's method; ``(inf, nan)`` without a crossover.
    """
    from scipy.optimize import brentq

    w = _frequency_grid(A, discrete, dt, points=3000) if omega is None else omega

    def resp(x):
        return _freqresp(A, B, C, D, np.atleast_1d(x), discrete, dt)[:, 0, 0]

    mag = np.abs(resp(w)) - 1.0
    best, wbest = math.inf, math.nan
    idx = np.flatnonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0)
    for i in idx:
        wc = brentq(lambda x: abs(resp(x)[0]) - 1.0, w[i], w[i + 1], xtol=1e-12 * w[i + 1], rtol=1e-12)
        pm = 180.0 - abs(math.degrees(float(np.angle(resp(wc)[0]))))
        if pm < best:
            best, wbest = pm, float(wc)
    return best, wbest


def _frequency_grid(AL, discrete: bool, dt, points: int = 500):
    ev = np.linalg.eigvals(AL) if AL.size else np.zeros(1)
    if discrete:
        ev = ev[np.abs(ev) > 1e-12]  # delay states sit at z = 0
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.log(ev.astype(complex)) / dt
    else:
        s = ev
    w = np.abs(s[np.isfinite(s)])
    w = w[w > 1e-9]
    lo = max((w.min() if w.size else 1.0) / 100.0, 1e-4)
    hi = np.pi / dt if discrete else max((w.max() if w.size else 1.0) * 100.0, 10.0)
    return np.unique(np.r_[np.logspace(np.log10(lo), np.log10(hi * (0.999 if discrete else 1.0)), points),
                           # either side of each pole frequency, never on it (L is infinite
                           # on an undamped pinning mode; S is not)
                           w[w < hi] * (1.0 - 1e-6), w[w < hi] * (1.0 + 1e-6)])


def _freqresp(AL, BL, CL, DL, w, discrete, dt):
    N = AL.shape[0]
    out = np.empty((w.size, CL.shape[0], BL.shape[1]), dtype=complex)
    for i, wi in enumerate(w):
        z = np.exp(1j * wi * dt) if discrete else 1j * wi
        try:
            out[i] = CL @ np.linalg.solve(z * np.eye(N) - AL, BL) + DL
        except np.linalg.LinAlgError:  # a pole exactly on the grid: nudge
            z *= 1.0 + 1e-9
            out[i] = CL @ np.linalg.solve(z * np.eye(N) - AL, BL) + DL
    return out


def _mu(M):
    """Upper bound of the structured singular value of ``M`` over complex scalar blocks.

    ``μ(M) ≤ min_D σ̄(D M D⁻¹)`` over positive diagonal ``D``: convex in ``log D``; minimized
    by L-BFGS with the gradient ``∂σ̄/∂ log d_i = σ̄ (|u_i|² − |v_i|²)`` (``u``, ``v`` the top
    singular vectors). Any ``D`` bounds μ from above, so a loose minimum errs on the safe
    side (a smaller disk margin). This is the bound slycot's ``ab13md`` computes.
    """
    m = M.shape[0]
    if m == 1:
        return float(abs(M[0, 0]))
    from scipy.optimize import minimize

    absM = np.abs(M)

    def f(x):
        lam = np.r_[0.0, x]
        e = np.exp(lam)
        Md = (e[:, None] * M) / e[None, :]
        U, sv, Vh = np.linalg.svd(Md)
        u, v = U[:, 0], Vh[0].conj()
        g = sv[0] * (np.abs(u) ** 2 - np.abs(v) ** 2)
        return sv[0], g[1:]

    # Osborne-like start: balance row and column sums of |M|
    lam = np.zeros(m)
    for _ in range(20):
        r = absM * np.exp(lam)[:, None] / np.exp(lam)[None, :]
        rs, cs = r.sum(axis=1) - np.diag(r), r.sum(axis=0) - np.diag(r)
        ok = (rs > 0) & (cs > 0)
        lam = lam + np.where(ok, 0.5 * np.log(np.where(ok, cs, 1.0) / np.where(ok, rs, 1.0)), 0.0)
    lam = np.clip(lam - lam[0], -30, 30)
    res = minimize(f, lam[1:], jac=True, method="L-BFGS-B", bounds=[(-30, 30)] * (m - 1),
                   options={"maxiter": 60, "gtol": 1e-10})
    return float(min(res.fun, f(lam[1:])[0], np.linalg.norm(M, 2)))


def disk_margin(AL, BL, CL, DL, *, discrete: bool, dt=None, scale=None, omega=None):
    """Balanced (skew 0) MIMO disk margin of ``L`` at the input.

    Returns ``(alpha, gain_margin_db, phase_margin_deg, frequency_rad_s)``.
    """
    m = BL.shape[1]
    D = np.ones(m) if scale is None else np.asarray(scale, dtype=float)
    Bs, Cs, Ds = BL / D[None, :] * 1.0, CL * D[:, None], DL * D[:, None] / D[None, :]
    w = _frequency_grid(AL, discrete, dt) if omega is None else np.asarray(omega, dtype=float)

    def alpha_at(ws):
        F = _freqresp(AL, Bs, Cs, Ds, ws, discrete, dt)
        out = np.empty(ws.size)
        for i in range(ws.size):
            S = np.linalg.inv(np.eye(m) + F[i])
            out[i] = 1.0 / max(_mu(S - 0.5 * np.eye(m)), 1e-300)
        return out

    a = alpha_at(w)
    i = int(np.argmin(a))
    if omega is None:  # refine around the worst grid point
        lo = w[max(i - 1, 0)]
        hi = w[min(i + 1, w.size - 1)]
        wf = np.linspace(lo, hi, 41)
        af = alpha_at(wf)
        if af.min() < a[i]:
            j = int(np.argmin(af))
            a_min, w_min = float(af[j]), float(wf[j])
        else:
            a_min, w_min = float(a[i]), float(w[i])
    else:
        a_min, w_min = float(a[i]), float(w[i])
    if a_min >= 2.0:
        return a_min, math.inf, 90.0, w_min
    gmin = (1.0 - a_min / 2.0) / (1.0 + a_min / 2.0)
    gmax = 1.0 / gmin
    dgm = 20.0 * math.log10(gmax)
    c = (1.0 + gmin * gmax) / (gmin + gmax)
    dpm = math.degrees(math.acos(min(1.0, c)))
    return a_min, dgm, dpm, w_min


def loop_margins(plant, controller, *, discrete: bool = True, delay_samples: int = 0,
                 sample_time: float | None = None, input_scale=None, state_scale=None) -> LoopMargins:
    """Loop-at-a-time and disk margins at the plant input.

    Parameters
    ----------
    plant : LinearPlant
        Continuous ``(A, B)`` and, for ``discrete``, the ZOH model at the controller's
        sample time (recomputed when ``sample_time`` differs from ``plant.discrete``'s).
    controller : LQRController, gain matrix, or controller with ``step``
        See :func:`controller_state_space`.
    discrete : bool
        Sampled-data (True) or continuous form.
    delay_samples : int
        Computation delay, samples.
    sample_time : float, s, optional
        Defaults to the controller's, then the plant's discrete model's.
    input_scale : (m,) array, optional
        Channel scaling for the μ computation (the actuator limits by default is a good
        choice; μ does not depend on it).
    state_scale : (12,) array, optional
        Perturbation scale when a controller must be linearized by differences.

    Returns
    -------
    LoopMargins
    """
    import control

    dt = sample_time or getattr(controller, "sample_time", None) or plant.sample_time
    if dt is None:
        raise SimulationError("margins need a sample time (controller or plant)")
    dt = float(dt)
    if discrete:
        if plant.discrete is not None and np.isclose(float(plant.discrete.dt), dt, rtol=1e-12):
            A, B = np.asarray(plant.discrete.A), np.asarray(plant.discrete.B)
        else:
            dsys = control.c2d(control.ss(plant.A, plant.B, np.eye(plant.A.shape[0]), 0), dt, "zoh")
            A, B = np.asarray(dsys.A), np.asarray(dsys.B)
    else:
        A, B = plant.A, plant.B
    ctrl = controller_state_space(controller, discrete=discrete, sample_time=dt,
                                  n_states=A.shape[0], scales=state_scale)
    AL, BL, CL, DL = loop_at_input(A, B, ctrl, discrete=discrete, delay_samples=delay_samples,
                                   sample_time=dt)
    Acl = AL - BL @ np.linalg.solve(np.eye(BL.shape[1]) + DL, CL)
    abscissa = _stability(Acl, discrete)
    stable = abscissa < 1.0 if discrete else abscissa < 0.0
    form = "discrete" if discrete else "continuous"
    if not stable:
        return LoopMargins(form=form, stable=False, spectral_abscissa=abscissa,
                           delay_samples=int(delay_samples), loop=(AL, BL, CL, DL), sample_time=dt)
    names = list(getattr(plant, "inputs", [f"u{j}" for j in range(B.shape[1])]))
    channels = []
    for j in range(BL.shape[1]):
        a, b, c, d = _close_others(AL, BL, CL, DL, j)
        kup, kdown = gain_margin_by_eigenvalues(a, b, c, d, discrete=discrete)
        up = 20.0 * math.log10(kup) if math.isfinite(kup) else math.inf
        down = 20.0 * math.log10(kdown) if math.isfinite(kdown) else math.inf
        pm, wc = _phase_margin(a, b, c, d, discrete=discrete, dt=dt)
        channels.append(ChannelMargins(channel=names[j], gain_margin_db=min(up, down),
                                       gain_margin_up_db=up, gain_margin_down_db=down,
                                       phase_margin_deg=pm, crossover_rad_s=wc))
    scale = None if input_scale is None else np.asarray(input_scale, dtype=float)
    if scale is not None:
        scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
    alpha, dgm, dpm, wd = disk_margin(AL, BL, CL, DL, discrete=discrete, dt=dt,
                                      scale=None if scale is None else 1.0 / scale)
    return LoopMargins(form=form, stable=True, spectral_abscissa=abscissa, channels=channels,
                       disk_margin=alpha, disk_gain_margin_db=dgm, disk_phase_margin_deg=dpm,
                       disk_frequency_rad_s=wd, delay_samples=int(delay_samples),
                       loop=(AL, BL, CL, DL), sample_time=dt)
