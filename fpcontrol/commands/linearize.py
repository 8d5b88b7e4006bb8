"""``fpcontrol linearize``: the linear plant about a design's equilibrium."""

from __future__ import annotations

import json

import numpy as np

from ..errors import DesignError
from ..plant.linearization import CONVENTIONS, METHODS, linearize
from ..plant.relative_plant import FRAMES
from ._common import add_design_argument, design_from_args

NAME = "linearize"
HELP = ("Linear plant about the design's equilibrium: A, B, C, D with state/input names, "
        "the equilibrium and the eigenvalues.")


def add_arguments(p):
    add_design_argument(p)
    p.add_argument("--json", action="store_true", help="print machine-readable JSON")
    p.add_argument("--convention", choices=CONVENTIONS, default="physical",
                   help="attitude convention: 'physical' (default, 12 states, body rotation "
                        "vector) or 'zhu2018' (the paper authors' 13-state convention that "
                        "reproduces their Table II; one magnet only)")
    p.add_argument("--method", choices=METHODS, default="closed_form",
                   help="how the Jacobians are computed (default closed_form)")
    p.add_argument("--frame", choices=FRAMES, default=None,
                   help="free target only: the 12-state plant of the chaser relative to the target "
                        "(default 'relative') or both bodies' 24 states ('absolute')")


def _matrix(name, M, rows, cols) -> list[str]:
    M = np.asarray(M)
    w = 12
    out = [f"{name} ({M.shape[0]}x{M.shape[1]}):"]
    if M.shape[1] == 0:
        return out + ["  (no columns)"]
    out.append(" " * 10 + "".join(f"{c:>{w}}" for c in cols))
    for r, row in zip(rows, M, strict=True):
        out.append(f"{r:>10}" + "".join(f"{v:>{w}.4g}" for v in row))
    return out


def run(args) -> int:
    design = design_from_args(args)
    if args.frame is not None and not design.free_target:
        raise DesignError(f"{design.source or design.name}: --frame {args.frame} needs a free [target]; "
                          "this design's superconductors are fixed (its plant is 'inertial')")
    plant = linearize(design, convention=args.convention, method=args.method, frame=args.frame)
    if args.json:
        out = {"design": design.name, **plant.to_dict()}
        print(json.dumps(out, indent=1))
        return 0
    eq = plant.equilibrium
    where = {"inertial": "", "relative": " (chaser relative to the free target, target frame)",
             "absolute": " (chaser and free target, inertial)"}[plant.frame]
    lines = [
        f"{design.name}: linear plant, frame {plant.frame!r}{where}, convention "
        f"{plant.convention!r}, Jacobians {plant.method}",
        f"equilibrium position_m = {np.array2string(eq.position, precision=9)}  "
        f"(sag from field cooling {np.array2string(eq.displacement_m * 1e3, precision=6)} mm)",
        f"equilibrium quaternion_xyzw = {np.array2string(eq.quaternion, precision=9)}",
        f"residual: force {np.abs(eq.force_residual_N).max():.3g} N, torque "
        f"{np.abs(eq.torque_residual_Nm).max():.3g} N*m after {eq.iterations} Newton "
        "iteration(s)",
        *([] if plant.two_body_equilibrium is None else [
            "both at rest: chaser at "
            f"{np.array2string(plant.two_body_equilibrium.state[0:3], precision=9)} m, target at "
            f"{np.array2string(plant.two_body_equilibrium.state[13:16], precision=9)} m (inertial"
            "; the equilibrium above is the chaser relative to the target, target frame)"]),
        "states: " + ", ".join(f"{s} [{u}]" for s, u in zip(plant.states, plant.state_units,
                                                             strict=True)),
        "inputs: " + (", ".join(plant.inputs) or "(none)"),
        "",
    ]
    lines += _matrix("A", plant.A, plant.states, plant.states) + [""]
    lines += _matrix("B", plant.B, plant.states, plant.inputs) + [""]
    lines += _matrix("C", plant.C, plant.outputs, plant.states) + [""]
    lines += _matrix("D", plant.D, plant.outputs, plant.inputs) + [""]
    ev = plant.eigenvalues
    ev = ev[np.lexsort((ev.real, -np.abs(ev.imag)))]
    lines.append("eigenvalues (1/s):")
    lines += [f"  {z.real:+.6g} {z.imag:+.6f}j   |lambda| = {abs(z):.4f} rad/s" for z in ev]
    if plant.discrete is not None:
        lines.append(f"discrete model: zero-order hold at {plant.sample_time:g} s")
    print("\n".join(lines))
    return 0
