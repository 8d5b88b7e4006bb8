"""``fpcontrol check``: the CI gate over one or more designs.

For each design: stability and margins of the linear loop, the nominal nonlinear run and
(when declared) the Monte Carlo pass rate, against its ``[requirements]``. Prints a table
per design and writes JUnit XML (one testcase per design × requirement) to ``--junit``
(default ``reports/check-junit.xml``). Exit 0 when everything passes, 1 when a requirement
fails, 2 when a design cannot be read or verified (bad input; the other designs are still
checked and the file records the error).
"""

from __future__ import annotations

import sys

from ..errors import FPControlError
from ._common import add_design_argument

NAME = "check"
HELP = ("CI gate: margins and requirements of every design given, a table each, JUnit XML; "
        "exit 0 all pass, 1 a requirement failed, 2 bad input.")

DEFAULT_JUNIT = "reports/check-junit.xml"


def add_arguments(p):
    add_design_argument(p, many=True)
    p.add_argument("--junit", metavar="FILE", default=DEFAULT_JUNIT,
                   help=f"JUnit XML to write (default {DEFAULT_JUNIT})")
    p.add_argument("--runs", type=int, default=None, metavar="N",
                   help="Monte Carlo runs per design (default: [uncertainty] runs)")
    p.add_argument("--seed", type=int, default=None, metavar="S", help="Monte Carlo seed")
    p.add_argument("--no-monte-carlo", action="store_true",
                   help="skip the Monte Carlo (min_pass_rate_pct is then not checked)")


def run(args) -> int:
    import xml.etree.ElementTree as ET

    from ..design import load_design
    from ..verify.gate import error_junit, format_table, verify_design, write_junit
    from .verify import check_counts

    check_counts(args)
    verdicts, errors = [], []
    for path in args.designs:
        try:
            design = load_design(path)
            v = verify_design(design, runs=args.runs, seed=args.seed, monte_carlo=not args.no_monte_carlo)
        except FPControlError as e:
            print(f"fpcontrol check: error: {e}", file=sys.stderr)
            errors.append((path, str(e)))
            continue
        verdicts.append(v)
        print(format_table(v))
        print()
    out = write_junit(verdicts, args.junit)
    if errors:  # append the bad designs as errored testcases
        tree = ET.parse(out)
        root = tree.getroot()
        for path, msg in errors:
            tmp = error_junit(out.with_name(out.name + ".err"), path, msg)
            root.extend(ET.parse(tmp).getroot())
            tmp.unlink()
        root.set("errors", str(len(errors)))
        tree.write(out, encoding="utf-8", xml_declaration=True)
    n_fail = sum(not v.passed for v in verdicts)
    print(f"fpcontrol check: {len(verdicts) - n_fail} passed, {n_fail} failed, {len(errors)} bad input; "
          f"wrote {out}")
    if errors:
        return 2
    return 1 if n_fail else 0
