"""Modal analysis of a linear plant: eigenpairs, frequencies, damping, named mode shapes.

Mode shapes are named by their dominant states, the largest entries of the eigenvector as
computed (the convention of the paper's Table II, Zhu & Peck 2018, Section V-C, where the
velocity entries of an oscillatory mode are ``|λ|`` times the displacement entries and
therefore usually lead). Eigenvalues below ``zero_rtol`` times the largest one are flagged
as rigid-body (zero) modes: the double zero of an axisymmetric magnet's spin about its own
axis, or any free direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._display import Display, displayed
from .._json import json_number
from ..errors import ModelError

__all__ = ["Mode", "ModalAnalysis", "modal_analysis"]


@dataclass(frozen=True)
class Mode:
    """One eigenpair of A.

    Attributes
    ----------
    eigenvalue : complex, 1/s
    frequency_rad_s : float
        Natural frequency ``|λ|``, rad/s.
    frequency_Hz : float
        ``|λ| / 2π``, Hz.
    damping_ratio : float
        ``−Re λ / |λ|`` (1 for a real negative eigenvalue, NaN for a zero mode).
    rigid_body : bool
        True for a zero eigenvalue (no restoring stiffness).
    dominant_states : tuple of str
        States whose eigenvector entries are at least 10 % of the largest, largest first
        (at most three), as in Table II's "mode" and "shape" columns.
    shape : (n,) complex array
        Eigenvector scaled so its largest entry is 1.
    """

    eigenvalue: complex
    frequency_rad_s: float
    frequency_Hz: float
    damping_ratio: float
    rigid_body: bool
    dominant_states: tuple[str, ...]
    shape: np.ndarray

    def to_dict(self) -> dict:
        return {
            "eigenvalue": [float(self.eigenvalue.real), float(self.eigenvalue.imag)],
            "frequency_rad_s": self.frequency_rad_s,
            "frequency_Hz": self.frequency_Hz,
            "damping_ratio": json_number(self.damping_ratio),
            "rigid_body": self.rigid_body,
            "dominant_states": list(self.dominant_states),
            "shape_abs": np.abs(self.shape).tolist(),
        }


@displayed
@dataclass(frozen=True)
class ModalAnalysis:
    """All eigenpairs of a plant, oscillatory pairs first by decreasing frequency.

    Attributes
    ----------
    modes : tuple of Mode
    states : tuple of str
        State names the shapes refer to.
    convention : str or None
        Attitude convention of the plant (``"physical"`` or ``"zhu2018"``).
    """

    modes: tuple[Mode, ...]
    states: tuple[str, ...]
    convention: str | None = None

    @property
    def frequencies_rad_s(self) -> np.ndarray:
        return np.array([m.frequency_rad_s for m in self.modes])

    @property
    def n_rigid_body(self) -> int:
        return sum(m.rigid_body for m in self.modes)

    def distinct_frequencies_rad_s(self, rtol: float = 1e-6) -> np.ndarray:
        """Non-zero natural frequencies with repeats (conjugates, symmetric pairs) merged."""
        out: list[float] = []
        for f in sorted((m.frequency_rad_s for m in self.modes if not m.rigid_body),
                        reverse=True):
            if not out or abs(f - out[-1]) > rtol * max(f, out[-1]):
                out.append(f)
        return np.array(out)

    def to_dict(self) -> dict:
        return {
            "convention": self.convention,
            "states": list(self.states),
            "modes": [m.to_dict() for m in self.modes],
        }

    def table(self) -> str:
        """Plain-text table in the layout of the paper's Table II."""
        lines = [
            f"{'#':>3} {'Re(lambda) 1/s':>15} {'Im(lambda) rad/s':>17} {'freq rad/s':>11} "
            f"{'freq Hz':>9} {'damping':>8}  mode shape (dominant states)"
        ]
        for i, m in enumerate(self.modes, 1):
            zeta = 0.0 if abs(m.damping_ratio) < 1e-12 else m.damping_ratio
            z = "-" if np.isnan(m.damping_ratio) else f"{zeta:.3g}"
            tag = "  [rigid-body]" if m.rigid_body else ""
            lines.append(
                f"{i:>3} {m.eigenvalue.real:>15.6g} {m.eigenvalue.imag:>17.6f} "
                f"{m.frequency_rad_s:>11.4f} {m.frequency_Hz:>9.4f} {z:>8}  "
                f"{', '.join(m.dominant_states)}{tag}"
            )
        return "\n".join(lines)

    def _display(self):
        f = self.distinct_frequencies_rad_s()
        brief = [f"{len(self.modes)} eigenvalues", f"{self.n_rigid_body} rigid-body"]
        if f.size:
            brief.append(f"{f.min():.4g}–{f.max():.4g} rad/s")
        return Display("ModalAnalysis", brief, [
            (f"mode {i + 1} ({'+'.join(m.dominant_states)})",
             f"{m.frequency_rad_s:.4g} rad/s, damping {m.damping_ratio:.3g}")
            for i, m in enumerate(self.modes)])


def modal_analysis(plant, *, states=None, zero_rtol: float = 1e-6) -> ModalAnalysis:
    """Eigen-decomposition of a linear plant.

    Parameters
    ----------
    plant : LinearPlant, control.StateSpace or (n, n) array
        The plant (its A matrix and state names are used).
    states : sequence of str, optional
        State names when ``plant`` is a bare matrix.
    zero_rtol : float
        Eigenvalues with ``|λ| ≤ zero_rtol · max |λ|`` are rigid-body modes. The default
        sits well above the ``√ε·|A|`` scatter of a defective double zero and well below
        any physical pinning frequency.

    Returns
    -------
    ModalAnalysis

    Notes
    -----
    Zhu & Peck 2018, Section V-C and Table II.
    """
    convention = getattr(plant, "convention", None)
    sys = getattr(plant, "continuous", plant)
    if hasattr(sys, "A"):
        A = np.asarray(sys.A, dtype=float)
        if states is None and hasattr(sys, "state_labels"):
            states = tuple(sys.state_labels)
    else:
        A = np.asarray(plant, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ModelError(f"modal_analysis needs a square A matrix, got shape {A.shape}")
    n = A.shape[0]
    states = tuple(states) if states is not None else tuple(f"x{i}" for i in range(n))
    if len(states) != n:
        raise ModelError(f"{len(states)} state names for a {n}-state plant")
    lam, V = np.linalg.eig(A)
    scale = float(np.max(np.abs(lam))) if n else 0.0
    modes = []
    for k in range(n):
        z = complex(lam[k])
        v = V[:, k]
        imax = int(np.argmax(np.abs(v)))
        v = v / v[imax]
        order = np.argsort(-np.abs(v), kind="stable")
        dom = tuple(states[i] for i in order[:3] if abs(v[i]) >= 0.1)
        w = abs(z)
        rigid = w <= zero_rtol * scale
        if rigid:
            z = complex(0.0, 0.0) if w == 0.0 else z
        modes.append(Mode(
            eigenvalue=z, frequency_rad_s=0.0 if rigid else w,
            frequency_Hz=0.0 if rigid else w / (2.0 * np.pi),
            damping_ratio=float("nan") if rigid else -z.real / w,
            rigid_body=bool(rigid), dominant_states=dom, shape=v,
        ))
    # oscillatory first by decreasing frequency, the positive-imaginary member of a pair first
    modes.sort(key=lambda m: (m.rigid_body, -round(m.frequency_rad_s, 9), -m.eigenvalue.imag))
    return ModalAnalysis(modes=tuple(modes), states=states, convention=convention)
