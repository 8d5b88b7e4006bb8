"""``fpcontrol check``: the CI gate over one or more designs.

For each design: stability, margins and damping of the linear loop, the nominal nonlinear
run, the Monte Carlo pass rate (when declared) and the ``[control.maneuver]`` run, against
its ``[requirements]`` and ``[requirements.maneuver]``. Prints a table per design and, with
``--junit FILE``, writes JUnit XML (one testcase per design × requirement). Exit 0 when
everything passes, 1 when a requirement fails or a design is not judged (no requirements
declared, or a flown manoeuvre without its own; ``--allow-empty`` lets those pass), 2 when
a design cannot be read or verified (bad input; the other designs are still checked and the
file records the error).
"""

from __future__ import annotations

import sys

from ._campaign import add_campaign_arguments, campaign_options
from ._common import add_design_argument

NAME = "check"
HELP = ("CI gate: margins and requirements of every design given, a table each, JUnit XML with "
        "--junit; exit 0 all pass, 1 a requirement failed or a design is not judged, 2 bad input.")


def add_arguments(p):
    add_design_argument(p, many=True)
    p.add_argument("--junit", metavar="FILE", default=None,
                   help="write JUnit XML (a testcase per design and requirement) to FILE")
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
    p.add_argument("--allow-empty", action="store_true",
                   help="let a design without requirements (not judged) pass instead of failing")
    add_campaign_arguments(p)


def run(args) -> int:
    from ..verify.gate import check_designs, format_table, write_junit
    from .verify import check_counts

    check_counts(args)
    campaign = campaign_options(args)
    if args.exported is not None:
        from .export import check_exported

        return check_exported(args, campaign=campaign)

    def show(verdict):
        print(format_table(verdict))
        print()

    def bad(path, message):
        print(f"fpcontrol check: error: {message}", file=sys.stderr)

    gate = check_designs(args.designs, runs=args.runs, seed=args.seed,
                         monte_carlo=not args.no_monte_carlo, on_verdict=show, on_error=bad,
                         allow_empty=args.allow_empty, campaign=campaign)
    wrote = ""
    if args.junit:
        out = write_junit(gate.verdicts, args.junit, errors=gate.errors, allow_empty=args.allow_empty)
        wrote = f"; wrote {out}"
    statuses = [v.status for v in gate.verdicts]
    n_pass, n_fail = statuses.count("PASS"), statuses.count("FAIL")
    n_empty = len(statuses) - n_pass - n_fail
    empty = ""
    if n_empty:
        why = "allowed" if args.allow_empty else "fails the gate; --allow-empty lets it pass"
        empty = f", {n_empty} not judged ({why})"
    print(f"fpcontrol check: {n_pass} passed, {n_fail} failed{empty}, {len(gate.errors)} bad input{wrote}")
    return gate.exit_code
