"""``fpcontrol sweep``: a design key (or several) over a range; a table and plots per point.

Each point of the grid is evaluated as a campaign item (equilibrium, stiffness, modes,
validity envelope, LQR synthesis, margins, optionally a Monte Carlo); the table goes to
``sweep.csv`` and ``sweep.parquet`` (one row per point, units in the column names; an
invalid point is a row with ``valid = False`` and its reason) and the plots to
``sweep_<key>.png`` in ``--out`` (default ``reports/<design name>-sweep/``).
"""

from __future__ import annotations

import sys
from pathlib import Path

from ._campaign import add_campaign_arguments, campaign_options

NAME = "sweep"
HELP = ("Design sweep / trade study: vary numeric design keys (KEY=START:STOP:N by TOML path) and "
        "tabulate the equilibrium, stiffness, modal frequencies, validity envelope, LQR margins "
        "(and a Monte Carlo with --runs) per point, with plots.")


def add_arguments(p):
    p.add_argument("design", metavar="DESIGN", help="design file (TOML)")
    p.add_argument("--param", action="append", default=[], metavar="KEY=START:STOP:N", required=True,
                   help="swept key by its TOML path, e.g. field_cooling.position_m[2]=0.005:0.02:16 or "
                        "magnets[0].moment_Am2=0.6:1.0:5 (file units); repeat for a grid")
    p.add_argument("--runs", type=int, default=0, metavar="N",
                   help="Monte Carlo runs per point (default 0: none)")
    p.add_argument("--seed", type=int, default=None, metavar="S", help="Monte Carlo seed")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output directory (default reports/<design name>-sweep/)")
    add_campaign_arguments(p, what="sweep points")


def run(args) -> int:
    import csv
    import math
    import os

    import pyarrow.parquet as pq

    from .._files import staged_directory
    from ..errors import CampaignError
    from ..report.sweep import plot_name, plot_sweep
    from ..verify.sweep import run_sweep

    opts = campaign_options(args)
    res, params = run_sweep(args.design, args.param, runs=args.runs, seed=args.seed, options=opts)
    cols = {k: res.column(k).tolist() for k in res.table.column_names}
    stem = Path(args.design).stem
    out = Path(args.out) if args.out else Path("reports") / f"{stem}-sweep"
    names = ["sweep.csv", "sweep.parquet"] + [plot_name(q.key) for q in params]
    with staged_directory(out, names, CampaignError) as tmp:
        pq.write_table(res.table, os.fspath(tmp / "sweep.parquet"))
        with open(tmp / "sweep.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(list(cols))
            for i in range(res.table.num_rows):
                w.writerow(["" if isinstance(v, float) and math.isnan(v) else v
                            for v in (cols[k][i] for k in cols)])
        plot_sweep(cols, params, tmp)
    n_bad = sum(not v for v in cols["valid"])
    print(f"{res.stats.summary()}")
    for i in range(res.table.num_rows):
        if not cols["valid"][i]:
            print(f"  point {cols['point'][i]} ({', '.join(f'{q.key}={cols[q.key][i]:g}' for q in params)}): "
                  f"invalid: {cols['reason'][i]}", file=sys.stderr)
    print(f"{stem}: {res.table.num_rows} point(s), {n_bad} invalid; wrote {out / 'sweep.csv'}, "
          f"{out / 'sweep.parquet'} and {len(params)} plot(s) in {out}")
    return 0
