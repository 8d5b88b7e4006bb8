"""Plots of the pipeline's results, as matplotlib figures a user can show, save or restyle.

These are the report's own figures (:mod:`fpcontrol.report.figures`), called on the
objects a design script holds: each function returns a :class:`matplotlib.figure.Figure`
built without pyplot, so it neither switches the back end nor piles up in pyplot's figure
list. In Jupyter a returned figure shows itself; elsewhere ``fig.savefig("poles.svg")``.
Reach them as :mod:`fpcontrol.plot`.
"""

from __future__ import annotations

import numpy as np

from ..errors import FPControlError
from . import figures as _fig
from .collect import _geometry

__all__ = ["configuration", "modes", "envelope", "poles", "loops", "time_history",
           "monte_carlo"]


def configuration(design, equilibrium=None):
    """Magnets, frozen and mobile images and superconductor planes in three views.

    Parameters
    ----------
    design : Design
    equilibrium : Equilibrium, optional
        The pose drawn (default :func:`~fpcontrol.plant.find_equilibrium` of the interface).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from ..plant import find_equilibrium

    eq = find_equilibrium(design.interface) if equilibrium is None else equilibrium
    return _fig.configuration_figure(_geometry(design, eq)).figure


def modes(modal):
    """Natural frequency and damping ratio of every mode, labelled with its dominant states.

    Parameters
    ----------
    modal : ModalAnalysis
        From :func:`~fpcontrol.plant.modal_analysis`.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib
    from matplotlib.figure import Figure

    ms = [m for m in modal.modes if not m.rigid_body and m.eigenvalue.imag >= 0.0]
    with matplotlib.rc_context(_fig._RC):
        fig = Figure(figsize=(_fig.WIDTH_IN, 3.0), layout="constrained")
        ax, ax_d = fig.subplots(1, 2, width_ratios=(2.2, 1.0))
        k = np.arange(1, len(ms) + 1)
        f = np.array([m.frequency_Hz for m in ms])
        ax.stem(k, f, basefmt=" ")
        for i, m in zip(k, ms, strict=True):
            ax.annotate("+".join(m.dominant_states), (i, m.frequency_Hz), textcoords="offset points",
                        xytext=(0, 4), ha="center", fontsize=6.5)
        ax.set_xlabel("mode")
        ax.set_ylabel("natural frequency (Hz)")
        ax.set_xticks(k)
        ax.set_ylim(0.0, 1.15 * (f.max() if f.size else 1.0))
        ax_d.plot(k, [m.damping_ratio for m in ms], "o", mfc="none")
        ax_d.set_xlabel("mode")
        ax_d.set_ylabel("damping ratio (1)")
        ax_d.set_xticks(k)
        fig.suptitle(f"Modes of the linear plant ({modal.convention or 'physical'} convention)")
    return fig


def envelope(env):
    """Relative error of the linear model's force and torque versus perturbation per axis.

    Parameters
    ----------
    env : Envelope
        From :func:`~fpcontrol.plant.validity_envelope`.

    Returns
    -------
    matplotlib.figure.Figure
    """
    return _fig.envelope_figure(env).figure


def poles(plant, controllers):
    """Open-loop eigenvalues and each controller's closed-loop poles in the s-plane.

    Parameters
    ----------
    plant : LinearPlant
    controllers : ControllerSet or dict of str to controller
        Controllers with ``continuous_poles`` (LQR/LQI); others are left out.

    Returns
    -------
    matplotlib.figure.Figure
    """
    items = controllers.controllers if hasattr(controllers, "controllers") else dict(controllers)
    cl = {name: c.continuous_poles for name, c in items.items() if hasattr(c, "continuous_poles")}
    return _fig.pole_map_figure(plant.eigenvalues, cl).figure


def loops(margins, channels=None):
    """Bode plot of every input channel's loop with its gain and phase margins.

    Parameters
    ----------
    margins : dict of str to LoopMargins or Verdict
        ``Verdict.margins`` (``"discrete"`` and ``"continuous"``), or a verdict.
    channels : sequence of str, optional
        Input names (default ``u1``, ``u2``, …).

    Returns
    -------
    matplotlib.figure.Figure
    """
    forms = dict(getattr(margins, "margins", margins))
    if not forms:
        raise FPControlError("loops: no margins to plot (verify the design first)")
    first = forms.get("discrete", next(iter(forms.values())))
    omega = first.frequency_grid()
    marks = [x for m in forms.values() for x in
             [c.crossover_rad_s for c in m.channels] + [m.disk_frequency_rad_s]]
    omega = np.unique(np.r_[omega, [x for x in marks if np.isfinite(x) and omega[0] <= x <= omega[-1]]])
    response = {form: m.channel_response(omega)[1] for form, m in forms.items()}
    n = next(iter(response.values())).shape[0]
    names = tuple(channels) if channels is not None else tuple(f"u{i + 1}" for i in range(n))
    return _fig.loop_figure(omega, response, forms, names).figure


def time_history(result, design=None, *, min_gap_mm: float | None = None, title: str | None = None):
    """A nonlinear closed-loop run against the linear model's prediction.

    Parameters
    ----------
    result : ClosedLoopResult
        From :func:`~fpcontrol.verify.simulate_closed_loop` or a verdict
        (``verdict.nominal``, ``verdict.maneuver``).
    design : Design, optional
        For the input names and units and the relative-motion labels of a free target.
    min_gap_mm : float, optional
        Required gap drawn on the gap panel, mm.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    if design is not None:
        acts = design.model.actuators
        names, units = [a.name for a in acts], [a.unit for a in acts]
        relative = bool(design.free_target)
    else:
        m = np.asarray(result.u).shape[-1]
        names, units, relative = [f"u{i + 1}" for i in range(m)], ["input"] * m, False
    kw = {} if title is None else {"title": title}
    gap = None if min_gap_mm is None else float(min_gap_mm) * 1e-3
    return _fig.time_history_figure(result, names, units, min_gap_m=gap, relative=relative, **kw).figure


def monte_carlo(mc, nominal=None, *, min_gap_mm: float | None = None):
    """Envelopes over time of the Monte Carlo runs: position, attitude and gap.

    Parameters
    ----------
    mc : MonteCarloResult
        Run with envelopes kept (``run_monte_carlo(..., bands=K)`` or
        ``verify_design(..., bands=K)``).
    nominal : ClosedLoopResult, optional
        The nominal run, drawn over the envelopes.
    min_gap_mm : float, optional
        Required gap, mm.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    FPControlError
        The Monte Carlo kept no envelopes.
    """
    if getattr(mc, "bands", None) is None:
        raise FPControlError("monte_carlo: this Monte Carlo kept no envelopes over time; run it "
                             "with bands=K (e.g. verify_design(design, bands=300))")
    gap = None if min_gap_mm is None else float(min_gap_mm) * 1e-3
    return _fig.monte_carlo_figure(mc.bands, nominal=nominal, min_gap_m=gap, runs=mc.runs).figure
