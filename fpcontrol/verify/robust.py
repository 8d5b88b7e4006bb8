"""Worst-case stability margins over the ``[uncertainty]`` box, re-derived from the physics at every sample.

The physics-derived counterpart of MATLAB's ``wcdiskmargin``, without a hand-built uncertain
model: every sample of the uncertainty box is a perturbed image model
(:func:`~fpcontrol.verify.montecarlo.apply_perturbation`, the Monte Carlo's own
perturbation), whose equilibrium is found again and linearized again (closed-form
Jacobians, ZOH at the controller's sample time); the **fixed nominal controller** is closed
around it with the computation delay, and its margins at the plant input are taken: the
loop-at-a-time gain and phase margins and the balanced MIMO disk margin α, as in
:func:`~fpcontrol.verify.margins.loop_margins` (discrete form, what flies).

The box
-------
One coordinate ``u ∈ [−1, 1]`` per uncertain parameter (:func:`uncertainty_box`): the moment
of each magnet, the field-cooling height, the mass, each principal inertia, and the tilt of
each superconductor (two coordinates, mapped onto the disk of tilts ``|tilt| ≤ t`` by the
square-to-disk map ``(a√(1 − b²/2), b√(1 − a²/2))``, so the box is exactly the Monte Carlo's
set, corners included). Half-widths are the ``[uncertainty]`` values for a uniform
distribution and :data:`BOX_SIGMAS` standard deviations for a normal one. Parameters with
zero spread are not part of the box. A free target (``[target]``) adds its own mass and
principal inertias, with the chaser's half-widths (the Monte Carlo's draws); each sample then
re-derives the two bodies' equilibrium (the target at its ``[target]`` pose) and the 12-state
*relative* plant the controllers were designed on
(:func:`~fpcontrol.plant.relative_plant.two_body_state_matrices`).

The search
----------
1. **Samples**: every vertex of the box when it has at most :data:`MAX_VERTEX_PARAMETERS`
   parameters (``2^n`` plants), else a Latin hypercube of ``samples`` points (seeded); the
   nominal plant (the centre) always comes first. They run as a campaign
   (:mod:`fpcontrol.verify.campaign`): chunks of samples, in-process or on Dask.
2. **Local refinement**: from the worst samples of each margin (disk, gain, phase), a bounded
   Powell search over the box coordinates, a few dozen plants each (a second campaign, one
   item per start).
3. **Final evaluation**: at the worst point of each margin, the full
   :func:`~fpcontrol.verify.margins.loop_margins` (the function ``fpcontrol verify`` uses) on
   the re-derived plant: those are the reported worst margins, with the parameters.

Steps 1 and 2 rank the plants with :class:`MarginScreen`, which computes the same margins
vectorized over frequency (the sensitivity at every frequency from one eigendecomposition
of the closed loop): the disk margin from the same
frequency grid and the same D-scaled bound (:func:`~fpcontrol.verify.margins.mu_upper_bound`),
evaluated only at the frequencies whose cheap Osborne-balanced bound can exceed the best
found (with the 1-norm balance that starts the D-scaling there: a bound of ``μ`` from above,
so the screen's α is never larger than the true one); the gain margins
from the closed-loop eigenvalues at the candidate gains of the phase crossovers (stability
can only change there); the phase margins at the gain crossovers of a grid that holds
every pole frequency. ``tests/test_robust.py`` holds it to ``loop_margins`` on perturbed
plants.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from .._json import jsonable
from ..errors import DesignError, EquilibriumError, ModelError
from .campaign import Campaign, CampaignOptions, content_hash, design_hash, run_campaign
from .margins import (
    _close_others,
    _freqresp,
    _frequency_grid,
    _scaled,
    closed_loop_damping,
    controller_state_space,
    loop_at_input,
    loop_margins,
)
from .montecarlo import apply_perturbation
from .requirements import judge

__all__ = ["UncertainParameter", "uncertainty_box", "interface_at", "model_at", "parameter_values",
           "MarginScreen", "ScreenMargins", "WorstPoint", "WorstCaseMargins", "worst_case_margins",
           "robust_chunk", "refine_chunk", "RobustTask", "BOX_SIGMAS", "MAX_VERTEX_PARAMETERS",
           "DEFAULT_SAMPLES", "DEFAULT_REFINE_STARTS", "DEFAULT_REFINE_EVALUATIONS", "METRICS"]

#: Half-width of a normal distribution's box, in standard deviations.
BOX_SIGMAS = 3.0
#: Boxes of at most this many parameters are searched at every vertex (2^10 = 1024 plants).
MAX_VERTEX_PARAMETERS = 10
#: Latin-hypercube samples of a bigger box.
DEFAULT_SAMPLES = 256
#: Local refinements per margin, from its worst samples.
DEFAULT_REFINE_STARTS = 2
#: Plants per local refinement (Powell, bounded).
DEFAULT_REFINE_EVALUATIONS = 60
#: Samples per campaign chunk.
CHUNK_SAMPLES = 50
#: Estimated compute per plant (s): equilibrium, Jacobians, ZOH and the margin screen.
COST_PER_PLANT_S = 0.05
#: The margins searched: ScreenMargins field, LoopMargins requirement key, requirement key.
METRICS = {
    "disk_margin": ("min_disk_margin", "min_worst_case_disk_margin"),
    "gain_margin_db": ("min_gain_margin_db", "min_worst_case_gain_margin_db"),
    "phase_margin_deg": ("min_phase_margin_deg", "min_worst_case_phase_margin_deg"),
}


# ---------------------------------------------------------------------------- the box
@dataclass(frozen=True)
class UncertainParameter:
    """One coordinate of the uncertainty box.

    Attributes
    ----------
    name : str
        Column-friendly id (``moment[m1]``, ``field_cooling_height``, ``mass``,
        ``inertia[x]``, ``tilt[sc1].a``, ``target_mass``, ``target_inertia[x]``).
    label : str
        For tables (``moment of m1``).
    unit : str
        Unit of :attr:`half_width` and of the values shown (``%``, ``mm``, ``deg``).
    half_width : float
        The box is ``±half_width`` in ``unit`` (for a tilt: the radius of the disk).
    kind : str
        ``moment``, ``height``, ``mass``, ``inertia``, ``tilt_a`` or ``tilt_b``; a free
        target's ``target_mass`` or ``target_inertia``.
    index : int
        Magnet, principal axis or superconductor it applies to (-1: none).
    """

    name: str
    label: str
    unit: str
    half_width: float
    kind: str
    index: int = -1


def uncertainty_box(model, uncertainty) -> tuple:
    """The coordinates of the box of an ``[uncertainty]`` table (zero spreads left out).

    Parameters
    ----------
    model : Interface or TwoBody
        The nominal model (names its magnets and superconductors). A free target
        (:class:`~fpcontrol.plant.twobody.TwoBody`) adds its own mass and principal
        inertias after the interface's parameters, with the same half-widths as the
        chaser's (``mass_pct``, ``inertia_pct``): the Monte Carlo's draws
        (:func:`~fpcontrol.verify.montecarlo.perturbed_interface`).
    uncertainty : Uncertainty

    Returns
    -------
    tuple of UncertainParameter
    """
    from ..plant.twobody import TwoBody

    two = isinstance(model, TwoBody)
    interface = model.interface if two else model
    f = BOX_SIGMAS if uncertainty.distribution == "normal" else 1.0
    out = []
    if uncertainty.magnet_moment > 0:
        out += [UncertainParameter(f"moment[{m.name}]", f"moment of {m.name}", "%",
                                   100.0 * f * uncertainty.magnet_moment, "moment", i)
                for i, m in enumerate(interface.magnets)]
    if uncertainty.field_cooling_height > 0:
        out.append(UncertainParameter("field_cooling_height", "field-cooling height", "mm",
                                      1e3 * f * uncertainty.field_cooling_height, "height"))
    if uncertainty.mass > 0:
        out.append(UncertainParameter("mass", "mass", "%", 100.0 * f * uncertainty.mass, "mass"))
    if uncertainty.inertia > 0:
        out += [UncertainParameter(f"inertia[{a}]", f"inertia I{a}{a}", "%", 100.0 * f * uncertainty.inertia,
                                   "inertia", c) for c, a in enumerate("xyz")]
    if uncertainty.superconductor_tilt > 0:
        t = math.degrees(f * uncertainty.superconductor_tilt)
        for k, s in enumerate(interface.superconductors):
            out.append(UncertainParameter(f"tilt[{s.name}].a", f"tilt of {s.name} (first in-plane axis)",
                                          "deg", t, "tilt_a", k))
            out.append(UncertainParameter(f"tilt[{s.name}].b", f"tilt of {s.name} (second in-plane axis)",
                                          "deg", t, "tilt_b", k))
    if two and uncertainty.mass > 0:
        out.append(UncertainParameter("target_mass", "target mass", "%", 100.0 * f * uncertainty.mass,
                                      "target_mass"))
    if two and uncertainty.inertia > 0:
        out += [UncertainParameter(f"target_inertia[{a}]", f"target inertia I{a}{a}", "%",
                                   100.0 * f * uncertainty.inertia, "target_inertia", c)
                for c, a in enumerate("xyz")]
    return tuple(out)


def _in_plane_axes(normal):
    n = np.asarray(normal, dtype=float)
    e1 = np.cross(n, [1.0, 0.0, 0.0])
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.cross(n, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def _tilts(params, u) -> dict:
    """Superconductor index -> in-plane tilt vector (rad) of box coordinates (disk map)."""
    a, b = {}, {}
    for p, x in zip(params, u, strict=True):
        if p.kind == "tilt_a":
            a[p.index] = (float(x), math.radians(p.half_width))
        elif p.kind == "tilt_b":
            b[p.index] = float(x)
    out = {}
    for k, (xa, t) in a.items():
        xb = b.get(k, 0.0)
        out[k] = t * np.array([xa * math.sqrt(max(0.0, 1.0 - xb * xb / 2.0)),
                               xb * math.sqrt(max(0.0, 1.0 - xa * xa / 2.0))])
    return out


def interface_at(nominal, params, u):
    """The perturbed interface at box coordinates ``u`` (a free target's own parameters are
    applied by :func:`model_at`).

    Parameters
    ----------
    nominal : Interface
    params : sequence of UncertainParameter
    u : (n,) array
        Box coordinates in ``[−1, 1]``.

    Returns
    -------
    Interface
    """
    u = np.clip(np.asarray(u, dtype=float).reshape(len(params)), -1.0, 1.0)
    moment = np.zeros(nominal.n_magnets)
    inertia = np.zeros(3)
    height = mass = 0.0
    for p, x in zip(params, u, strict=True):
        v = p.half_width * x
        if p.kind == "moment":
            moment[p.index] = v / 100.0
        elif p.kind == "height":
            height = v * 1e-3
        elif p.kind == "mass":
            mass = v / 100.0
        elif p.kind == "inertia":
            inertia[p.index] = v / 100.0
    tilts = _tilts(params, u)
    normals = []
    for k, s in enumerate(nominal.superconductors):
        tv = tilts.get(k)
        if tv is None or not np.any(tv):
            normals.append(s.normal)
            continue
        e1, e2 = _in_plane_axes(s.normal)
        ang = float(np.hypot(*tv))
        d = (tv[0] * e1 + tv[1] * e2) / ang
        normals.append(s.normal * math.cos(ang) + d * math.sin(ang))
    return apply_perturbation(nominal, moment=moment, height=height, mass=mass, inertia=inertia,
                              normals=normals)


def model_at(nominal, params, u):
    """The perturbed model at box coordinates ``u``: :func:`interface_at` for a fixed target;
    for a free target the two bodies over the perturbed interface, the target's mass and
    principal inertias perturbed as the Monte Carlo does (``m_t → m_t (1 + e)``,
    ``I_t → S I_t S``, ``S = diag(√(1 + e))``).

    Parameters
    ----------
    nominal : Interface or TwoBody
    params : sequence of UncertainParameter
    u : (n,) array
        Box coordinates in ``[−1, 1]``.

    Returns
    -------
    Interface or TwoBody
    """
    from ..plant.interface import RigidBody
    from ..plant.twobody import TwoBody

    if not isinstance(nominal, TwoBody):
        return interface_at(nominal, params, u)
    u = np.clip(np.asarray(u, dtype=float).reshape(len(params)), -1.0, 1.0)
    mass, inertia = 0.0, np.zeros(3)
    for p, x in zip(params, u, strict=True):
        if p.kind == "target_mass":
            mass = p.half_width * x / 100.0
        elif p.kind == "target_inertia":
            inertia[p.index] = p.half_width * x / 100.0
    S = np.diag(np.sqrt(1.0 + inertia))
    target = RigidBody(nominal.target.mass * (1.0 + mass), S @ nominal.target.inertia @ S)
    return TwoBody(interface_at(nominal.interface, params, u), target,
                   target_actuators=nominal.target_actuators, mean_motion=nominal.mean_motion)


def parameter_values(params, u) -> dict:
    """Physical values of box coordinates: name -> value in the parameter's unit.

    Tilts are reported as the in-plane tilt components after the disk map (deg).

    Parameters
    ----------
    params : sequence of UncertainParameter
    u : (n,) array
    """
    u = np.asarray(u, dtype=float).reshape(len(params))
    tilts = _tilts(params, u)
    out = {}
    for p, x in zip(params, u, strict=True):
        if p.kind in ("tilt_a", "tilt_b"):
            out[p.name] = math.degrees(float(tilts[p.index][0 if p.kind == "tilt_a" else 1]))
        else:
            out[p.name] = p.half_width * float(x)
    return out


# ---------------------------------------------------------------------------- the screen
@dataclass(frozen=True)
class ScreenMargins:
    """Margins of one perturbed loop (discrete form, with the delay).

    Attributes
    ----------
    valid : bool
        The perturbed model has an equilibrium (else every margin is 0).
    reason : str
        Why not, when not.
    stable : bool
    spectral_radius : float
    disk_margin : float
    disk_frequency_rad_s : float
    gain_margin_db : float
        Smallest over channels and directions.
    gain_margin_channel : str
    phase_margin_deg : float
        Smallest over channels and gain crossovers.
    phase_margin_channel : str
    damping_ratio : float
    """

    valid: bool
    reason: str
    stable: bool
    spectral_radius: float
    disk_margin: float
    disk_frequency_rad_s: float
    gain_margin_db: float
    gain_margin_channel: str
    phase_margin_deg: float
    phase_margin_channel: str
    damping_ratio: float

    @classmethod
    def lost(cls, reason: str, *, valid: bool = False, radius: float = math.nan) -> ScreenMargins:
        return cls(valid=valid, reason=reason, stable=False, spectral_radius=radius, disk_margin=0.0,
                   disk_frequency_rad_s=math.nan, gain_margin_db=0.0, gain_margin_channel="",
                   phase_margin_deg=0.0, phase_margin_channel="", damping_ratio=math.nan)


#: Largest condition number of the loop's eigenvector matrix for which the screen takes its
#: frequency responses in modal form (:class:`_Response`); a nearly defective loop (a double
#: pole: an unpinned direction, a rigid-body mode) takes the dense solves of
#: :func:`~fpcontrol.verify.margins._freqresp` instead. The shipped loops have 50 to 250.
MODAL_COND_MAX = 1e6
#: Relative agreement of the modal and the dense responses at the check frequencies, else the
#: dense solves (round-off of a well-conditioned modal form is some 1e-13 there).
MODAL_CHECK_RTOL = 1e-8
#: Cyclic Osborne sweeps of the vectorized 1-norm balance (one already balances the shipped
#: loops' sensitivities to round-off; every scaling bounds ``μ`` from above whatever).
OSBORNE_SWEEPS = 2
#: Frequencies per sweep of the disk margin's grid whose bound is tightened by the exact
#: 1-norm balance (:func:`~fpcontrol.verify.margins.balance`), from the largest Osborne bound
#: down; the next one's Osborne bound, when above, stands for the rest (an upper bound too).
BALANCED_PER_SWEEP = 2
#: Frequencies whose exact ``σ̄`` is taken first, from the top of the cheap bound.
_TOP = 8


class _Response:
    """The sensitivity ``S = (I + L)⁻¹`` of one discrete loop at any ``ω``.

    ``S`` is itself a system: ``A_S = A_L − B_L E C_L`` (the closed loop), ``B_S = B_L E``,
    ``C_S = −E C_L``, ``D_S = E``, ``E = (I + D_L)⁻¹``. In modal form when ``A_S`` is
    diagonalizable with a well-conditioned eigenvector matrix (``A_S = V Λ V⁻¹``: one
    eigendecomposition, then ``D_S + (C_S V) diag(1/(z − λ)) (V⁻¹ B_S)`` per frequency, no
    solve and no inverse; a channel's ``S_jj`` alone is a dot product), checked against
    ``(I + L)⁻¹`` from the dense solves of :func:`~fpcontrol.verify.margins._freqresp` at
    three frequencies. Else (and at a frequency on a closed-loop pole, which a stable loop
    never has) those dense solves and a batched inverse.

    Attributes
    ----------
    eigenvalues : (N,) complex array
        Of the closed loop ``A_S``.
    """

    def __init__(self, AL, BL, CL, DL, dt, check_w):
        self.loop = (AL, BL, CL, DL)
        self.dt = float(dt)
        m = BL.shape[1]
        self.eye = np.eye(m)
        E = np.linalg.inv(self.eye + DL)
        As, Bs, Cs, self.Ds = AL - BL @ E @ CL, BL @ E, -E @ CL, E
        self.modal = None
        lam, V = np.linalg.eig(As)
        self.eigenvalues = lam
        with np.errstate(all="ignore"):
            cond = float(np.linalg.cond(V))
        if math.isfinite(cond) and cond <= MODAL_COND_MAX:
            CV, VB = Cs @ V, np.linalg.solve(V, Bs)
            # S(z) = D_S + Σ_n (C_S V)[:, n] (V⁻¹ B_S)[n, :] / (z − λ_n): one product (W × N)(N × m²)
            self.modal = (lam, np.einsum("jn,nk->njk", CV, VB).reshape(lam.size, m * m),
                          np.einsum("jn,nj->nj", CV, VB))
            wc = np.asarray(check_w, dtype=float)
            ref = self._dense(wc)
            err = np.linalg.norm(self._modal(wc) - ref, axis=(1, 2))
            if not np.all(err <= MODAL_CHECK_RTOL * np.linalg.norm(ref, axis=(1, 2))):
                self.modal = None

    def _dense(self, w):
        return np.linalg.inv(self.eye + _freqresp(*self.loop, w, True, self.dt))

    def _resolvent(self, w):
        z = np.exp(1j * w * self.dt)
        with np.errstate(divide="ignore", invalid="ignore"):
            return 1.0 / (z[:, None] - self.modal[0][None, :])

    def _modal(self, w):
        m = self.eye.shape[0]
        return (self._resolvent(w) @ self.modal[1]).reshape(-1, m, m) + self.Ds

    def sensitivity(self, w) -> np.ndarray:
        """``S`` at ``w`` (rad/s), ``(W, m, m)``."""
        w = np.atleast_1d(np.asarray(w, dtype=float)).reshape(-1)
        if self.modal is None:
            return self._dense(w)
        S = self._modal(w)
        bad = ~np.all(np.isfinite(S), axis=(1, 2))
        if bad.any():
            S[bad] = self._dense(w[bad])
        return S

    def diagonal(self, w) -> np.ndarray:
        """``S_jj`` of every channel at ``w`` (rad/s), ``(W, m)``."""
        w = np.atleast_1d(np.asarray(w, dtype=float)).reshape(-1)
        if self.modal is None:
            return np.diagonal(self._dense(w), axis1=1, axis2=2)
        d = self._resolvent(w) @ self.modal[2] + np.diagonal(self.Ds)[None, :]
        bad = ~np.all(np.isfinite(d), axis=1)
        if bad.any():
            d[bad] = np.diagonal(self._dense(w[bad]), axis1=1, axis2=2)
        return d


def _loops_of(Sd) -> np.ndarray:
    """Each channel's loop with the others closed, ``ℓ_j = 1/S_jj − 1``, from the diagonal
    ``S_jj`` of the sensitivity (any shape): the sensitivity a channel sees with every loop
    closed is ``1/(1 + ℓ_j)`` (block inversion of ``I + L``), so one ``S`` gives every
    channel."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return 1.0 / Sd - 1.0


def _osborne(M, sweeps: int = OSBORNE_SWEEPS) -> np.ndarray:
    """Osborne's balance of ``|M|`` for a stack ``(W, m, m)``: cyclic sweeps (one index at a
    time, vectorized over the stack) that equalize each off-diagonal row and column sum of
    ``|D M D⁻¹|``; the diagonal ``D`` as ``(W, m)``."""
    A = np.abs(M)
    W, m, _ = A.shape
    d = np.ones((W, m))
    diag = np.diagonal(A, axis1=1, axis2=2)
    for _ in range(sweeps):
        for i in range(m):
            r = (A[:, i, :] / d).sum(axis=1) * d[:, i] - diag[:, i]
            c = (A[:, :, i] * d).sum(axis=1) / d[:, i] - diag[:, i]
            ok = (r > 0) & (c > 0)
            d[:, i] *= np.where(ok, np.sqrt(np.where(ok, c, 1.0) / np.where(ok, r, 1.0)), 1.0)
    return d / d[:, :1]


def _balanced_sigma(M) -> np.ndarray:
    """An upper bound of ``μ`` per matrix of a stack ``(W, m, m)``: ``σ̄(D M D⁻¹)`` with ``D``
    from :func:`_osborne` where it can be the largest, else the cheaper bound
    ``√(‖·‖₁ ‖·‖_∞) ≥ σ̄`` of the same balanced matrix.

    The exact ``σ̄`` is taken at the :data:`_TOP` frequencies of the cheap bound and then
    wherever the cheap bound exceeds the largest of them: the entry that holds the maximum is
    always exact, and so is every entry that could compete with it (any positive diagonal
    scaling bounds ``μ`` from above, so every entry is a bound at its frequency).
    """
    d = _osborne(M)
    Mb = M * (d[:, :, None] / d[:, None, :])
    A = np.abs(Mb)
    ub = np.sqrt(A.sum(axis=1).max(axis=1) * A.sum(axis=2).max(axis=1))
    order = np.argsort(-ub, kind="stable")
    top = order[:_TOP]
    ub[top] = np.linalg.svd(Mb[top], compute_uv=False)[:, 0]
    rest = order[_TOP:]
    rest = rest[ub[rest] > ub[top].max()]
    if rest.size:
        ub[rest] = np.linalg.svd(Mb[rest], compute_uv=False)[:, 0]
    return ub


class MarginScreen:
    """The margins of :func:`~fpcontrol.verify.margins.loop_margins` (discrete form), fast.

    Built once for the fixed controller; :meth:`evaluate` takes each perturbed ZOH plant.

    Parameters
    ----------
    controller_ss : ControllerSS
        The controller (:func:`~fpcontrol.verify.margins.controller_state_space`).
    sample_time : float, s
    delay_samples : int
    inputs : sequence of str
        Channel names.
    input_scale : (m,) array, optional
        Input units for the computation (the actuator limits); the margins do not depend on
        it, the round-off does.

    Notes
    -----
    Per plant: one eigendecomposition of the closed loop gives every frequency response
    (:class:`_Response`, the sensitivity ``S`` in the closed loop's modal form), from which
    come both the disk margin (``S − I/2``) and every channel's loop with the others closed
    (:func:`_loops_of`); the crossings of all channels are refined together, vectorized.
    """

    def __init__(self, controller_ss, *, sample_time: float, delay_samples: int, inputs, input_scale=None):
        self.ctrl = controller_ss
        self.dt = float(sample_time)
        self.delay = int(delay_samples)
        self.inputs = tuple(inputs)
        m = len(self.inputs)
        s = np.ones(m) if input_scale is None else np.asarray(input_scale, dtype=float)
        self.scale = np.where(np.isfinite(s) & (s > 0), s, 1.0)

    # -- the loop
    def loop(self, Ad, Bd):
        """``(A_L, B_L, C_L, D_L)`` of the loop broken at the input, inputs in unit ranges."""
        AL, BL, CL, DL = loop_at_input(Ad, Bd, self.ctrl, discrete=True, delay_samples=self.delay,
                                       sample_time=self.dt)
        s = self.scale
        return AL, BL * s[None, :], CL / s[:, None], DL * s[None, :] / s[:, None]

    def evaluate(self, Ad, Bd) -> ScreenMargins:
        """Margins of the loop with the perturbed ZOH plant ``(A_d, B_d)``.

        Parameters
        ----------
        Ad : (n, n) array
        Bd : (n, m) array

        Returns
        -------
        ScreenMargins
        """
        AL, BL, CL, DL = self.loop(Ad, Bd)
        m = BL.shape[1]
        Acl = AL - BL @ np.linalg.solve(np.eye(m) + DL, CL)
        rho = float(np.max(np.abs(np.linalg.eigvals(Acl))))
        if not rho < 1.0:
            return ScreenMargins.lost(f"closed loop unstable (spectral radius {rho:.6g})", valid=True,
                                      radius=rho)
        dt = self.dt
        # every channel's own loop poles on the grid (its resonances are where the
        # crossovers crowd)
        closed = [_close_others(AL, BL, CL, DL, j) for j in range(m)]
        extra = []
        for a, *_ in closed:
            ev = np.linalg.eigvals(a)
            ev = ev[np.abs(ev) > 1e-12]
            with np.errstate(divide="ignore", invalid="ignore"):
                wp = np.abs(np.log(ev.astype(complex)) / dt)
            wp = wp[np.isfinite(wp) & (wp > 1e-9) & (wp < math.pi / dt)]
            extra.append(np.concatenate([wp * f for f in (1 - 1e-3, 1 - 1e-6, 1 + 1e-6, 1 + 1e-3)]))
        w0 = _frequency_grid(AL, True, dt)
        w = np.unique(np.r_[w0, *extra])  # (poles shared by channels once)
        w = w[(w > 0) & (w < math.pi / dt)]
        resp = _Response(AL, BL, CL, DL, dt, np.geomspace(w0[0], w0[-1], 7)[1::2])
        base = np.isin(w, w0)
        alpha, w_disk = self._disk(resp, w[base], resp.sensitivity(w[base]))
        ell = _loops_of(resp.diagonal(w))
        gms = self._gain_margins(closed, ell, w, resp)
        pms = self._phase_margins(ell, w, resp)
        j = int(np.argmin(gms))  # the first of equal ones, as a loop over the channels
        gm, gm_ch = (float(gms[j]), self.inputs[j]) if gms[j] < math.inf else (math.inf, "")
        j = int(np.argmin(pms))
        pm, pm_ch = (float(pms[j]), self.inputs[j]) if pms[j] < math.inf else (math.inf, "")
        zeta, _ = closed_loop_damping(Acl, discrete=True, sample_time=dt)
        return ScreenMargins(valid=True, reason="", stable=True, spectral_radius=rho, disk_margin=alpha,
                             disk_frequency_rad_s=w_disk, gain_margin_db=gm, gain_margin_channel=gm_ch,
                             phase_margin_deg=pm, phase_margin_channel=pm_ch, damping_ratio=zeta)

    # -- disk margin
    def _disk(self, resp, w, S):
        """α on the grid of :func:`~fpcontrol.verify.margins.disk_margin` (``w``, ``S`` the
        sensitivity there), refined between the neighbours of the worst point, as there.

        The bound of ``μ`` at each frequency is ``σ̄`` of the balanced matrix: the 1-norm
        balance (:func:`~fpcontrol.verify.margins.balance`) that starts
        :func:`~fpcontrol.verify.margins.mu_upper_bound`, without its further D-scaling
        descent, taken only where the vectorized Osborne balance (:func:`_balanced_sigma`)
        leaves a bound above the best so far, at most :data:`BALANCED_PER_SWEEP` times per
        grid (the next Osborne bound, if higher still, is then the sweep's value: any
        positive diagonal scaling bounds ``μ`` from above, so no frequency that could exceed
        the best is skipped and none is given less than a bound). Every value is
        an upper bound of ``μ`` at its frequency, so the screen's α is never above the one
        the same bound gives at the same frequencies; the grid is refined by two nested
        9-point sub-grids where ``disk_margin`` uses one of 41, so the two α agree to about
        1e-7 relative on the shipped designs (``tests/test_robust.py``); the reported worst
        case is ``loop_margins``' own.
        """
        from .margins import balance

        m = S.shape[1]
        eye = np.eye(m)
        best = {"mu": -1.0, "w": math.nan}

        def sweep(ws, Ss):
            Ms = Ss - 0.5 * eye
            ub = _balanced_sigma(Ms)
            for k, i in enumerate(np.argsort(-ub, kind="stable")):
                if ub[i] <= best["mu"]:
                    break  # μ there is below its bound, below the best: no later one can win
                if k == BALANCED_PER_SWEEP:  # the rest keep their Osborne bound (still a bound)
                    best.update(mu=float(ub[i]), w=float(ws[i]))
                    break
                v = min(float(ub[i]), float(np.linalg.norm(_scaled(Ms[i], balance(Ms[i])), 2)))
                if v > best["mu"]:
                    best.update(mu=v, w=float(ws[i]))

        sweep(w, S)
        i = int(np.searchsorted(w, best["w"]))
        lo, hi = w[max(i - 1, 0)], w[min(i + 1, w.size - 1)]
        for _ in range(2):  # two nested sub-grids between the neighbours of the worst point
            wl = np.linspace(lo, hi, 9)
            sweep(wl, resp.sensitivity(wl))
            step = (hi - lo) / 8.0
            lo, hi = max(lo, best["w"] - step), min(hi, best["w"] + step)
        mu = best["mu"]
        return (1.0 / mu if mu > 0 else math.inf), best["w"]

    # -- loop-at-a-time
    @staticmethod
    def _roots(resp, chans, lo, hi, part, rounds: int = 2, points: int = 17):
        """Sign changes of ``part(ℓ_j)`` in brackets ``[lo_k, hi_k]`` of channels ``j_k``, all
        brackets at once: ``rounds`` sub-grids of ``points`` frequencies each, then linear
        interpolation. Returns ``(found (K,), ω (K,), ℓ_j(ω) (K,))``."""
        chans = np.asarray(chans, dtype=int)
        lo = np.asarray(lo, dtype=float).copy()
        hi = np.asarray(hi, dtype=float).copy()
        K = chans.size
        found = np.ones(K, dtype=bool)
        a = np.zeros(K)
        b = np.zeros(K)
        la = np.zeros(K, dtype=complex)
        lb = np.zeros(K, dtype=complex)
        if K == 0:
            return found, lo, la
        s = np.linspace(0.0, 1.0, points)
        r = np.arange(K)
        for _ in range(rounds):
            x = lo[:, None] + (hi - lo)[:, None] * s[None, :]
            ell = _loops_of(resp.diagonal(x.reshape(-1)).reshape(K, points, -1)[r, :, chans])
            with np.errstate(divide="ignore", invalid="ignore"):
                v = part(ell)
            sc = np.sign(v[:, :-1]) * np.sign(v[:, 1:]) <= 0
            found &= sc.any(axis=1)
            i = np.argmax(sc, axis=1)
            keep = found
            lo = np.where(keep, x[r, i], lo)
            hi = np.where(keep, x[r, i + 1], hi)
            a, b = np.where(keep, v[r, i], a), np.where(keep, v[r, i + 1], b)
            la, lb = np.where(keep, ell[r, i], la), np.where(keep, ell[r, i + 1], lb)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(a != b, a / np.where(a != b, a - b, 1.0), 0.5)
        return found, lo + t * (hi - lo), la + t * (lb - la)

    def _phase_margins(self, ell, w, resp) -> np.ndarray:
        """Per channel: the smallest phase margin (deg) over the gain crossovers on the grid,
        the two smallest refined (inf without a crossover)."""
        m = ell.shape[1]
        approx_of, brackets = [], []
        with np.errstate(divide="ignore", invalid="ignore"):
            mags = np.log(np.abs(ell))
        for j in range(m):
            mag = mags[:, j]
            idx = np.flatnonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0)
            approx = []
            for i in idx:  # interpolate each crossover in log-frequency, take the phase there
                t = mag[i] / (mag[i] - mag[i + 1])
                ph0, ph1 = np.angle(ell[i, j]), np.angle(ell[i + 1, j])
                dph = (ph1 - ph0 + math.pi) % (2 * math.pi) - math.pi
                ph = ph0 + t * dph
                approx.append((180.0 - abs(math.degrees((ph + math.pi) % (2 * math.pi) - math.pi)), int(i)))
            approx.sort()
            approx_of.append(approx)
            brackets += [(j, i) for _, i in approx[:2]]  # refine the two smallest
        out = np.full(m, math.inf)
        if not brackets:
            return out
        ch = np.array([j for j, _ in brackets])
        ii = np.array([i for _, i in brackets])
        ok, _, lv = self._roots(resp, ch, w[ii], w[ii + 1], lambda e: np.log(np.abs(e)))
        best = np.full(m, math.inf)
        refined = np.zeros(m, dtype=bool)
        for k, j in enumerate(ch):
            if not ok[k]:
                continue
            refined[j] = True
            best[j] = min(best[j], 180.0 - abs(math.degrees(float(np.angle(lv[k])))))
        for j in range(m):
            if approx_of[j]:
                out[j] = best[j] if refined[j] else approx_of[j][0][0]
        return out

    def _gain_margins(self, closed, ell, w, resp) -> np.ndarray:
        """Per channel: the smaller of the upward and downward gain margins (dB), from the
        closed-loop eigenvalues at the candidate gains of the phase crossovers (stability
        can only change there), with probes between them (the exhaustive search of
        :func:`~fpcontrol.verify.margins.gain_margin_by_eigenvalues` when a probe fails)."""
        from .margins import GAIN_SEARCH_MAX, gain_margin_by_eigenvalues

        m = ell.shape[1]
        chans, idx = [], []
        for j in range(m):
            im = ell[:, j].imag
            i = np.flatnonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0)
            chans += [j] * i.size
            idx += list(i)
        cands = [[] for _ in range(m)]
        if chans:
            ii = np.array(idx, dtype=int)
            ok, _, lv = self._roots(resp, chans, w[ii], w[ii + 1], lambda e: e.imag)
            for k, j in enumerate(chans):
                if not ok[k]:
                    continue
                v = lv[k]
                if abs(v.imag) > 1e-3 * abs(v) or not v.real < 0:
                    continue  # a jump across a pole, or a crossing of the positive real axis
                cands[j].append(-1.0 / v.real)
        for x in (0.0, math.pi / self.dt):  # ω = 0 and Nyquist: ℓ is real there
            with np.errstate(all="ignore"):
                try:
                    lv = _loops_of(resp.diagonal(x))[0]
                except np.linalg.LinAlgError:
                    continue
            for j in range(m):
                if np.isfinite(lv[j]) and lv[j].real < 0:
                    cands[j].append(-1.0 / lv[j].real)
        kmax = GAIN_SEARCH_MAX
        loops = []
        for j in range(m):
            a, b, c, d = closed[j]
            loops.append((a, b @ c, float(np.asarray(d).reshape(-1)[0]) if np.size(d) else 0.0))

        def stable(js, ks):
            """Stability of channel ``js[i]``'s loop at gain ``ks[i]``, all in one batch."""
            ks = np.asarray(ks, dtype=float)
            if ks.size == 0:
                return np.zeros(0, dtype=bool)
            dd = np.array([loops[j][2] for j in js])
            den = 1.0 + ks * dd
            okd = np.abs(den) >= 1e-14
            g = np.where(okd, ks / np.where(okd, den, 1.0), 0.0)
            mats = np.stack([loops[j][0] - gk * loops[j][1] for j, gk in zip(js, g, strict=True)])
            return okd & (np.max(np.abs(np.linalg.eigvals(mats)), axis=1) < 1.0)

        ups = [np.array(sorted(k for k in cands[j] if 1.0 < k <= kmax)) for j in range(m)]
        downs = [np.array(sorted((k for k in cands[j] if 1.0 / kmax <= k < 1.0), reverse=True))
                 for j in range(m)]
        # the candidates of every channel at once: the first unstable one each way
        js = [j for j in range(m) for _ in range(ups[j].size + downs[j].size)]
        ks = np.concatenate([np.r_[ups[j] * (1 + 1e-7), downs[j] * (1 - 1e-7)] for j in range(m)]) \
            if js else np.zeros(0)
        st = stable(js, ks)
        k_up, k_dn = np.full(m, math.inf), np.zeros(m)
        o = 0
        for j in range(m):
            su, sd = st[o:o + ups[j].size], st[o + ups[j].size:o + ups[j].size + downs[j].size]
            o += ups[j].size + downs[j].size
            if su.size and not su.all():
                k_up[j] = float(ups[j][np.argmin(su)])
            if sd.size and not sd.all():
                k_dn[j] = float(downs[j][np.argmin(sd)])
        # probes between 1 and each margin, every channel at once
        t = np.array([0.25, 0.5, 0.75])
        hi = np.log(np.minimum(k_up, kmax))
        lo = np.log(np.maximum(k_dn, 1.0 / kmax))
        probes = np.exp(np.concatenate([np.r_[hi[j] * t, lo[j] * t[::-1]] for j in range(m)]))
        ok = stable([j for j in range(m) for _ in range(6)], probes).reshape(m, 6).all(axis=1)
        out = np.full(m, math.inf)
        for j in range(m):
            if not ok[j]:  # a crossing the grid missed: the safe way
                a, b, c, d = closed[j]
                kup, kdn_inv = gain_margin_by_eigenvalues(a, b, c, d, discrete=True)
                k_up[j], k_dn[j] = kup, (1.0 / kdn_inv if math.isfinite(kdn_inv) else 0.0)
            up_db = 20.0 * math.log10(k_up[j]) if math.isfinite(k_up[j]) else math.inf
            dn_db = -20.0 * math.log10(k_dn[j]) if k_dn[j] > 0 else math.inf
            out[j] = min(up_db, dn_db)
        return out


# ---------------------------------------------------------------------------- one plant
def _zoh(A, B, dt):
    from scipy.linalg import expm

    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A * dt, B * dt
    E = expm(M)
    return E[:n, :n], E[:n, n:]


@dataclass(frozen=True)
class RobustTask:
    """Everything a worst-case chunk needs (the campaign payload).

    Attributes
    ----------
    nominal : Interface or TwoBody
        The nominal model (a free target: the chaser and the target, the interface in the
        target's frame).
    params : tuple of UncertainParameter
    screen : MarginScreen
    eq_position, eq_quaternion : arrays
        The nominal equilibrium (each perturbed search of a fixed target starts there; a
        free target's starts at the field-cooling pose, as
        :func:`~fpcontrol.plant.twobody.find_two_body_equilibrium` does).
    points : (N, n) array
        Box coordinates of the samples (step 1).
    starts : (S, n) array
        Box coordinates of the refinement starts (step 2).
    start_metrics : tuple of str
        The margin each start refines (:data:`METRICS` keys).
    evaluations : int
        Plants per refinement.
    target_pose : (position (3,), quaternion (4,)) or None
        A free target's pose (the design's ``[target]`` initial pose, as
        :func:`~fpcontrol.plant.linearization.linearize` takes it).
    """

    nominal: object
    params: tuple
    screen: MarginScreen
    eq_position: np.ndarray
    eq_quaternion: np.ndarray
    points: np.ndarray
    starts: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    start_metrics: tuple = ()
    evaluations: int = DEFAULT_REFINE_EVALUATIONS
    target_pose: tuple | None = None


def _plant_at(task: RobustTask, u):
    """The perturbed model, its equilibrium and its continuous and ZOH matrices, or the reason
    there are none.

    A fixed target: the equilibrium of the perturbed interface (from the nominal one) and
    its 12-state plant. A free target: the perturbed two bodies, their equilibrium
    (:func:`~fpcontrol.plant.twobody.find_two_body_equilibrium`, the target at its pose)
    and the 12-state *relative* plant
    (:func:`~fpcontrol.plant.relative_plant.two_body_state_matrices`), the one the
    controllers were designed on.
    """
    from ..plant.twobody import TwoBody

    if isinstance(task.nominal, TwoBody):
        from ..plant.relative_plant import two_body_state_matrices
        from ..plant.twobody import find_two_body_equilibrium

        try:
            model = model_at(task.nominal, task.params, u)
            eq = find_two_body_equilibrium(model, target_pose=task.target_pose)
            A, B = two_body_state_matrices(model, eq, frame="relative")
        except (EquilibriumError, DesignError, ModelError) as e:
            return None, None, None, str(e)
    else:
        from ..plant.equilibrium import find_equilibrium
        from ..plant.linearization import state_matrices

        try:
            model = interface_at(task.nominal, task.params, u)
            eq = find_equilibrium(model, start=(task.eq_position, task.eq_quaternion))
        except (EquilibriumError, DesignError, ModelError) as e:
            return None, None, None, str(e)
        A, B = state_matrices(model, eq)
    Ad, Bd = _zoh(A, B, task.screen.dt)
    return model, eq, (A, B, Ad, Bd), ""


def _evaluate(task: RobustTask, u) -> ScreenMargins:
    _, _, mats, why = _plant_at(task, u)
    if mats is None:
        return ScreenMargins.lost(f"no equilibrium: {why}")
    return task.screen.evaluate(mats[2], mats[3])


def _columns(rows) -> dict:
    out = {}
    for f in dataclasses.fields(ScreenMargins):
        vals = [getattr(r, f.name) for r in rows]
        if f.type in ("bool",):
            out[f.name] = np.array(vals, dtype=bool)
        elif f.type in ("float",):
            out[f.name] = np.array(vals, dtype=float)
        else:
            out[f.name] = np.array([str(v) for v in vals], dtype=object)
    return out


def robust_chunk(task: RobustTask, start: int, stop: int, progress=None) -> dict:
    """Samples ``start .. stop-1`` of step 1: one row of margins per perturbed plant.

    Parameters
    ----------
    task : RobustTask
    start, stop : int
    progress : callable, optional
        ``progress(fraction)`` (in-process only).

    Returns
    -------
    dict of columns
        ``sample``, ``u`` (box coordinates, a fixed-size list) and the
        :class:`ScreenMargins` fields.
    """
    import pyarrow as pa
    from threadpoolctl import threadpool_limits

    rows = []
    with threadpool_limits(limits=1):  # small dense matrices: threaded BLAS only waits (see loop_margins)
        for k, i in enumerate(range(start, stop)):
            rows.append(_evaluate(task, task.points[i]))
            if progress is not None:
                progress((k + 1) / (stop - start))
    cols = {"sample": np.arange(start, stop, dtype=np.int64)}
    n = task.points.shape[1]
    cols["u"] = pa.FixedSizeListArray.from_arrays(pa.array(task.points[start:stop].reshape(-1)), max(n, 1)) \
        if n else pa.array([[]] * (stop - start))
    cols.update(_columns(rows))
    return cols


def _objective(metric: str, s: ScreenMargins) -> float:
    v = getattr(s, metric)
    return float(v) if math.isfinite(v) else 1e6


def refine_chunk(task: RobustTask, start: int, stop: int, progress=None) -> dict:
    """Refinements ``start .. stop-1`` of step 2: a bounded Powell search from each start.

    Parameters
    ----------
    task : RobustTask
    start, stop : int
    progress : callable, optional

    Returns
    -------
    dict of columns
        ``start``, ``metric``, ``u`` (the best point found), ``value`` (its margin),
        ``evaluations``.
    """
    import pyarrow as pa
    from scipy.optimize import minimize
    from threadpoolctl import threadpool_limits

    n = task.starts.shape[1]
    best_u, best_v, evals = [], [], []
    for k, i in enumerate(range(start, stop)):
        metric = task.start_metrics[i]
        seen = {"n": 0, "best": math.inf, "u": task.starts[i].copy()}

        def f(x, metric=metric, seen=seen):
            seen["n"] += 1
            v = _objective(metric, _evaluate(task, np.clip(x, -1.0, 1.0)))
            if v < seen["best"]:
                seen["best"], seen["u"] = v, np.clip(x, -1.0, 1.0).copy()
            return v

        with threadpool_limits(limits=1):
            f(task.starts[i])
            minimize(f, task.starts[i], method="Powell", bounds=[(-1.0, 1.0)] * n,
                     options={"maxfev": int(task.evaluations), "xtol": 1e-3, "ftol": 1e-6})
        best_u.append(seen["u"])
        best_v.append(seen["best"])
        evals.append(seen["n"])
        if progress is not None:
            progress((k + 1) / (stop - start))
    flat = np.array(best_u).reshape(-1)
    return {"start": np.arange(start, stop, dtype=np.int64),
            "metric": np.array([task.start_metrics[i] for i in range(start, stop)], dtype=object),
            "u": pa.FixedSizeListArray.from_arrays(pa.array(flat), max(n, 1)),
            "value": np.array(best_v, dtype=float), "evaluations": np.array(evals, dtype=np.int64)}


# ---------------------------------------------------------------------------- the result
@dataclass(frozen=True)
class WorstPoint:
    """The worst plant found for one margin.

    Attributes
    ----------
    metric : str
        ``disk_margin``, ``gain_margin_db`` or ``phase_margin_deg``.
    u : (n,) array
        Box coordinates.
    values : dict of str to float
        Parameter values there (units of :class:`UncertainParameter`).
    screen : ScreenMargins
        The screen's margins there.
    margins : LoopMargins or None
        :func:`~fpcontrol.verify.margins.loop_margins` of the re-derived plant there (None
        when it has no equilibrium).
    found_by : str
        ``"sample N"`` or ``"refinement from sample N"``.
    """

    metric: str
    u: np.ndarray
    values: dict
    screen: ScreenMargins
    margins: object
    found_by: str

    @property
    def value(self) -> float:
        """The margin at this point by ``loop_margins`` (the screen's when there is no plant)."""
        if self.margins is None:
            return float(getattr(self.screen, self.metric))
        key = METRICS[self.metric][0]
        return float(self.margins.requirement_value(key)[0])

    @property
    def detail(self) -> str:
        if self.margins is None:
            return self.screen.reason
        return self.margins.requirement_value(METRICS[self.metric][0])[1]


@dataclass(frozen=True)
class WorstCaseMargins:
    """The worst margins of a fixed controller over the uncertainty box.

    Attributes
    ----------
    design, controller : str
    parameters : tuple of UncertainParameter
    method : str
        What was searched (``"256 vertices of an 8-parameter box, ..."``).
    delay_samples : int
    sample_time : float, s
    table : pyarrow.Table
        One row per sample of step 1 (:func:`robust_chunk` columns), sample 0 the nominal.
    refinements : pyarrow.Table or None
        One row per refinement start (:func:`refine_chunk` columns).
    worst : dict of str to WorstPoint
        Per margin (:data:`METRICS`).
    nominal : ScreenMargins
        The nominal plant (sample 0).
    plants : int
        Perturbed plants evaluated (samples and refinements).
    invalid : int
        Samples without an equilibrium.
    campaign : list of CampaignStats
    """

    design: str
    controller: str
    parameters: tuple
    method: str
    delay_samples: int
    sample_time: float
    table: object = field(repr=False)
    refinements: object = field(repr=False)
    worst: dict = field(default_factory=dict)
    nominal: ScreenMargins | None = None
    plants: int = 0
    invalid: int = 0
    campaign: list = field(default_factory=list, repr=False)

    def column(self, name: str) -> np.ndarray:
        return self.table.column(name).to_numpy(zero_copy_only=False)

    @property
    def points(self) -> np.ndarray:
        """Box coordinates of the samples, (N, n)."""
        n = len(self.parameters)
        flat = np.asarray(self.table.column("u").combine_chunks().flatten())
        return flat.reshape(self.table.num_rows, max(n, 1))[:, :n]

    def requirement_results(self, requirements) -> list:
        """The declared worst-case requirements judged on :attr:`worst`.

        Parameters
        ----------
        requirements : Requirements
        """
        out = []
        for metric, (_, key) in METRICS.items():
            if key not in requirements.thresholds:
                continue
            wp = self.worst[metric]
            vals = ", ".join(f"{p.name} {v:+.4g} {p.unit}" for p, v in
                             zip(self.parameters, wp.values.values(), strict=True))
            detail = (f"worst of {self.plants} perturbed plants ({self.method}) at {vals or 'the nominal'}; "
                      f"{wp.detail}")
            out.append(judge(key, key, wp.value, requirements.thresholds[key], detail))
        return out

    def to_dict(self) -> dict:
        def point(wp):
            return {"metric": wp.metric, "value": wp.value, "u": wp.u, "parameters": wp.values,
                    "found_by": wp.found_by, "detail": wp.detail,
                    "screen": dataclasses.asdict(wp.screen),
                    "loop_margins": None if wp.margins is None else wp.margins.to_dict()}
        return jsonable({
            "design": self.design, "controller": self.controller, "method": self.method,
            "delay_samples": self.delay_samples, "sample_time_s": self.sample_time,
            "parameters": [dataclasses.asdict(p) for p in self.parameters],
            "plants": self.plants, "invalid_samples": self.invalid,
            "nominal": None if self.nominal is None else dataclasses.asdict(self.nominal),
            "worst": {k: point(v) for k, v in self.worst.items()},
            "campaign": [s.to_dict() for s in self.campaign],
        })


def _sample_points(params, samples: int | None, seed: int):
    n = len(params)
    if n == 0:
        return np.zeros((1, 0)), "the nominal plant only (the [uncertainty] box has no plant parameter)"
    if n <= MAX_VERTEX_PARAMETERS and samples is None:
        corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * n, indexing="ij")).reshape(n, -1).T
        return np.vstack([np.zeros((1, n)), corners]), f"the {2 ** n} vertices of the {n}-parameter box"
    from scipy.stats import qmc

    N = int(samples or DEFAULT_SAMPLES)
    lhs = qmc.LatinHypercube(d=n, seed=np.random.default_rng(np.random.SeedSequence([int(seed), 14, 3])))
    pts = 2.0 * lhs.random(N) - 1.0
    return np.vstack([np.zeros((1, n)), pts]), f"a Latin hypercube of {N} points in the {n}-parameter box"


def _worst_point(task, controller, metric, u, found_by, dt, input_scale):
    from ..plant.linearization import linearize

    itf, eq, mats, why = _plant_at(task, u)
    vals = parameter_values(task.params, u)
    if mats is None:
        return WorstPoint(metric, np.asarray(u), vals, ScreenMargins.lost(f"no equilibrium: {why}"), None,
                          found_by)
    screen = task.screen.evaluate(mats[2], mats[3])
    plant = linearize(itf, equilibrium=eq, sample_time=dt)
    lm = loop_margins(plant, controller, discrete=True, delay_samples=task.screen.delay,
                      input_scale=input_scale)
    return WorstPoint(metric, np.asarray(u, dtype=float), vals, screen, lm, found_by)


def worst_case_margins(design, controller, *, controller_name: str | None = None, plant=None,
                       delay_samples: int | None = None, samples: int | None = None,
                       refine_starts: int | None = None,
                       refine_evaluations: int = DEFAULT_REFINE_EVALUATIONS, seed: int | None = None,
                       campaign: CampaignOptions | None = None, state_scale=None) -> WorstCaseMargins:
    """Worst-case margins of a fixed controller over the design's ``[uncertainty]`` box.

    Parameters
    ----------
    design : Design
        With an ``[uncertainty]`` table.
    controller
        The fixed nominal controller (LQR/LQI, a gain matrix, or one with ``step``).
    controller_name : str, optional
        For reports.
    plant : LinearPlant, optional
        The nominal plant (its sample time and equilibrium); derived when omitted.
    delay_samples : int, optional
        Computation delay; ``[requirements] delay_samples`` by default.
    samples : int, optional
        Latin-hypercube samples; given, they replace the vertices of a small box too.
    refine_starts : int, optional
        Local refinements per margin (0: none; default :data:`DEFAULT_REFINE_STARTS`).
    refine_evaluations : int
        Plants per refinement.
    seed : int, optional
        Seed of the Latin hypercube; ``[uncertainty] seed`` by default.
    campaign : CampaignOptions, optional
        Where the plants are evaluated (and their store).
    state_scale : (12,) array, optional
        Perturbation scale for linearizing a controller by differences.

    Returns
    -------
    WorstCaseMargins

    Raises
    ------
    DesignError
        No ``[uncertainty]`` table, or bad counts.

    Notes
    -----
    A free target (``[target]``): every sample re-derives the two bodies (the perturbed
    interface in the target's frame and the target's own mass and inertia, see
    :func:`uncertainty_box`), their equilibrium with the target at its ``[target]`` pose,
    and the 12-state relative plant the controllers see; the fixed controller is closed
    around that.
    """
    from ..plant.linearization import linearize

    where = str(design.source) if design.source is not None else f"design {design.name!r}"
    unc = design.uncertainty
    if unc is None:
        raise DesignError(f"{where}: the worst-case margins need an [uncertainty] table (the box searched)")
    for name, v, lo in (("samples", samples, 1), ("refine_starts", refine_starts, 0),
                        ("refine_evaluations", refine_evaluations, 1)):
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo):
            raise DesignError(f"worst-case search {name} = {v!r} must be an integer >= {lo}")
    refine_starts = DEFAULT_REFINE_STARTS if refine_starts is None else refine_starts
    req = design.requirements
    delay = int(req.delay_samples if (delay_samples is None and req is not None) else (delay_samples or 0))
    plant = linearize(design) if plant is None else plant
    dt = float(getattr(controller, "sample_time", None) or plant.sample_time or design.sample_time)
    free = bool(getattr(design, "free_target", False))
    # a free target: the two bodies (the interface in the target's frame), the target at its
    # [target] pose, the relative plant re-derived per sample (as linearize(design) derives it)
    itf = design.model if free else design.interface
    x_t = design.target.initial_state if free else None
    pose = (x_t[0:3].copy(), x_t[6:10].copy()) if free else None
    params = uncertainty_box(itf, unc)
    s = int(unc.seed if seed is None else seed)
    pts, how = _sample_points(params, samples, s)
    ctrl = controller_state_space(controller, discrete=True, sample_time=dt, n_states=12, scales=state_scale)
    screen = MarginScreen(ctrl, sample_time=dt, delay_samples=delay, inputs=itf.input_names,
                          input_scale=itf.input_limits)
    eq = plant.equilibrium
    task = RobustTask(nominal=itf, params=params, screen=screen, eq_position=eq.position.copy(),
                      eq_quaternion=eq.quaternion.copy(), points=pts, evaluations=int(refine_evaluations),
                      target_pose=pose)
    opts = campaign or CampaignOptions()
    name = controller_name or getattr(controller, "name", type(controller).__name__)
    ident = {"design_sha256": design_hash(design), "controller": str(name),
             "controller_sha256": content_hash(ctrl), "delay_samples": delay, "sample_time_s": dt.hex(),
             "points_sha256": content_hash(pts), "box": [dataclasses.asdict(p) for p in params]}
    camp = Campaign(kind="worst_case_margins", label=f"{design.name} worst-case margins",
                    chunk_fn=robust_chunk,
                    payload=task, size=int(pts.shape[0]), chunk_size=int(opts.chunk_size or CHUNK_SAMPLES),
                    identity=jsonable(ident), unit="plant", cost_s=pts.shape[0] * COST_PER_PLANT_S)
    res = run_campaign(camp, dataclasses.replace(opts, store=None if opts.store is None else
                                                 _sub(opts.store, "samples")))
    table = res.table
    stats = [res.stats]
    cols = {k: table.column(k).to_numpy(zero_copy_only=False) for k in METRICS}
    valid = table.column("valid").to_numpy(zero_copy_only=False).astype(bool)
    # step 2: local refinement from the worst samples of each margin
    starts, metrics, origin = [], [], []
    n = len(params)
    if refine_starts and n:
        for metric in METRICS:
            order = np.argsort(cols[metric], kind="stable")
            picked = [int(i) for i in order if valid[i]][: int(refine_starts)]
            for i in picked:
                starts.append(pts[i])
                metrics.append(metric)
                origin.append(i)
    refined = None
    plants = int(pts.shape[0])
    if starts:
        rtask = dataclasses.replace(task, starts=np.array(starts), start_metrics=tuple(metrics))
        rcamp = Campaign(kind="worst_case_refinement", label=f"{design.name} worst-case refinement",
                         chunk_fn=refine_chunk, payload=rtask, size=len(starts), chunk_size=1,
                         identity=jsonable({**ident, "starts_sha256": content_hash(np.array(starts)),
                                            "metrics": list(metrics),
                                            "evaluations": int(refine_evaluations)}),
                         unit="refinement", cost_s=len(starts) * refine_evaluations * COST_PER_PLANT_S)
        rres = run_campaign(rcamp, dataclasses.replace(opts, chunk_size=1, store=None if opts.store is None
                                                       else _sub(opts.store, "refinement")))
        refined = rres.table
        stats.append(rres.stats)
        plants += int(np.sum(refined.column("evaluations").to_numpy()))
    # step 3: the worst point of each margin, by loop_margins (once per distinct point: the
    # worst disk and phase margins often sit on the same plant)
    worst = {}
    done = {}
    for metric in METRICS:
        i = int(np.argmin(np.where(np.isfinite(cols[metric]), cols[metric], 1e6)))
        best_u, best_v, found = pts[i], float(cols[metric][i]), f"sample {i}"
        if refined is not None:
            rm = refined.column("metric").to_pylist()
            rv = refined.column("value").to_numpy()
            ru = np.asarray(refined.column("u").combine_chunks().flatten()).reshape(len(rm), -1)
            for k, (mm, v) in enumerate(zip(rm, rv, strict=True)):
                if mm == metric and v < best_v:
                    best_u, best_v, found = ru[k, :n], float(v), f"refinement from sample {origin[k]}"
        key = np.asarray(best_u, dtype=float).tobytes()
        if key not in done:
            done[key] = _worst_point(task, controller, metric, best_u, found, dt, itf.input_limits)
        worst[metric] = dataclasses.replace(done[key], metric=metric, found_by=found)
    nominal = ScreenMargins(**{f.name: _cell(table, f.name, 0) for f in dataclasses.fields(ScreenMargins)})
    refine_txt = (f", then {len(starts)} bounded Powell refinements of <= {refine_evaluations} plants from "
                  f"the {refine_starts} worst samples of each margin") if starts else ""
    return WorstCaseMargins(
        design=design.name, controller=str(name), parameters=params, method=how + refine_txt,
        delay_samples=delay, sample_time=dt, table=table, refinements=refined, worst=worst, nominal=nominal,
        plants=plants, invalid=int((~valid).sum()), campaign=stats)


def _cell(table, name, i):
    v = table.column(name)[i].as_py()
    return v


def _sub(store, name):
    from pathlib import Path

    return Path(store) / name


def judge_worst_case(design, controller, plant, requirements, *, controller_name: str | None = None,
                     campaign: CampaignOptions | None = None, state_scale=None):
    """The worst-case search of :func:`worst_case_margins` and its declared requirements.

    Parameters
    ----------
    design : Design
    controller
        The verified controller.
    plant : LinearPlant
        Its nominal plant.
    requirements : Requirements
        With at least one of :data:`~fpcontrol.design.requirements.ROBUST_KEYS`.
    controller_name : str, optional
    campaign : CampaignOptions, optional
        Where the plants are evaluated.
    state_scale : (12,) array, optional

    Returns
    -------
    (WorstCaseMargins, list of RequirementResult)

    Raises
    ------
    DesignError
        The design declares no ``[uncertainty]`` table (naming the requirement).
    """
    if design.uncertainty is None:
        where = str(design.source) if design.source is not None else f"design {design.name!r}"
        key = next(iter(requirements.robust))
        raise DesignError(f"{where}: [requirements] {key} needs an [uncertainty] table (the box the worst "
                          "case is searched over)")
    wc = worst_case_margins(design, controller, controller_name=controller_name, plant=plant,
                            delay_samples=requirements.delay_samples, campaign=campaign,
                            state_scale=state_scale)
    return wc, wc.requirement_results(requirements)
