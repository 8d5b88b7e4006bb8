"""fpcontrol.plot: the report's figures on the objects a design script holds.

Each function returns a matplotlib Figure (not pyplot-managed, so no back-end switch and no
leak into pyplot's list) whose axes carry units; bad calls say what is missing.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.figure import Figure

import fpcontrol
from fpcontrol.errors import FPControlError


@pytest.fixture(scope="module")
def figures(table1_pipeline):
    p = table1_pipeline
    v = p["verdict"]
    before = list(plt.get_fignums())
    out = {
        "configuration": fpcontrol.plot.configuration(p["design"]),
        "modes": fpcontrol.plot.modes(p["modes"]),
        "envelope": fpcontrol.plot.envelope(p["envelope"]),
        "poles": fpcontrol.plot.poles(p["plant"], p["controllers"]),
        "loops": fpcontrol.plot.loops(v.margins, channels=p["design"].interface.input_names),
        "time_history": fpcontrol.plot.time_history(v.nominal, p["design"], min_gap_mm=9.0),
        "monte_carlo": fpcontrol.plot.monte_carlo(v.monte_carlo, v.nominal),
    }
    assert plt.get_fignums() == before  # none of them went through pyplot
    return out


def test_each_returns_a_drawn_figure(figures):
    for name, fig in figures.items():
        assert isinstance(fig, Figure), name
        axes = [ax for ax in fig.axes if ax.has_data()]
        assert axes, f"{name}: nothing drawn"


def test_axes_say_their_units(figures):
    unit = ("(", "[")
    for name, fig in figures.items():
        labels = [ax.get_ylabel() for ax in fig.axes if ax.has_data() and ax.get_ylabel()
                  and ax.get_ylabel() != "runs"]  # a count has no unit
        assert labels and all(any(u in lb for u in unit) for lb in labels), (name, labels)


def test_modes_plot_shows_each_oscillatory_pair_once(figures, table1_pipeline):
    modal = table1_pipeline["modes"]
    ax = figures["modes"].axes[0]
    expected = sorted(m.frequency_Hz for m in modal.modes if not m.rigid_body and m.eigenvalue.imag >= 0)
    drawn = sorted(np.concatenate([np.asarray(c.get_ydata()) for c in ax.lines if len(c.get_ydata()) > 0
                                   and c.get_marker() not in ("None", "", None)]))
    assert np.allclose(drawn, expected, rtol=1e-12)  # the stems are the modal frequencies


def test_poles_plot_draws_every_lqr_pole(figures, table1_pipeline):
    cs = table1_pipeline["controllers"]
    ax = figures["poles"].axes[0]
    for name in cs:
        c = cs[name]
        if not hasattr(c, "continuous_poles"):
            continue
        line = next(ln for ln in ax.lines if ln.get_label() == f"closed loop, {name}")
        assert np.allclose(np.sort(line.get_xdata()), np.sort(np.real(c.continuous_poles)))


def test_monte_carlo_without_envelopes_says_so(table1_pipeline):
    import dataclasses

    mc = dataclasses.replace(table1_pipeline["verdict"].monte_carlo, bands=None)
    with pytest.raises(FPControlError, match="bands=K"):
        fpcontrol.plot.monte_carlo(mc)


def test_loops_without_margins_says_so():
    with pytest.raises(FPControlError, match="no margins"):
        fpcontrol.plot.loops({})
