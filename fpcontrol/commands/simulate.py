"""``fpcontrol simulate``: free response of the nonlinear image model to a CSV file."""

from __future__ import annotations

import sys

import numpy as np

from ..errors import DesignError
from ..plant.rotations import compose_rotation_vector
from ..plant.simulation import simulate, write_csv
from ._common import add_design_argument, design_from_args

NAME = "simulate"
HELP = ("Free response of the nonlinear image model, written as CSV (time and the 13 states, or "
        "the chaser's and the target's 26 for a free target, units in the header).")


def add_arguments(p):
    add_design_argument(p)
    p.add_argument("--duration", type=float, required=True, metavar="S", help="simulated time, s")
    p.add_argument("--initial-offset", "--initial-offset-mm", dest="offset", type=float, nargs=3,
                   default=(0.0, 0.0, 0.0), metavar=("X_MM", "Y_MM", "Z_MM"),
                   help="offset of the centre of mass from the design's initial position, mm "
                        "(for a free target: of the chaser relative to the target, target frame)")
    p.add_argument("--initial-rotation", "--initial-rotation-deg", dest="rotation", type=float,
                   nargs=3, default=(0.0, 0.0, 0.0), metavar=("RX_DEG", "RY_DEG", "RZ_DEG"),
                   help="rotation vector applied in the body frame to the initial attitude, deg")
    p.add_argument("--sample-time", type=float, default=1e-3, metavar="S",
                   help="output sample spacing, s (default 0.001)")
    p.add_argument("--out", required=True, metavar="FILE.csv", help="CSV file to write")


def run(args) -> int:
    design = design_from_args(args)
    for label, values in (("--initial-offset", args.offset), ("--initial-rotation", args.rotation),
                          ("--duration", [args.duration]), ("--sample-time", [args.sample_time])):
        if not np.all(np.isfinite(values)):
            raise DesignError(f"{label} = {list(values)} must be finite")
    if args.duration <= 0:
        raise DesignError(f"--duration = {args.duration} must be > 0 s")
    model = design.model
    x0 = design.initial_state.copy()
    if design.free_target:
        # the offset and the rotation move the chaser relative to the target
        rel = model.relative_states(x0)
        rel[:3] += np.asarray(args.offset) * 1e-3
        rel[6:10] = compose_rotation_vector(rel[6:10], np.deg2rad(args.rotation))
        x0 = model.absolute_states(rel, x0[13:])
        gaps = model.gaps(x0)
    else:
        x0[:3] += np.asarray(args.offset) * 1e-3
        x0[6:10] = compose_rotation_vector(x0[6:10], np.deg2rad(args.rotation))
        gaps = design.interface.gaps(x0[:3], x0[6:10])
    if gaps.min() <= 0:
        raise DesignError(
            f"--initial-offset {list(args.offset)} mm puts a magnet {gaps.min() * 1e3:.3g} mm from a "
            "superconductor surface: it must stay in front of it"
        )
    traj = simulate(model, x0, args.duration, sample_time=args.sample_time)
    path = write_csv(traj, args.out)
    bodies = " (chaser and target, inertial)" if design.free_target else ""
    print(f"{design.name}: {traj.message}; wrote {len(traj.t)} rows of {traj.x.shape[1]} states"
          f"{bodies} to {path} (DOP853, rtol {traj.rtol:g}, atol {traj.atol:g})")
    if not traj.ok:
        print(f"{design.name}: warning: run ended early: {traj.status}", file=sys.stderr)
    return 0
