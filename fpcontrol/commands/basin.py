"""``fpcontrol basin``: the capture-basin atlas and the passive energy certificate of a design.

Flies every initial state of the design's ``[basin]`` table on the nonlinear model without
control and with each controller, and writes ``basin.npz``, ``basin.json`` and one slice
plot per pair of axes (``basin_<key>_<key>.png``) into ``--out`` (default
``reports/<design name>-basin/``). ``--certificate-runs N`` also flies N states drawn inside
the certified set without control: none may reach contact or escape (exit 1 otherwise).
"""

from __future__ import annotations

import math
from pathlib import Path

from ._campaign import add_campaign_arguments, campaign_options
from ._common import add_design_argument, design_from_args

NAME = "basin"
HELP = ("Capture-basin atlas on the nonlinear model (held / contact / escaped / undecided / invalid "
        "start per initial state of the [basin] table, passive and per controller), the energy "
        "certificate of the passive well, the largest held box; writes basin.npz, basin.json and "
        "slice plots (default reports/<design name>-basin/).")


def add_arguments(p):
    add_design_argument(p)
    p.add_argument("--controller", action="append", default=None, metavar="NAME",
                   help="controller to fly ('passive' for none; repeat for several; default: "
                        "[basin] controllers, else passive and the [requirements] controller)")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="output directory (default reports/<design name>-basin/)")
    p.add_argument("--certificate-runs", type=int, default=0, metavar="N",
                   help="also fly N states drawn inside the certified set without control "
                        "(none may reach contact or escape; default 0: none)")
    p.add_argument("--certificate-duration", type=float, default=0.5, metavar="S",
                   help="simulated time of each certificate run, s (default 0.5)")
    add_campaign_arguments(p, what="atlas states")


def certificate_text(cert) -> str:
    """The certified set in physical terms, one paragraph.

    Parameters
    ----------
    cert : EnergyCertificate
    """
    lines = [f"energy certificate: critical energy {cert.critical_energy_J:.6g} J on {cert.boundary.label} "
             f"({cert.margin_J:.4g} J above the equilibrium); IPOPT minimum "
             f"{cert.optimizer_minimum_J:.6g} J, "
             f"lowest of {cert.sampled_points} boundary samples {cert.sampled_minimum_J:.6g} J "
             f"(check {'passed' if cert.check_passed else 'FAILED'}); damping: {cert.damping}"]
    offs = ", ".join(f"{a} -{lo * 1e3:.4g}/+{hi * 1e3:.4g} mm"
                     for a, (lo, hi) in cert.offsets_at_rest_m.items())
    rots = ", ".join(f"{a} ±{math.degrees(min(lo, hi)):.4g} deg" for a, (lo, hi) in
                     cert.rotations_at_rest_rad.items())
    lines.append(f"  certified at rest: offsets {offs}; rotations {rots}")
    lines.append(f"  smallest certified offset at rest: {cert.certified_offset_m * 1e3:.4g} mm along "
                 f"{cert.certified_offset_axis}; largest speed through the equilibrium "
                 f"{cert.max_speed_m_s * 1e3:.4g} mm/s")
    return "\n".join(lines)


def run(args) -> int:
    from .._files import staged_directory
    from ..errors import DesignError, ReportError
    from ..report.figures import basin_figure
    from ..verify.basin import BASIN_FILES, run_basin_atlas

    opts = campaign_options(args)
    if args.certificate_runs < 0:
        raise DesignError(f"--certificate-runs = {args.certificate_runs} must be >= 0")
    if not (math.isfinite(args.certificate_duration) and args.certificate_duration > 0):
        raise DesignError(f"--certificate-duration = {args.certificate_duration} must be > 0 s")
    design = design_from_args(args)
    atlas = run_basin_atlas(design, controllers=args.controller, campaign=opts)
    out = Path(args.out) if args.out else Path("reports") / f"{design.name}-basin"
    axes = atlas.cells.axes
    pairs = [(i, j) for i in range(len(axes)) for j in range(i + 1, len(axes))] or [(0, 0)]
    figs = [basin_figure(atlas, pair) for pair in pairs]
    names = list(BASIN_FILES) + [f"{f.key}.png" for f in figs]
    with staged_directory(out, names, ReportError) as tmp:
        atlas.save(tmp)
        for f in figs:  # a raster for any viewer (the figure's URI is the report's SVG)
            f.figure.savefig(tmp / f"{f.key}.png", format="png", dpi=150, bbox_inches="tight",
                             metadata={"Software": None})
    print(f"{design.name}: {atlas.cells.size} initial states ({atlas.cells.settings.sampling}, seed "
          f"{atlas.cells.settings.seed}) over {', '.join(a.key for a in axes)}")
    for name, ca in atlas.controllers.items():
        counts = ", ".join(f"{k} {v}" for k, v in ca.counts.items())
        box = ", ".join(f"{a.key} [{ca.box.low[k] / a.scale:.4g}, {ca.box.high[k] / a.scale:.4g}]"
                        for k, a in enumerate(axes))
        print(f"  {name} ({ca.duration:g} s): {counts}")
        print(f"    largest held box: {box}" if ca.box.held else
              "    largest held box: none (the state nearest the equilibrium is not held)")
    if atlas.certificate is not None:
        print("  " + certificate_text(atlas.certificate).replace("\n", "\n  "))
    else:
        print(f"  energy certificate: none ({atlas.certificate_reason})")
    if atlas.level_set is not None:
        print(f"  dlqr Lyapunov level set (sampled, not proved): level {atlas.level_set.level:.4g} over "
              f"{atlas.level_set.samples} samples per trial")
    code = 0
    if args.certificate_runs:
        if atlas.certificate is None:
            raise DesignError(f"--certificate-runs: {design.name} has no energy certificate "
                              f"({atlas.certificate_reason})")
        from ..verify.certificate import certificate_test

        t = certificate_test(design, atlas.certificate, runs=args.certificate_runs,
                             duration=args.certificate_duration, plant=None, campaign=opts)
        print(f"  certificate test: {t.runs} states inside the certified set, {t.duration_s:g} s each "
              f"(RK4 {t.step_s * 1e3:.3g} ms, seed {t.seed}): {t.lost} reached contact or escape, "
              f"{t.non_finite} non-finite; smallest gap {t.min_gap_mm:.4g} mm; largest relative energy "
              f"rise {t.max_energy_rise:.3g} -> {'passed' if t.passed else 'FAILED'}")
        code = 0 if t.passed else 1
    print(f"wrote {', '.join(str(out / n) for n in names)}")
    return code
