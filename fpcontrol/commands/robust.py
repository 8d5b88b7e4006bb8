"""``fpcontrol robust``: worst-case margins of the fixed nominal controller over ``[uncertainty]``.

Every sample of the box (its vertices when it has at most 10 parameters, else a Latin
hypercube; then a local refinement from the worst samples) re-derives the equilibrium and
the linear plant, and the margins of the *fixed* nominal controller are computed on it. The
worst disk, gain and phase margins are printed with the parameters that produce them; with
``--out DIR``, ``robust.json`` (the search and the worst points) and ``robust.csv`` (one row
per sample, parameters in their units) are written there. Exit 1 when a declared
``min_worst_case_*`` requirement fails.

A free target (``[target]``) is searched the same way: every sample re-derives the two
bodies (the perturbed interface in the target's frame and the target's own mass and
principal inertias, with the chaser's half-widths), their equilibrium and the 12-state
relative plant the controllers see.
"""

from __future__ import annotations

from pathlib import Path

from ._campaign import add_campaign_arguments, campaign_options
from ._common import add_design_argument, design_from_args

NAME = "robust"
HELP = ("Worst-case loop-at-a-time and disk margins of the fixed nominal controller over the "
        "[uncertainty] box (equilibrium and linear plant re-derived per sample), with the parameter "
        "combination of each worst case; exit 1 when a min_worst_case_* requirement fails.")


def add_arguments(p):
    add_design_argument(p)
    p.add_argument("--controller", default=None, metavar="NAME",
                   help="controller (default: the [requirements] controller, else dlqr)")
    p.add_argument("--samples", type=int, default=None, metavar="N",
                   help="Latin-hypercube samples instead of the default search (vertices of a box of "
                        "<= 10 parameters, else 256 samples)")
    p.add_argument("--refine", type=int, default=None, metavar="K",
                   help="local refinements from the K worst samples of each margin (default 2; 0: none)")
    p.add_argument("--seed", type=int, default=None, metavar="S",
                   help="Latin-hypercube seed (default [uncertainty] seed)")
    p.add_argument("--out", metavar="DIR", default=None, help="also write robust.json and robust.csv here")
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")
    add_campaign_arguments(p, what="perturbed plants")


def worst_case_text(wc, thresholds=None) -> str:
    """The worst-case table (and the declared requirements), as printed.

    Parameters
    ----------
    wc : WorstCaseMargins
    thresholds : dict, optional
        Declared ``min_worst_case_*`` requirements.
    """
    from ..verify.robust import METRICS

    th = thresholds or {}
    nom = wc.nominal
    lines = [f"{wc.design}: worst-case margins of {wc.controller} ({wc.delay_samples} sample(s) of delay) "
             "over "
             f"{wc.plants} perturbed plants: {wc.method}; {wc.invalid} sample(s) without an equilibrium"]
    for metric, (_, key) in METRICS.items():
        wp = wc.worst[metric]
        unit = {"disk_margin": "", "gain_margin_db": " dB", "phase_margin_deg": " deg"}[metric]
        nominal = getattr(nom, metric) if nom is not None else float("nan")
        verdict = ""
        if key in th:
            verdict = f"  [{'pass' if wp.value >= th[key] else 'FAIL'}: {key} = {th[key]:g}{unit}]"
        lines.append(f"  {metric}: worst {wp.value:.4g}{unit} (nominal {nominal:.4g}{unit}), {wp.found_by}"
                     f"{verdict}")
        vals = ", ".join(f"{p.name} {v:+.4g} {p.unit}" for p, v in zip(wc.parameters, wp.values.values(),
                                                                       strict=True))
        lines.append(f"    at {vals or 'the nominal'}")
        lines.append(f"    {wp.detail}")
    return "\n".join(lines)


def run(args) -> int:
    import csv
    import json

    from .._files import staged_directory
    from ..controllers.synthesis import synthesize
    from ..errors import DesignError, ReportError
    from ..verify.gate import requirements_of
    from ..verify.robust import worst_case_margins

    opts = campaign_options(args)
    for name in ("samples", "refine", "seed"):
        v = getattr(args, name)
        if v is not None and v < (1 if name == "samples" else 0):
            raise DesignError(f"--{name} = {v} must be >= {1 if name == 'samples' else 0}")
    design = design_from_args(args)
    req = requirements_of(design)
    name = args.controller or req.controller
    cs = synthesize(design, mpc=name == "mpc", nmpc=name == "nmpc")
    if name not in cs:
        raise DesignError(f"--controller {name!r}: the design synthesizes {', '.join(cs.names)}")
    kw = {} if args.refine is None else {"refine_starts": args.refine}
    wc = worst_case_margins(design, cs[name], controller_name=name, plant=cs.plant,
                            delay_samples=req.delay_samples, samples=args.samples, seed=args.seed,
                            campaign=opts, **kw)
    results = wc.requirement_results(req) if design.requirements is not None else []
    if args.json:
        print(json.dumps({**wc.to_dict(), "requirements": [r.to_dict() for r in results]}, indent=1))
    else:
        print(worst_case_text(wc, req.robust))
    if args.out:
        out = Path(args.out)
        with staged_directory(out, ["robust.json", "robust.csv"], ReportError) as tmp:
            (tmp / "robust.json").write_text(json.dumps({**wc.to_dict(), "requirements": [
                r.to_dict() for r in results]}, indent=1), encoding="utf-8")
            from ..verify.robust import parameter_values

            cols = [c for c in wc.table.column_names if c != "u"]
            data = {c: wc.column(c) for c in cols}
            pts = wc.points
            with open(tmp / "robust.csv", "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(["sample"] + [f"{p.name}_{p.unit.replace('%', 'pct')}" for p in wc.parameters]
                           + cols)
                for i in range(wc.table.num_rows):
                    vals = list(parameter_values(wc.parameters, pts[i]).values())
                    w.writerow([i] + vals + [data[c][i] for c in cols])
        if not args.json:
            print(f"wrote {out / 'robust.json'} and {out / 'robust.csv'}")
    return 1 if any(not r.passed for r in results) else 0
