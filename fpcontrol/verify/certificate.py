"""The passive energy certificate: a sublevel set of the image-model energy that provably stays pinned.

Without control the image model is mechanical: its energy ``E = T + V`` (kinetic, plus the
interaction energy of the magnets with their frozen and mobile images, plus the potential of
uniform gravity and of a constant external force; :meth:`Interface.mechanical_energy`)
obeys ``dE/dt = −c_t |v|² − c_r |ω|² ≤ 0`` for non-negative viscous damping. Let ``S`` be
the safe set of the loss-of-pinning thresholds of the closed loop
(:func:`~fpcontrol.verify.closedloop.loss_thresholds`): every magnet farther than
``contact_gap`` from every superconductor plane and closer than ``escape_distance`` to its
field-cooled position. Its boundary is the *contact surface* (a gap equal to
``contact_gap``) and the *escape boundary* (an excursion equal to ``escape_distance``). With

``E_c = min over ∂S of V``     (velocities are free, and ``T ≥ 0``, so the minimum is at rest)

a trajectory that starts in ``S`` with ``E < E_c`` can never reach ``∂S``: it would need
``E ≥ E_c`` there, and ``E`` does not increase. So the set ``{x ∈ S : E(x) < E_c}`` is
invariant: every state in it is captured, whatever the damping (zero included).

``E_c`` is computed by constrained minimization of ``V`` over each piece of ``∂S`` (each
magnet on each contact surface, each magnet on its escape sphere, the other constraints of
``S`` as inequalities) with CasADi and IPOPT from several starts, on the CasADi twin of the
one energy definition; the result is checked against dense random sampling of the same
surfaces with the numpy twin (:attr:`EnergyCertificate.sampled_minimum_J`), and the lower
of the two is used. The certified set is then stated in physical terms: the largest offset
at rest along each axis (the first point of the ray from the equilibrium where ``V = E_c``),
the largest rotation at rest about each body axis, the largest speed through the
equilibrium ``√(2 (E_c − E_eq)/m)`` and the largest rate about each body axis.

Not conservative (no certificate): a constant external *torque* (it does no work that a
potential accounts for). Electromagnets are at their nominal current (no input).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .._json import jsonable
from ..errors import SimulationError
from ..plant.interface import Interface
from ..plant.rotations import (
    quaternion_multiply,
    quaternion_multiply_components,
    rotation_matrix_components,
)
from .closedloop import loss_thresholds

__all__ = ["BoundaryMinimum", "EnergyCertificate", "energy_certificate", "safe_set_measure", "sample_inside",
           "CertificateTest", "certificate_test", "certificate_chunk",
           "CERTIFICATE_AXES", "DEFAULT_STARTS", "DEFAULT_SAMPLES"]

#: Translation axes along which the certified offset at rest is stated.
CERTIFICATE_AXES = ("x", "y", "z")
#: IPOPT starts per piece of the boundary.
DEFAULT_STARTS = 10
#: Random points per piece of the boundary: one set seeds IPOPT, an independent one checks it.
DEFAULT_SAMPLES = 20000
#: A piece whose lowest sample exceeds the lowest sample of all pieces by more than this
#: many times the well's depth (that sample less the equilibrium energy) gets two IPOPT starts.
FAR_ABOVE = 10.0


@dataclass(frozen=True)
class BoundaryMinimum:
    """The lowest potential energy found on one piece of the safe set's boundary.

    Attributes
    ----------
    surface : {"contact", "escape"}
    magnet : str
        The magnet on the surface.
    superconductor : str
        The superconductor it touches (contact); ``""`` for the escape boundary.
    energy_J : float
        Lowest ``V`` found by IPOPT on this piece, J.
    position_m : (3,) array, m
        Centre of mass there.
    quaternion : (4,) array
        Attitude there (unit, scalar last).
    starts : int
        IPOPT starts.
    converged : int
        Starts that ended feasible and converged.
    sampled_minimum_J : float
        Lowest ``V`` of the dense random samples of this piece, J (``inf`` when no sample
        was feasible).
    sampled_points : int
        Feasible random samples.
    """

    surface: str
    magnet: str
    superconductor: str
    energy_J: float
    position_m: np.ndarray
    quaternion: np.ndarray
    starts: int
    converged: int
    sampled_minimum_J: float
    sampled_points: int

    @property
    def label(self) -> str:
        if self.surface == "contact":
            return f"contact of magnet {self.magnet} with superconductor {self.superconductor}"
        return f"escape of magnet {self.magnet}"

    def to_dict(self) -> dict:
        return jsonable({"surface": self.surface, "magnet": self.magnet,
                         "superconductor": self.superconductor, "energy_J": self.energy_J,
                         "position_m": self.position_m, "quaternion_xyzw": self.quaternion,
                         "starts": self.starts, "converged": self.converged,
                         "sampled_minimum_J": self.sampled_minimum_J,
                         "sampled_points": self.sampled_points})


@dataclass(frozen=True)
class EnergyCertificate:
    """A certified sublevel set ``{x ∈ S : E(x) < E_c}`` of the passive image model.

    Attributes
    ----------
    critical_energy_J : float
        ``E_c``: the lower of the IPOPT minimum and the sampled minimum over ``∂S``, J.
    equilibrium_energy_J : float
        ``E`` at rest at the equilibrium, J.
    boundary : BoundaryMinimum
        The piece of ``∂S`` where ``E_c`` is attained.
    pieces : tuple of BoundaryMinimum
        Every piece (each magnet on each contact surface, each magnet on its escape
        sphere).
    optimizer_minimum_J, sampled_minimum_J : float
        The lowest IPOPT value and the lowest sampled value over all pieces, J. The check
        holds when ``optimizer_minimum_J <= sampled_minimum_J`` (to round-off).
    sampled_points : int
        Feasible random boundary samples of the check.
    contact_gap_m, escape_distance_m : float
        The thresholds that define ``S`` (those of the closed loop).
    offsets_at_rest_m : dict of str to (float, float)
        Largest offset at rest from the equilibrium along each axis, ``(toward −, toward +)``
        in m (positive numbers): every state at rest on the segment is certified.
    rotations_at_rest_rad : dict of str to (float, float)
        Largest rotation at rest about each body axis, ``(−, +)``, rad (``π``: any).
    max_speed_m_s : float
        Largest speed through the equilibrium (any direction), m/s.
    max_rate_rad_s : (3,) array, rad/s
        Largest angular rate about each body axis through the equilibrium.
    mass_kg : float
    position_m, quaternion : arrays
        The equilibrium pose.
    damping : str
        How the energy decreases (``"none: energy conserved"`` or the damping values).
    interface : Interface
        The model the certificate is for (its energy and geometry decide membership).
    """

    critical_energy_J: float
    equilibrium_energy_J: float
    boundary: BoundaryMinimum
    pieces: tuple
    optimizer_minimum_J: float
    sampled_minimum_J: float
    sampled_points: int
    contact_gap_m: float
    escape_distance_m: float
    offsets_at_rest_m: dict
    rotations_at_rest_rad: dict
    max_speed_m_s: float
    max_rate_rad_s: np.ndarray
    mass_kg: float
    position_m: np.ndarray
    quaternion: np.ndarray
    damping: str
    interface: Interface = field(repr=False, compare=False, default=None)

    @property
    def margin_J(self) -> float:
        """``E_c − E_eq``: the energy the certified set admits above the equilibrium, J."""
        return self.critical_energy_J - self.equilibrium_energy_J

    @property
    def certified_offset_m(self) -> float:
        """The smallest certified offset at rest over ``±x, ±y, ±z``, m."""
        return float(min(min(v) for v in self.offsets_at_rest_m.values()))

    @property
    def certified_offset_axis(self) -> str:
        """Where :attr:`certified_offset_m` is attained (``"-z"``)."""
        best, where = math.inf, ""
        for a, (lo, hi) in self.offsets_at_rest_m.items():
            for sign, v in (("-", lo), ("+", hi)):
                if v < best:
                    best, where = v, sign + a
        return where

    @property
    def check_passed(self) -> bool:
        """IPOPT found a point at least as low as every random sample (to 1e-9 relative)."""
        tol = 1e-9 * max(abs(self.margin_J), 1e-300)
        return self.optimizer_minimum_J <= self.sampled_minimum_J + tol

    def contains(self, X) -> np.ndarray:
        """Which states are in the certified set (``E < E_c`` inside the safe set).

        Parameters
        ----------
        X : (n, 13) array
            Nonlinear states ``[r (m), v (m/s), q, ω (rad/s)]``.

        Returns
        -------
        (n,) bool array
        """
        X = np.atleast_2d(np.asarray(X, dtype=float))
        with np.errstate(all="ignore"):
            gap, exc = safe_set_measure(self.interface, X)
            inside = (gap > self.contact_gap_m) & (exc < self.escape_distance_m)
            E = np.full(X.shape[0], np.inf)
            ok = inside & np.all(np.isfinite(X), axis=1) & (gap > 0.0)
            if np.any(ok):
                E[ok] = self.interface.energy(X[ok])
        return ok & (E < self.critical_energy_J)

    def energy(self, X) -> np.ndarray:
        """Energy of states (J), ``inf`` where a magnet is at or behind a plane.

        Parameters
        ----------
        X : (n, 13) array
            Nonlinear states.
        """
        X = np.atleast_2d(np.asarray(X, dtype=float))
        gap, _ = safe_set_measure(self.interface, X)
        E = np.full(X.shape[0], np.inf)
        ok = gap > 0.0
        if np.any(ok):
            E[ok] = self.interface.energy(X[ok])
        return E

    def to_dict(self) -> dict:
        return jsonable({
            "critical_energy_J": self.critical_energy_J,
            "equilibrium_energy_J": self.equilibrium_energy_J, "margin_J": self.margin_J,
            "boundary": self.boundary.to_dict(), "pieces": [p.to_dict() for p in self.pieces],
            "optimizer_minimum_J": self.optimizer_minimum_J,
            "sampled_minimum_J": self.sampled_minimum_J, "sampled_points": self.sampled_points,
            "check_passed": self.check_passed, "contact_gap_m": self.contact_gap_m,
            "escape_distance_m": self.escape_distance_m,
            "offsets_at_rest_m": {k: list(v) for k, v in self.offsets_at_rest_m.items()},
            "rotations_at_rest_rad": {k: list(v) for k, v in self.rotations_at_rest_rad.items()},
            "certified_offset_m": self.certified_offset_m,
            "certified_offset_axis": self.certified_offset_axis,
            "max_speed_m_s": self.max_speed_m_s, "max_rate_rad_s": self.max_rate_rad_s,
            "damping": self.damping,
        })


# ---------------------------------------------------------------------------- geometry
def safe_set_measure(interface: Interface, X):
    """Smallest magnet-to-plane gap and largest magnet excursion from field cooling, per state.

    Parameters
    ----------
    interface : Interface
    X : (n, 13) array
        States (only the pose is used).

    Returns
    -------
    gap : (n,) array, m
    excursion : (n,) array, m
    """
    X = np.atleast_2d(np.asarray(X, dtype=float))
    gaps = interface.gaps(X[:, 0:3], X[:, 6:10]).reshape(X.shape[0], -1)
    p, _ = interface.magnet_states(X[:, 0:3], X[:, 6:10])
    p_fc, _ = interface.magnet_states(interface.fc_position, interface.fc_quaternion)
    return gaps.min(axis=1), np.linalg.norm(p - p_fc, axis=-1).max(axis=1)


def _chart_quaternion(q_ref, psi):
    """``q_ref ⊗ [ψ/2, 1]`` normalized: the smooth chart of attitudes (all but half turns)."""
    psi = np.atleast_2d(psi)
    d = np.concatenate([0.5 * psi, np.ones((psi.shape[0], 1))], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return quaternion_multiply(np.broadcast_to(q_ref, d.shape), d)


def _random_chart(rng, n):
    """Attitude charts ``ψ`` of uniformly random rotations (Haar): ``ψ = 2 v / w``, ``w > 0``."""
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, 3:4] < 0, -q, q)
    return 2.0 * q[:, 0:3] / np.maximum(q[:, 3:4], 1e-3)


def _states(r, q):
    n = r.shape[0]
    return np.concatenate([r, np.zeros((n, 3)), q, np.zeros((n, 3))], axis=1)


# ---------------------------------------------------------------------------- IPOPT
def _distinct_planes(interface: Interface) -> list[int]:
    """Indices of the superconductors whose planes differ (two pucks in one plane are one
    contact surface: their gap constraints coincide)."""
    out = []
    for k, s in enumerate(interface.superconductors):
        same = [j for j in out if _coplanar(interface.superconductors[j], s)]
        if not same:
            out.append(k)
    return out


class _Pieces:
    """The CasADi problem of each piece of ``∂S``: variables, energy and constraints."""

    def __init__(self, interface: Interface, eq, cg: float, esc: float):
        import casadi as ca

        from ..plant.backends import CASADI

        self.itf, self.eq, self.cg, self.esc = interface, eq, cg, esc
        g0 = float(interface.gaps(interface.fc_position, interface.fc_quaternion).min())
        self.g0 = g0
        K = np.asarray(eq.stiffness)
        k = max(float(np.max(np.linalg.eigvalsh(0.5 * (K[0:3, 0:3] + K[0:3, 0:3].T)))), 1e-300)
        self.e_scale = 0.5 * k * g0 * g0  # J: the well's depth scale at one gap
        w = ca.SX.sym("w", 6)  # [ξ (3): offset / g0, ψ (3): attitude chart]
        r = tuple(float(eq.position[c]) + g0 * w[c] for c in range(3))
        d = (0.5 * w[3], 0.5 * w[4], 0.5 * w[5], 1.0)
        q = quaternion_multiply_components(tuple(float(v) for v in eq.quaternion), d)
        nu = interface.n_inputs
        x = r + (0.0, 0.0, 0.0) + q + (0.0, 0.0, 0.0)
        u = tuple(0.0 for _ in range(nu))
        E0 = float(interface.energy(eq.state))
        self.E0 = E0
        V = interface.mechanical_energy(x, u, CASADI)
        self.f = (V - E0) / self.e_scale
        R = rotation_matrix_components(q)
        b = [m.position for m in interface.magnets]
        pos = [tuple(r[c] + R[c][0] * bi[0] + R[c][1] * bi[1] + R[c][2] * bi[2] for c in range(3))
               for bi in b]
        p_fc, _ = interface.magnet_states(interface.fc_position, interface.fc_quaternion)
        self.planes = _distinct_planes(interface)
        self.gap = []  # (i, plane) -> gap / g0
        for p in pos:
            for k in self.planes:
                s = interface.superconductors[k]
                n, O = s.normal, s.point
                self.gap.append(((p[0] - O[0]) * n[0] + (p[1] - O[1]) * n[1] + (p[2] - O[2]) * n[2]) / g0)
        self.exc = [sum((p[c] - p_fc[i][c]) ** 2 for c in range(3)) / (esc * esc)
                    for i, p in enumerate(pos)]
        self.w = w
        self.M, self.K = interface.n_magnets, len(self.planes)
        self.ca = ca

    def solve(self, kind: str, i: int, k: int, starts, max_iter: int = 100):
        """Lowest ``V`` (J) IPOPT reaches on the piece from the starts ``(n, 6)``.

        Returns ``(energy, w, converged)``: the lowest energy of any start that ended on the
        piece and inside ``S`` (converged or stopped at ``max_iter``: a feasible point's
        energy is a value of ``V`` on the piece either way), its variables, and how many
        starts converged. ``(inf, None, 0)`` when none ended feasible.
        """
        ca = self.ca
        cgs = self.cg / self.g0
        if kind == "contact":
            eq_g = self.gap[i * self.K + k] - cgs
        else:
            eq_g = self.exc[i] - 1.0
        ineq = [g - cgs for j, g in enumerate(self.gap) if not (kind == "contact" and j == i * self.K + k)]
        ineq += [1.0 - e for j, e in enumerate(self.exc) if not (kind == "escape" and j == i)]
        g = ca.vertcat(eq_g, *ineq)
        lbg = np.r_[0.0, np.zeros(len(ineq))]
        ubg = np.r_[0.0, np.full(len(ineq), np.inf)]
        solver = ca.nlpsol("fpcontrol_boundary_energy", "ipopt", {"x": self.w, "f": self.f, "g": g},
                           {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                            "ipopt.tol": 1e-10, "ipopt.max_iter": int(max_iter)})
        best, best_w, ok = math.inf, None, 0
        for w0 in starts:
            try:
                sol = solver(x0=w0, lbg=lbg, ubg=ubg)
            except RuntimeError:  # IPOPT gave up on this start; the others decide
                continue
            wv = np.asarray(sol["x"]).ravel()
            gv = np.asarray(sol["g"]).ravel()
            if not (abs(gv[0]) < 1e-8 and np.all(gv[1:] > -1e-8)):
                continue
            ok += int(bool(solver.stats().get("success", False)))
            val = float(sol["f"])
            if val < best:
                best, best_w = val, wv
        if best_w is None:
            return math.inf, None, ok
        return self.E0 + best * self.e_scale, best_w, ok

    def chart(self, X) -> np.ndarray:
        """The variables ``w`` of states ``(n, 13)`` (their pose)."""
        from ..plant.rotations import quaternion_conjugate

        X = np.atleast_2d(X)
        rel = quaternion_multiply(np.broadcast_to(quaternion_conjugate(self.eq.quaternion), (X.shape[0], 4)),
                                  X[:, 6:10])
        rel = np.where(rel[:, 3:4] < 0, -rel, rel)
        psi = 2.0 * rel[:, 0:3] / np.maximum(rel[:, 3:4], 1e-3)
        return np.concatenate([(X[:, 0:3] - self.eq.position) / self.g0, psi], axis=1)

    def pose(self, w):
        r = self.eq.position + self.g0 * w[0:3]
        q = _chart_quaternion(self.eq.quaternion, w[3:6])[0]
        return r, q


def _coplanar(a, b) -> bool:
    return bool(np.allclose(a.normal, b.normal, atol=1e-12) and abs((a.point - b.point) @ a.normal) < 1e-12)


def _starts(pieces: _Pieces, kind: str, i: int, k: int, n: int, rng) -> np.ndarray:
    """Start points ``w`` on a piece: spread over it, attitude at the equilibrium and random."""
    itf, eq, g0 = pieces.itf, pieces.eq, pieces.g0
    b = itf.magnets[i].position
    p_fc, _ = itf.magnet_states(itf.fc_position, itf.fc_quaternion)
    out = []
    for j in range(n):
        psi = np.zeros(3) if j % 2 == 0 else 0.5 * rng.standard_normal(3)
        q = _chart_quaternion(eq.quaternion, psi)[0]
        Rm = np.array(rotation_matrix_components(tuple(q)))
        if kind == "escape":
            # Fibonacci directions on the escape sphere
            z = 1.0 - 2.0 * (j + 0.5) / n
            phi = j * math.pi * (3.0 - math.sqrt(5.0))
            u = np.array([math.sqrt(max(0.0, 1 - z * z)) * math.cos(phi),
                          math.sqrt(max(0.0, 1 - z * z)) * math.sin(phi), z])
            p = p_fc[i] + pieces.esc * u
        else:
            s = itf.superconductors[pieces.planes[k]]
            t = np.cross(s.normal, rng.standard_normal(3))
            t /= max(np.linalg.norm(t), 1e-12)
            foot = p_fc[i] - ((p_fc[i] - s.point) @ s.normal) * s.normal
            rho = pieces.esc * (j / max(n - 1, 1)) * 0.9
            p = foot + rho * t + pieces.cg * s.normal
        r = p - Rm @ b
        out.append(np.r_[(r - eq.position) / g0, psi])
    return np.array(out)


def _sample_piece(pieces: _Pieces, kind: str, i: int, k: int, n: int, rng):
    """Random feasible points of a piece: their states ``(p, 13)`` and energies ``(p,)`` (J),
    on the numpy twin of the energy."""
    itf, eq = pieces.itf, pieces.eq
    psi = np.where(rng.uniform(size=(n, 1)) < 0.5, _random_chart(rng, n), 0.3 * rng.standard_normal((n, 3)))
    q = _chart_quaternion(eq.quaternion, psi)
    R = np.array(rotation_matrix_components(tuple(q.T)))  # (3, 3, n)
    b = itf.magnets[i].position
    arm = np.einsum("ijn,j->ni", R, b)
    p_fc, _ = itf.magnet_states(itf.fc_position, itf.fc_quaternion)
    if kind == "escape":
        u = rng.standard_normal((n, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        p = p_fc[i] + pieces.esc * u
    else:
        s = itf.superconductors[pieces.planes[k]]
        e1 = np.cross(s.normal, [1.0, 0.0, 0.0])
        if np.linalg.norm(e1) < 1e-6:
            e1 = np.cross(s.normal, [0.0, 1.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(s.normal, e1)
        foot = p_fc[i] - ((p_fc[i] - s.point) @ s.normal) * s.normal
        rad = pieces.esc * np.sqrt(rng.uniform(size=n))
        ang = rng.uniform(0.0, 2 * math.pi, n)
        p = foot + pieces.cg * s.normal + rad[:, None] * (np.cos(ang)[:, None] * e1
                                                          + np.sin(ang)[:, None] * e2)
    X = _states(p - arm, q)
    gap, exc = safe_set_measure(itf, X)
    tol = 1e-12 * pieces.g0
    feas = (gap >= pieces.cg - tol) & (exc <= pieces.esc + tol)
    X = X[feas]
    return X, (itf.energy(X) if X.shape[0] else np.zeros(0))


# ---------------------------------------------------------------------------- rays
def _first_crossing(fun, s_max: float, points: int = 4001) -> float:
    """Smallest ``s`` in ``(0, s_max]`` with ``fun(s) >= 0`` (``fun(0) < 0``), refined by Brent."""
    from scipy.optimize import brentq

    s = np.linspace(0.0, s_max, points)
    v = fun(s)
    hit = np.flatnonzero(~(v < 0.0))
    if hit.size == 0:
        return float(s_max)
    j = int(hit[0])
    if j == 0:
        return 0.0
    lo, hi = s[j - 1], s[j]
    if not np.isfinite(v[j]):
        return float(lo)
    return float(brentq(lambda x: float(fun(np.array([x]))[0]), lo, hi, xtol=1e-12 * max(hi, 1e-300)))


def _ray_offsets(itf: Interface, eq, Ec, cg, esc):
    out = {}
    for c, name in enumerate(CERTIFICATE_AXES):
        pair = []
        for sign in (-1.0, 1.0):
            e = np.zeros(3)
            e[c] = sign

            def excess(s, e=e):
                r = eq.position + np.outer(s, e)
                X = _states(r, np.tile(eq.quaternion, (len(s), 1)))
                gap, exc = safe_set_measure(itf, X)
                E = np.full(len(s), np.inf)
                ok = (gap > cg) & (exc < esc)
                if np.any(ok):
                    E[ok] = itf.energy(X[ok])
                return E - Ec

            pair.append(_first_crossing(excess, 2.0 * esc))
        out[name] = (pair[0], pair[1])
    return out


def _ray_rotations(itf: Interface, eq, Ec, cg, esc):
    from ..plant.rotations import rotvec_to_quaternion

    out = {}
    for c, name in enumerate(("theta_x", "theta_y", "theta_z")):
        pair = []
        for sign in (-1.0, 1.0):
            def excess(a, c=c, sign=sign):
                th = np.zeros((len(a), 3))
                th[:, c] = sign * a
                q = quaternion_multiply(np.tile(eq.quaternion, (len(a), 1)), rotvec_to_quaternion(th))
                X = _states(np.tile(eq.position, (len(a), 1)), q)
                gap, exc = safe_set_measure(itf, X)
                E = np.full(len(a), np.inf)
                ok = (gap > cg) & (exc < esc)
                if np.any(ok):
                    E[ok] = itf.energy(X[ok])
                return E - Ec

            pair.append(_first_crossing(excess, math.pi, points=2001))
        out[name] = (pair[0], pair[1])
    return out


# ---------------------------------------------------------------------------- entry point
def energy_certificate(interface: Interface, equilibrium=None, *, contact_gap: float | None = None,
                       escape_distance: float | None = None, starts: int = DEFAULT_STARTS,
                       samples: int = DEFAULT_SAMPLES, seed: int = 0) -> EnergyCertificate:
    """The passive energy certificate of a design's well (see the module notes).

    Parameters
    ----------
    interface : Interface
        The image model, without control (electromagnets at their nominal current).
    equilibrium : Equilibrium, optional
        The pinned equilibrium (found when omitted).
    contact_gap, escape_distance : float, m, optional
        The safe set's thresholds; those of the closed loop by default
        (:func:`~fpcontrol.verify.closedloop.loss_thresholds`).
    starts : int
        IPOPT starts per piece of the boundary (>= 1).
    samples : int
        Random points per piece for the dense-sampling check (>= 1).
    seed : int
        Seed of the starts and the samples.

    Returns
    -------
    EnergyCertificate

    Raises
    ------
    SimulationError
        The model is not conservative (a constant external torque), or no start converged on
        any piece.
    """
    from ..plant.equilibrium import find_equilibrium

    if np.any(interface.external_torque != 0.0):
        raise SimulationError(
            f"no energy certificate: the constant external torque {interface.external_torque.tolist()} "
            "N*m does no work a potential accounts for, so the energy is not a Lyapunov function")
    for name, v in (("starts", starts), ("samples", samples)):
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise SimulationError(f"energy_certificate {name} = {v!r} must be an integer >= 1")
    eq = find_equilibrium(interface) if equilibrium is None else equilibrium
    cg, esc = loss_thresholds(interface, contact_gap=contact_gap, escape_distance=escape_distance)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 14]))
    pc = _Pieces(interface, eq, cg, esc)
    todo = [("contact", i, k) for i in range(pc.M) for k in range(pc.K)] + \
           [("escape", i, -1) for i in range(pc.M)]  # k: index into the distinct planes
    # sample every piece first (set A: starts), then IPOPT from the lowest samples of each
    # piece and from spread starts; set B, drawn independently, is the check
    drawn = [_sample_piece(pc, kind, i, k, int(samples), rng) for kind, i, k in todo]
    low = [float(E.min()) if E.size else math.inf for _, E in drawn]
    best_sampled = min(low)
    scale = abs(best_sampled - float(interface.energy(eq.state))) if math.isfinite(best_sampled) else math.inf
    pieces = []
    for (kind, i, k), (XA, EA), lowA in zip(todo, drawn, low, strict=True):
        # a piece whose every sample lies far above the lowest sample of all pieces (contact
        # surfaces, where the mobile images repel as 1/gap^3) gets two starts, not all
        far = math.isfinite(scale) and lowA - best_sampled > FAR_ABOVE * scale
        n_s = 2 if far else int(starts)
        order = np.argsort(EA)[: max(1, n_s - n_s // 3)] if EA.size else np.zeros(0, dtype=int)
        st = [pc.chart(XA[j])[0] for j in order]
        st += list(_starts(pc, kind, i, k, max(1, n_s - len(st)), rng))
        E, w, ok = pc.solve(kind, i, k, np.array(st[:max(n_s, 1)]))
        XB, EB = _sample_piece(pc, kind, i, k, int(samples), rng)
        sB = float(EB.min()) if EB.size else math.inf
        if lowA < E:  # a sample of set A is lower than where IPOPT ended: keep it
            j = int(np.argmin(EA))
            E, w = lowA, pc.chart(XA[j])[0]
        r, q = pc.pose(w) if w is not None else (np.full(3, np.nan), np.full(4, np.nan))
        same = [s.name for s in interface.superconductors if kind == "contact" and _coplanar(
            s, interface.superconductors[pc.planes[k]])]
        pieces.append(BoundaryMinimum(
            surface=kind, magnet=interface.magnets[i].name, superconductor="/".join(same),
            energy_J=E, position_m=r, quaternion=q, starts=min(n_s, len(st)), converged=ok,
            sampled_minimum_J=sB, sampled_points=int(XB.shape[0])))
    finite = [p for p in pieces if math.isfinite(p.energy_J)]
    if not finite:
        raise SimulationError("no energy certificate: IPOPT converged on no piece of the safe set's "
                              "boundary from any start")
    opt = min(finite, key=lambda p: p.energy_J)
    s_min = min(p.sampled_minimum_J for p in pieces)
    Ec = min(opt.energy_J, s_min)
    boundary = opt if opt.energy_J <= s_min else min(pieces, key=lambda p: p.sampled_minimum_J)
    E_eq = float(interface.energy(eq.state))
    dE = Ec - E_eq
    if not dE > 0.0:
        raise SimulationError(
            f"no energy certificate: the lowest energy on the safe set's boundary ({Ec:.6g} J, "
            f"{boundary.label}) is not above the equilibrium's ({E_eq:.6g} J)")
    I = interface.body.inertia
    rates = np.array([math.sqrt(2.0 * dE / float(I[c, c])) for c in range(3)])
    ct, cr = interface.translational_damping, interface.rotational_damping
    damping = ("none: the energy is conserved" if ct == 0.0 and cr == 0.0 else
               f"viscous, {ct:g} N*s/m and {cr:g} N*m*s/rad: the energy decreases")
    return EnergyCertificate(
        critical_energy_J=float(Ec), equilibrium_energy_J=E_eq, boundary=boundary, pieces=tuple(pieces),
        optimizer_minimum_J=float(opt.energy_J), sampled_minimum_J=float(s_min),
        sampled_points=int(sum(p.sampled_points for p in pieces)), contact_gap_m=float(cg),
        escape_distance_m=float(esc), offsets_at_rest_m=_ray_offsets(interface, eq, Ec, cg, esc),
        rotations_at_rest_rad=_ray_rotations(interface, eq, Ec, cg, esc),
        max_speed_m_s=math.sqrt(2.0 * dE / interface.body.mass), max_rate_rad_s=rates,
        mass_kg=float(interface.body.mass), position_m=eq.position.copy(), quaternion=eq.quaternion.copy(),
        damping=damping, interface=interface)


# ---------------------------------------------------------------------------- the test
def sample_inside(cert: EnergyCertificate, n: int, rng, *, near_boundary: float = 0.5) -> np.ndarray:
    """``n`` states of the certified set ``{x ∈ S : E(x) < E_c}``.

    Poses by rejection (uniform offsets within the escape distance of the equilibrium plus
    the largest magnet lever arm, rotation vectors uniform in the ball of the largest
    certified rotation at rest, accepted where ``V < E_c`` inside ``S``); velocity and rate in
    a uniformly random direction of the mass-weighted 6-D velocity space, with kinetic energy
    ``f (E_c − V)``: ``f`` uniform in (0, 1) for a share ``1 − near_boundary`` of the states,
    and within 1e-3 of 1 for the others (the states the certificate is tightest on).

    Parameters
    ----------
    cert : EnergyCertificate
    n : int
    rng : numpy.random.Generator
    near_boundary : float
        Share of the states with ``E`` within 0.1 % of ``E_c − V`` below ``E_c``.

    Returns
    -------
    (n, 13) array
    """
    from ..plant.rotations import rotvec_to_quaternion

    itf = cert.interface
    reach = cert.escape_distance_m + max(float(np.linalg.norm(m.position)) for m in itf.magnets)
    rot = max(max(v) for v in cert.rotations_at_rest_rad.values())
    rot = min(rot * 1.5, math.pi)
    poses = []
    need = int(n)
    for _ in range(10000):
        k = max(4 * need, 1000)
        r = cert.position_m + rng.uniform(-reach, reach, (k, 3))
        th = rng.standard_normal((k, 3))
        th *= (rot * rng.uniform(size=(k, 1)) ** (1.0 / 3.0)) / np.linalg.norm(th, axis=1, keepdims=True)
        q = quaternion_multiply(np.broadcast_to(cert.quaternion, (k, 4)), rotvec_to_quaternion(th))
        X = _states(r, q)
        ok = cert.contains(X)
        poses.append(X[ok])
        need -= int(ok.sum())
        if need <= 0:
            break
    X = np.concatenate(poses)[: int(n)]
    if X.shape[0] < n:
        raise SimulationError(f"could draw only {X.shape[0]} of {n} states inside the certificate")
    V = itf.energy(X)
    budget = np.maximum(cert.critical_energy_J - V, 0.0)
    f = rng.uniform(size=n)
    m = int(round(near_boundary * n))
    f[:m] = 1.0 - 1e-3 * rng.uniform(size=m)
    f = np.minimum(f, 1.0 - 1e-9)
    d = rng.standard_normal((n, 6))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    kin = f * budget  # kinetic energy: ½ m |v|² + ½ ωᵀ I ω = kin, split along d
    mass = itf.body.mass
    Lc = np.linalg.cholesky(itf.body.inertia)
    s = np.sqrt(2.0 * kin)[:, None]
    X[:, 3:6] = s * d[:, 0:3] / math.sqrt(mass)
    X[:, 10:13] = np.linalg.solve(Lc.T, (s * d[:, 3:6]).T).T  # ωᵀ I ω = |Lᵀ ω|²
    return X


@dataclass(frozen=True)
class CertificateTest:
    """States drawn inside the certificate, flown without control.

    Attributes
    ----------
    runs : int
    duration_s : float
    step_s : float
        RK4 step.
    lost : int
        Runs that reached contact or escape (the certificate says none can).
    non_finite : int
        Runs whose integration failed.
    max_energy_rise : float
        Largest ``(E(t_end) − E(0)) / (E_c − E_eq)`` over the runs that kept pinning: the
        integrator's energy error (the model's energy cannot rise).
    min_gap_mm : float
        Smallest gap any run reached.
    critical_energy_J : float
    seed : int
    campaign : CampaignStats or None
    """

    runs: int
    duration_s: float
    step_s: float
    lost: int
    non_finite: int
    max_energy_rise: float
    min_gap_mm: float
    critical_energy_J: float
    seed: int
    campaign: object = None

    @property
    def passed(self) -> bool:
        return self.lost == 0 and self.non_finite == 0

    def to_dict(self) -> dict:
        return jsonable({k: getattr(self, k) for k in ("runs", "duration_s", "step_s", "lost", "non_finite",
                                                      "max_energy_rise", "min_gap_mm", "critical_energy_J",
                                                      "seed", "passed")})


@dataclass(frozen=True)
class _TestTask:
    cert: EnergyCertificate
    plant: object
    duration: float
    sample_time: float
    substeps: int
    seed: int


def certificate_chunk(task: _TestTask, start: int, stop: int, progress=None) -> dict:
    """Runs ``start .. stop-1`` of a certificate test (states drawn from ``(seed, start, stop)``).

    Parameters
    ----------
    task : _TestTask
    start, stop : int
    progress : callable, optional

    Returns
    -------
    dict of columns
        ``run``, ``lost_reason``, ``energy_rise`` (relative), ``min_gap_mm``.
    """
    from .closedloop import simulate_batch

    cert = task.cert
    itf = cert.interface
    rng = np.random.default_rng(np.random.SeedSequence([int(task.seed), 14, 4, int(start), int(stop)]))
    X0 = sample_inside(cert, int(stop) - int(start), rng)
    res = simulate_batch([itf] * X0.shape[0], task.plant, np.zeros((itf.n_inputs, 12)), X0,
                         duration=task.duration, sample_time=task.sample_time, substeps=task.substeps,
                         delay_samples=0, progress=progress)
    E0 = itf.energy(X0)
    fin = res.final_state
    rise = np.full(X0.shape[0], np.nan)
    ok = np.array([not m.lost_pinning for m in res.metrics])
    if np.any(ok):
        rise[ok] = (itf.energy(fin[ok]) - E0[ok]) / cert.margin_J
    return {"run": np.arange(start, stop, dtype=np.int64),
            "lost_reason": np.array([m.lost_reason for m in res.metrics], dtype=object),
            "energy_rise": rise, "min_gap_mm": np.array([m.min_gap_mm for m in res.metrics])}


def _test_step(cert: EnergyCertificate, plant, rng) -> float:
    """An RK4 step that resolves the stiffest motion inside the certificate: ``0.2/ω`` with
    ``ω²`` the largest stiffness eigenvalue over mass (or inertia) at the certified poses of
    smallest gap."""
    from ..plant.jacobians import wrench_jacobian

    itf = cert.interface
    X = sample_inside(cert, 2000, rng, near_boundary=0.0)
    gap, _ = safe_set_measure(itf, X)
    w2 = 0.0
    I_min = float(np.min(np.linalg.eigvalsh(itf.body.inertia)))
    for i in np.argsort(gap)[:40]:
        K = -wrench_jacobian(itf, X[i, 0:3], X[i, 6:10])[2][:, :6]
        Ks = 0.5 * (K + K.T)
        w2 = max(w2, float(np.max(np.linalg.eigvalsh(Ks[0:3, 0:3]))) / itf.body.mass,
                 float(np.max(np.linalg.eigvalsh(Ks[3:6, 3:6]))) / I_min)
    w2 = max(w2, float(np.max(np.abs(np.linalg.eigvals(plant.A)))) ** 2)
    return 0.2 / math.sqrt(w2)


def certificate_test(design, cert: EnergyCertificate, *, runs: int, duration: float = 0.5, seed: int = 0,
                     plant=None, campaign=None) -> CertificateTest:
    """Fly ``runs`` states drawn inside the certificate without control: none may lose pinning.

    Parameters
    ----------
    design : Design
    cert : EnergyCertificate
    runs : int
        States (>= 1).
    duration : float, s
        Simulated time of each.
    seed : int
    plant : LinearPlant, optional
        The nominal plant (its equilibrium); derived when omitted.
    campaign : CampaignOptions, optional
        Where the runs go (chunks of 1000).

    Returns
    -------
    CertificateTest
    """
    from ..plant.linearization import linearize
    from .campaign import Campaign, CampaignOptions, design_hash, run_campaign

    if isinstance(runs, bool) or not isinstance(runs, int | np.integer) or runs < 1:
        raise SimulationError(f"certificate test runs = {runs!r} must be an integer >= 1")
    if not (math.isfinite(duration) and duration > 0):
        raise SimulationError(f"certificate test duration = {duration!r} s must be > 0")
    plant = linearize(design) if plant is None else plant
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 14, 5]))
    h = _test_step(cert, plant, rng)
    dt = float(design.sample_time or plant.sample_time or 1e-3)
    sub = max(1, int(math.ceil(dt / h)))
    task = _TestTask(cert=cert, plant=plant, duration=float(duration), sample_time=dt, substeps=sub,
                     seed=int(seed))
    ident = {"design_sha256": design_hash(design), "critical_energy_J": float(cert.critical_energy_J).hex(),
             "duration_s": float(duration).hex(), "substeps": sub, "seed": int(seed)}
    steps = int(round(duration / dt)) * sub
    chunk = int((campaign.chunk_size if campaign else None) or 1000)
    camp = Campaign(kind="certificate_test", label=f"{design.name} certificate test",
                    chunk_fn=certificate_chunk, payload=task, size=int(runs), chunk_size=chunk,
                    identity=ident, unit="run", cost_s=runs * steps * 5e-6)
    res = run_campaign(camp, campaign or CampaignOptions())
    reason = res.column("lost_reason")
    rise = res.column("energy_rise").astype(float)
    return CertificateTest(
        runs=int(runs), duration_s=float(duration), step_s=dt / sub,
        lost=int(np.sum((reason == "contact") | (reason == "escaped"))),
        non_finite=int(np.sum(reason == "non-finite")),
        max_energy_rise=float(np.nanmax(rise)) if np.any(np.isfinite(rise)) else math.nan,
        min_gap_mm=float(np.min(res.column("min_gap_mm"))), critical_energy_J=cert.critical_energy_J,
        seed=int(seed), campaign=res.stats)
