"""``fpcontrol report``: the design-review report, ``report.html`` and ``report.pdf``."""

from __future__ import annotations

import time

from ._campaign import add_campaign_arguments, campaign_options
from ._common import add_design_argument, design_from_args

NAME = "report"
HELP = ("Design report for a review: configuration, equilibrium, modes, validity envelope, "
        "controllers, margins, closed-loop runs, the manoeuvre, Monte Carlo, requirements and "
        "provenance, as a self-contained HTML file and a PDF (default directory "
        "reports/<design name>/). The PDF needs WeasyPrint's system libraries (Pango); "
        "--html-only writes the HTML alone.")


def add_arguments(p):
    add_design_argument(p)
    p.add_argument("--out", metavar="DIR", default=None,
                   help="directory to write report.html and report.pdf into "
                        "(default reports/<design name>/)")
    p.add_argument("--runs", type=int, default=100, metavar="N",
                   help="Monte Carlo runs (default 100)")
    p.add_argument("--seed", type=int, default=None, metavar="S",
                   help="Monte Carlo seed (default: the design's [uncertainty] seed, as for "
                        "fpcontrol verify)")
    p.add_argument("--html-only", action="store_true",
                   help="write report.html only (no PDF, no WeasyPrint or Pango needed)")
    add_campaign_arguments(p)


def run(args) -> int:
    from ..report import collect_report, write_report
    from ..report.collect import available
    from ..report.render import check_target, probe_pdf_renderer

    campaign = campaign_options(args)
    if not args.html_only:
        probe_pdf_renderer()  # a missing system library is said now, not after the computation
    design = design_from_args(args)
    if args.out is not None:
        check_target(args.out)
    t0 = time.perf_counter()
    data = collect_report(design, runs=args.runs, seed=args.seed, campaign=campaign)
    out = write_report(design, args.out, data=data, pdf=not args.html_only)
    missing = [k for k, v in data.sections().items() if not available(v)]
    note = f"; not available: {', '.join(missing)}" if missing else ""
    files = f"{out / 'report.html'}" + ("" if args.html_only else f" and {out / 'report.pdf'}")
    verdict = data.verification.status_text if available(data.verification) else "not verified"
    print(f"{design.name}: wrote {files} in {time.perf_counter() - t0:.1f} s; verification "
          f"{verdict}{note}")
    return 0
