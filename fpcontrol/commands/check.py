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
    p.add_argument("--exported", metavar="DIR", default=None,
                   help="gate the design on its exported C controller (fpcontrol export --c DIR): the "
                        "[requirements] controller's library is compiled and flown instead of Python's")
    p.add_argument("--c-precision", choices=("double", "float"), default="double",
                   help="with --exported: the library's precision (float: -DFPCONTROL_FLOAT=float)")


def run(args) -> int:
    from ..verify.gate import check_designs, format_table, write_junit
    from .verify import check_counts

    check_counts(args)
    if args.exported is not None:
        from .export import check_exported

        return check_exported(args)

    def show(verdict):
        print(format_table(verdict))
        print()

    def bad(path, message):
        print(f"fpcontrol check: error: {message}", file=sys.stderr)

    gate = check_designs(args.designs, runs=args.runs, seed=args.seed,
                         monte_carlo=not args.no_monte_carlo, on_verdict=show, on_error=bad)
    out = write_junit(gate.verdicts, args.junit, errors=gate.errors)
    n_fail = sum(not v.passed for v in gate.verdicts)
    print(f"fpcontrol check: {len(gate.verdicts) - n_fail} passed, {n_fail} failed, "
          f"{len(gate.errors)} bad input; wrote {out}")
    return gate.exit_code
