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
  formulas report spurious zero margins; the phase margin is the smallest over the gain
  crossovers ``|ℓ_j| = 1`` (bracketed on a dense grid, refined by Brent's method);
* **MIMO disk margin** (balanced, skew 0): ``α = 1 / max_ω μ(S − I/2)`` with
  ``S = (I + L)⁻¹`` and ``μ`` the structured singular value over independent complex
  scalar perturbations per channel, bounded from above by ``min_D σ̄(D M D⁻¹)`` — the
  quantity of python-control's :func:`control.disk_margins` (which calls slycot's
  ``ab13md`` for it). The bound is minimized here by :func:`mu_upper_bound`, every
  frequency balanced first (:func:`balance`), so that ``α`` does not depend on the units
  of the input channels; the worst frequency is checked by one ``ab13md`` call and both
  numbers are reported. (On the unbalanced loops of these stiff plants python-control's
  ``disk_margins`` takes 4 s per frequency on the Table I design in SI units, minutes with
  inputs scaled by their limits; on the balanced matrix ``ab13md`` takes about a
  millisecond.) Disk-based gain and phase margins follow from ``α``;
* **closed-loop damping**: the smallest damping ratio of the closed-loop poles of each
  form, with the delay (:func:`closed_loop_damping`).

References
----------
Seiler, Packard & Gahinet, "An introduction to disk margins", IEEE Control Systems
Magazine 40(5), 2020 (eqs. for α, the disk gain and phase margins).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from .._format import fmt
from .._json import jsonable
from ..errors import SimulationError

__all__ = [
    "ChannelMargins",
    "LoopMargins",
    "loop_at_input",
    "loop_margins",
    "sensor_plant",
    "output_feedback_controller",
    "controller_state_space",
    "disk_margin",
    "DiskMargin",
    "mu_upper_bound",
    "MuBound",
    "balance",
    "closed_loop_damping",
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
        ``"discrete"``, ``"continuous"`` (state feedback) or ``"output"`` (the sampled LQG
        loop: controller fed by the steady-state filter through the sensors).
    stable : bool
        Closed-loop stability of the nominal linear loop.
    spectral_abscissa : float
        Largest real part (continuous, 1/s) or spectral radius (discrete) of the closed loop.
    channels : list of ChannelMargins
    disk_margin : float
        Balanced MIMO disk margin α (dimensionless); 0 when unstable.
    disk_gain_margin_db, disk_phase_margin_deg : float
    disk_frequency_rad_s : float
    disk_margin_ab13md : float
        The disk margin at ``disk_frequency_rad_s`` by slycot's ``ab13md`` (the check of
        the μ bound; NaN when not computed).
    disk_bound_converged : bool
        The D-scaling minimization met its tolerance at the worst frequency; when False
        the disk margin is safe but possibly conservative (:class:`DiskMargin`).
    disk_margin_unscaled : float
        ``1/σ̄(S − I/2)`` at the worst frequency without D-scaling: depends on the input
        units, shown only beside the real one.
    damping_ratio : float
        Smallest damping ratio ``ζ = −Re s / |s|`` of the closed-loop poles of this form
        (discrete poles mapped by ``s = ln z / T``; the pure delay poles at ``z = 0`` count
        as ``ζ = 1``); NaN when unstable.
    damping_frequency_rad_s : float
        Natural frequency ``|s|`` of that pole, rad/s.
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
    disk_margin_ab13md: float = float("nan")
    disk_bound_converged: bool = True
    disk_margin_unscaled: float = float("nan")
    damping_ratio: float = float("nan")
    damping_frequency_rad_s: float = float("nan")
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
            return c.phase_margin_deg, f"channel {c.channel} at {fmt(c.crossover_rad_s)} rad/s"
        if key == "min_disk_margin":
            text = (f"at {fmt(self.disk_frequency_rad_s)} rad/s (disk gain "
                    f"{fmt(self.disk_gain_margin_db, 3)} dB, phase {fmt(self.disk_phase_margin_deg, 3)} deg)"
                    f"; slycot ab13md there: {fmt(self.disk_margin_ab13md)}")
            if not self.disk_bound_converged:
                text += "; the D-scaling stopped early: the margin is safe but may be conservative"
            return self.disk_margin, text
        if key == "min_damping_ratio":
            return self.damping_ratio, (f"closed-loop pole at {fmt(self.damping_frequency_rad_s)} rad/s"
                                        f" (with {self.delay_samples} sample(s) delay)")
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
        w = _frequency_grid(AL, self.form in ("discrete", "output"), self.sample_time, points=2)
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
        disc = self.form in ("discrete", "output")
        out = np.empty((BL.shape[1], w.size), dtype=complex)
        for j in range(BL.shape[1]):
            a, b, c, d = _close_others(AL, BL, CL, DL, j)
            out[j] = _freqresp(a, b, c, d, w, disc, self.sample_time)[:, 0, 0]
        return w, out

    def _abscissa_text(self) -> str:
        what = "spectral radius" if self.form in ("discrete", "output") else "largest real part"
        return f"{what} {self.spectral_abscissa:.6g}"

    def to_dict(self) -> dict:
        return jsonable({
            "form": self.form, "stable": self.stable,
            "spectral_abscissa": self.spectral_abscissa, "delay_samples": self.delay_samples,
            "gain_margin_db": self.gain_margin_db, "phase_margin_deg": self.phase_margin_deg,
            "disk_margin": self.disk_margin, "disk_gain_margin_db": self.disk_gain_margin_db,
            "disk_phase_margin_deg": self.disk_phase_margin_deg,
            "disk_frequency_rad_s": self.disk_frequency_rad_s,
            "disk_margin_ab13md": self.disk_margin_ab13md,
            "disk_bound_converged": self.disk_bound_converged,
            "disk_margin_unscaled": self.disk_margin_unscaled,
            "damping_ratio": self.damping_ratio,
            "damping_frequency_rad_s": self.damping_frequency_rad_s,
            "channels": [dict(c.__dict__) for c in self.channels],
        })


# ---------------------------------------------------------------------------- the loop
def controller_state_space(controller, *, discrete: bool, sample_time: float | None = None,
                           n_states: int = 12, scales=None) -> ControllerSS:
    """Linear state-space of a controller acting on the plant state.

    Parameters
    ----------
    controller : LQRController, (m, n) array or controller with ``step``
        The controller acting on the plant state deviation.
    discrete : bool
        Discrete form (the controller's sample time) or continuous form.
    sample_time : float, s, optional
        Sample time of the discrete form; the controller's own by default.
    n_states : int
        Plant states the controller reads.
    scales : (n_states,) array, optional
        Characteristic state magnitudes for the finite-difference linearization.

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


def sensor_plant(A, B, kf):
    """The plant seen through the sensors of a steady-state filter, at the control rate.

    States ``[x (12), delay lines, u_prev]``: the ZOH plant, one delay line per delayed
    sensor's channels (fed by the measurement Jacobian), and the input held over the
    previous period when a sensor reads it (an accelerometer, an electromagnet's field).

    Parameters
    ----------
    A, B : arrays
        ZOH plant (12 states).
    kf : SteadyStateKF
        Its model's sensors, Jacobians and latencies.

    Returns
    -------
    A_s, B_s, C_s, D_prev : arrays
        The augmented plant and ``y = C_s x_s``; ``D_prev`` (p, m) is the measurement's
        dependence on the previous input (zero when no sensor reads it).
    """
    model = kf.model
    n, m = B.shape
    H = [h[:, :12] for h in model.H]
    Dp = []
    x_eq = np.concatenate([model.equilibrium.position, np.zeros(3), model.equilibrium.quaternion,
                           np.zeros(3)])
    from ..plant.sensors import measurement_jacobian

    for s in model.suite:
        Dp.append(measurement_jacobian(s, model.interface, x_eq, model.equilibrium.inputs)[1])
    Dprev = np.vstack(Dp) if Dp else np.zeros((0, m))
    use_prev = bool(np.any(Dprev != 0))
    nl = sum(s.latency_samples * s.n_channels for s in model.suite)
    N = n + nl + (m if use_prev else 0)
    As = np.zeros((N, N))
    Bs = np.zeros((N, m))
    As[:n, :n] = A
    Bs[:n] = B
    iprev = slice(n + nl, N)
    if use_prev:
        Bs[iprev] = np.eye(m)
    rows = []
    pos = n
    off = 0
    for s, h in zip(model.suite, H, strict=True):
        p = s.n_channels
        Di = Dprev[off:off + p]
        off += p
        C = np.zeros((p, N))
        if s.latency_samples:
            d = s.latency_samples
            As[pos:pos + p, :n] = h
            if use_prev:
                As[pos:pos + p, iprev] = Di
            for j in range(1, d):
                As[pos + j * p:pos + (j + 1) * p, pos + (j - 1) * p:pos + j * p] = np.eye(p)
            C[:, pos + (d - 1) * p:pos + d * p] = np.eye(p)
            pos += d * p
        else:
            C[:, :n] = h
            if use_prev:
                C[:, iprev] = Di
        rows.append(C)
    return As, Bs, np.vstack(rows), Dprev if use_prev else np.zeros_like(Dprev)


def output_feedback_controller(state_ctrl: ControllerSS, kf, *, delay_samples: int, Cs, Dprev):
    """The controller of the LQG loop: a steady-state filter feeding a state-feedback law.

    Per sample: ``x̂⁺ = x̂⁻ + M (y − C x̂⁻ − D u_app[k−1])``; the law (``state_ctrl``, acting on
    the plant part of ``x̂⁺``) gives the command; ``x̂⁻[k+1] = Φ x̂⁺ + B_d u_app[k]`` with
    ``u_app`` the command delayed by ``delay_samples`` (the filter knows what it applied,
    not what the plant received: the loop is broken at the plant input).

    Parameters
    ----------
    state_ctrl : ControllerSS
        The law on the 12 plant states (:func:`controller_state_space`, discrete form).
    kf : SteadyStateKF
    delay_samples : int
        The computation delay.
    Cs : (p, N_s) array
        Sensor outputs of the sensor plant (:func:`sensor_plant`).
    Dprev : (p, m) array
        The measurements' dependence on the previous applied input.

    Returns
    -------
    ControllerSS
        Input: the sensor plant's state (through ``Cs``); output: the command.
    """
    Na = kf.Phi.shape[0]
    m = state_ctrl.D.shape[0]
    p = kf.C.shape[0]
    d = int(delay_samples)
    use_prev = bool(np.any(Dprev != 0))
    nb = d + (1 if use_prev else 0)
    nc0 = state_ctrl.A.shape[0]
    Sx = np.zeros((12, Na))
    Sx[:, :12] = np.eye(12)
    G = np.eye(Na) - kf.M @ kf.C
    nw = m * nb
    nt = Na + nc0 + nw
    ix, ic, iw = slice(0, Na), slice(Na, Na + nc0), slice(Na + nc0, nt)

    def wblock(j):  # w_j = u_cmd[k - j], j = 1..nb
        return slice(Na + nc0 + (j - 1) * m, Na + nc0 + j * m)

    # x̂⁺ = Xs z + Xy y  (z the controller state)
    Xs = np.zeros((Na, nt))
    Xs[:, ix] = G
    if use_prev:
        Xs[:, wblock(d + 1)] = -kf.M @ Dprev
    Xy = kf.M
    # u = Us z + Uy y
    Us = state_ctrl.D @ Sx @ Xs
    Us[:, ic] += state_ctrl.C
    Uy = state_ctrl.D @ Sx @ Xy
    Ac = np.zeros((nt, nt))
    Bc = np.zeros((nt, p))
    # filter prediction
    Ac[ix] = kf.Phi @ Xs
    Bc[ix] = kf.Phi @ Xy
    if d == 0:
        Ac[ix] += kf.Bd @ Us
        Bc[ix] += kf.Bd @ Uy
    else:
        Ac[ix, wblock(d)] += kf.Bd
    # the law's own states (integrators)
    if nc0:
        Ac[ic] = state_ctrl.B @ Sx @ Xs
        Ac[ic, ic] += state_ctrl.A
        Bc[ic] = state_ctrl.B @ Sx @ Xy
    # command buffer
    if nb:
        Ac[wblock(1)] = Us
        Bc[wblock(1)] = Uy
        for j in range(2, nb + 1):
            Ac[wblock(j), wblock(j - 1)] = np.eye(m)
    del iw
    return ControllerSS(Ac, Bc @ Cs, Us, Uy @ Cs)


def loop_at_input(A, B, ctrl: ControllerSS, *, discrete: bool, delay_samples: int = 0,
                  sample_time: float | None = None):
    """State-space ``(A_L, B_L, C_L, D_L)`` of ``L`` (input → −controller output).

    Parameters
    ----------
    A, B : arrays
        Plant state and input matrices (the form given by ``discrete``).
    ctrl : ControllerSS
        The controller's state-space (:func:`controller_state_space`).
    discrete : bool
        Discrete or continuous form.
    delay_samples : int
        Computation delay in samples.
    sample_time : float, s, optional
        Sample time (needed for the continuous Padé delay).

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


def closed_loop_damping(Acl, *, discrete: bool, sample_time: float | None = None):
    """Smallest damping ratio of the poles of ``Acl`` and that pole's natural frequency.

    ``ζ = −Re s / |s|``; discrete poles are mapped to ``s = ln z / T`` first (a pole at
    ``z = 0``, a pure delay, is infinitely fast: ``ζ = 1``). Real stable poles have
    ``ζ = 1``, unstable ones ``ζ < 0``.

    Parameters
    ----------
    Acl : (N, N) array
        Closed-loop state matrix.
    discrete : bool
    sample_time : float, s, optional
        Needed for ``discrete``.

    Returns
    -------
    (float, float)
        ``(ζ_min, ω_n)`` with ``ω_n`` in rad/s; ``(1.0, nan)`` without poles.
    """
    ev = np.linalg.eigvals(Acl) if Acl.size else np.zeros(0, dtype=complex)
    if discrete:
        if sample_time is None:
            raise SimulationError("the damping of a discrete loop needs its sample time")
        ev = ev[np.abs(ev) > 1e-12]
        s = np.log(ev.astype(complex)) / float(sample_time)
    else:
        s = ev.astype(complex)
    s = s[np.abs(s) > 0]
    if s.size == 0:
        return 1.0, math.nan
    zeta = -s.real / np.abs(s)
    i = int(np.argmin(zeta))
    return float(zeta[i]), float(abs(s[i]))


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


def gain_margin_by_eigenvalues(A, B, C, D, *, discrete: bool, kmax: float = GAIN_SEARCH_MAX,
                               points: int = 241):
    """Upward and downward gain margins (ratios ≥ 1) of a SISO loop from closed-loop eigenvalues.

    Parameters
    ----------
    A, B, C, D : arrays
        State-space of the SISO loop transfer (input → loop output).
    discrete : bool
        Stability in the unit disc (discrete) or the left half-plane (continuous).
    kmax : float
        Largest gain ratio searched, both ways.
    points : int
        Log-spaced gains stepped over each way before bisecting.

    The loop gain ``k`` multiplies the channel: ``A_cl(k) = A − k B (1 + k D)⁻¹ C``. Returns
    ``(k_up, 1/k_down)``: the smallest ``k > 1`` and the largest ``k < 1`` at which the closed
    loop is unstable, each to 1e-4 relative; ``inf`` when none within ``[1/kmax, kmax]``.
    The search steps over ``points`` log-spaced gains each way (241: 0.25 dB steps up to
    60 dB) before bisecting; a stability window narrower than a step could be missed.
    """
    d = float(np.asarray(D).reshape(-1)[0]) if np.size(D) else 0.0

    def stable(k):
        den = 1.0 + k * d
        if abs(den) < 1e-14:
            return False
        return _is_stable(A - (k / den) * (B @ C), discrete)

    out = []
    for sign in (1, -1):
        grid = np.logspace(0, sign * np.log10(kmax), int(points))[1:]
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


#: Loops with more states than this take their frequency responses on the complex Schur
#: form (one O(N³) factorization, then an O(N²) triangular solve per frequency) instead of
#: one dense solve per frequency: the LQG loop of a delayed sensor has about a hundred.
SCHUR_ABOVE = 40


def _freqresp_schur(AL, BL, CL, DL, z):
    from scipy.linalg import schur, solve_triangular

    T, U = schur(np.asarray(AL, dtype=complex), output="complex")
    UB = U.conj().T @ BL
    CU = CL @ U
    N = T.shape[0]
    out = np.empty((z.size, CL.shape[0], BL.shape[1]), dtype=complex)
    eye = np.eye(N)
    for i, zi in enumerate(z):
        M = zi * eye - T
        try:
            X = solve_triangular(M, UB, check_finite=False)
        except np.linalg.LinAlgError:  # a pole exactly on the grid: nudge
            X = solve_triangular(zi * (1.0 + 1e-9) * eye - T, UB, check_finite=False)
        out[i] = CU @ X + DL
    return out


def _freqresp(AL, BL, CL, DL, w, discrete, dt):
    """``C (zI − A)⁻¹ B + D`` at every frequency of ``w`` (``z = e^{jωT}`` or ``jω``)."""
    N = AL.shape[0]
    w = np.atleast_1d(np.asarray(w, dtype=float))
    z = np.exp(1j * w * dt) if discrete else 1j * w
    if N > SCHUR_ABOVE and w.size > 4:
        return _freqresp_schur(AL, BL, CL, DL, z)
    out = np.empty((w.size, CL.shape[0], BL.shape[1]), dtype=complex)
    eye = np.eye(N)
    for k in range(0, w.size, 256):  # batched solves, in chunks
        zk = z[k:k + 256]
        try:
            X = np.linalg.solve(zk[:, None, None] * eye - AL, np.broadcast_to(BL, (zk.size, *BL.shape)))
        except np.linalg.LinAlgError:  # a pole exactly on the grid: nudge, one at a time
            X = np.empty((zk.size, N, BL.shape[1]), dtype=complex)
            for i, zi in enumerate(zk):
                try:
                    X[i] = np.linalg.solve(zi * eye - AL, BL)
                except np.linalg.LinAlgError:
                    X[i] = np.linalg.solve(zi * (1.0 + 1e-9) * eye - AL, BL)
        out[k:k + zk.size] = CL @ X + DL
    return out


@dataclass(frozen=True)
class MuBound:
    """Upper bound of the structured singular value over complex scalar blocks.

    Attributes
    ----------
    value : float
        ``σ̄(D M D⁻¹)`` at the scaling found: an upper bound of ``μ(M)`` whatever ``D``.
    scaling : (m,) array
        The positive diagonal ``D`` (first entry 1), relative to the matrix given.
    converged : bool
        The minimization over ``D`` met its tolerance. When False the value is still a
        valid upper bound, but possibly a loose one.
    unscaled : float
        ``σ̄(M)`` (the bound with ``D = I``), for comparison only.
    """

    value: float
    scaling: np.ndarray
    converged: bool
    unscaled: float


#: Exponents ``p`` of the Schatten-``2p`` norms minimized in turn (``p = 1`` is Frobenius,
#: large ``p`` approaches ``σ̄``); each stage starts where the previous one stopped.
_SCHATTEN_STAGES = (1, 4, 16, 64, 256, 1024, 4096)


def _scaled(M, lam):
    """``e^Λ M e^-Λ`` entry by entry (exact zeros stay zero, no 0·inf)."""
    E = np.exp(np.clip(lam[:, None] - lam[None, :], -700.0, 700.0))
    return np.where(M == 0, 0.0, M * E)


def balance(M, *, tol: float = 1e-14, maxiter: int = 200) -> np.ndarray:
    """Log of the diagonal scaling that balances ``M`` (Osborne's 1-norm balance).

    Minimizes ``log Σ_{i≠j} |M_ij| e^{λ_i − λ_j}`` — convex and smooth in ``λ``, its minimum
    equalizes the off-diagonal row and column sums of ``|D M D⁻¹|`` (Osborne 1960) — by
    Newton's method in the log domain (no overflow, whatever the spread of the entries).
    The result is the same for ``M`` and any ``D₀ M D₀⁻¹`` up to the shift ``log D₀`` and
    round-off: a scaling-invariant start for :func:`mu_upper_bound`. Entries that take part
    in no cycle of ``|M|`` (a reducible loop) are driven toward zero until they no longer
    show in the sums (relative ``tol``).

    Parameters
    ----------
    M : (m, m) array
    tol : float
        Stop when the largest gradient entry (a difference of relative row and column
        weights) or the last decrease of the objective is below this: entries still
        unbalanced then weigh less than ``tol`` of the sum.
    maxiter : int
        Newton iterations at most.

    Returns
    -------
    (m,) array
        ``λ`` with ``λ_0 = 0``; the balanced matrix is ``e^Λ M e^-Λ``.
    """
    A = np.abs(np.asarray(M))
    m = A.shape[0]
    lam = np.zeros(m)
    off = ~np.eye(m, dtype=bool) & (A > 0)
    if m == 1 or not off.any():
        return lam
    I, J = np.nonzero(off)
    a = np.log(A[I, J])
    E = np.zeros((I.size, m))  # ∂z/∂λ for z = a + λ_i − λ_j
    E[np.arange(I.size), I] += 1.0
    E[np.arange(I.size), J] -= 1.0

    def value(lm):
        z = a + E @ lm
        zmax = z.max()
        w = np.exp(z - zmax)
        s = w.sum()
        return zmax + math.log(s), w / s

    f, w = value(lam)
    for _ in range(maxiter):
        g = E.T @ w
        if np.max(np.abs(g)) < tol:
            break
        H = E.T @ (w[:, None] * E) - np.outer(g, g)
        H += np.full((m, m), 1.0 / m)  # fixes the free common shift of λ
        H += 1e-12 * np.trace(H) * np.eye(m)
        step = -np.linalg.solve(H, g)
        t = 1.0
        while True:  # backtracking (Armijo)
            f_new, w_new = value(lam + t * step)
            if f_new <= f + 1e-4 * t * float(g @ step) or t < 1e-10:
                break
            t *= 0.5
        if not f_new < f:
            break
        lam, decrease = lam + t * step, f - f_new
        f, w = f_new, w_new
        if decrease < tol:  # what is left to balance weighs below tol of the sum
            break
    return lam - lam[0]


def _schatten(Mb, p: int):
    """``log ‖e^Λ M e^-Λ‖_{S_2p}`` and its gradient in ``λ[1:]`` (``λ_0 = 0``)."""

    def fun(x):
        lam = np.r_[0.0, x]
        U, s, Vh = np.linalg.svd(_scaled(Mb, lam))
        if s[0] <= 0.0:
            return -745.0, np.zeros_like(x)
        r = (s / s[0]) ** (2 * p)
        tot = r.sum()
        val = math.log(s[0]) + math.log(tot) / (2 * p)
        wk = r / tot
        g = (np.abs(U) ** 2 - np.abs(Vh.conj().T) ** 2) @ wk
        return val, g[1:]

    return fun


def mu_upper_bound(M) -> MuBound:
    """``min_D σ̄(D M D⁻¹)`` over positive diagonal ``D``: the upper bound of ``μ(M)`` for
    independent complex scalar perturbations per channel (slycot's ``ab13md`` computes it
    too).

    The minimum is taken in three steps, each scaling-invariant, so that the bound does
    not depend on the units of ``M``'s channels: (1) the Osborne balance of ``|M|``
    (:func:`balance`); (2) from there, the Schatten-``2p`` norms of ``D M D⁻¹`` for
    ``p = 1, 4, …, 4096`` (:data:`_SCHATTEN_STAGES`), smooth and convex in ``log D``,
    minimized in turn by BFGS, each approaching ``σ̄`` more closely
    (``σ̄ ≤ ‖·‖_{S_2p} ≤ m^{1/2p} σ̄``); (3) ``σ̄`` at the last scaling, which bounds ``μ``
    whatever the scaling (an early stop only loosens the bound, and says so).

    Parameters
    ----------
    M : (m, m) complex array

    Returns
    -------
    MuBound
    """
    from scipy.optimize import minimize

    M = np.asarray(M, dtype=complex)
    m = M.shape[0]
    unscaled = float(np.linalg.norm(M, 2)) if m else 0.0
    if m <= 1:
        return MuBound(float(abs(M[0, 0])) if m else 0.0, np.ones(m), True, unscaled)
    lam0 = balance(M)
    Mb = _scaled(M, lam0)
    x = np.zeros(m - 1)
    best = float(np.linalg.norm(Mb, 2))
    best_x = x
    converged = True
    for p in _SCHATTEN_STAGES:
        res = minimize(_schatten(Mb, p), x, jac=True, method="BFGS",
                       options={"gtol": 1e-9, "maxiter": 400})
        x = res.x
        sv = float(np.linalg.norm(_scaled(Mb, np.r_[0.0, x]), 2))
        if sv < best:
            best, best_x = sv, x
        converged = bool(res.success) or res.status == 2  # 2: precision loss at the optimum
    lam = lam0 + np.r_[0.0, best_x]
    return MuBound(best, np.exp(lam - lam[0]), converged, unscaled)


def _disk_from_alpha(alpha: float) -> tuple[float, float]:
    """Disk-based gain (dB) and phase (deg) margins of a balanced disk of size ``alpha``."""
    if alpha >= 2.0:
        return math.inf, 90.0
    gmin = (1.0 - alpha / 2.0) / (1.0 + alpha / 2.0)
    gmax = 1.0 / gmin
    c = (1.0 + gmin * gmax) / (gmin + gmax)
    return 20.0 * math.log10(gmax), math.degrees(math.acos(min(1.0, c)))


def _balanced_sensitivity(F):
    """``S − I/2`` with ``S = (I + L)⁻¹`` of one frequency response ``F = L(jω)``, formed on
    the balanced loop ``D F D⁻¹`` (:func:`balance`): the inverse is then taken on a
    well-scaled matrix whatever the units of the channels. ``μ`` is the same for both."""
    m = F.shape[0]
    Fb = _scaled(F, balance(F))
    return np.linalg.inv(np.eye(m) + Fb) - 0.5 * np.eye(m)


@dataclass(frozen=True)
class DiskMargin:
    """Balanced (skew 0) MIMO disk margin of a loop (:func:`disk_margin`).

    Attributes
    ----------
    alpha : float
        ``1 / max_ω μ̄(S − I/2)``, dimensionless; ``μ̄`` the D-scaled upper bound
        (:func:`mu_upper_bound`).
    gain_margin_db, phase_margin_deg : float
        Disk-based margins that follow from ``alpha``.
    frequency_rad_s : float
        Where the smallest disk margin occurs.
    alpha_ab13md : float
        The same quantity at that frequency by slycot's ``ab13md`` (one call; NaN when
        slycot is missing): the independent check.
    converged : bool
        The D-scaling minimization met its tolerance at the worst frequency (else the
        margin is still safe, but possibly conservative).
    alpha_unscaled : float
        ``1 / σ̄(S − I/2)`` at the worst frequency (``D = I``): a lower bound of the disk
        margin that depends on the channel units, shown only for comparison.
    """

    alpha: float
    gain_margin_db: float
    phase_margin_deg: float
    frequency_rad_s: float
    alpha_ab13md: float
    converged: bool
    alpha_unscaled: float

    def __iter__(self):  # (alpha, gain dB, phase deg, frequency): the former tuple
        return iter((self.alpha, self.gain_margin_db, self.phase_margin_deg, self.frequency_rad_s))


def _ab13md_alpha(Mb) -> float:
    try:
        from slycot import ab13md
    except ImportError:  # pragma: no cover - slycot is a runtime dependency
        return math.nan
    m = Mb.shape[0]
    # mu is invariant under diagonal similarity: hand ab13md the Osborne-balanced matrix (on
    # the cubesat's LQG loop, the unbalanced sensitivity at its worst frequency kept ab13md
    # iterating past 90 s; balanced it returns at once)
    Mb = _scaled(np.asarray(Mb, dtype=complex), balance(Mb))
    bound = float(ab13md(np.asarray(Mb, dtype=complex), np.ones(m, dtype=int),
                         2 * np.ones(m, dtype=int))[0])
    return 1.0 / bound if bound > 0 else math.inf


def disk_margin(AL, BL, CL, DL, *, discrete: bool, dt=None, scale=None, omega=None) -> DiskMargin:
    """Balanced (skew 0) MIMO disk margin of ``L`` at the input.

    ``α = 1 / max_ω μ̄(S(jω) − I/2)`` over the frequency grid (:func:`_frequency_grid`,
    refined around its worst point unless ``omega`` is given). Each frequency is balanced
    before ``S`` is formed (:func:`_balanced_sensitivity`), and ``μ̄`` is the
    scaling-invariant bound of :func:`mu_upper_bound`, so ``α`` does not depend on the
    units of the input channels (nor on ``scale``). To spare work, a frequency gets the
    full minimization only when its balanced ``σ̄`` — already an upper bound of ``μ̄`` —
    exceeds the largest ``μ̄`` found so far; the result is the same as evaluating every
    point. The worst frequency is checked by slycot's ``ab13md``.

    Parameters
    ----------
    AL, BL, CL, DL : arrays
        The loop (:func:`loop_at_input`).
    discrete : bool
        ``z = e^{jωT}`` (True) or ``s = jω``.
    dt : float, s, optional
        Sample time (discrete form, and the grid's Nyquist limit).
    scale : (m,) array, optional
        Diagonal scaling of the loop's channels before the computation (``B/scale``,
        ``C·scale``); it changes round-off only.
    omega : array, rad/s, optional
        Frequencies to use instead of the default grid (no refinement then).

    Returns
    -------
    DiskMargin
    """
    m = BL.shape[1]
    D = np.ones(m) if scale is None else np.asarray(scale, dtype=float)
    Bs, Cs, Ds = BL / D[None, :], CL * D[:, None], DL * D[:, None] / D[None, :]
    w = _frequency_grid(AL, discrete, dt) if omega is None else np.asarray(omega, dtype=float)
    best = {"mu": -1.0, "w": math.nan, "bound": None, "M": None}

    def sweep(ws):
        F = _freqresp(AL, Bs, Cs, Ds, ws, discrete, dt)
        Ms = [_balanced_sensitivity(F[i]) for i in range(ws.size)]
        cheap = np.array([np.linalg.norm(_scaled(Mi, balance(Mi)), 2) for Mi in Ms])
        for i in np.argsort(-cheap, kind="stable"):
            if cheap[i] <= best["mu"]:
                break  # no later point can exceed the best: its upper bound is lower
            b = mu_upper_bound(Ms[i])
            if b.value > best["mu"]:
                best.update(mu=b.value, w=float(ws[i]), bound=b, M=Ms[i])

    sweep(w)
    if omega is None and w.size > 1:  # refine between the neighbours of the worst point
        i = int(np.searchsorted(w, best["w"]))
        lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
        sweep(np.linspace(lo, hi, 41))
    mu = best["mu"]
    alpha = 1.0 / mu if mu > 0 else math.inf
    dgm, dpm = _disk_from_alpha(alpha)
    b = best["bound"]
    return DiskMargin(alpha=alpha, gain_margin_db=dgm, phase_margin_deg=dpm, frequency_rad_s=best["w"],
                      alpha_ab13md=_ab13md_alpha(best["M"]), converged=b.converged,
                      alpha_unscaled=1.0 / b.unscaled if b.unscaled > 0 else math.inf)


def loop_margins(plant, controller, *, discrete: bool = True, delay_samples: int = 0,
                 sample_time: float | None = None, input_scale=None, state_scale=None,
                 estimator=None) -> LoopMargins:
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
        Units of the input channels for the computation (e.g. the actuator limits: unit
        range inputs). The margins do not depend on it — every frequency is balanced
        before the μ bound is minimized (:func:`disk_margin`) — it changes round-off only.
    state_scale : (12,) array, optional
        Perturbation scale when a controller must be linearized by differences.
    estimator : SteadyStateKF, optional
        Output feedback: the loop of the controller fed by this filter through the sensors
        (:func:`sensor_plant`, :func:`output_feedback_controller`), broken at the plant
        input — the LQG loop. Discrete form only (form ``"output"``).

    Returns
    -------
    LoopMargins
    """
    # Every step below is dense linear algebra on one loop of 30 to 120 states (the LQG
    # loop of a delayed sensor is the large one), hundreds of eigenvalue and frequency-
    # response solves: multithreaded BLAS only adds synchronisation there, and on a shared
    # machine it made each 110-state eigenvalue solve 25 times slower (0.5 s against 0.02 s)
    # on this two-core machine
    with threadpool_limits(limits=1):
        return _loop_margins(plant, controller, discrete=discrete, delay_samples=delay_samples,
                             sample_time=sample_time, input_scale=input_scale,
                             state_scale=state_scale, estimator=estimator)


def _loop_margins(plant, controller, *, discrete, delay_samples, sample_time, input_scale,
                  state_scale, estimator) -> LoopMargins:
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
    form = "discrete" if discrete else "continuous"
    if estimator is not None:
        if not discrete:
            raise SimulationError("the output-feedback (LQG) loop is taken in its sampled form only")
        if not np.isclose(estimator.model.sample_time, dt, rtol=1e-12):
            raise SimulationError(f"the filter runs at {estimator.model.sample_time:g} s, the controller at "
                                  f"{dt:g} s")
        A, B, Cs, Dprev = sensor_plant(A, B, estimator)
        ctrl = output_feedback_controller(ctrl, estimator, delay_samples=delay_samples, Cs=Cs, Dprev=Dprev)
        form = "output"
    AL, BL, CL, DL = loop_at_input(A, B, ctrl, discrete=discrete, delay_samples=delay_samples,
                                   sample_time=dt)
    Acl = AL - BL @ np.linalg.solve(np.eye(BL.shape[1]) + DL, CL)
    abscissa = _stability(Acl, discrete)
    stable = abscissa < 1.0 if discrete else abscissa < 0.0
    if not stable:
        return LoopMargins(form=form, stable=False, spectral_abscissa=abscissa,
                           delay_samples=int(delay_samples), loop=(AL, BL, CL, DL), sample_time=dt)
    names = list(getattr(plant, "inputs", [f"u{j}" for j in range(B.shape[1])]))
    channels = []
    for j in range(BL.shape[1]):
        a, b, c, d = _close_others(AL, BL, CL, DL, j)
        # the LQG loop is four times larger: 1 dB steps there (the bisection still refines
        # to 1e-4); 0.25 dB for the state-feedback loops
        kup, kdown = gain_margin_by_eigenvalues(a, b, c, d, discrete=discrete,
                                                points=61 if form == "output" else 241)
        up = 20.0 * math.log10(kup) if math.isfinite(kup) else math.inf
        down = 20.0 * math.log10(kdown) if math.isfinite(kdown) else math.inf
        pm, wc = _phase_margin(a, b, c, d, discrete=discrete, dt=dt)
        channels.append(ChannelMargins(channel=names[j], gain_margin_db=min(up, down),
                                       gain_margin_up_db=up, gain_margin_down_db=down,
                                       phase_margin_deg=pm, crossover_rad_s=wc))
    scale = None if input_scale is None else np.asarray(input_scale, dtype=float)
    if scale is not None:
        scale = np.where(np.isfinite(scale) & (scale > 0), scale, 1.0)
    dm = disk_margin(AL, BL, CL, DL, discrete=discrete, dt=dt,
                     scale=None if scale is None else 1.0 / scale)
    zeta, wz = closed_loop_damping(Acl, discrete=discrete, sample_time=dt)
    return LoopMargins(form=form, stable=True, spectral_abscissa=abscissa, channels=channels,
                       disk_margin=dm.alpha, disk_gain_margin_db=dm.gain_margin_db,
                       disk_phase_margin_deg=dm.phase_margin_deg, disk_frequency_rad_s=dm.frequency_rad_s,
                       disk_margin_ab13md=dm.alpha_ab13md, disk_bound_converged=dm.converged,
                       disk_margin_unscaled=dm.alpha_unscaled, damping_ratio=zeta,
                       damping_frequency_rad_s=wz, delay_samples=int(delay_samples),
                       loop=(AL, BL, CL, DL), sample_time=dt)
