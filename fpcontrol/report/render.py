"""Render a design report: Jinja2 template → self-contained HTML → WeasyPrint PDF.

One template (``templates/report.html.j2``, with its stylesheet inlined) serves both files.
Autoescaping is on, so strings from design files (names, descriptions) always show as text.
Figures are ``data:`` URIs; the PDF renderer gets a URL fetcher that refuses every other
URL, so building a report never touches the network or the file system beyond its output.

Writes are atomic: both files are built in a temporary directory next to the target and
moved into place only when everything succeeded. A failed run leaves the previous report
untouched and no partial files behind.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from jinja2 import Environment, PackageLoader, StrictUndefined, select_autoescape

from .._files import staged_directory
from ..errors import ReportError
from ..plant.states import LINEAR_STATE_UNIT
from . import figures as _fig
from .collect import ReportData, Unavailable, available, collect_report

__all__ = ["ReportError", "build_figures", "check_target", "render_html", "render_pdf", "write_report",
           "REPORT_FILES", "default_report_dir"]

#: The files a report consists of.
REPORT_FILES = ("report.html", "report.pdf")


# ---------------------------------------------------------------------------- formatting
def _num(value, digits: int = 4) -> str:
    """A number with ``digits`` significant digits; ``—`` for None, text for inf/NaN."""
    if value is None:
        return "—"
    if isinstance(value, str):
        return value
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, complex | np.complexfloating):
        z = complex(value)
        return f"{_num(z.real, digits)} {'+' if z.imag >= 0 else '−'} {_num(abs(z.imag), digits)}j"
    v = float(value)
    if math.isnan(v):
        return "—"
    if math.isinf(v):
        return "∞" if v > 0 else "−∞"
    if v == 0.0:
        return "0"
    if 1e-3 <= abs(v) < 1e5:
        text = f"{v:.{digits}g}"
    else:
        mant, exp = f"{v:.{digits - 1}e}".split("e")
        text = f"{mant}e{int(exp)}"
    return text.replace("-", "−")


def _vec(values, digits: int = 4, scale: float = 1.0) -> str:
    """A vector as ``[a, b, c]``; a scalar or string passes through :func:`_num`."""
    if isinstance(values, str):
        return values
    arr = np.asarray(values)
    if arr.ndim == 0:
        return _num(arr.item() * scale if arr.dtype.kind in "fiu" else arr.item(), digits)
    return "[" + ", ".join(_num(v * scale, digits) for v in arr.ravel()) + "]"


def _chop(value, scale, rel: float = 1e-9):
    """Show ``value`` as 0 when it is below ``rel`` times ``scale`` (round-off of a zero).

    Display only: the data keep the computed value."""
    v = float(value)
    return 0.0 if abs(v) < rel * float(scale) else v


def _absmax(values) -> float:
    """Largest magnitude of an array (0 when empty): the scale :func:`_chop` compares with."""
    a = np.asarray(values, dtype=float)
    return float(np.max(np.abs(a))) if a.size else 0.0


def _environment() -> Environment:
    env = Environment(
        loader=PackageLoader("fpcontrol.report", "templates"),
        autoescape=select_autoescape(enabled_extensions=("html", "j2", "css"),
                                     default_for_string=True, default=True),
        undefined=StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
    )
    env.filters["num"] = _num
    env.filters["vec"] = _vec
    env.filters["chop"] = _chop
    env.filters["absmax"] = _absmax
    env.tests["available"] = available
    env.globals["available"] = available
    env.globals["Unavailable"] = Unavailable
    env.globals["inf"] = math.inf
    env.globals["state_units"] = LINEAR_STATE_UNIT
    return env


# ---------------------------------------------------------------------------- figures
def build_figures(data: ReportData) -> dict:
    """Draw every figure whose data is available: key -> :class:`~.figures.Figure`."""
    out = {}
    if available(data.geometry):
        out["configuration"] = _fig.configuration_figure(data.geometry)
    if available(data.envelope):
        out["envelope"] = _fig.envelope_figure(data.envelope)
    if available(data.controllers) and available(data.plant):
        cl = {name: c.continuous_poles for name, c in data.controllers.controllers.items()
              if hasattr(c, "continuous_poles")}
        out["poles"] = _fig.pole_map_figure(data.plant.eigenvalues, cl)
    acts = data.design.model.actuators
    names, units = [a.name for a in acts], [a.unit for a in acts]
    if available(data.margins):
        mg = data.margins
        out["loops"] = _fig.loop_figure(mg.omega, mg.response, mg.forms, mg.channels)
    if available(data.closed_loop):
        run = data.closed_loop
        out["closed_loop"] = _fig.time_history_figure(
            run.result, names, units, controller=run.controller,
            min_gap_m=run.requirements.min_gap, relative=data.design.free_target)
    if available(data.maneuver):
        man = data.maneuver
        out["maneuver"] = _fig.time_history_figure(
            man.result, names, units, controller=man.controller, key="maneuver",
            title="Docking manoeuvre ([control.maneuver])",
            what=(f"The design's manoeuvre, released {_vec(man.settings.initial_offset, 3, 1e3)} mm "
                  "from the equilibrium and commanded to [control.reference],"),
            relative=data.design.free_target)
    if available(data.monte_carlo) and data.monte_carlo.result.bands is not None:
        mc = data.monte_carlo
        nominal = data.closed_loop.result if available(data.closed_loop) else None
        out["monte_carlo"] = _fig.monte_carlo_figure(
            mc.result.bands, nominal=nominal, min_gap_m=mc.requirements.min_gap,
            runs=mc.result.runs)
    return out


def render_html(data: ReportData, figures: dict | None = None) -> str:
    """The report as one self-contained HTML string.

    Parameters
    ----------
    data : ReportData
    figures : dict, optional
        From :func:`build_figures` (drawn here when omitted).
    """
    env = _environment()
    css = env.get_template("report.css").render()
    figs = build_figures(data) if figures is None else figures
    numbers = {key: i + 1 for i, key in enumerate(figs)}  # build order = reading order
    return env.get_template("report.html.j2").render(d=data, fig=figs, fig_no=numbers, css=css)


# ---------------------------------------------------------------------------- PDF
def _fetcher():
    """A WeasyPrint URL fetcher that serves ``data:`` URIs and refuses everything else."""
    from weasyprint.urls import FatalURLFetchingError, URLFetcher

    class _DataOnly(URLFetcher):
        def fetch(self, url, headers=None):
            if not url.startswith("data:"):
                raise FatalURLFetchingError(
                    f"report refers to {url[:80]!r}: reports must be self-contained (data: URIs only)")
            return super().fetch(url, headers)

    return _DataOnly(allowed_protocols=("data",), fail_on_errors=True)


def render_pdf(html: str, target) -> None:
    """Render ``html`` to a PDF file with WeasyPrint, without any network or file access.

    Raises
    ------
    ReportError
        When the HTML refers to anything other than a ``data:`` URI, or WeasyPrint fails.
    """
    try:
        import weasyprint
    except ImportError as e:  # pragma: no cover - a runtime dependency
        raise ReportError("weasyprint is not installed: pip install 'weasyprint>=68'") from e
    from weasyprint.urls import FatalURLFetchingError

    try:
        weasyprint.HTML(string=html, base_url="data:,", url_fetcher=_fetcher()).write_pdf(
            str(target))
    except FatalURLFetchingError as e:
        cause = e.__cause__ or e
        raise ReportError(str(cause)) from e


# ---------------------------------------------------------------------------- writing
def default_report_dir(design) -> Path:
    """``reports/<design name>/`` relative to the working directory."""
    return Path("reports") / design.name


def check_target(out_dir) -> Path:
    """The report directory, refused early when it cannot be one.

    Raises
    ------
    ReportError
        ``out_dir`` exists and is not a directory.
    """
    target = Path(out_dir)
    if target.exists() and not target.is_dir():
        raise ReportError(f"{target}: exists and is not a directory")
    return target


def write_report(design, out_dir=None, *, runs: int = 100, seed: int = 0,
                 data: ReportData | None = None) -> Path:
    """Collect, draw, render and write ``report.html`` and ``report.pdf``.

    Parameters
    ----------
    design : Design
    out_dir : str or Path, optional
        Target directory; :func:`default_report_dir` by default.
    runs : int
        Monte Carlo runs.
    seed : int
        Monte Carlo seed.
    data : ReportData, optional
        Already collected results (``collect`` is skipped).

    Returns
    -------
    Path
        The report directory.

    Raises
    ------
    ReportError
        The report could not be rendered or the target cannot be written; the previous
        report in ``out_dir``, if any, is unchanged.
    """
    target = check_target(default_report_dir(design) if out_dir is None else out_dir)
    with staged_directory(target, REPORT_FILES, ReportError) as tmp:
        if data is None:
            data = collect_report(design, runs=runs, seed=seed)
        html = render_html(data)
        (tmp / "report.html").write_text(html, encoding="utf-8")
        render_pdf(html, tmp / "report.pdf")
    return target
