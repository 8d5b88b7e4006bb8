"""Render a design report: Jinja2 template → self-contained HTML → WeasyPrint PDF.

One template (``templates/report.html.j2``, with its stylesheet inlined) serves both files.
Autoescaping is on, so strings from design files (names, descriptions) always show as text.
Figures are ``data:`` URIs; the PDF renderer gets a URL fetcher that refuses every other
URL, so building a report never touches the network or the file system beyond its output.

Writes are atomic: both files are built in a temporary directory next to the target and
published as one unit (one rename, or one atomic exchange with a previous report) only when
everything succeeded, so ``report.html`` and ``report.pdf`` always come from the same run. A
failed or killed run leaves the previous report untouched; its staging directory is removed,
or by the next run when the process was killed (:mod:`fpcontrol._files`). The default
directory ``reports/<design name>/`` never lies outside ``reports/``.

The PDF needs WeasyPrint and the system libraries it loads (Pango, HarfBuzz, fontconfig,
GObject). :func:`probe_pdf_renderer` loads them up front, so that a machine without them
hears so — one line naming the library and its Debian package — before any computation;
``write_report(..., pdf=False)`` (``fpcontrol report --html-only``) writes the HTML alone.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import math
import re
from pathlib import Path

import numpy as np
from jinja2 import Environment, PackageLoader, StrictUndefined, select_autoescape

from .. import _checks
from .._files import staged_directory
from .._format import fmt, fmt_measured
from .._progress import LOGGER, stage
from ..errors import ReportError, ReportLayoutError, SystemDependencyError
from ..plant.states import LINEAR_STATE_UNIT
from . import figures as _fig
from .collect import ReportData, Unavailable, available, collect_report

__all__ = ["ReportError", "build_figures", "check_target", "render_html", "render_pdf", "write_report",
           "REPORT_FILES", "default_report_dir", "probe_pdf_renderer", "SYSTEM_LIBRARIES", "PageFill",
           "page_fill", "thin_pages", "MIN_PAGE_FILL"]

#: The files a report consists of.
REPORT_FILES = ("report.html", "report.pdf")

#: Shared libraries WeasyPrint loads (by the first name it tries) and the Debian/Ubuntu
#: package that provides each.
SYSTEM_LIBRARIES = {
    "libgobject-2.0-0": "libglib2.0-0",
    "libpango-1.0-0": "libpango-1.0-0",
    "libharfbuzz-0": "libharfbuzz0b",
    "libharfbuzz-subset-0": "libharfbuzz-subset0",
    "libfontconfig-1": "libfontconfig1",
    "libpangoft2-1.0-0": "libpangoft2-1.0-0",
}


def probe_pdf_renderer() -> None:
    """Load WeasyPrint and its system libraries now, before any long computation.

    Raises
    ------
    SystemDependencyError
        A shared library cannot be loaded (the message names it and its Debian package)
        or WeasyPrint is not installed; either way ``--html-only`` still works.
    """
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # WeasyPrint prints a banner on failure
            import weasyprint  # noqa: F401
    except ImportError:
        raise SystemDependencyError(
            "the PDF renderer WeasyPrint is not installed: pip install 'weasyprint>=68' "
            "(or --html-only writes the HTML report without it)") from None
    except OSError as e:
        found = re.search(r"cannot load library '([^']+)'", str(e))
        lib = found.group(1) if found else str(e).split(":")[0].strip() or "unknown"
        pkg = SYSTEM_LIBRARIES.get(lib)
        where = (f"install the Debian/Ubuntu package {pkg} (apt-get install {pkg})" if pkg else
                 "install the Pango, HarfBuzz and fontconfig libraries of your system")
        raise SystemDependencyError(
            f"the PDF renderer WeasyPrint cannot load the system library {lib!r}: {where}, "
            "or use --html-only to write the HTML report without it") from None


# ---------------------------------------------------------------------------- formatting
def _num(value, digits: int = 4) -> str:
    """A number for the report: the shared formatter, typographic (``−``, ``∞``, ``—``)."""
    return fmt(value, digits, typographic=True)


def _measured(result) -> str:
    """A requirement's measured value, with the digits that tell it from its threshold."""
    return fmt_measured(result.measured, result.threshold, typographic=True)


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


def _status_class(status: str) -> str:
    """CSS class of a verdict status: green PASS, red FAIL, neutral NOT JUDGED."""
    return {"PASS": "pass", "FAIL": "fail"}.get(status, "neutral")


def _failing_in(verdict, group: str) -> list[str]:
    """Names of the failing requirements of one summary group."""
    from ..verify.gate import requirement_group

    return [r.name for r in verdict.failures if requirement_group(r.name) == group]


def _axes_over(fractions) -> str:
    from ..verify.metrics import EXCURSION_AXES

    return ", ".join(f"{a} {_num(f, 3)}×" for a, f in zip(EXCURSION_AXES, fractions, strict=True) if f > 1.0)


def _envelope_flags(data: ReportData) -> list[str]:
    """One phrase per run of a linear-model controller that left the 5 % validity envelope."""
    v = data.verification
    if not available(v) or v.envelope_bound is None:
        return []
    out = []
    if v.linear_controller():
        f = v.envelope_fractions()
        if f is not None and f.max() > 1.0:
            out.append(f"the nominal run ({_axes_over(f)} the 5 % bound)")
        mc = v.monte_carlo_envelope()
        if mc is not None and mc[1]:
            out.append(f"{mc[1]} of {v.monte_carlo.runs} Monte Carlo runs (worst {_axes_over(mc[0])})")
    if v.maneuver is not None and v.linear_controller(maneuver=True):
        f = v.envelope_fractions(v.maneuver)
        if f.max() > 1.0:
            out.append(f"the manoeuvre ({_axes_over(f)})")
    return out


#: A passing requirement this close to its limit (fraction of the threshold) is an open risk.
RISK_FRACTION = 0.10


def _open_risks(verdict, requirements=None) -> list[str]:
    """Passing requirements within :data:`RISK_FRACTION` of their threshold, closest first
    (each with its ``[requirements.trace]`` id where the design gives one)."""
    from .._format import quantity

    out = []
    for r in verdict.results:
        th, m = r.threshold, r.measured
        if not r.passed or th is None or not math.isfinite(th) or th == 0.0 or not math.isfinite(m):
            continue
        if r.name.endswith("pinning") or r.name.startswith("closed_loop_stable"):
            continue  # yes/no verdicts: a stable loop's spectral radius is no slack to a limit
        slack = (th - m) / abs(th) if r.comparison == "max" else (m - th) / abs(th)
        if 0.0 <= slack < RISK_FRACTION:
            need = "at most" if r.comparison == "max" else "at least"
            tr = None if requirements is None else requirements.trace_of(r.name)
            label = f"{tr.id} {r.name}" if tr is not None and tr.id else r.name
            out.append((slack, f"{label}: {quantity(m, r.unit)} against {need} {quantity(th, r.unit)}"))
    return [text for _, text in sorted(out)]


def _worst_margins(verdict) -> list[tuple[str, str]]:
    """(what, value) of the worst margins over both forms of the loop."""
    forms = list(verdict.margins.values())
    if not forms:
        return []

    def worst(attr):
        return min(forms, key=lambda m: getattr(m, attr))

    g, p, d, z = (worst("gain_margin_db"), worst("phase_margin_deg"), worst("disk_margin"),
                  worst("damping_ratio"))
    return [("gain margin", f"{_num(g.gain_margin_db, 3)} dB ({g.form})"),
            ("phase margin", f"{_num(p.phase_margin_deg, 3)} deg ({p.form})"),
            ("disk margin", f"{_num(d.disk_margin, 3)} ({d.form})"),
            ("damping ratio", f"{_num(z.damping_ratio, 3)} ({z.form})")]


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
    env.filters["measured"] = _measured
    env.filters["vec"] = _vec
    env.filters["chop"] = _chop
    env.filters["absmax"] = _absmax
    env.tests["available"] = available
    env.globals["available"] = available
    env.globals["Unavailable"] = Unavailable
    env.globals["inf"] = math.inf
    env.globals["state_units"] = LINEAR_STATE_UNIT
    env.globals["status_class"] = _status_class
    env.globals["failing_in"] = _failing_in
    env.globals["envelope_flags"] = _envelope_flags
    env.globals["open_risks"] = _open_risks
    env.globals["worst_margins"] = _worst_margins
    return env


# ---------------------------------------------------------------------------- figures
def build_figures(data: ReportData) -> dict:
    """Draw every figure whose data is available: key -> :class:`~.figures.Figure`.

    Parameters
    ----------
    data : ReportData
        What :func:`~fpcontrol.report.collect.collect_report` gathered.
    """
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
            min_gap_m=None if man.requirements is None else man.requirements.min_gap,
            title="Docking manoeuvre ([control.maneuver])",
            height_in=4.9,  # the manoeuvre follows its requirement table on the page of 7.1's end
            what=(f"The design's manoeuvre, released {_vec(man.settings.initial_offset, 3, 1e3)} mm "
                  "from the equilibrium and commanded to [control.reference],"),
            relative=data.design.free_target)
    if data.capture is not None and available(data.capture):
        out["capture"] = _fig.capture_figure(data.capture.run)
    est = data.estimation
    if est is not None and available(est) and est.nominal is not None:
        ready = est.nominal_metrics.estimation_ready_s if est.nominal_metrics is not None else 0.0
        out["estimation"] = _fig.estimation_figure(est.nominal, ready_s=ready, thresholds=est.thresholds)
    if available(data.monte_carlo) and data.monte_carlo.result.bands is not None:
        mc = data.monte_carlo
        nominal = data.closed_loop.result if available(data.closed_loop) else None
        out["monte_carlo"] = _fig.monte_carlo_figure(
            mc.result.bands, nominal=nominal, min_gap_m=mc.requirements.min_gap,
            runs=mc.result.runs)
    if available(data.basin):
        at = data.basin.atlas
        d = len(at.cells.axes)
        for pair in ([(i, j) for i in range(d) for j in range(i + 1, d)] or [(0, 0)])[:3]:
            f = _fig.basin_figure(at, pair)
            out[f.key] = f
    if available(data.robustness):
        out["robustness"] = _fig.margin_histogram_figure(data.robustness.result, data.robustness.thresholds)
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


#: The least a page may be filled unless it ends a section (a design review reads no
#: half-empty pages in the middle of a section).
MIN_PAGE_FILL = 0.60


@dataclasses.dataclass(frozen=True)
class PageFill:
    """How full one rendered PDF page is.

    Attributes
    ----------
    page : int
        Page number, from 1.
    fraction : float
        Lowest text line, table row or image below the top of the content area, as a share
        of its height (running header and footer excluded).
    ends_section : bool
        The next page opens with a section heading (an outline entry of level 2, or a
        numbered one of level 3 such as "7.2 Docking manoeuvre", at its top), or this is the
        last page: a short page there is the end of a section.
    """

    page: int
    fraction: float
    ends_section: bool

    @property
    def thin(self) -> bool:
        """Under :data:`MIN_PAGE_FILL` inside a section."""
        return self.fraction < MIN_PAGE_FILL and not self.ends_section


def page_fill(document) -> list[PageFill]:
    """The fill of every page of a rendered WeasyPrint document.

    Parameters
    ----------
    document : weasyprint.document.Document or str
        A rendered document, or the HTML of one (rendered here without any file access).

    Returns
    -------
    list of PageFill
    """
    if isinstance(document, str):
        probe_pdf_renderer()
        import weasyprint

        document = weasyprint.HTML(string=document, base_url="data:,", url_fetcher=_fetcher()).render()
    from weasyprint.formatting_structure import boxes as B

    out = []
    pages = document.pages
    for i, page in enumerate(pages):
        pb = page._page_box  # WeasyPrint keeps the laid-out boxes of a page here
        top, height = pb.content_box_y(), pb.height
        bottom = top
        stack = [c for c in pb.children if not isinstance(c, B.MarginBox)]
        while stack:
            box = stack.pop()
            if isinstance(box, B.LineBox | B.ReplacedBox) or getattr(box, "element_tag", "") == "tr":
                bottom = max(bottom, box.position_y + box.margin_height())
            stack.extend(getattr(box, "children", []))
        nxt = pages[i + 1] if i + 1 < len(pages) else None
        # a section heading (level 2, or a numbered level-3 one such as "7.2 Docking
        # manoeuvre") within 40 px of the next page's top opens a new section there
        ends = nxt is None or any((level == 2 or (level == 3 and label[:1].isdigit())) and y <= top + 40.0
                                  for level, label, (_x, y), _state in nxt.bookmarks)
        out.append(PageFill(i + 1, (bottom - top) / height, ends))
    return out


def thin_pages(fills) -> list[PageFill]:
    """The pages under :data:`MIN_PAGE_FILL` inside a section.

    Parameters
    ----------
    fills : list of PageFill
        :func:`page_fill` of a document.
    """
    return [f for f in fills if f.thin]


def render_pdf(html: str, target) -> list[PageFill]:
    """Render ``html`` to a PDF file with WeasyPrint, without any network or file access.

    Parameters
    ----------
    html : str
        A self-contained report page (:func:`render_html`).
    target : str or Path
        The PDF file to write.

    Returns
    -------
    list of PageFill
        The fill of every page written (:func:`page_fill`): the layout check.

    Raises
    ------
    ReportError
        When the HTML refers to anything other than a ``data:`` URI, or WeasyPrint fails.
    """
    probe_pdf_renderer()
    import weasyprint
    from weasyprint.urls import FatalURLFetchingError

    try:
        document = weasyprint.HTML(string=html, base_url="data:,", url_fetcher=_fetcher()).render()
        document.write_pdf(str(target))
    except FatalURLFetchingError as e:
        cause = e.__cause__ or e
        raise ReportError(str(cause)) from e
    return page_fill(document)


# ---------------------------------------------------------------------------- writing
def default_report_dir(design) -> Path:
    """``reports/<design name>/`` relative to the working directory, never outside it.

    Parameters
    ----------
    design : Design
        The design reported on (its name names the folder).

    Raises
    ------
    ReportError
        The name is not a valid design name (a design built in code may carry any string:
        ``"../x"``, ``"/abs"``) or ``reports/<name>`` resolves outside ``reports/`` (a link).
    """
    from ..design.loader import NAME_PATTERN

    name = str(design.name)
    root = Path("reports")
    if not NAME_PATTERN.fullmatch(name):
        raise ReportError(f"design name {_checks.show(name, 60)} cannot name a folder under reports/ "
                          "(letters, digits, '_', '-', '.'; not starting with '.'): give --out DIR")
    target = root / name
    if target.resolve().parent != root.resolve():
        raise ReportError(f"{target} resolves to {target.resolve()}, outside reports/: give --out DIR")
    return target


def check_target(out_dir) -> Path:
    """The report directory, refused early when it cannot be one.

    Parameters
    ----------
    out_dir : str or Path
        The directory the report goes to.

    Raises
    ------
    ReportError
        ``out_dir`` exists and is not a directory, or cannot be created (a file where its
        parent should be, a directory that is not writable).
    """
    from .._files import check_output_path

    return check_output_path(out_dir, ReportError, directory=True)


def write_report(design, out_dir=None, *, runs: int = 100, seed: int = 0,
                 data: ReportData | None = None, pdf: bool = True,
                 strict_layout: bool = False) -> Path:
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
    pdf : bool
        Also write ``report.pdf`` (WeasyPrint, probed before anything is computed); False
        writes ``report.html`` alone.
    strict_layout : bool
        Refuse a PDF with a page under :data:`MIN_PAGE_FILL` filled inside a section
        (:class:`~fpcontrol.errors.ReportLayoutError`, nothing written); otherwise each
        such page is a warning on the ``fpcontrol`` log.

    Returns
    -------
    Path
        The report directory.

    Raises
    ------
    SystemDependencyError
        ``pdf`` and WeasyPrint or one of its system libraries is missing (raised first).
    ReportError
        The report could not be rendered or the target cannot be written, or (with
        ``strict_layout``) failed its layout check; the previous report in ``out_dir``, if
        any, is unchanged.
    """
    if pdf:
        probe_pdf_renderer()
    target = check_target(default_report_dir(design) if out_dir is None else out_dir)
    files = REPORT_FILES if pdf else REPORT_FILES[:1]
    with staged_directory(target, files, ReportError, replaces=REPORT_FILES) as tmp:
        if data is None:
            data = collect_report(design, runs=runs, seed=seed)
        with stage("HTML (figures and page)"):
            html = render_html(data)
            (tmp / "report.html").write_text(html, encoding="utf-8")
        if pdf:
            with stage("PDF"):
                fills = render_pdf(html, tmp / "report.pdf")
            for f in thin_pages(fills):
                LOGGER.warning("%s: report page %d is %.0f %% filled inside a section (layout "
                               "check: at least %.0f %%)", design.name, f.page, 100 * f.fraction,
                               100 * MIN_PAGE_FILL)
            if strict_layout and thin_pages(fills):
                pages = ", ".join(f"{f.page} ({100 * f.fraction:.0f} %)" for f in thin_pages(fills))
                raise ReportLayoutError(f"{design.name}: report pages under {100 * MIN_PAGE_FILL:.0f} % "
                                        f"filled inside a section: {pages}; nothing written")
    return target
