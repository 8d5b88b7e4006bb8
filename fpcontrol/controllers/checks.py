"""Stabilizability and detectability of a linear plant, by the PBH (Hautus) test.

A mode ``λ`` of ``A`` that is not strictly stable (``Re λ >= 0``, or ``|λ| >= 1`` in discrete
time) is *uncontrollable* when ``[A − λI, B]`` loses row rank and *unobservable* when
``[A − λI; C]`` loses column rank. LQR needs (A, B) stabilizable and (A, Q^½) with no
unobservable mode on the stability boundary; a state-feedback law needs the fed-back states
to be reconstructible from the sensors, i.e. (A, C) detectable.

On a flux-pinned plant every mode is on the boundary (undamped oscillations, and the free
rotation about the axis of an axisymmetric magnet at ``λ = 0``), so every eigenvalue is
tested. The test runs in scaled coordinates (states and inputs divided by their
characteristic magnitudes, time by the fastest mode's period) so that a rank decision is
not swamped by the ten decades of units; offending modes are named by the states that
dominate the left (right) null vector, completed with their kinematic partner
(``theta_z`` ↔ ``omega_z``) because a mechanical mode always involves both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..plant.states import RATE_OF
from .base import SynthesisError

__all__ = [
    "Mode",
    "uncontrollable_modes",
    "unobservable_modes",
    "check_stabilizable",
    "check_detectable",
    "check_decoupled",
    "partner_state",
    "PBH_RTOL",
    "BOUNDARY_RTOL",
    "COUPLING_RTOL",
]

#: Relative smallest-singular-value threshold of the PBH matrix (scaled problem): below it
#: the mode counts as lost. sqrt(machine epsilon): the eigenvalue itself is only accurate to
#: about that for the double eigenvalues of symmetric (x/y) designs.
PBH_RTOL = 1.5e-8
#: Modes with ``Re λ >= −BOUNDARY_RTOL·max(1, |λ|max)`` (or ``|z| >= 1 − BOUNDARY_RTOL``) are
#: tested: the undamped plant's eigenvalues sit on the boundary up to round-off (~1e-14).
BOUNDARY_RTOL = 1e-8

#: Largest coupling ``|A[kept, dropped]|`` accepted when states are dropped, relative to the
#: largest ``|A|`` entry. A decoupled mode (the free rotation about an axisymmetric magnet's
#: axis) has exact zeros there up to round-off (1e-18 relative on the shipped designs); a mode
#: decoupled only by symmetry inherits the equilibrium's own error, converged to 1e-10 of the
#: force scale (``find_equilibrium(rtol=1e-10)``). 1e-9 accepts both and refuses any coupling
#: a kept state could feel.
COUPLING_RTOL = 1e-9

_PARTNERS = dict(RATE_OF)
_PARTNERS.update({v: k for k, v in list(_PARTNERS.items())})


@dataclass(frozen=True)
class Mode:
    """A mode that fails the PBH test.

    Parameters
    ----------
    eigenvalue : complex
        Eigenvalue of A, 1/s (continuous) or dimensionless (discrete).
    states : tuple of str
        Dominant states of the mode, kinematic partners included.
    margin : float
        Smallest singular value of the scaled PBH matrix relative to its norm.
    """

    eigenvalue: complex
    states: tuple[str, ...]
    margin: float

    def describe(self, discrete: bool) -> str:
        """One phrase naming the mode: ``the theta_z/omega_z mode (eigenvalue 0 1/s)``.

        Parameters
        ----------
        discrete : bool
            The eigenvalue is a z-plane one (no unit) instead of 1/s.
        """
        z = self.eigenvalue
        unit = "" if discrete else " 1/s"
        if abs(z.imag) < 1e-9 * max(1.0, abs(z)):
            ev = f"{z.real:.4g}{unit}"
        else:
            ev = f"{z.real:.3g}{z.imag:+.4g}j{unit}"
        return f"the {'/'.join(self.states)} mode (eigenvalue {ev})"


def _split(name: str) -> tuple[str, str] | None:
    """``"chaser_theta_z"`` → ``("chaser_", "theta_z")``; None for a name outside the vocabulary."""
    for base in sorted(_PARTNERS, key=len, reverse=True):
        if name == base:
            return "", base
        if name.endswith("_" + base):
            return name[: -len(base)], base
    return None


def partner_state(name: str) -> str | None:
    """The kinematic partner of a linear state name (``"theta_z"`` → ``"omega_z"``), or None.

    Parameters
    ----------
    name : str
        A linear state name, possibly prefixed (``"chaser_x"`` → ``"chaser_vx"``).
    """
    split = _split(name)
    return None if split is None else split[0] + _PARTNERS[split[1]]


def _boundary(eigs: np.ndarray, discrete: bool) -> np.ndarray:
    if discrete:
        return np.abs(eigs) >= 1.0 - BOUNDARY_RTOL
    scale = max(1.0, float(np.max(np.abs(eigs)))) if eigs.size else 1.0
    return eigs.real >= -BOUNDARY_RTOL * scale


def _dominant(vec: np.ndarray, names) -> tuple[str, ...]:
    mag = np.abs(vec)
    top = mag.max() if mag.size else 0.0
    picked = [names[i] for i in np.argsort(-mag) if mag[i] >= 0.3 * top]
    out: list[str] = []
    for n in picked:
        for m in (n, partner_state(n)):
            if m is not None and m in names and m not in out:
                out.append(m)
    order = {n: i for i, n in enumerate(names)}
    return tuple(sorted(out, key=order.__getitem__))


def _scaled(A, M, state_scale, other_scale, discrete, *, inputs: bool):
    """Scale states (and inputs or outputs) to unit magnitudes and time to the fastest mode."""
    n = A.shape[0]
    sx = np.ones(n) if state_scale is None else np.asarray(state_scale, dtype=float)
    so = np.ones(M.shape[1] if inputs else M.shape[0]) if other_scale is None else np.asarray(
        other_scale, dtype=float)
    As = A / sx[:, None] * sx[None, :]
    if inputs:
        Ms = M / sx[:, None] * so[None, :]
    else:
        Ms = M * sx[None, :] / so[:, None]
    t = 1.0
    if not discrete:
        wmax = float(np.max(np.abs(np.linalg.eigvals(A)))) if n else 0.0
        t = 1.0 / wmax if wmax > 0 else 1.0
    return As * t, Ms * (t if inputs else 1.0), t


def uncontrollable_modes(
    A, B, state_names, *, discrete: bool = False, state_scale=None, input_scale=None,
    all_modes: bool = False,
) -> list[Mode]:
    """Modes of ``A`` on or outside the stability boundary that ``B`` cannot reach.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
    state_names : sequence of str
        Names of the n states, for the report.
    discrete : bool
        Test ``|λ| >= 1`` instead of ``Re λ >= 0``.
    state_scale, input_scale : (n,), (m,) arrays, optional
        Characteristic magnitudes (state and input units) used to scale the test.
    all_modes : bool
        Test every eigenvalue, stable ones included (a controllability test).

    Returns
    -------
    list of Mode
        Empty when (A, B) is stabilizable.
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float).reshape(A.shape[0], -1)
    names = tuple(state_names)
    As, Bs, _ = _scaled(A, B, state_scale, input_scale, discrete, inputs=True)
    n = As.shape[0]
    eigs = np.linalg.eigvals(As)
    test = np.ones(n, bool) if all_modes else _boundary(eigs, discrete)
    norm = max(1.0, float(np.linalg.norm(np.hstack([As, Bs]), 2)))
    found: list[Mode] = []
    for lam in eigs[test]:
        if any(abs(lam - f_lam) <= 1e-6 * max(1.0, abs(lam)) for f_lam in _scaled_eigs(found)):
            continue
        P = np.hstack([As - lam * np.eye(n), Bs.astype(complex)])
        U, s, _ = np.linalg.svd(P)
        if s[-1] <= PBH_RTOL * norm:
            w = U[:, -1]  # left null vector: the direction the inputs cannot move
            found.append(Mode(eigenvalue=complex(lam), states=_dominant(w, names),
                              margin=float(s[-1] / norm)))
    t = _scaled(A, B, state_scale, input_scale, discrete, inputs=True)[2]
    return [Mode(complex(m.eigenvalue / t), m.states, m.margin) for m in _dedupe(found)]


def _scaled_eigs(found):
    return [m.eigenvalue for m in found]


def _dedupe(found: list[Mode]) -> list[Mode]:
    """Merge complex-conjugate pairs (report the one with Im >= 0)."""
    out: list[Mode] = []
    for m in found:
        if any(abs(m.eigenvalue.conjugate() - o.eigenvalue) <= 1e-6 * max(1.0, abs(o.eigenvalue))
               and m.states == o.states for o in out):
            continue
        out.append(m)
    return [Mode(complex(m.eigenvalue.real, abs(m.eigenvalue.imag)), m.states, m.margin) for m in out]


def unobservable_modes(
    A, C, state_names, *, discrete: bool = False, state_scale=None, output_scale=None,
    all_modes: bool = False,
) -> list[Mode]:
    """Modes of ``A`` on or outside the stability boundary that ``C`` does not see.

    Parameters
    ----------
    A : (n, n) array
    C : (p, n) array
    state_names : sequence of str
    discrete : bool
    state_scale : (n,) array, optional
    output_scale : (p,) array, optional
    all_modes : bool
        Test every eigenvalue (an observability test).

    Returns
    -------
    list of Mode
        Empty when (A, C) is detectable.
    """
    A = np.asarray(A, dtype=float)
    C = np.asarray(C, dtype=float).reshape(-1, A.shape[0])
    # duality: (A, C) detectable  <=>  (Aᵀ, Cᵀ) stabilizable; scaling by sx turns into 1/sx
    sx = None if state_scale is None else 1.0 / np.asarray(state_scale, dtype=float)
    so = None if output_scale is None else 1.0 / np.asarray(output_scale, dtype=float)
    return uncontrollable_modes(A.T, C.T, state_names, discrete=discrete, state_scale=sx,
                                input_scale=so, all_modes=all_modes)


def _actuator_hint(states: tuple[str, ...], inputs=()) -> str:
    """The actuators to add for these states, leaving out those the design already has (an
    input ``tz`` or ``chaser_tz`` that does not reach the mode is not helped by another)."""
    have = {str(u).rsplit("_", 1)[-1] for u in inputs}
    hints = []
    for s in states:
        split = _split(s)
        if split is None:
            continue
        base = split[1]
        axis = base[-1]
        if base.startswith(("theta_", "omega_")):
            name, h = f"t{axis}", f"a torque actuator about {axis} ([actuators] torque_limit_N_m)"
        else:
            name, h = f"f{axis}", f"a force actuator along {axis} ([actuators] force_limit_N)"
        if name not in have and h not in hints:
            hints.append(h)
    return " or ".join(hints) if hints else "an actuator that moves these states"


def check_stabilizable(
    A, B, state_names, input_names, *, discrete: bool = False, state_scale=None,
    input_scale=None, where: str = "design",
) -> None:
    """Raise :class:`SynthesisError` naming every mode the inputs cannot stabilize.

    The message suggests the actuator to add and the ``drop_states`` option, for example
    ``... the theta_z/omega_z mode (eigenvalue 0 1/s) is not controllable with inputs fx,
    fy, fz, tx, ty: add a torque actuator about z ([actuators] torque_limit_N_m) or set
    [control.weights] drop_states = ["theta_z", "omega_z"]``.

    Parameters
    ----------
    A : (n, n) array
    B : (n, m) array
    state_names : sequence of str
        Names of the n states.
    input_names : sequence of str
        Names of the m inputs, for the message.
    discrete : bool
        Test ``|λ| >= 1`` instead of ``Re λ >= 0``.
    state_scale, input_scale : (n,), (m,) arrays, optional
        Characteristic magnitudes used to scale the test.
    where : str
        Prefix of the message (the design file).
    """
    modes = uncontrollable_modes(A, B, state_names, discrete=discrete, state_scale=state_scale,
                                 input_scale=input_scale)
    if not modes:
        return
    states = tuple(dict.fromkeys(s for m in modes for s in m.states))
    what = _modes_text(modes, discrete)
    inputs = _some(list(input_names), 6) if len(input_names) else "no inputs"
    drop = _some([f'"{s}"' for s in states], 4, more=", ...")
    hints = _actuator_hint(states, input_names).split(" or ")
    hint = hints[0] + (f" (or {len(hints) - 1} more actuators)" if len(hints) > 1 else "")
    raise SynthesisError(
        f"{where}: {what} {'is' if len(modes) == 1 else 'are'} not controllable with inputs "
        f"{inputs}: add {hint} or set [control.weights] drop_states = [{drop}]"
    )


def _some(items: list, n: int, more: str | None = None, budget: int = 80) -> str:
    """At most the first ``n`` items joined, within ``budget`` characters, and how many more
    there are (a message stays one short line however many inputs or states a design has:
    make fuzz found 300 characters for ten inputs)."""
    shown = []
    for item in items[:n]:
        if shown and len(", ".join([*shown, item])) > budget:
            break
        shown.append(item if len(item) <= budget else item[: budget - 3] + "...")
    if len(shown) == len(items):
        return ", ".join(shown)
    return ", ".join(shown) + (more if more is not None else f" and {len(items) - len(shown)} more")


#: Modes named in one message; the rest are counted (the message stays one short line).
_MODES_NAMED = 1


def _modes_text(modes, discrete: bool) -> str:
    """The first modes described, and how many more there are."""
    text = "; ".join(m.describe(discrete) for m in modes[:_MODES_NAMED])
    if len(modes) > _MODES_NAMED:
        text += f" and {len(modes) - _MODES_NAMED} more"
    return text


def check_detectable(
    A, C, state_names, *, discrete: bool = False, state_scale=None, output_scale=None,
    where: str = "design", seen_by: str = "the sensors", fix: str = "measure one of them",
) -> None:
    """Raise :class:`SynthesisError` naming every boundary mode that ``C`` does not see.

    Parameters
    ----------
    A : (n, n) array
    C : (p, n) array
    state_names : sequence of str
        Names of the n states.
    discrete : bool
        Test ``|λ| >= 1`` instead of ``Re λ >= 0``.
    state_scale, output_scale : (n,), (p,) arrays, optional
        Characteristic magnitudes used to scale the test.
    where : str
        Prefix of the message (the design file).
    seen_by : str
        What C is (``"[sensors] outputs"``, ``"the state weights Q"``).
    fix : str
        What to change, appended to the message.
    """
    modes = unobservable_modes(A, C, state_names, discrete=discrete, state_scale=state_scale,
                               output_scale=output_scale)
    if not modes:
        return
    what = _modes_text(modes, discrete)
    raise SynthesisError(
        f"{where}: {what} {'is' if len(modes) == 1 else 'are'} not detectable from {seen_by}: {fix}"
    )


def check_decoupled(A, state_names, keep, *, where: str = "design") -> None:
    """Raise :class:`SynthesisError` when the kept states depend on the dropped ones.

    Dropping states (``[control.weights] drop_states``) is exact only when the kept rows of
    ``A`` have no entry in the dropped columns: ``|A[kept, dropped]| <=``
    :data:`COUPLING_RTOL` ``· max |A|``.

    Parameters
    ----------
    A : (n, n) array
        State matrix (continuous or discrete) in the order of ``state_names``.
    state_names : sequence of str
        Names of the n states.
    keep : (n,) bool array
        True for the kept states.
    where : str
        Prefix of the error message (the design file).

    Raises
    ------
    SynthesisError
        Naming the dropped states, the coupling and the largest entry.
    """
    A = np.asarray(A, dtype=float)
    keep = np.asarray(keep, dtype=bool)
    drop = ~keep
    if not drop.any() or not keep.any():
        return
    coupling = float(np.abs(A[np.ix_(keep, drop)]).max())
    ref = max(float(np.abs(A).max()), 1e-300)
    if coupling > COUPLING_RTOL * ref:
        cols = [s for s, d in zip(state_names, drop, strict=True) if d]
        raise SynthesisError(
            f"{where}: [control.weights] drop_states = {cols} cannot be dropped: the kept states "
            f"depend on them (|A| coupling {coupling:.3g} against {ref:.3g}); drop only decoupled "
            "modes such as the free rotation about an axisymmetric magnet's axis"
        )
