"""Closed-loop verification on the nonlinear image model: runs, margins, Monte Carlo, the gate."""
from .campaign import Campaign, CampaignOptions, run_campaign
from .closedloop import ClosedLoopResult, RunStatus, Scenario, as_policy, simulate_batch, simulate_closed_loop
from .gate import GateResult, Verdict, check_designs, fly_maneuver, verify_design, write_junit
from .margins import LoopMargins, loop_margins
from .metrics import Metrics
from .montecarlo import MonteCarloResult, run_monte_carlo
from .requirements import RequirementResult

__all__ = ["Campaign", "CampaignOptions", "run_campaign",
           "ClosedLoopResult", "GateResult", "LoopMargins", "Metrics", "MonteCarloResult",
           "RequirementResult", "RunStatus", "Scenario", "Verdict", "as_policy", "check_designs",
           "fly_maneuver", "loop_margins", "run_monte_carlo", "simulate_batch", "simulate_closed_loop",
           "verify_design", "write_junit"]
