"""Pass/fail checks of the requirements a design declares.

The thresholds themselves are typed design settings (:mod:`fpcontrol.design.requirements`);
this module judges measured values against them. A requirement result says what was
measured, the threshold, the unit and pass or fail.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .._json import json_number
from ..design.requirements import REQUIREMENT_KEYS, Requirements

__all__ = [
    "RequirementResult",
    "judge",
    "check_metrics",
    "check_margins",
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
        op = "<=" if self.comparison == "max" else ">="
        return f"{_fmt(self.measured)} {self.unit} {op} {_fmt(self.threshold)} {self.unit}"


def _fmt(v: float) -> str:
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    if math.isnan(v):
        return "nan"
    return f"{v:.4g}"


def judge(name: str, key: str, measured: float, threshold: float, detail: str = "") -> RequirementResult:
    """Pass/fail of one measured value against the threshold of ``key``."""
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
def check_metrics(metrics, requirements: Requirements, *, prefix: str = "") -> list[RequirementResult]:
    """Time-domain requirements against one run's :class:`~fpcontrol.verify.metrics.Metrics`.

    A run that lost pinning fails every time-domain requirement it declares plus an
    implicit ``pinning`` requirement (always checked).
    """
    values = metrics.requirement_values()
    out = [RequirementResult(
        name=f"{prefix}pinning", measured=0.0 if metrics.lost_pinning else 1.0, threshold=1.0,
        unit="1", comparison="min", passed=not metrics.lost_pinning,
        detail=metrics.message if metrics.lost_pinning else "held in the potential well")]
    for key, threshold in requirements.time_domain.items():
        measured = values[key]
        r = judge(prefix + key, key, measured, threshold, metrics.detail_for(key))
        if metrics.lost_pinning and r.passed:
            r = RequirementResult(r.name, r.measured, r.threshold, r.unit, r.comparison, False,
                                  f"run lost pinning ({metrics.message})")
        out.append(r)
    return out


def check_margins(margins, requirements: Requirements) -> list[RequirementResult]:
    """Margin requirements against :class:`~fpcontrol.verify.margins.LoopMargins` results.

    ``margins`` maps the form (``"discrete"``, ``"continuous"``) to its margins; each
    declared margin requirement is checked on each form (one result per form).
    """
    out = []
    for form, m in margins.items():
        for key, threshold in requirements.margins.items():
            value, detail = m.requirement_value(key)
            out.append(judge(f"{key}[{form}]", key, value, threshold, detail))
    return out
