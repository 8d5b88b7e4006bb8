"""Design reports: collect the pipeline's results, draw them, render HTML and PDF atomically."""
from .collect import PAPER_TABLE_II, ReportData, Unavailable, collect_report
from .render import REPORT_FILES, default_report_dir, render_html, write_report

__all__ = ["PAPER_TABLE_II", "REPORT_FILES", "ReportData", "Unavailable", "collect_report",
           "default_report_dir", "render_html", "write_report"]
