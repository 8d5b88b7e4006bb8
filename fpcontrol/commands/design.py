"""``fpcontrol design``: synthesize the design's controllers, write them, print the poles."""

from __future__ import annotations

import numpy as np

from ..controllers.export import export_controllers
from ..controllers.synthesis import synthesize
from ._common import add_design_argument, design_from_args

NAME = "design"
HELP = ("Synthesize the controllers a design declares (LQR/LQI continuous and discrete, MPC, "
        "NMPC), write them with their plant as JSON + npz to --out, and print the closed-loop "
        "poles of the linear loop.")


def add_arguments(p):
    add_design_argument(p)
    p.add_argument("--out", metavar="DIR", default=None,
                   help="directory to write controllers.json/.npz and plant.json/.npz into "
                        "(replaced atomically if it holds a previous export); nothing is "
                        "written without it")
    p.add_argument("--riccati", choices=("auto", "slycot", "scipy"), default="auto",
                   help="Riccati solver (default auto: python-control's default, scipy on a "
                        "warning)")
    p.add_argument("--no-mpc", action="store_true", help="skip the MPC and NMPC builders")


def _pole_lines(ctrl) -> list[str]:
    unit = "z" if ctrl.discrete else "s (1/s)"
    lines = [f"  {'pole ' + unit:>28}  {'wn_rad_s':>10}  {'f_Hz':>9}  {'damping':>8}"]
    for r in ctrl.pole_table():
        p = r["pole"]
        lines.append(f"  {p.real:+13.6g} {p.imag:+13.6g}j  {r['wn_rad_s']:10.4g}  "
                     f"{r['wn_rad_s'] / (2 * np.pi):9.4g}  {r['damping']:8.4f}")
    return lines


def run(args) -> int:
    design = design_from_args(args)
    method = None if args.riccati == "auto" else args.riccati
    cset = synthesize(design, method=method, mpc=not args.no_mpc, nmpc=not args.no_mpc)
    plant = cset.plant
    lines = [
        f"{design.name}: controllers on the linear plant about the equilibrium "
        f"(sample time {plant.sample_time:g} s; inputs {', '.join(plant.inputs)}; weights "
        f"{cset.weights.source})",
    ]
    if cset.weights.dropped:
        lines.append(f"dropped states (uncontrolled, zero gain): {', '.join(cset.weights.dropped)}")
    for name, ctrl in cset.controllers.items():
        if hasattr(ctrl, "pole_table"):
            kind = "discrete" if ctrl.discrete else "continuous"
            extra = f", integral action on {', '.join(ctrl.integrated)}" if ctrl.integrated else ""
            lines.append("")
            lines.append(f"{name}: {kind} {ctrl.kind.upper()}{extra}; Riccati residual "
                         f"{ctrl.riccati_residual:.2e} (relative, {ctrl.method}); closed-loop poles:")
            lines += _pole_lines(ctrl)
        else:
            lines.append("")
            describe = getattr(ctrl, "describe", None)
            if callable(describe):
                lines.append(f"{name}: {describe()}")
            else:
                parts = [type(ctrl).__name__]
                for attr, label in (("horizon", "horizon"), ("solver", "solver")):
                    v = getattr(ctrl, attr, None)
                    if v is None:
                        v = getattr(getattr(ctrl, "settings", None), attr, None)
                    if v is not None:
                        parts.append(f"{label} {v}")
                lines.append(f"{name}: {', '.join(parts)}")
    for note in cset.notes:
        lines.append(f"note: {note}")
    if args.out is not None:
        out = export_controllers(cset, args.out)
        lines.append("")
        lines.append(f"wrote {out}/controllers.json, controllers.npz, plant.json, plant.npz")
    print("\n".join(lines))
    return 0
