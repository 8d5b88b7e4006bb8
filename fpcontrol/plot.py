"""Plots of the pipeline's results (the report's figures) as matplotlib figures.

``fpcontrol.plot.poles(plant, controllers)``, ``.envelope(env)``, ``.modes(modal)``,
``.loops(verdict.margins)``, ``.time_history(verdict.nominal, design)``,
``.monte_carlo(verdict.monte_carlo)``, ``.configuration(design)``: see
:mod:`fpcontrol.report.plot`.
"""

from .report.plot import (
    configuration,
    envelope,
    loops,
    modes,
    monte_carlo,
    poles,
    time_history,
)

__all__ = ["configuration", "modes", "envelope", "poles", "loops", "time_history", "monte_carlo"]
