"""Figures of the design report. They only draw.

Every function takes results gathered by :mod:`fpcontrol.report.collect` and returns a
:class:`Figure`: an inline PNG (``data:`` URI, so the HTML is self-contained and WeasyPrint
fetches nothing) with a title and a caption that says what to look at. Nothing here
computes a result: unit conversions for the axes (m → mm, fractions → %) are the only
arithmetic. Figures are built without pyplot (the user's
back end is never switched; saving renders with Agg); user strings are drawn as plain text
(mathtext is switched off for them).
"""

from __future__ import annotations

import base64
import io
from dataclasses import dataclass, field

import matplotlib
import matplotlib.artist
import matplotlib.patches
import matplotlib.ticker
import numpy as np
from matplotlib.figure import Figure as _MplFigure
from matplotlib.lines import Line2D

__all__ = ["Figure", "configuration_figure", "envelope_figure", "pole_map_figure",
           "time_history_figure", "loop_figure", "monte_carlo_figure", "capture_figure",
           "basin_figure", "margin_histogram_figure", "estimation_figure", "OUTCOME_COLORS", "DPI",
           "WIDTH_IN"]

#: Raster resolution of the embedded PNGs, dots per inch (sharp in print at A4 width).
DPI = 170
#: Figure width, inches: the A4 text width with the report's 18 mm margins.
WIDTH_IN = 6.8

_RC = {
    "font.size": 8.0,
    "axes.titlesize": 8.5,
    "axes.labelsize": 8.0,
    "legend.fontsize": 7.5,
    "xtick.labelsize": 7.0,
    "ytick.labelsize": 7.0,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.5,
    "lines.linewidth": 1.2,
    "savefig.dpi": DPI,
}
_C_MAGNET, _C_FROZEN, _C_MOBILE, _C_SC = "#c0392b", "#1f5fa8", "#2e8b57", "#555555"
_C_COIL = "#8e44ad"


@dataclass(frozen=True)
class Figure:
    """One embedded figure.

    Attributes
    ----------
    key : str
        Identifier (HTML anchor).
    title : str
    caption : str
        What the figure shows and what to look at. Plain text (escaped by the template).
    uri : str
        ``data:image/svg+xml;base64,...``: vector graphics, sharp at any zoom and in print.
    figure : matplotlib.figure.Figure or None
        The drawing itself (what :mod:`fpcontrol.plot` hands to a user).
    """

    key: str
    title: str
    caption: str
    uri: str
    figure: object = field(default=None, repr=False, compare=False)


def _plain(text: str) -> str:
    """A user string safe for matplotlib: no mathtext, no stray format characters."""
    return str(text).replace("$", r"\$")


def _encode(fig) -> str:
    """The figure as an SVG ``data:`` URI (text drawn as paths, so no font is needed to show
    it; no date in the file, so the same figure gives the same bytes)."""
    buf = io.BytesIO()
    with matplotlib.rc_context({"svg.fonttype": "path", "svg.hashsalt": "fpcontrol"}):
        fig.savefig(buf, format="svg", bbox_inches="tight", pad_inches=0.04, metadata={"Date": None})
    return "data:image/svg+xml;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


# ---------------------------------------------------------------------------- configuration
_VIEWS = (("x", "z", 0, 2), ("y", "z", 1, 2), ("x", "y", 0, 1))


def _plane_trace(point, normal, a, b, half):
    """Segment of a plane's trace in the (a, b) view through its surface point, or None."""
    na, nb = normal[a], normal[b]
    if np.hypot(na, nb) < 1e-9:
        return None
    t = np.array([-nb, na]) / np.hypot(na, nb)
    c = np.array([point[a], point[b]])
    return np.array([c - half * t, c + half * t])


def _arrows(ax, P, moments, a, b, length, color):
    """Moment directions as arrows of fixed ``length`` in the (a, b) view."""
    norm = np.linalg.norm(moments, axis=1)
    norm = np.where(norm > 0, norm, 1.0)
    U = moments[:, a] / norm * length
    V = moments[:, b] / norm * length
    keep = np.hypot(U, V) > 1e-3 * length
    if np.any(keep):
        ax.quiver(P[keep, a], P[keep, b], U[keep], V[keep], angles="xy", scale_units="xy",
                  scale=1.0, color=color, width=0.008, headwidth=3.5, headlength=4, zorder=4)


def configuration_figure(geometry, *, title: str = "Configuration") -> Figure:
    """Magnets, frozen and mobile images and superconductor planes in three views.

    Parameters
    ----------
    geometry : Geometry
        From :func:`fpcontrol.report.collect.collect`.
    title : str
        Figure title.

    Returns
    -------
    Figure
    """
    g = geometry
    mm = 1e3
    coils = np.asarray(getattr(g, "coil_positions", np.zeros((0, 3)))).reshape(-1, 3)
    tcom = getattr(g, "target_com", None)
    tcom = np.zeros((0, 3)) if tcom is None else np.asarray(tcom, dtype=float).reshape(1, 3)
    pts = np.vstack([g.magnets_eq, g.frozen_positions, g.mobile_positions, g.sc_points,
                     g.com_eq[None, :], coils, tcom]) * mm
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    span = float(max(np.max(hi - lo), 1.0))
    arrow = 0.16 * span
    with matplotlib.rc_context(_RC):
        fig = _MplFigure(figsize=(WIDTH_IN, 2.75), layout="constrained")
        axes = fig.subplots(1, 3)
        for ax, (an, bn, a, b) in zip(axes, _VIEWS, strict=True):
            top_view = (a, b) == (0, 1)
            half = 0.6 * span
            for k, (p, n) in enumerate(zip(g.sc_points, g.sc_normals, strict=True)):
                seg = _plane_trace(p * mm, n, a, b, half)
                if seg is not None:
                    ax.plot(seg[:, 0], seg[:, 1], color=_C_SC, lw=2.2, solid_capstyle="butt")
                    back = seg - 0.04 * span * np.array([n[a], n[b]]) / np.hypot(n[a], n[b])
                    poly = np.vstack([seg, back[::-1]])
                    ax.fill(poly[:, 0], poly[:, 1], color=_C_SC, alpha=0.18, lw=0)
                    end = seg[np.argmax(seg[:, 0])]  # label at the right end, stacked
                    ax.annotate(_plain(g.superconductor_names[k]), (end[0], end[1]),
                                xytext=(-3, 3 + 8 * k), textcoords="offset points",
                                fontsize=6.5, color=_C_SC, ha="right", va="bottom",
                                annotation_clip=False)
                else:
                    ax.plot(p[a] * mm, p[b] * mm, "s", ms=9, mfc="none", mec=_C_SC, mew=1.5,
                            zorder=2)
                    ax.annotate(_plain(g.superconductor_names[k]), (p[a] * mm, p[b] * mm),
                                xytext=(-4, -12), textcoords="offset points", fontsize=6.5,
                                color=_C_SC, ha="center")

            ax.plot(g.frozen_positions[:, a] * mm, g.frozen_positions[:, b] * mm, "o", ms=8,
                    mfc="none", mec=_C_FROZEN, mew=1.4, zorder=3)
            _arrows(ax, g.frozen_positions * mm, g.frozen_moments, a, b, arrow, _C_FROZEN)
            ax.plot(g.mobile_positions[:, a] * mm, g.mobile_positions[:, b] * mm, "x", ms=6,
                    color=_C_MOBILE, mew=1.4, zorder=5)
            ax.plot(g.magnets_eq[:, a] * mm, g.magnets_eq[:, b] * mm, "o", ms=6,
                    color=_C_MAGNET, zorder=5)
            _arrows(ax, g.magnets_eq * mm, g.moments_eq, a, b, arrow, _C_MAGNET)
            ax.plot(g.com_eq[a] * mm, g.com_eq[b] * mm, "+", ms=9, color="k", mew=1.3)
            if coils.size:
                ax.plot(coils[:, a] * mm, coils[:, b] * mm, "D", ms=5, mfc="none", mec=_C_COIL,
                        mew=1.3, zorder=4)
                _arrows(ax, coils * mm, g.coil_axes, a, b, 0.6 * arrow, _C_COIL)
            if tcom.size:
                ax.plot(tcom[0, a] * mm, tcom[0, b] * mm, "P", ms=8, mfc="none", mec="k", mew=1.2)
            if top_view:
                for i, name in enumerate(g.magnet_names):
                    ax.annotate(_plain(name), (g.magnets_eq[i, a] * mm, g.magnets_eq[i, b] * mm),
                                xytext=(0, 6), textcoords="offset points", fontsize=6.5,
                                color=_C_MAGNET, ha="center")
            ax.set_xlabel(f"{an} (mm)")
            ax.set_ylabel(f"{bn} (mm)")
            ax.set_title(f"{bn} over {an}" + (" (top view)" if top_view else " (side view)"))
            ax.set_aspect("equal", adjustable="box")
            if top_view:  # zoom on the magnets and surface points: that is what it is for
                xy = np.vstack([g.magnets_eq, g.sc_points, coils])[:, [a, b]] * mm
                c2 = 0.5 * (xy.min(axis=0) + xy.max(axis=0))
                h2 = max(0.8 * float(np.max(xy.max(axis=0) - xy.min(axis=0))), 0.3 * span)
                ax.set_xlim(c2[0] - h2, c2[0] + h2)
                ax.set_ylim(c2[1] - h2, c2[1] + h2)
            else:
                c = 0.5 * (lo + hi)
                ax.set_xlim(c[a] - 0.75 * span, c[a] + 0.75 * span)
                ax.set_ylim(c[b] - 0.75 * span, c[b] + 0.75 * span)
        handles = [
            Line2D([], [], marker="o", ls="none", color=_C_MAGNET, label="magnet (at equilibrium)"),
            Line2D([], [], marker="o", ls="none", mfc="none", mec=_C_FROZEN, mew=1.4, ms=8,
                   label="frozen image (field cooling)"),
            Line2D([], [], marker="x", ls="none", color=_C_MOBILE, mew=1.4,
                   label="mobile image (at equilibrium)"),
            Line2D([], [], color=_C_SC, lw=2.2, label="superconductor surface"),
            Line2D([], [], marker="+", ls="none", color="k", ms=9, mew=1.3,
                   label="centre of mass"),
        ]
        if coils.size:
            handles.append(Line2D([], [], marker="D", ls="none", mfc="none", mec=_C_COIL, mew=1.3,
                                  ms=5, label="coil (axis)"))
        if tcom.size:
            handles[4] = Line2D([], [], marker="+", ls="none", color="k", ms=9, mew=1.3,
                                label="chaser centre of mass")
            handles.append(Line2D([], [], marker="P", ls="none", mfc="none", mec="k", mew=1.2,
                                  ms=8, label="target centre of mass"))
        fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 5),
                   frameon=False,
                   handletextpad=0.3, columnspacing=1.0)
        uri = _encode(fig)
    caption = (
        f"Three orthogonal views of the interface, {getattr(g, 'frame', 'inertial frame')}, mm. "
        + ("The superconductors and coils belong to the free target; the chaser is drawn at its "
           "pose relative to the target. " if getattr(g, "frame", "") == "target frame" else "")
        + "Arrows give the moment "
        "directions (not to scale). Each magnet leaves a frozen image at the mirror of its "
        "field-cooled position in every superconductor and has a mobile image that mirrors "
        "its current position. Look for: every magnet in front of every surface; frozen and "
        "mobile images coincide when the equilibrium is the field-cooling pose, and separate "
        "by twice the sag under a load."
    )
    return Figure("configuration", title, caption, uri, fig)


# ---------------------------------------------------------------------------- envelope
def _fmt_bound(value: float, unit: str) -> str:
    if not np.isfinite(value):
        return "not reached"
    if unit == "m":
        return f"{value * 1e3:.3g} mm"
    return f"{value * 1e3:.3g} mrad"


def envelope_figure(envelope) -> Figure:
    """Relative linear-model error of force and torque versus perturbation on each axis.

    Parameters
    ----------
    envelope : Envelope
        From :func:`fpcontrol.plant.envelope.validity_envelope`.

    Returns
    -------
    Figure
        The paper's Figs. 5–9 in one grid, with the 1 % and 5 % levels and their crossings.
    """
    levels = tuple(envelope.levels)
    with matplotlib.rc_context(_RC):
        fig = _MplFigure(figsize=(WIDTH_IN, 4.6), layout="constrained")
        axes = fig.subplots(2, 3)
        for ax, (name, axe) in zip(axes.ravel(), envelope.axes.items(), strict=True):
            rot = axe.unit == "rad"
            scale, unit = (1e3, "mrad") if rot else (1e3, "mm")
            d = axe.perturbations * scale
            curves = (
                (axe.force_error_plus, "#1f5fa8", "-", "force, +δ"),
                (axe.force_error_minus, "#1f5fa8", "--", "force, −δ"),
                (axe.torque_error_plus, "#c0392b", "-", "torque, +δ"),
                (axe.torque_error_minus, "#c0392b", "--", "torque, −δ"),
            )
            drawn = False
            for err, color, ls, _label in curves:
                e = np.asarray(err, dtype=float)
                ok = np.isfinite(e) & (e > 0)
                if np.any(ok):
                    primary = (color == "#1f5fa8") != rot
                    ax.loglog(d[ok], 100.0 * e[ok], color=color, ls=ls,
                              lw=1.4 if primary else 0.8, alpha=1.0 if primary else 0.55)
                    drawn = True
            for lv, c in zip(levels, ("#7f7f7f", "#000000"), strict=False):
                ax.axhline(100.0 * lv, color=c, lw=0.8, ls=":")
            texts = []
            for lv in levels:
                b = axe.bound(lv)
                if np.isfinite(b):
                    ax.axvline(b * scale, color="#444444", lw=0.7, ls="-.")
                texts.append(f"{100 * lv:g} %: {_fmt_bound(b, axe.unit)}")
            if drawn:
                ax.text(0.03, 0.97, "\n".join(texts), transform=ax.transAxes, va="top",
                        ha="left", fontsize=6.5,
                        bbox={"boxstyle": "round,pad=0.25", "fc": "white", "ec": "#bbbbbb",
                              "lw": 0.5})
            else:
                ax.set_xscale("log")
                ax.set_yscale("log")
                ax.set_xlim(d[0], d[-1])
                ax.set_ylim(1e-4, 1e2)
                ax.text(0.5, 0.5, "no restoring force or torque\nalong this axis: the linear\n"
                        "model is exact (zero)", transform=ax.transAxes, ha="center",
                        va="center", fontsize=7, color="#444444")
            label = name.replace("theta_", "θ")
            ax.set_title(f"{label}: {axe.primary} error")
            ax.set_xlabel(f"|δ{label}| ({unit})")
            ax.set_ylabel("relative error (%)")
        handles = [
            Line2D([], [], color="#1f5fa8", ls="-", label="force, +δ"),
            Line2D([], [], color="#1f5fa8", ls="--", label="force, −δ"),
            Line2D([], [], color="#c0392b", ls="-", label="torque, +δ"),
            Line2D([], [], color="#c0392b", ls="--", label="torque, −δ"),
        ] + [Line2D([], [], color=c, ls=":", label=f"{100 * lv:g} % level")
             for lv, c in zip(levels, ("#7f7f7f", "#000000"), strict=False)] + [
            Line2D([], [], color="#444444", ls="-.", lw=0.7, label="crossing (smaller side)"),
        ]
        fig.legend(handles=handles, loc="outside lower center", ncol=4, frameon=False)
        uri = _encode(fig)
    z = envelope.axes.get("z")
    zb = "" if z is None else (
        f" Here the z force error reaches 5 % at {_fmt_bound(z.bound(0.05), 'm')}"
        if 0.05 in levels else "")
    caption = (
        "Relative error |ΔW_nonlinear − J·δ| / |ΔW_nonlinear| of the linear force (blue) and "
        "torque (red) against the nonlinear image model, for a perturbation δ along each "
        "translation (mm) and body rotation axis (mrad), both signs; bold is the quantity the "
        "axis is judged by (force for translations, torque for rotations). The paper's "
        "Figs. 5–9. Look at where each bold curve crosses the dotted 1 % and 5 % levels: "
        "beyond those perturbations the linear plant, and any controller designed on it, "
        "should not be trusted." + zb + ("." if zb else "")
    )
    return Figure("envelope", "Validity envelope of the linear model", caption, uri, fig)


# ---------------------------------------------------------------------------- poles
_POLE_STYLE = {
    "lqr": ("o", "#1f5fa8"), "dlqr": ("s", "#2e8b57"), "lqi": ("^", "#c0392b"),
    "dlqi": ("v", "#8e44ad"), "mpc": ("D", "#d35400"), "nmpc": ("P", "#7f8c8d"),
}


def pole_map_figure(open_loop, closed_loop: dict) -> Figure:
    """Open-loop plant eigenvalues and closed-loop poles in the s-plane.

    Parameters
    ----------
    open_loop : (n,) complex array, 1/s
        Eigenvalues of the plant's A.
    closed_loop : dict of str to (k,) complex array, 1/s
        Closed-loop poles per controller (discrete designs as ``ln z / T``).

    Returns
    -------
    Figure
    """
    with matplotlib.rc_context(_RC):
        fig = _MplFigure(figsize=(WIDTH_IN, 3.3), layout="constrained")
        ax = fig.subplots()
        ol = np.asarray(open_loop, dtype=complex)
        ax.plot(ol.real, ol.imag, "x", ms=8, mew=1.6, color="k", label="open loop (plant)",
                zorder=6)
        for name, poles in closed_loop.items():
            p = np.asarray(poles, dtype=complex)
            marker, color = _POLE_STYLE.get(name, ("o", "#333333"))
            ax.plot(p.real, p.imag, marker, ms=5.5, mfc="none", mec=color, mew=1.2,
                    label=f"closed loop, {name}", zorder=5)
        ax.axvline(0.0, color="#333333", lw=0.8)
        ax.axhline(0.0, color="#333333", lw=0.5)
        ax.set_xlabel("Re s (1/s)")
        ax.set_ylabel("Im s (rad/s)")
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), frameon=False)
        uri = _encode(fig)
    caption = (
        "Eigenvalues of the open-loop plant (×) and closed-loop poles of each controller in "
        "the s-plane; discrete designs are shown as s = ln(z)/T. Look for: every closed-loop "
        "pole strictly left of the imaginary axis (the undamped pinning modes sit on it "
        "without control), and no closed-loop pole so fast that the sample time cannot "
        "resolve it."
    )
    return Figure("poles", "Closed-loop pole map", caption, uri, fig)


# ---------------------------------------------------------------------------- time histories
_AXIS_COLORS = ("#1f5fa8", "#c0392b", "#2e8b57")


def time_history_figure(result, input_names, input_units, *, controller: str = "",
                        min_gap_m: float | None = None, key: str = "closed_loop",
                        title: str = "Closed-loop time histories",
                        what: str = "Nominal closed-loop run", relative: bool = False,
                        height_in: float = 5.5) -> Figure:
    """Nonlinear closed-loop run against the linear model's prediction.

    Parameters
    ----------
    result : ClosedLoopResult
        From :func:`fpcontrol.verify.simulate_closed_loop`.
    input_names, input_units : sequence of str
        Names and units of the inputs (``fx``/``N``, ``tx``/``N*m``, ...).
    controller : str
        Name shown in the title.
    min_gap_m : float, optional
        Required smallest gap, m, drawn on the gap panel.
    key, title : str
        Figure identifier and title.
    what : str
        How the caption names the run.
    relative : bool
        The deviations are of the chaser relative to a free target (target frame): say so
        on the axes and in the caption.
    height_in : float
        Height of the drawing, in (the width is the page's).

    Returns
    -------
    Figure
    """
    r = result
    ref = np.asarray(r.reference, dtype=float)
    diff_um = 0.0
    if r.linear_t.size:
        n = min(len(r.t), len(r.linear_t))
        diff_um = float(np.max(np.abs(r.dx[:n, 0:3] - r.linear_dx[:n, 0:3]))) * 1e6
    dscale, dunit = (1e3, "mm") if diff_um > 2000.0 else (1e6, "µm")
    with matplotlib.rc_context(_RC):
        fig = _MplFigure(figsize=(WIDTH_IN, height_in), layout="constrained")
        axes = fig.subplots(3, 2, sharex=True)
        (ax_p, ax_a), (ax_f, ax_t), (ax_g, ax_d) = axes
        for c, name in enumerate("xyz"):
            col = _AXIS_COLORS[c]
            ax_p.plot(r.t, r.dx[:, c] * 1e3, color=col, label=f"δ{name}")
            ax_a.plot(r.t, r.dx[:, 6 + c] * 1e3, color=col, label=f"δθ{name}")
            if r.linear_t.size:
                ax_p.plot(r.linear_t, r.linear_dx[:, c] * 1e3, color=col, ls="--", lw=0.9)
                ax_a.plot(r.linear_t, r.linear_dx[:, 6 + c] * 1e3, color=col, ls="--", lw=0.9)
            if np.any(ref[0:3] != 0.0):
                ax_p.axhline(ref[c] * 1e3, color=col, ls=":", lw=0.8)
        if r.linear_t.size:
            n = min(len(r.t), len(r.linear_t))
            for c, name in enumerate("xyz"):
                ax_d.plot(r.t[:n], (r.dx[:n, c] - r.linear_dx[:n, c]) * dscale,
                          color=_AXIS_COLORS[c], label=f"δ{name}")
        else:
            ax_d.text(0.5, 0.5, "no linear prediction", transform=ax_d.transAxes, ha="center")
        units = list(input_units)
        names = list(input_names)
        tu = r.t[:-1] if len(r.u) == len(r.t) - 1 else r.t[: len(r.u)]
        fi = [i for i, u in enumerate(units) if u == "N"]
        ti = [i for i, u in enumerate(units) if u in ("N*m", "N·m")]
        for k, i in enumerate(fi):
            ax_f.step(tu, r.u[:, i], where="post", color=_AXIS_COLORS[k % 3], label=names[i])
        for k, i in enumerate(ti):
            ax_t.step(tu, r.u[:, i] * 1e3, where="post", color=_AXIS_COLORS[k % 3], label=names[i])
        ax_g.plot(r.t, r.gap * 1e3, color="k", label="smallest gap")
        if min_gap_m is not None:
            ax_g.axhline(min_gap_m * 1e3, color="#b3261e", ls=":", label="required minimum")
        rel = " relative to target" if relative else ""
        ax_p.set_ylabel(f"position deviation{rel} (mm)")
        ax_a.set_ylabel(f"attitude deviation{rel} (mrad)")
        ax_f.set_ylabel("applied force (N)")
        ax_t.set_ylabel("applied torque (mN·m)")
        ax_g.set_ylabel("smallest gap (mm)")
        ax_d.set_ylabel(f"nonlinear − linear ({dunit})")
        ax_p.set_title("position: nonlinear (solid), linear (dashed)")
        ax_a.set_title("attitude: nonlinear (solid), linear (dashed)")
        ax_f.set_title("force inputs" if fi else "force inputs (none)")
        ax_t.set_title("torque inputs" if ti else "torque inputs (none)")
        ax_g.set_title("magnet-to-superconductor gap")
        ax_d.set_title("position difference, nonlinear − linear")
        for ax in axes.ravel():
            if ax.lines:
                ax.legend(loc="best", ncol=3, frameon=False, fontsize=6.5)
        for ax in axes[-1]:
            ax.set_xlabel("time (s)")
        uri = _encode(fig)
    tag = f" ({_plain(controller)})" if controller else ""
    refnote = (" Dotted lines on the position panel are the commanded reference."
               if np.any(ref[0:3] != 0.0) else "")
    frame = (" The deviations are the chaser's relative to the free target, in the target's frame "
             "(the relative plant's states); the target's own recoil is in the free-target table."
             if relative else "")
    caption = (
        f"{what}{tag} on the nonlinear image model, with the linear model's "
        "prediction for the same controller, delay and saturation (dashed)." + refnote +
        " Look for: the solid and dashed curves on top of each other (the bottom-right panel "
        f"gives their difference, {dunit}) — a growing difference means the run leaves the "
        "linear envelope; inputs inside their limits; the gap staying above its required "
        f"minimum.{frame} Outcome: {r.message}."
    )
    return Figure(key, title, caption, uri, fig)


# ---------------------------------------------------------------------------- margins
_FORM_STYLE = {"discrete": ("-", 1.2), "continuous": ("--", 0.9)}


def _fmt_db(v: float) -> str:
    return "∞" if not np.isfinite(v) else f"{v:.3g}"


def loop_figure(omega, response: dict, margins: dict, channels) -> Figure:
    """Bode plot of every input channel's loop, the loop its margins are taken on.

    Parameters
    ----------
    omega : (K,) array, rad/s
    response : dict of str to (m, K) complex array
        Per form (``"discrete"``, ``"continuous"``), each channel's loop ``ℓ_j``.
    margins : dict of str to LoopMargins
        Per form: the margins drawn on the curves.
    channels : sequence of str
        Input names.

    Returns
    -------
    Figure
    """
    names = list(channels)
    m = len(names)
    ncol = 3 if m > 2 else m
    nrow = -(-m // ncol)
    w = np.asarray(omega, dtype=float)
    with matplotlib.rc_context(_RC):
        row_in = 2.45 if nrow <= 2 else 1.4  # three rows (7-9 inputs) still fit under the intro
        fig = _MplFigure(figsize=(WIDTH_IN, row_in * nrow + 0.35), layout="constrained")
        grid = fig.add_gridspec(2 * nrow, ncol, height_ratios=[1.0, 0.8] * nrow)
        for j, name in enumerate(names):
            r, c = divmod(j, ncol)
            ax_m = fig.add_subplot(grid[2 * r, c])
            ax_p = fig.add_subplot(grid[2 * r + 1, c], sharex=ax_m)
            disc = margins.get("discrete")
            title = f"input {_plain(name)}"
            for form, H in response.items():
                ls, lw = _FORM_STYLE.get(form, ("-", 1.0))
                h = np.asarray(H[j])
                with np.errstate(divide="ignore"):
                    ax_m.semilogx(w, 20.0 * np.log10(np.abs(h)), color="#1f5fa8", ls=ls, lw=lw)
                ph = np.degrees(np.unwrap(np.angle(h)))
                ph -= 360.0 * np.round(ph[0] / 360.0)  # start in (−180°, 180°]
                ax_p.semilogx(w, ph, color="#c0392b", ls=ls, lw=lw)
                mg = margins.get(form)
                if mg is None or not mg.stable:
                    continue
                ch = mg.channels[j]
                if np.isfinite(ch.crossover_rad_s):
                    k = int(np.argmin(np.abs(w - ch.crossover_rad_s)))
                    crit = 180.0 * (2.0 * np.round((ph[k] - 180.0) / 360.0) + 1.0)
                    ax_m.plot(w[k], 0.0, "o", ms=3.5, color="k", zorder=5)
                    ax_p.annotate("", (w[k], ph[k]), (w[k], crit),
                                  arrowprops={"arrowstyle": "<->", "lw": 0.8, "color": "k",
                                              "ls": ls, "shrinkA": 0, "shrinkB": 0})
                    ax_p.plot(w[k], ph[k], "o", ms=3.0, color="k", zorder=5)
            ax_m.axhline(0.0, color="#333333", lw=0.7)
            if disc is not None and disc.stable:
                ch = disc.channels[j]
                if np.isfinite(ch.gain_margin_up_db):
                    ax_m.axhline(-ch.gain_margin_up_db, color="#7f7f7f", ls=":", lw=0.9)
                if np.isfinite(ch.gain_margin_down_db):
                    ax_m.axhline(ch.gain_margin_down_db, color="#7f7f7f", ls=":", lw=0.9)
                title = (f"input {_plain(name)}: GM {_fmt_db(ch.gain_margin_up_db)} dB up, "
                         f"{_fmt_db(ch.gain_margin_down_db)} down\nPM {ch.phase_margin_deg:.3g}° "
                         f"at {ch.crossover_rad_s:.3g} rad/s (discrete)")
            else:
                title = f"input {_plain(name)}"
            lo, hi = ax_p.get_ylim()
            for k in range(int(np.floor((lo - 180.0) / 360.0)), int(np.ceil((hi + 180.0) / 360.0)) + 1):
                line = 360.0 * k + 180.0
                if lo <= line <= hi:
                    ax_p.axhline(line, color="#333333", lw=0.7)
            ax_p.set_ylim(lo, hi)
            ax_p.yaxis.set_major_locator(matplotlib.ticker.MultipleLocator(
                90.0 if hi - lo <= 540.0 else 180.0))
            ax_m.set_title(title, fontsize=7.0)
            ax_m.set_ylabel("|ℓ| (dB)")
            ax_p.set_ylabel("∠ℓ (deg)")
            ax_p.set_xlabel("ω (rad/s)")
            matplotlib.artist.setp(ax_m.get_xticklabels(), visible=False)
        handles = [
            Line2D([], [], color="#555555", ls="-", label="discrete (ZOH, delay z⁻ᵈ)"),
            Line2D([], [], color="#555555", ls="--", lw=0.9, label="continuous (Padé delay)"),
            Line2D([], [], color="#7f7f7f", ls=":", label="levels −GM up, +GM down (discrete)"),
            Line2D([], [], marker="o", ls="none", color="k", ms=3.5, label="gain crossover, PM"),
        ]
        fig.legend(handles=handles, loc="outside lower center", ncol=4, frameon=False)
        uri = _encode(fig)
    caption = (
        "Bode plots of the loop broken at each plant input with the other inputs closed (the "
        "loop-at-a-time margins of the table below), magnitude in dB and phase in degrees "
        "against frequency in rad/s, up to the Nyquist frequency π/T. Solid: the sampled-data "
        "loop that flies; dashed: the continuous loop with the delay as a Padé approximant. "
        "Look for: the arrow at each gain crossover (|ℓ| = 0 dB), whose length is the phase "
        "margin to the nearest ±180° line; the dotted lines, the magnitude the loop could be "
        "scaled by before it goes unstable; sharp peaks at the pinning frequencies, where the "
        "loop is barely damped."
    )
    return Figure("loops", "Loop-at-a-time loops at the plant input", caption, uri, fig)


# ---------------------------------------------------------------------------- Monte Carlo
def monte_carlo_figure(bands, *, nominal=None, min_gap_m: float | None = None,
                       runs: int = 0) -> Figure:
    """Envelopes of the Monte Carlo runs over time: position, attitude and gap.

    Parameters
    ----------
    bands : MonteCarloBands
        From :func:`fpcontrol.verify.montecarlo.run_monte_carlo` (``bands=K``).
    nominal : ClosedLoopResult, optional
        The nominal run, drawn for comparison.
    min_gap_m : float, optional
        Required smallest gap, m.
    runs : int
        Number of runs (for the caption).

    Returns
    -------
    Figure
    """
    b = bands
    t = np.asarray(b.t)
    lo_i, mid_i, hi_i = 0, len(b.percentiles) // 2, len(b.percentiles) - 1
    with matplotlib.rc_context(_RC):
        fig = _MplFigure(figsize=(WIDTH_IN, 6.0), layout="constrained")
        grid = fig.add_gridspec(3, 3, height_ratios=[1.0, 1.0, 0.9])
        panels = []
        for row, (arr, amin, amax, off, unit, sym) in enumerate((
                (b.position, b.position_min, b.position_max, 0, "mm", "δ"),
                (b.attitude, b.attitude_min, b.attitude_max, 6, "mrad", "δθ"))):
            for c, axis in enumerate("xyz"):
                ax = fig.add_subplot(grid[row, c])
                col = _AXIS_COLORS[c]
                ax.fill_between(t, arr[lo_i, :, c] * 1e3, arr[hi_i, :, c] * 1e3, color=col,
                                alpha=0.25, lw=0)
                ax.plot(t, arr[mid_i, :, c] * 1e3, color=col, lw=1.0)
                ax.plot(t, amin[:, c] * 1e3, color=col, lw=0.6, ls=":")
                ax.plot(t, amax[:, c] * 1e3, color=col, lw=0.6, ls=":")
                if nominal is not None:
                    ax.plot(nominal.t, nominal.dx[:, off + c] * 1e3, color="k", lw=0.7, ls="--")
                ax.set_title(f"{sym}{axis}")
                ax.set_ylabel(f"{sym}{axis} ({unit})")
                panels.append(ax)
        ax_g = fig.add_subplot(grid[2, :2])
        ax_g.fill_between(t, b.gap[lo_i] * 1e3, b.gap[hi_i] * 1e3, color="#555555", alpha=0.25,
                          lw=0)
        ax_g.plot(t, b.gap[mid_i] * 1e3, color="#333333", lw=1.0)
        ax_g.plot(t, b.gap_min * 1e3, color="#b3261e", lw=0.9, ls="-.")
        if nominal is not None:
            ax_g.plot(nominal.t, nominal.gap * 1e3, color="k", lw=0.7, ls="--")
        if min_gap_m is not None:
            ax_g.axhline(min_gap_m * 1e3, color="#b3261e", ls=":", lw=1.0)
        ax_g.set_title("smallest magnet-to-superconductor gap")
        ax_g.set_ylabel("gap (mm)")
        ax_g.set_xlabel("time (s)")
        ax_n = fig.add_subplot(grid[2, 2])
        ax_n.plot(t, b.pinned, color="k", lw=1.0)
        ax_n.set_ylim(-0.05 * max(runs, 1), 1.08 * max(runs, int(np.max(b.pinned, initial=1))))
        ax_n.set_title("runs still pinned")
        ax_n.set_ylabel("runs")
        ax_n.set_xlabel("time (s)")
        for ax in panels[3:]:
            ax.set_xlabel("time (s)")
        p_lo, p_mid, p_hi = (f"{b.percentiles[i]:g}" for i in (lo_i, mid_i, hi_i))
        handles = [
            matplotlib.patches.Patch(color="#777777", alpha=0.35, lw=0, label=f"{p_lo}–{p_hi} % band"),
            Line2D([], [], color="#555555", lw=1.0, label=f"median ({p_mid} %)"),
            Line2D([], [], color="#555555", lw=0.6, ls=":", label="min / max over runs"),
            Line2D([], [], color="#b3261e", lw=0.9, ls="-.", label="smallest gap over runs"),
            Line2D([], [], color="k", lw=0.7, ls="--", label="nominal run"),
        ]
        if min_gap_m is not None:
            handles.append(Line2D([], [], color="#b3261e", ls=":", label="required minimum gap"))
        fig.legend(handles=handles, loc="outside lower center", ncol=3, frameon=False)
        uri = _encode(fig)
    caption = (
        f"Envelopes over the {runs} Monte Carlo runs of the centre-of-mass offset (mm) and body "
        "rotation (mrad) from the equilibrium and of the smallest gap (mm), sampled every "
        f"{(t[1] - t[0]) if t.size > 1 else 0:.3g} s. Statistics at each time are over the runs "
        "still pinned. Look for: the band and the worst case (dotted) converging like the "
        "nominal run (dashed) — a wide or late band means the requirements hold only for part "
        "of the uncertainty; the worst gap staying above the required minimum; no run lost."
    )
    return Figure("monte_carlo", "Monte Carlo envelopes", caption, uri, fig)


# ---------------------------------------------------------------------------- capture
_PHASE_COLORS = {"approach": "#dbe8f6", "cool": "#fde2c8", "capture": "#d7f0dd", "hold": "#eeeeee",
                 "release": "#f6d7e4"}


def capture_figure(run, *, axis_index: int = 2) -> Figure:
    """The flown capture sequence: trajectory in the superconductors' frame, the distance to
    the docked pose, and the well's energy, phases shaded.

    Parameters
    ----------
    run : CaptureRun
        From :func:`fpcontrol.verify.capture.fly_sequence`.
    axis_index : int
        The docking axis's coordinate in the superconductors' frame (z: 2).

    Returns
    -------
    Figure
    """
    rel, t = run.rel, run.t
    dock = run.docked_position
    lat = [i for i in range(3) if i != axis_index]
    with matplotlib.rc_context(_RC):
        fig = _MplFigure(figsize=(WIDTH_IN, 4.6), layout="constrained")
        axes = fig.subplots(2, 2)
        (ax_tr, ax_d), (ax_v, ax_e) = axes
        along = (rel[:, axis_index] - dock[axis_index]) * 1e3
        for k, i in enumerate(lat):
            ax_tr.plot(along, (rel[:, i] - dock[i]) * 1e3, color=_AXIS_COLORS[k],
                       label=f"{'xyz'[i]} offset")
        if run.cooling_position is not None:
            cp = run.cooling_position
            ax_tr.plot([(cp[axis_index] - dock[axis_index]) * 1e3], [(cp[lat[0]] - dock[lat[0]]) * 1e3],
                       "k*", ms=8, label="cooling pose")
        ax_tr.set_xscale("symlog", linthresh=1.0)
        ax_tr.invert_xaxis()
        ax_tr.set_xlabel(f"distance along the docking axis from the docked pose ({'xyz'[axis_index]}, mm)")
        ax_tr.set_ylabel("lateral offset (mm)")
        ax_tr.set_title("trajectory in the superconductors' frame")
        dist = np.linalg.norm(rel[:, 0:3] - dock, axis=1) * 1e3
        ax_d.semilogy(t, np.maximum(dist, 1e-4), color="k")
        ax_d.set_ylabel("distance to the docked pose (mm)")
        ax_d.set_title("approach, cooling, pull-in and hold")
        ax_v.plot(t, np.linalg.norm(rel[:, 3:6], axis=1) * 1e3, color="k")
        ax_v.set_ylabel("relative speed (mm/s)")
        ax_v.set_yscale("symlog", linthresh=0.1)
        ax_v.set_title("relative speed")
        if run.t_cool is not None:
            after = t >= run.t_cool
            ax_e.plot(t[after], (run.energy[after] - run.energy[after][0]) * 1e6, color="#1f5fa8")
            ax_e.set_title("well energy after cooling, from its value at cooling")
        else:
            ax_e.text(0.5, 0.5, "never cooled", transform=ax_e.transAxes, ha="center")
            ax_e.set_title("well energy")
        ax_e.set_ylabel("energy change (µJ)")
        for ax in (ax_d, ax_v, ax_e):
            for r in run.records:
                ax.axvspan(r.t_start, max(r.t_end, r.t_start + 1e-9), color=_PHASE_COLORS.get(r.kind, "#eee"),
                           lw=0, zorder=0)
            if run.t_cool is not None:
                ax.axvline(run.t_cool, color="#c0392b", ls=":", lw=0.9)
            ax.set_xlabel("time (s)")
        handles = [matplotlib.patches.Patch(color=_PHASE_COLORS.get(r.kind, "#eee"), label=r.name)
                   for r in run.records]
        ax_d.legend(handles=handles, loc="best", frameon=False, fontsize=6.5)
        ax_tr.legend(loc="best", frameon=False, fontsize=6.5)
        uri = _encode(fig)
    caption = (
        "The capture sequence flown on the nonlinear model: the chaser's trajectory relative to "
        "the superconductors (the docking axis runs right to left, symmetric-log scale), its "
        "distance to the docked pose and its speed (phases shaded; the dotted red line is the "
        "cooling event), and the mechanical energy after cooling (thrusters still act: it "
        "changes only by their work). Look for: a slow, centred arrival inside the approach "
        "cone, the cooling star near the docked pose, and the distance settling in the well. "
        f"Outcome: {_plain(run.outcome)} ({_plain(run.message)})."
    )
    return Figure("capture", "Capture sequence", caption, uri, fig)


# ---------------------------------------------------------------------------- estimation
def estimation_figure(history, *, ready_s: float = 0.0, thresholds=None) -> Figure:
    """Estimation errors of the nominal run against the filter's own 3-sigma bounds.

    Parameters
    ----------
    history : EstimationHistory
        From the nominal run with output feedback (:attr:`ClosedLoopResult.estimation`).
    ready_s : float, s
        When every sensor had delivered (the errors are judged from then on).
    thresholds : dict, optional
        ``max_estimation_error_mm`` / ``_deg`` to draw.

    Returns
    -------
    Figure
    """
    t, e, sg = history.t, history.error, history.sigma
    thresholds = thresholds or {}
    with matplotlib.rc_context(_RC):
        fig = _MplFigure(figsize=(WIDTH_IN, 2.5), layout="constrained")
        ax_p, ax_a, ax_n = fig.subplots(1, 3)
        for ax, cols, f, unit, key in ((ax_p, range(0, 3), 1e3, "mm", "max_estimation_error_mm"),
                                       (ax_a, range(6, 9), 180.0 / np.pi, "deg", "max_estimation_error_deg")):
            for k, c in enumerate(cols):
                col = _AXIS_COLORS[k]
                ax.plot(t, e[:, c] * f, color=col, lw=0.9, label="xyz"[k])
                ax.plot(t, 3.0 * sg[:, c] * f, color=col, lw=0.7, ls="--")
                ax.plot(t, -3.0 * sg[:, c] * f, color=col, lw=0.7, ls="--")
            if key in thresholds:
                lim = float(thresholds[key])
                ax.axhline(lim, color="#c0392b", lw=0.8, ls=":")
                ax.axhline(-lim, color="#c0392b", lw=0.8, ls=":")
            late = t >= ready_s
            if np.any(late):  # the scale of the judged part (the prior before it is far wider)
                top = float(np.nanmax(np.r_[np.abs(e[late][:, list(cols)]).ravel(),
                                            3.0 * sg[late][:, list(cols)].ravel()])) * f
                if np.isfinite(top) and top > 0:
                    ax.set_ylim(-1.3 * top, 1.3 * top)
            ax.axvline(ready_s, color="#777777", lw=0.7, ls=":")
            ax.set_xlabel("time (s)")
            ax.set_ylabel(f"truth − estimate ({unit})")
            ax.legend(loc="upper right", frameon=False, fontsize=6.5, ncol=3)
        ax_p.set_title("position error, ±3σ dashed")
        ax_a.set_title("attitude error (body axes), ±3σ dashed")
        ax_n.semilogy(t, np.maximum(history.nees, 1e-3), color="k", lw=0.7)
        ax_n.axhline(12.0, color="#1f5fa8", lw=0.8, ls="--", label="12 expected")
        ax_n.axvline(ready_s, color="#777777", lw=0.7, ls=":")
        ax_n.set_title("NEES of the 12 plant states")
        ax_n.set_xlabel("time (s)")
        ax_n.legend(loc="upper right", frameon=False, fontsize=6.5)
        uri = _encode(fig)
    caption = (
        "The nominal run flown on the estimator: truth minus estimate of the position and of the "
        "attitude (the body-axis rotation from the estimate to the truth) with the filter's own "
        "±3σ bounds dashed, and the normalized estimation error squared of the 12 plant states "
        "(12 expected for a consistent filter). The dotted vertical line is when every sensor "
        "had delivered (the loop closes and the errors are judged from then on); dotted red "
        "lines are the declared estimation-error limits (when inside the axes). Look for: "
        "errors inside their bounds and a NEES near 12 (far above: the filter is overconfident)."
    )
    return Figure("estimation", "Estimation errors of the nominal run", caption, uri, fig)


# ---------------------------------------------------------------------------- capture basin
#: Outcome colours of the atlas (held, contact, escaped, undecided, invalid start).
OUTCOME_COLORS = ("#3c9d5d", "#c0392b", "#e08a1e", "#b8b8b8", "#222222")


def _slice(atlas, i: int, j: int):
    """Cells of the 2-D slice through the equilibrium of axes ``i, j`` of a grid atlas:
    (index array (p, p) into the cells, x values, y values) in file units."""
    cells = atlas.cells
    p = int(cells.settings.points)
    d = len(cells.axes)
    vals = cells.grid_values()
    at = [int(np.argmin(np.abs(v))) for v in vals]
    idx = np.empty((p, p), dtype=np.int64)
    for a in range(p):
        for b in range(p):
            sub = list(at)
            sub[i], sub[j] = a, b
            idx[a, b] = np.ravel_multi_index(tuple(sub), (p,) * d)
    ax_i, ax_j = cells.axes[i], cells.axes[j]
    return idx, vals[i] / ax_i.scale, vals[j] / ax_j.scale


def basin_figure(atlas, pair=(0, 1)) -> Figure:
    """Outcome regions of every controller of an atlas over two of its axes.

    A grid atlas is cut through the equilibrium (the other axes at the grid point nearest
    zero); a Sobol atlas is projected (every sample drawn). The energy certificate's set is
    outlined in blue, the LQR's sampled Lyapunov level set dashed in purple on the panels of
    the discrete LQR, and each controller's largest held box dotted.

    Parameters
    ----------
    atlas : BasinAtlas
    pair : (int, int)
        The two axes (indices into ``atlas.cells.axes``); a one-axis atlas draws a strip.

    Returns
    -------
    Figure
    """
    from matplotlib.colors import BoundaryNorm, ListedColormap

    cells = atlas.cells
    names = list(atlas.controllers)
    d = len(cells.axes)
    i, j = (pair[0], pair[1]) if d >= 2 else (0, 0)
    ax_i, ax_j = cells.axes[i], cells.axes[j]
    cmap = ListedColormap(OUTCOME_COLORS)
    norm = BoundaryNorm(np.arange(-0.5, len(OUTCOME_COLORS) + 0.5), cmap.N)
    n = len(names)
    with matplotlib.rc_context(_RC):
        fig = _MplFigure(figsize=(WIDTH_IN, 3.0 if n > 1 else 3.6), layout="constrained")
        axes = fig.subplots(1, n, squeeze=False)
        for k, name in enumerate(names):
            ax = axes[0, k]
            ca = atlas.controllers[name]
            if cells.is_grid and d >= 2:
                idx, xv, yv = _slice(atlas, i, j)
                ax.pcolormesh(xv, yv, ca.outcome[idx].T, cmap=cmap, norm=norm, shading="nearest")
                if np.any(ca.certified[idx]) and not np.all(ca.certified[idx]):
                    ax.contour(xv, yv, ca.certified[idx].T.astype(float), levels=[0.5], colors="#1f5fa8",
                               linewidths=1.3)
                if name == "dlqr" and np.any(ca.in_level_set[idx]):
                    ax.contour(xv, yv, ca.in_level_set[idx].T.astype(float), levels=[0.5], colors="#7b2d8e",
                               linewidths=1.1, linestyles="--")
            elif cells.is_grid:
                xv = cells.grid_values()[0] / ax_i.scale
                ax.pcolormesh(xv, [0, 1], ca.outcome[None, :], cmap=cmap, norm=norm, shading="nearest")
                ax.set_yticks([])
            else:
                X = cells.coordinates(0, cells.size)
                xs, ys = X[:, i] / ax_i.scale, X[:, j] / ax_j.scale
                ax.scatter(xs, ys, c=[OUTCOME_COLORS[c] for c in ca.outcome], s=4, lw=0)
                cert = ca.certified
                if np.any(cert):
                    ax.scatter(xs[cert], ys[cert], s=8, facecolors="none", edgecolors="#1f5fa8", lw=0.5)
            if ca.box.held and d >= 2:
                lo, hi = ca.box.low, ca.box.high
                ax.add_patch(matplotlib.patches.Rectangle(
                    (lo[i] / ax_i.scale, lo[j] / ax_j.scale), (hi[i] - lo[i]) / ax_i.scale,
                    (hi[j] - lo[j]) / ax_j.scale, fill=False, ls=":", lw=1.3, ec="k"))
            ax.plot([0], [0] if d >= 2 else [0.5], marker="+", color="k", ms=8, mew=1.2)
            ax.set_title(_plain(f"{name} ({ca.duration:g} s)"))
            ax.set_xlabel(_plain(f"δ{ax_i.label}"))
            if d >= 2:
                ax.set_ylabel(_plain(f"δ{ax_j.label}"))
        labels = ("held", "contact", "escaped", "undecided", "invalid start")
        handles = [matplotlib.patches.Patch(color=c, label=o)
                   for c, o in zip(OUTCOME_COLORS, labels, strict=True)]
        handles += [Line2D([], [], color="#1f5fa8", lw=1.3, label="energy certificate (proved)"),
                    Line2D([], [], color="#7b2d8e", lw=1.1, ls="--",
                           label="dlqr level set (sampled, not proved)"),
                    Line2D([], [], color="k", lw=1.3, ls=":", label="largest held box")]
        fig.legend(handles=handles, loc="outside lower center", ncol=4, frameon=False)
        uri = _encode(fig)
    how = ("cut through the equilibrium (the other axes at their grid point nearest zero)"
           if cells.is_grid else "projected (every sample drawn; hollow blue: inside the certificate)")
    if d == 1:
        how = "along its one axis"
    caption = (f"Outcome of every initial state of the atlas, {how}, on the nonlinear model: without "
               "control (passive) and with each controller, for the time limit in each title. The blue "
               "outline is the energy certificate's set (states in it are proved to stay pinned); the "
               "dashed purple outline the discrete LQR's Lyapunov level set where the decrease held on "
               "every sample (sampled, not proved); the dotted rectangle the largest box of held states. "
               "Look for: the held region (green) around the equilibrium (+) and how far it reaches "
               "toward contact; held states outside the certificate are captured too, but without proof.")
    key = f"basin_{ax_i.key}_{ax_j.key}" if d >= 2 else f"basin_{ax_i.key}"
    return Figure(key, f"Capture basin over {ax_i.state} and {ax_j.state}" if d >= 2 else
                  f"Capture basin along {ax_i.state}", caption, uri, fig)


def margin_histogram_figure(worst, thresholds=None) -> Figure:
    """Histograms of the disk, gain and phase margins over the samples of a worst-case search.

    Parameters
    ----------
    worst : WorstCaseMargins
    thresholds : dict, optional
        Declared ``min_worst_case_*`` requirements, drawn as lines.

    Returns
    -------
    Figure
    """
    th = thresholds or {}
    panels = (("disk_margin", "disk margin α", "min_worst_case_disk_margin", ""),
              ("gain_margin_db", "gain margin (dB)", "min_worst_case_gain_margin_db", " dB"),
              ("phase_margin_deg", "phase margin (deg)", "min_worst_case_phase_margin_deg", " deg"))
    valid = worst.column("valid").astype(bool)
    with matplotlib.rc_context(_RC):
        fig = _MplFigure(figsize=(WIDTH_IN, 2.5), layout="constrained")
        axes = fig.subplots(1, 3)
        for ax, (col, label, key, _) in zip(axes, panels, strict=True):
            v = worst.column(col).astype(float)[valid]
            v = v[np.isfinite(v)]
            if v.size:
                ax.hist(v, bins=min(40, max(5, v.size // 6)), color="#7a8fa6", alpha=0.85)
            if worst.nominal is not None and np.isfinite(getattr(worst.nominal, col)):
                ax.axvline(getattr(worst.nominal, col), color="k", ls="--", lw=1.0)
            wp = worst.worst.get(col)
            if wp is not None and np.isfinite(wp.value):
                ax.axvline(wp.value, color="#b3261e", lw=1.2)
            if key in th:
                ax.axvline(th[key], color="#b3261e", ls=":", lw=1.2)
            ax.set_xlabel(label)
            ax.set_ylabel("plants")
        handles = [Line2D([], [], color="k", ls="--", label="nominal plant"),
                   Line2D([], [], color="#b3261e", lw=1.2, label="worst case (loop_margins)"),
                   Line2D([], [], color="#b3261e", ls=":", lw=1.2, label="requirement")]
        fig.legend(handles=handles, loc="outside lower center", ncol=3, frameon=False)
        uri = _encode(fig)
    caption = (f"Margins of the fixed nominal controller on each of the {int(valid.sum())} perturbed "
               f"plants of the search ({worst.method}): discrete loop with {worst.delay_samples} sample(s) "
               "of delay, each plant with its own equilibrium and linearization. Look for: the spread "
               "against the nominal (dashed) and the worst case (red) against the requirement (dotted).")
    return Figure("robustness", "Margins over the uncertainty box", caption, uri, fig)
