"""Pass/fail checks of the requirements a design declares.

The thresholds themselves are typed design settings (:mod:`fpcontrol.design.requirements`);
this module judges measured values against them. A requirement result says what was
measured, the threshold, the unit and pass or fail.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .._format import fmt, quantity
from .._json import json_number
from ..design.requirements import REQUIREMENT_KEYS, Requirements
from .metrics import EXCURSION_AXES

__all__ = [
    "RequirementResult",
    "judge",
    "check_metrics",
    "check_margins",
    "envelope_fractions",
]


@dataclass(frozen=True)
class RequirementResult:
    """One requirement checked: measured value against threshold.

    Attributes
    ----------
    name : str
        The design-file key (``settling_time_s``) plus a qualifier where one key yields
        several results (``min_gain_margin_db[discrete]``).
    measured, threshold : float
        In ``unit``; ``measured`` may be ``inf`` (never settled, unbounded margin).
    unit : str
    comparison : {"max", "min"}
    passed : bool
    detail : str
        Where the worst value came from (channel, frequency, run).
    """

    name: str
    measured: float
    threshold: float
    unit: str
    comparison: str
    passed: bool
    detail: str = ""

    def to_dict(self) -> dict:
        return {"name": self.name, "measured": json_number(self.measured),
                "threshold": json_number(self.threshold), "unit": self.unit,
                "comparison": "<=" if self.comparison == "max" else ">=",
                "passed": self.passed, "detail": self.detail}

    @property
    def text(self) -> str:
        """``measured op threshold`` with units (none for a dimensionless value)."""
        op = "<=" if self.comparison == "max" else ">="
        shown = quantity(self.measured, self.unit, against=self.threshold)
        return f"{shown} {op} {quantity(self.threshold, self.unit)}"

    @property
    def sentence(self) -> str:
        """The verdict as a sentence (the JUnit text): what, measured, required, where."""
        if self.name.endswith("pinning") or self.name == "capture.captured":
            head = f"{self.name} {'passed' if self.passed else 'failed'}: "
            return head + (self.detail or ("held" if self.passed else "lost")) + "."
        need = "at most" if self.comparison == "max" else "at least"
        out = (f"{self.name} {'passed' if self.passed else 'failed'}: measured "
               f"{quantity(self.measured, self.unit, against=self.threshold)}, required {need} "
               f"{quantity(self.threshold, self.unit)}")
        return out + (f" ({self.detail})." if self.detail else ".")


def judge(name: str, key: str, measured: float, threshold: float, detail: str = "") -> RequirementResult:
    """Pass/fail of one measured value against the threshold of ``key``.

    Parameters
    ----------
    name : str
        Name of the result (the key plus a qualifier).
    key : str
        The requirement key whose comparison and unit apply.
    measured : float
        The measured value, in the key's unit.
    threshold : float
        The declared threshold.
    detail : str
        Where the value came from.
    """
    comparison, unit, _ = REQUIREMENT_KEYS[key]
    m = float(measured)
    if math.isnan(m):
        passed = False
    elif comparison == "max":
        passed = m <= threshold
    else:
        passed = m >= threshold
    return RequirementResult(name=name, measured=m, threshold=float(threshold), unit=unit,
                             comparison=comparison, passed=bool(passed), detail=detail)


# ---------------------------------------------------------------------------- checks
def envelope_fractions(metrics, bound) -> np.ndarray:
    """Largest excursion of a run per axis over the 5 % validity bound (dimensionless).

    Parameters
    ----------
    metrics : Metrics
        With :attr:`~fpcontrol.verify.metrics.Metrics.peak_excursion`.
    bound : (6,) array
        The bound per axis of :data:`~fpcontrol.verify.metrics.EXCURSION_AXES`
        (m, m, m, rad, rad, rad); ``inf`` where the envelope has none.

    Returns
    -------
    (6,) array
        1 means the run reached the bound on that axis.
    """
    b = np.asarray(bound, dtype=float)
    exc = np.asarray(metrics.peak_excursion, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.isinf(b), 0.0, exc / b)


def _envelope_value(metrics, bound) -> tuple[float, str]:
    if bound is None:
        return math.nan, "no validity envelope was given to judge against"
    f = envelope_fractions(metrics, bound)
    i = int(np.nanargmax(f)) if np.any(np.isfinite(f)) else 0
    scale, unit = (1e3, "mm") if i < 3 else (1e3, "mrad")
    return float(f[i]), (f"axis {EXCURSION_AXES[i]}: {fmt(metrics.peak_excursion[i] * scale, 3)} {unit} "
                         f"from the equilibrium, 5 % bound {fmt(float(bound[i]) * scale, 3)} {unit}")


def check_metrics(metrics, requirements, *, prefix: str = "", envelope_bound=None) -> list[RequirementResult]:
    """Time-domain requirements against one run's :class:`~fpcontrol.verify.metrics.Metrics`.

    A run that lost pinning fails every time-domain requirement it declares plus an
    implicit ``pinning`` requirement (always checked).

    Parameters
    ----------
    metrics : Metrics
    requirements : Requirements or ManeuverRequirements
        Their ``time_domain`` thresholds are checked.
    prefix : str
        Put before every result's name (``"maneuver."``).
    envelope_bound : (6,) array, optional
        The 5 % validity bound for ``max_envelope_fraction``; by default
        ``requirements.envelope_bound``.
    """
    values = metrics.requirement_values()
    bound = envelope_bound if envelope_bound is not None else getattr(requirements, "envelope_bound", None)
    out = [RequirementResult(
        name=f"{prefix}pinning", measured=0.0 if metrics.lost_pinning else 1.0, threshold=1.0,
        unit="1", comparison="min", passed=not metrics.lost_pinning,
        detail=metrics.message if metrics.lost_pinning else "held in the potential well")]
    for key, threshold in requirements.time_domain.items():
        if key == "max_envelope_fraction":
            measured, detail = _envelope_value(metrics, bound)
        else:
            measured, detail = values[key], metrics.detail_for(key)
        r = judge(prefix + key, key, measured, threshold, detail)
        if metrics.lost_pinning and r.passed:
            r = RequirementResult(r.name, r.measured, r.threshold, r.unit, r.comparison, False,
                                  f"run lost pinning ({metrics.message})")
        out.append(r)
    return out


def check_margins(margins, requirements: Requirements) -> list[RequirementResult]:
    """Margin requirements against :class:`~fpcontrol.verify.margins.LoopMargins` results.

    Parameters
    ----------
    margins : dict of str to LoopMargins
        Margins by loop form.
    requirements : Requirements
        The declared thresholds.

    ``margins`` maps the form (``"discrete"``, ``"continuous"``) to its margins; each
    declared margin requirement is checked on each form (one result per form).
    """
    out = []
    for form, m in margins.items():
        for key, threshold in requirements.margins.items():
            value, detail = m.requirement_value(key)
            out.append(judge(f"{key}[{form}]", key, value, threshold, detail))
    return out


#: Relative error level of the linear model's validity bound that ``max_envelope_fraction``
#: is taken against (5 %, section 4 of the report).
ENVELOPE_LEVEL = 0.05


def envelope_bound(envelope, level: float = ENVELOPE_LEVEL) -> np.ndarray:
    """The symmetric validity bound per axis (m, m, m, rad, rad, rad) of an
    :class:`~fpcontrol.plant.envelope.Envelope` at ``level`` (``inf``: never reached).

    Parameters
    ----------
    envelope : Envelope
        The validity envelope of the linear plant.
    level : float
        Relative error level of the crossing (0.05 = 5 %).
    """
    return np.array([ax.bound(level) for ax in envelope.axes.values()], dtype=float)


def design_envelope_bound(design, plant) -> np.ndarray:
    """:func:`envelope_bound` of the design's validity envelope about the plant's equilibrium
    (what ``max_envelope_fraction`` is judged against)."""
    from ..plant.envelope import validity_envelope

    return envelope_bound(validity_envelope(design.interface, plant.equilibrium))
