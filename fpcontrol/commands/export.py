"""``fpcontrol export``: a design's controllers out of the toolkit.

``--out DIR`` writes the loadable export (JSON + npz + .mat, :func:`~fpcontrol.load_controllers`
reads it back); ``--c DIR`` writes one C99 library per controller (``make -C DIR`` builds
them) and compiles each once with the system C compiler unless ``--no-build``. Exit 0 ok,
2 bad input (a controller the design does not declare, an unwritable directory), 3 a
missing C compiler or missing DAQP sources.
"""

from __future__ import annotations

import numpy as np

from ._common import add_design_argument, design_from_args

NAME = "export"
HELP = ("Export a design's controllers: --out DIR (JSON + npz + .mat, loadable with "
        "fpcontrol.load_controllers) and/or --c DIR (self-contained C99 libraries, one per controller, "
        "built by `make -C DIR`).")


def add_arguments(p):
    add_design_argument(p)
    p.add_argument("--out", metavar="DIR", default=None, help="write the loadable export here")
    p.add_argument("--c", metavar="DIR", default=None, dest="c_dir",
                   help="write the C libraries here (DIR/<controller>/, a Makefile, fpcontrol_c.json)")
    p.add_argument("--controller", metavar="NAME", action="append", default=None,
                   help="export only this controller (repeatable): lqr, dlqr, lqi, dlqi, mpc, nmpc")
    p.add_argument("--daqp-source", metavar="PATH", default=None,
                   help="DAQP sdist (.tar.gz) or source tree for the MPC/NMPC libraries "
                        "(default: the daqp sdist of the installed version in fpcontrol's source cache)")
    p.add_argument("--no-build", action="store_true",
                   help="do not compile the C libraries once after writing them")


def run(args) -> int:
    from ..controllers.export import compile_library, export_c, export_controllers
    from ..controllers.export.cbuild import find_compiler
    from ..controllers.synthesis import synthesize

    if args.out is None and args.c_dir is None:
        from ..errors import ExportError

        raise ExportError("give --out DIR (loadable export) and/or --c DIR (C libraries)")
    design = design_from_args(args)
    if args.c_dir is not None and not args.no_build:
        find_compiler()  # a missing compiler is an environment error before any work
    want = set(args.controller or ())
    cset = synthesize(design, mpc=not want or "mpc" in want, nmpc=not want or "nmpc" in want)
    lines = []
    if args.out is not None:
        out = export_controllers(cset, args.out)
        lines.append(f"wrote {out}/ (controllers.json, .npz, .mat, plant.json, .npz"
                     f"{', design.toml' if (out / 'design.toml').is_file() else ''})")
    if args.c_dir is not None:
        out = export_c(cset, args.c_dir, controllers=args.controller, daqp_source=args.daqp_source)
        import json

        doc = json.loads((out / "fpcontrol_c.json").read_text())
        for e in doc["controllers"]:
            built = ""
            if not args.no_build:
                compile_library(out / e["name"])
                built = ", compiled"
            arena = f", solver arena {e['arena_bytes']:,} B" if e["arena_bytes"] else ""
            lines.append(f"  {e['name']:6s} {e['kind']:5s} {e['solver']:12s} x[{e['n_x']}] -> u[{e['n_u']}]"
                         f"{arena}{built}")
        lines.insert(len(lines) - len(doc["controllers"]),
                     f"wrote {out}/: {len(doc['controllers'])} C99 librar"
                     f"{'y' if len(doc['controllers']) == 1 else 'ies'} (build: make -C {out})")
    print("\n".join(lines))
    return 0


# ---------------------------------------------------------------------------- check --exported
def exported_policy(ctrl, entry: dict):
    """The exported C controller as the closed loop and the margins see it.

    The loop flies the C library one step at a time. For an LQR/LQI library the margins
    take the linear law compiled into it (its gains and integrators, from the export's
    manifest); an MPC or NMPC library is linearized by differences of its own steps, as
    the Python one is.

    Parameters
    ----------
    ctrl : CController
    entry : dict
        The controller's entry of ``fpcontrol_c.json``.
    """
    from ..verify.closedloop import as_policy

    if entry["kind"] != "lqr":
        return ctrl
    policy = as_policy(ctrl, batched=False)
    policy.K = np.asarray(entry["K"], dtype=float)
    policy.K_i = np.asarray(entry["K_i"], dtype=float).reshape(policy.K.shape[0], -1)
    policy.integrated = tuple(entry["integrated"])
    policy.states = tuple(entry["states"])
    policy.feedforward = np.asarray(entry["feedforward"], dtype=float)
    return policy


def check_exported(args, campaign=None) -> int:
    """``fpcontrol check DESIGN --exported DIR``: the design's requirements on its C controller.

    Parameters
    ----------
    args : argparse.Namespace
        ``fpcontrol check``'s arguments (``designs``, ``exported``, ``c_precision``, ``runs``,
        ``seed``, ``no_monte_carlo``, ``junit``, ``allow_empty``).
    campaign : CampaignOptions, optional
        Where the Monte Carlo runs (the C library is pickled by path: workers load the
        same file).

    Returns
    -------
    int
        0 every requirement met, 1 one failed (or a run not judged).
    """
    import json
    from pathlib import Path

    from ..controllers.export import load_c_controller
    from ..controllers.synthesis import synthesize
    from ..design import load_design
    from ..errors import DesignError
    from ..verify.gate import format_table, requirements_of, verify_design, write_junit

    if len(args.designs) != 1:
        raise DesignError(f"--exported gates one design on its export, got {len(args.designs)} designs")
    design = load_design(args.designs[0])
    req = requirements_of(design)
    single = args.c_precision == "float"
    doc = json.loads((Path(args.exported) / "fpcontrol_c.json").read_text()) \
        if (Path(args.exported) / "fpcontrol_c.json").is_file() else None
    # the requirements' controller and the manoeuvre's (when declared) both fly in C
    man = design.control.maneuver
    names = [req.controller] + ([man.controller] if man is not None and man.controller != req.controller
                                else [])
    loaded = {}
    for name in names:
        c = load_c_controller(args.exported, name, design=design, single=single)
        entry = next(e for e in doc["controllers"] if e["name"] == name)
        c.name = f"C {name} ({args.c_precision})"
        loaded[name] = exported_policy(c, entry)
    print(f"{design.name}: exported C {', '.join(names)} ({args.c_precision} precision) from {args.exported}")
    cs = synthesize(design, mpc="mpc" in names, nmpc="nmpc" in names)
    for name, c in loaded.items():
        cs.controllers[name] = c
    verdict = verify_design(design, controller=loaded[req.controller], controllers=cs, runs=args.runs,
                            seed=args.seed, monte_carlo=not args.no_monte_carlo, campaign=campaign)
    print(format_table(verdict))
    if args.junit:
        write_junit([verdict], args.junit, allow_empty=args.allow_empty)
    ok = verdict.passed or (args.allow_empty and verdict.status != "FAIL")
    print(f"fpcontrol check: exported C {req.controller} ({args.c_precision}) "
          f"{'passed' if ok else 'failed'}: {verdict.status_text}")
    return 0 if ok else 1
