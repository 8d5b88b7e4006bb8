"""``fpcontrol modes``: modal table of the linear plant (the paper's Table II layout)."""

from __future__ import annotations

import json

from ..errors import DesignError
from ..plant.linearization import CONVENTIONS, linearize
from ..plant.modes import modal_analysis
from ..plant.relative_plant import FRAMES
from ._common import add_design_argument, design_from_args

NAME = "modes"
HELP = ("Modal analysis of the linear plant: eigenvalues, natural frequencies (rad/s, Hz), "
        "damping ratios and mode shapes named by their dominant states.")


def add_arguments(p):
    add_design_argument(p)
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")
    p.add_argument("--convention", choices=CONVENTIONS, default="physical",
                   help="attitude convention: 'physical' (default) or 'zhu2018' (the paper "
                        "authors' convention of Table II; one magnet only)")
    p.add_argument("--frame", choices=FRAMES, default=None,
                   help="free target only: modes of the relative plant (default) or of both "
                        "bodies' absolute plant")


def run(args) -> int:
    design = design_from_args(args)
    if args.frame is not None and not design.free_target:
        raise DesignError(f"{design.source or design.name}: --frame {args.frame} needs a free [target]")
    plant = linearize(design, convention=args.convention, frame=args.frame)
    ma = modal_analysis(plant)
    if args.json:
        print(json.dumps({"design": design.name,
                          "equilibrium": plant.equilibrium.to_dict(), **ma.to_dict()}, indent=1))
        return 0
    freqs = ", ".join(f"{f:.3f}" for f in ma.distinct_frequencies_rad_s())
    frame = "" if plant.frame == "inertial" else f", frame {plant.frame!r}"
    print(f"{design.name}: {len(ma.modes)} modes{frame}, convention {plant.convention!r}; distinct "
          f"natural frequencies {freqs} rad/s; {ma.n_rigid_body} rigid-body (zero) mode(s)")
    print(ma.table())
    return 0
