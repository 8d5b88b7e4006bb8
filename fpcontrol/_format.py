"""How numbers look to a person: the one formatter of the CLI tables, the JUnit text and the
report.

``fmt`` gives ``digits`` significant digits, plain between 1e-3 and 1e5 and in exponent form
outside (``1.234e-5``), ``0`` for zero, ``inf``/``nan`` as words. The report asks for the
typographic variant (``−`` for minus, ``∞``, ``—`` for a missing value); terminals and
JUnit get plain ASCII. ``quantity`` adds the unit, and a dimensionless value (unit ``"1"``)
shows none.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["fmt", "fmt_measured", "quantity", "unit_text", "DIMENSIONLESS"]

#: Unit strings that mean "dimensionless": shown without a unit.
DIMENSIONLESS = ("1", "", "-", "—")


def fmt(value, digits: int = 4, *, typographic: bool = False) -> str:
    """A number as text with ``digits`` significant digits.

    Parameters
    ----------
    value : float, int, complex, bool, str or None
        Strings pass through; None is a missing value.
    digits : int
        Significant digits.
    typographic : bool
        Unicode minus, ``∞`` and ``—`` (the report) instead of ``-``, ``inf`` and ``nan``.

    Returns
    -------
    str
    """
    if value is None:
        return "—" if typographic else "-"
    if isinstance(value, str):
        return value
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, complex | np.complexfloating):
        z = complex(value)
        sign = "+" if z.imag >= 0 else ("−" if typographic else "-")
        return f"{fmt(z.real, digits, typographic=typographic)} {sign} " \
               f"{fmt(abs(z.imag), digits, typographic=typographic)}j"
    v = float(value)
    if math.isnan(v):
        return "—" if typographic else "nan"
    if math.isinf(v):
        if typographic:
            return "∞" if v > 0 else "−∞"
        return "inf" if v > 0 else "-inf"
    if v == 0.0:
        return "0"
    if 1e-3 <= abs(v) < 1e5:
        text = f"{v:.{digits}g}"
    else:
        mant, exp = f"{v:.{digits - 1}e}".split("e")
        mant = mant.rstrip("0").rstrip(".") if "." in mant else mant
        text = f"{mant}e{int(exp)}"
    return text.replace("-", "−") if typographic else text


def fmt_measured(measured, threshold, digits: int = 4, *, typographic: bool = False) -> str:
    """A measured value shown beside its threshold: with as many more digits (up to 12) as it
    takes for the two not to read the same when they differ.

    A spectral radius of 0.9999994 against a bound of 1 reads ``0.9999994``, not ``1``: a
    verdict table where a passing value looks equal to its limit (or a failing one looks
    inside it) is a verdict a reviewer cannot check.
    """
    text = fmt(measured, digits, typographic=typographic)
    try:
        m, th = float(measured), float(threshold)
    except (TypeError, ValueError):
        return text
    if not (math.isfinite(m) and math.isfinite(th)) or m == th:
        return text
    shown = fmt(th, digits, typographic=typographic)
    d = digits
    while text == shown and d < 12:
        d += 1
        text = fmt(measured, d, typographic=typographic)
    return text


def unit_text(unit: str) -> str:
    """The unit as shown after a number: empty for a dimensionless one."""
    return "" if unit in DIMENSIONLESS else unit


def quantity(value, unit: str, digits: int = 4, *, typographic: bool = False, against=None) -> str:
    """``fmt(value)`` followed by its unit (none for a dimensionless value); with ``against``
    (a threshold) the value is shown by :func:`fmt_measured`."""
    u = unit_text(unit)
    text = (fmt(value, digits, typographic=typographic) if against is None else
            fmt_measured(value, against, digits, typographic=typographic))
    return f"{text} {u}" if u else text
