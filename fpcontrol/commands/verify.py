"""``fpcontrol verify``: fly a design's controller against the nonlinear model and check it."""

from __future__ import annotations

import json

from ..errors import DesignError
from ._campaign import add_campaign_arguments, campaign_options
from ._common import add_design_argument, design_from_args

NAME = "verify"
HELP = ("Closed-loop verification of one design on the nonlinear image model: margins, the "
        "nominal run, Monte Carlo ([uncertainty]) and the [requirements]; exit 1 on a failure.")


def add_arguments(p):
    add_design_argument(p)
    p.add_argument("--runs", type=int, default=None, metavar="N",
                   help="Monte Carlo runs (default: [uncertainty] runs; 0 skips the Monte Carlo)")
    p.add_argument("--seed", type=int, default=None, metavar="S",
                   help="Monte Carlo seed (default: [uncertainty] seed); same seed, same runs")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")
    p.add_argument("--junit", metavar="FILE", default=None, help="also write JUnit XML here")
    p.add_argument("--maneuver", action="store_true",
                   help="also fly the design's [control.maneuver] on the nonlinear model and report it")
    add_campaign_arguments(p)


def check_counts(args) -> None:
    if args.runs is not None and args.runs < 0:
        raise DesignError(f"--runs = {args.runs} must be >= 0")
    if args.seed is not None and args.seed < 0:
        raise DesignError(f"--seed = {args.seed} must be >= 0")


def monte_carlo_text(mc) -> str:
    lines = [f"Monte Carlo: {mc.runs} runs, seed {mc.seed}, {mc.integrator}, {mc.wall_time_s:.2f} s: "
             f"pass rate {mc.pass_rate_pct:.4g} %, {mc.lost_pinning} run(s) lost pinning"]
    if mc.campaign is not None:
        lines.append("  " + mc.campaign.summary() + (f"; store {mc.store}" if mc.store else ""))
    head = ("requirement", "pass %", "worst", "p5", "p50", "p95", "threshold", "unit", "worst run")
    rows = [head]
    for k, v in mc.per_requirement.items():
        if k == "pinning":
            rows.append((k, f"{v['pass_rate_pct']:.4g}", "", "", "", "", "", "", str(v["worst_run"])))
            continue
        rows.append((k, f"{v['pass_rate_pct']:.4g}", f"{v['worst']:.4g}", f"{v['p5']:.4g}",
                     f"{v['p50']:.4g}", f"{v['p95']:.4g}", f"{v['threshold']:.4g}", v["unit"],
                     str(v["worst_run"])))
    w = [max(len(r[i]) for r in rows) for i in range(len(head))]
    for r in rows:
        lines.append("  " + "  ".join(c.ljust(x) for c, x in zip(r, w, strict=True)))
    return "\n".join(lines)


def run(args) -> int:
    from ..verify.gate import format_table, verify_design, write_junit

    check_counts(args)
    campaign = campaign_options(args)
    design = design_from_args(args)
    runs = args.runs
    if args.maneuver and design.control.maneuver is None:
        raise DesignError(f"{design.source or design.name}: --maneuver needs a [control.maneuver] table")
    verdict = verify_design(design, runs=runs, seed=args.seed, monte_carlo=runs != 0,
                            maneuver=args.maneuver, campaign=campaign)
    if args.junit:
        write_junit([verdict], args.junit)
    if args.json:
        print(json.dumps(verdict.to_dict(), indent=1))
    else:
        print(format_table(verdict))
        nom = verdict.nominal
        print(f"nominal run: {nom.message}; {nom.integrator}; linear prediction within "
              f"{nom.linear_error() * 1e3:.3g} mm of the nonlinear run")
        if verdict.monte_carlo is not None:
            print(monte_carlo_text(verdict.monte_carlo))
        if verdict.maneuver is not None:
            man, m = verdict.maneuver, verdict.maneuver.metrics
            print(f"manoeuvre ({verdict.maneuver_controller}): {man.message}; min gap "
                  f"{m.min_gap_mm:.4g} mm, final position error {m.steady_state_error_mm:.3g} mm, "
                  f"overshoot {m.overshoot_pct:.3g} %, peak effort {m.max_effort_pct:.3g} % of the limits")
        if args.junit:
            print(f"wrote {args.junit}")
    return 0 if verdict.passed else 1
