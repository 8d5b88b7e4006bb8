"""Closed-loop verification against the nonlinear image model.

Sampled-data closed loop (:mod:`~fpcontrol.verify.closedloop`), metrics
(:mod:`~fpcontrol.verify.metrics`), requirements and uncertainty from the design file
(:mod:`~fpcontrol.verify.requirements`), stability margins at the plant input
(:mod:`~fpcontrol.verify.margins`), Monte Carlo (:mod:`~fpcontrol.verify.montecarlo`) and
the CI verdict (:mod:`~fpcontrol.verify.gate`). Verification never imports the report
stage.

The submodules are imported on first use: the design loader imports
:mod:`~fpcontrol.verify.requirements` to read the ``[requirements]`` and ``[uncertainty]``
tables, and must not pull in the simulation stack.
"""

from __future__ import annotations

import importlib

__all__ = [
    "Scenario",
    "RunStatus",
    "ClosedLoopResult",
    "simulate_closed_loop",
    "simulate_batch",
    "as_policy",
    "Metrics",
    "Requirements",
    "Uncertainty",
    "RequirementResult",
    "LoopMargins",
    "loop_margins",
    "MonteCarloResult",
    "run_monte_carlo",
    "Verdict",
    "verify_design",
    "write_junit",
]

_WHERE = {
    "Scenario": "closedloop", "RunStatus": "closedloop", "ClosedLoopResult": "closedloop",
    "simulate_closed_loop": "closedloop", "simulate_batch": "closedloop", "as_policy": "closedloop",
    "Metrics": "metrics", "Requirements": "requirements", "Uncertainty": "requirements",
    "RequirementResult": "requirements", "LoopMargins": "margins", "loop_margins": "margins",
    "MonteCarloResult": "montecarlo", "run_monte_carlo": "montecarlo", "Verdict": "gate",
    "verify_design": "gate", "write_junit": "gate",
}


def __getattr__(name):
    if name in _WHERE:
        return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
