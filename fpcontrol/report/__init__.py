"""Design reports in HTML and PDF (issue 6).

The last stage of the pipeline: :func:`collect` runs the earlier stages on a design and
gathers their results; :mod:`~fpcontrol.report.figures` draws them; :func:`write_report`
renders one Jinja2 template to a self-contained ``report.html`` and, through WeasyPrint, to
``report.pdf``, atomically. Nothing upstream imports this package.
"""

from .collect import PAPER_TABLE_II, ReportData, Unavailable, collect
from .render import REPORT_FILES, ReportError, default_report_dir, render_html, write_report

__all__ = [
    "PAPER_TABLE_II",
    "REPORT_FILES",
    "ReportData",
    "ReportError",
    "Unavailable",
    "collect",
    "default_report_dir",
    "render_html",
    "write_report",
]
