"""``fpcontrol verify``: fly a design's controller against the nonlinear model and check it."""

from __future__ import annotations

from .._format import fmt, unit_text
from .._json import dumps
from .._limits import MAX_RUNS
from ..errors import DesignError
from ._campaign import add_campaign_arguments, campaign_options
from ._common import add_design_argument, design_from_args

NAME = "verify"
HELP = ("Closed-loop verification of one design on the nonlinear image model: margins, the "
        "nominal run, Monte Carlo ([uncertainty]), the [control.maneuver], the capture [[sequence]] "
        "and the [requirements]; "
        "exit 1 on a failure or when nothing is judged (unless --allow-empty).")


def add_arguments(p):
    add_design_argument(p)
    p.add_argument("--runs", type=int, default=None, metavar="N",
                   help="Monte Carlo runs (default: [uncertainty] runs; 0 skips the Monte Carlo; at "
                        f"most {MAX_RUNS})")
    p.add_argument("--seed", type=int, default=None, metavar="S",
                   help="Monte Carlo seed (default: [uncertainty] seed); same seed, same runs")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")
    p.add_argument("--junit", metavar="FILE", default=None, help="also write JUnit XML here")
    p.add_argument("--no-maneuver", action="store_true",
                   help="do not fly the design's [control.maneuver] or its capture [[sequence]] "
                        "(they are then not judged)")
    p.add_argument("--allow-empty", action="store_true",
                   help="exit 0 when the design declares no requirements (not judged)")
    add_campaign_arguments(p)


def check_counts(args, *, minimum_runs: int = 0) -> None:
    """Refuse ``--runs`` and ``--seed`` outside their stated ranges, and an unwritable
    ``--junit`` file, before anything is computed.

    Parameters
    ----------
    args : argparse.Namespace
    minimum_runs : int
        Smallest ``--runs`` (0 skips the Monte Carlo where a command allows it).
    """
    from .._checks import show
    from .._files import check_output_path
    from .._limits import MAX_RUNS, MAX_SEED
    from ..errors import OutputError

    if args.runs is not None and not minimum_runs <= args.runs <= MAX_RUNS:
        raise DesignError(f"--runs = {show(args.runs)} must be in [{minimum_runs}, {MAX_RUNS}]"
                          + (" (0 skips the Monte Carlo)" if minimum_runs == 0 else ""))
    if args.seed is not None and not 0 <= args.seed <= MAX_SEED:
        raise DesignError(f"--seed = {show(args.seed)} must be in [0, {MAX_SEED}]")
    junit = getattr(args, "junit", None)
    if junit:
        check_output_path(junit, OutputError)


def monte_carlo_text(mc) -> str:
    lines = [f"Monte Carlo: {mc.runs} runs, seed {mc.seed}, {mc.integrator}, {fmt(mc.wall_time_s, 3)} s: "
             f"pass rate {fmt(mc.pass_rate_pct)} %, {mc.lost_pinning} run(s) lost pinning"]
    if mc.campaign is not None:
        lines.append("  " + mc.campaign.summary() + (f"; store {mc.store}" if mc.store else ""))
    head = ("requirement", "pass %", "worst", "p5", "p50", "p95", "threshold", "unit", "worst run")
    rows = [head]
    for k, v in mc.per_requirement.items():
        if k == "pinning":
            rows.append((k, fmt(v["pass_rate_pct"]), "", "", "", "", "", "", str(v["worst_run"])))
            continue
        rows.append((k, fmt(v["pass_rate_pct"]), fmt(v["worst"]), fmt(v["p5"]), fmt(v["p50"]),
                     fmt(v["p95"]), fmt(v["threshold"]), unit_text(v["unit"]), str(v["worst_run"])))
    w = [max(len(r[i]) for r in rows) for i in range(len(head))]
    for r in rows:
        lines.append(("  " + "  ".join(c.ljust(x) for c, x in zip(r, w, strict=True))).rstrip())
    return "\n".join(lines)


def envelope_text(verdict) -> str:
    """Largest excursions as fractions of the linear model's 5 % validity bound, per axis."""
    from ..verify.metrics import EXCURSION_AXES

    def axes(f):
        return ", ".join(f"{a} {fmt(x, 3)}" for a, x in zip(EXCURSION_AXES, f, strict=True))

    lines = []
    f = verdict.envelope_fractions()
    if f is not None and verdict.linear_controller():
        flag = "  OUTSIDE the linear model's validity" if f.max() > 1.0 else ""
        lines.append(f"envelope (excursion / 5 % bound), nominal run: {axes(f)}{flag}")
    mc = verdict.monte_carlo_envelope()
    if mc is not None and verdict.linear_controller():
        worst, outside = mc
        lines.append(f"envelope, Monte Carlo worst: {axes(worst)}; {outside} of {verdict.monte_carlo.runs} "
                     "run(s) outside it")
    if verdict.maneuver is not None and verdict.linear_controller(maneuver=True):
        fm = verdict.envelope_fractions(verdict.maneuver)
        flag = "  OUTSIDE the linear model's validity" if fm.max() > 1.0 else ""
        lines.append(f"envelope, manoeuvre: {axes(fm)}{flag}")
    return "\n".join(lines)


def run(args) -> int:
    from ..verify.gate import NOT_JUDGED, format_table, verify_design, write_junit

    check_counts(args)
    campaign = campaign_options(args)
    design = design_from_args(args)
    runs = args.runs
    verdict = verify_design(design, runs=runs, seed=args.seed, monte_carlo=runs != 0,
                            maneuver=not args.no_maneuver, campaign=campaign)
    if args.junit:
        write_junit([verdict], args.junit, allow_empty=args.allow_empty)
    if args.json:
        print(dumps(verdict.to_dict(), indent=1))
    else:
        print(format_table(verdict))
        nom = verdict.nominal
        print(f"nominal run: {nom.message}; {nom.integrator}; linear prediction within "
              f"{fmt(nom.linear_error() * 1e3, 3)} mm of the nonlinear run")
        env = envelope_text(verdict)
        if env:
            print(env)
        if verdict.monte_carlo is not None:
            print(monte_carlo_text(verdict.monte_carlo))
        if verdict.maneuver is not None:
            man, m = verdict.maneuver, verdict.maneuver.metrics
            print(f"manoeuvre ({verdict.maneuver_controller}): {man.message}; min gap "
                  f"{fmt(m.min_gap_mm)} mm, overshoot {fmt(m.overshoot_pct, 3)} %, time to the band "
                  f"{fmt(m.settling_time_s, 3)} s, final position error "
                  f"{fmt(m.steady_state_error_mm, 3)} mm, "
                  f"saturated {fmt(m.saturated_pct, 3)} % of samples, peak command "
                  f"{fmt(m.max_effort_pct, 3)} % of the limits")
        if verdict.capture is not None:
            cr = verdict.capture
            phases = ", ".join(f"{p.name} {fmt(p.t_start, 4)}-{fmt(p.t_end, 4)} s ({p.ended})"
                               for p in cr.records)
            print(f"capture sequence: {cr.outcome} ({cr.message}); phases: {phases}")
            mc = verdict.capture_monte_carlo
            if mc is not None:
                modes = ", ".join(f"{k} {v}" for k, v in mc.failure_modes.items()) or "none"
                print(f"capture Monte Carlo: {mc.captured}/{mc.runs} captured, probability "
                      f"{fmt(100 * mc.probability, 4)} % (Wilson 95 % [{fmt(100 * mc.wilson_low, 4)}, "
                      f"{fmt(100 * mc.wilson_high, 4)}] %); failure modes: {modes}; runs flown "
                      f"{mc.method}{', plants perturbed per [uncertainty]' if mc.plant_perturbed else ''}")
        if args.junit:
            print(f"wrote {args.junit}")
    if verdict.status == NOT_JUDGED and args.allow_empty:
        return 0
    return 0 if verdict.passed else 1
