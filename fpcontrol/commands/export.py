"""``fpcontrol export``: a design's controllers out of the toolkit.

``--out DIR`` writes the loadable export (JSON + npz + .mat, :func:`~fpcontrol.load_controllers`
reads it back); ``--c DIR`` writes one C99 library per controller (``make -C DIR`` builds
them) and compiles each once with the system C compiler unless ``--no-build``. Exit 0 ok,
2 bad input (a controller the design does not declare, an unwritable directory), 3 a
missing C compiler or missing DAQP sources.
"""

from __future__ import annotations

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
            lines.append(f"  {e['name']:6s} {e['kind']:5s} {e['solver']:12s} x[{e['n_x']}] -> u[{e['n_u']}]"
                         f"{', solver arena ' + format(e['arena_bytes'], ',') + ' B' if e['arena_bytes'] else ''}"
                         f"{built}")
        lines.insert(len(lines) - len(doc["controllers"]),
                     f"wrote {out}/: {len(doc['controllers'])} C99 librar"
                     f"{'y' if len(doc['controllers']) == 1 else 'ies'} (build: make -C {out})")
    print("\n".join(lines))
    return 0
