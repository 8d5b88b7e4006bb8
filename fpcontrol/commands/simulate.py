"""``fpcontrol simulate``: free response of the nonlinear image model to a CSV file."""

from __future__ import annotations

import sys

import numpy as np

from .._files import check_output_path
from .._limits import (
    MAX_CSV_ROWS,
    MAX_DURATION_S,
    MAX_OFFSET_MM,
    MAX_ROTATION_DEG,
    MAX_SAMPLE_TIME_S,
    MIN_SAMPLE_TIME_S,
)
from ..errors import DesignError, OutputError
from ..plant.rotations import compose_rotation_vector
from ..plant.simulation import simulate, write_csv
from ._common import add_design_argument, design_from_args

NAME = "simulate"
HELP = (f"Free response of the nonlinear image model, written as CSV (time and the 13 states, or "
        f"the chaser's and the target's 26 for a free target, units in the header). Limits: "
        f"--duration <= {MAX_DURATION_S:g} s, --sample-time in [{MIN_SAMPLE_TIME_S:g}, "
        f"{MAX_SAMPLE_TIME_S:g}] s, offsets within {MAX_OFFSET_MM:g} mm and rotations within "
        f"{MAX_ROTATION_DEG:g} deg per axis, at most {MAX_CSV_ROWS} rows unless --allow-large.")

#: Bytes per CSV row (time and 13 states at 17 significant digits) and in memory (14 float64);
#: a free target's 26 states double both.
_CSV_ROW_BYTES, _MEMORY_ROW_BYTES = 14 * 24, 14 * 8


def add_arguments(p):
    add_design_argument(p)
    p.add_argument("--duration", type=float, required=True, metavar="S",
                   help=f"simulated time, s (at most {MAX_DURATION_S:g})")
    p.add_argument("--initial-offset", "--initial-offset-mm", dest="offset", type=float, nargs=3,
                   default=(0.0, 0.0, 0.0), metavar=("X_MM", "Y_MM", "Z_MM"),
                   help="offset of the centre of mass from the design's initial position, mm "
                        "(for a free target: of the chaser relative to the target, target frame)")
    p.add_argument("--initial-rotation", "--initial-rotation-deg", dest="rotation", type=float,
                   nargs=3, default=(0.0, 0.0, 0.0), metavar=("RX_DEG", "RY_DEG", "RZ_DEG"),
                   help="rotation vector applied in the body frame to the initial attitude, deg")
    p.add_argument("--sample-time", type=float, default=1e-3, metavar="S",
                   help=f"output sample spacing, s (default 0.001, in [{MIN_SAMPLE_TIME_S:g}, "
                        f"{MAX_SAMPLE_TIME_S:g}])")
    p.add_argument("--out", required=True, metavar="FILE.csv",
                   help="CSV file to write (replaced only when the run succeeds)")
    p.add_argument("--allow-large", action="store_true",
                   help=f"write more than {MAX_CSV_ROWS} rows (duration / sample time): about "
                        f"{MAX_CSV_ROWS * _MEMORY_ROW_BYTES / 1e9:.1f} GB in memory and "
                        f"{MAX_CSV_ROWS * _CSV_ROW_BYTES / 1e9:.1f} GB on disk at the limit")


def check_arguments(args) -> int:
    """Refuse out-of-range numbers up front (one line each); the number of CSV rows.

    Parameters
    ----------
    args : argparse.Namespace
        ``duration``, ``sample_time``, ``offset``, ``rotation``, ``out``, ``allow_large``.
    """
    for label, values in (("--initial-offset", args.offset), ("--initial-rotation", args.rotation),
                          ("--duration", [args.duration]), ("--sample-time", [args.sample_time])):
        if not np.all(np.isfinite(values)):
            raise DesignError(f"{label} = {list(values)} must be finite")
    if not 0 < args.duration <= MAX_DURATION_S:
        raise DesignError(f"--duration = {args.duration:g} must be > 0 and <= {MAX_DURATION_S:g} s")
    if not MIN_SAMPLE_TIME_S <= args.sample_time <= MAX_SAMPLE_TIME_S:
        raise DesignError(f"--sample-time = {args.sample_time:g} must be in [{MIN_SAMPLE_TIME_S:g}, "
                          f"{MAX_SAMPLE_TIME_S:g}] s")
    if np.max(np.abs(args.offset)) > MAX_OFFSET_MM:
        raise DesignError(f"--initial-offset = {list(args.offset)} mm: each entry within "
                          f"±{MAX_OFFSET_MM:g} mm")
    if np.max(np.abs(args.rotation)) > MAX_ROTATION_DEG:
        raise DesignError(f"--initial-rotation = {list(args.rotation)} deg: each entry within "
                          f"±{MAX_ROTATION_DEG:g} deg")
    rows = int(args.duration / args.sample_time) + 2
    if rows > MAX_CSV_ROWS and not args.allow_large:
        raise DesignError(
            f"--duration {args.duration:g} s at --sample-time {args.sample_time:g} s is {rows:.3g} rows, "
            f"about {rows * _MEMORY_ROW_BYTES / 1e9:.2g} GB in memory and "
            f"{rows * _CSV_ROW_BYTES / 1e9:.2g} GB "
            f"of CSV: more than {MAX_CSV_ROWS} rows needs --allow-large (or a longer --sample-time)")
    check_output_path(args.out, OutputError)
    return rows


def run(args) -> int:
    check_arguments(args)
    design = design_from_args(args)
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
