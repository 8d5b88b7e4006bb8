"""The verdict on one design: margins, nominal nonlinear run, Monte Carlo, requirements.

:func:`verify_design` synthesizes the controllers (:func:`fpcontrol.controllers.synthesis.synthesize`),
picks the one named by ``[requirements] controller`` and checks, each as a
:class:`~fpcontrol.verify.requirements.RequirementResult`:

* ``closed_loop_stable[discrete]`` and ``[continuous]`` — the linear loop with the delay
  (always);
* the declared margin requirements on both loop forms (``min_gain_margin_db[discrete]``...);
* ``pinning`` (always) and the declared time-domain requirements on the **nominal
  nonlinear** run (DOP853, tight tolerance);
* ``min_pass_rate_pct`` on the Monte Carlo runs when declared (and ``[uncertainty]``).

On request it also flies the design's ``[control.maneuver]`` (:func:`fly_maneuver`), which
carries no requirement of its own, and keeps the Monte Carlo envelopes over time.

:func:`write_junit` writes one JUnit testcase per design × requirement.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..design.requirements import Requirements, Uncertainty
from ..errors import DesignError
from .closedloop import (
    ClosedLoopResult,
    Scenario,
    loop_equilibrium,
    simulate_closed_loop,
    state_from_deviation,
)
from .margins import loop_margins
from .montecarlo import MonteCarloResult, run_monte_carlo
from .requirements import RequirementResult, check_margins, check_metrics, judge

__all__ = ["Verdict", "GateResult", "verify_design", "check_designs", "fly_maneuver", "write_junit",
           "format_table", "requirements_of", "uncertainty_of"]


def requirements_of(design) -> Requirements:
    """The design's ``[requirements]`` (defaults when the table is absent)."""
    return design.requirements or Requirements()


def uncertainty_of(design) -> Uncertainty | None:
    """The design's ``[uncertainty]``, or None."""
    return design.uncertainty


@dataclass
class Verdict:
    """Everything verified for one design.

    Attributes
    ----------
    design : str
        Design name.
    source : str
        The file (or ``<code>``).
    controller : str
    results : list of RequirementResult
    margins : dict of str to LoopMargins
    nominal : ClosedLoopResult
    monte_carlo : MonteCarloResult or None
    maneuver : ClosedLoopResult or None
        The ``[control.maneuver]`` run, when flown (``verify_design(..., maneuver=True)``).
    maneuver_controller : str
        The controller that flew it.
    """

    design: str
    source: str
    controller: str
    results: list = field(default_factory=list)
    margins: dict = field(default_factory=dict)
    nominal: ClosedLoopResult | None = None
    monte_carlo: MonteCarloResult | None = None
    maneuver: ClosedLoopResult | None = None
    maneuver_controller: str = ""

    @property
    def passed(self) -> bool:
        return all(r.passed for r in self.results)

    @property
    def failures(self) -> list[RequirementResult]:
        return [r for r in self.results if not r.passed]

    def to_dict(self) -> dict:
        nom = None
        if self.nominal is not None:
            nom = {"status": self.nominal.status.value, "message": self.nominal.message,
                   "integrator": self.nominal.integrator, "metrics": self.nominal.metrics.to_dict(),
                   "linear_prediction_max_position_difference_m": self.nominal.linear_error()}
        out = {
            "design": self.design, "source": self.source, "controller": self.controller,
            "passed": self.passed, "requirements": [r.to_dict() for r in self.results],
            "margins": {k: v.to_dict() for k, v in self.margins.items()}, "nominal_run": nom,
            "monte_carlo": None if self.monte_carlo is None else self.monte_carlo.to_dict(),
        }
        if self.maneuver is not None:
            out["maneuver"] = {"controller": self.maneuver_controller,
                               "status": self.maneuver.status.value, "message": self.maneuver.message,
                               "metrics": self.maneuver.metrics.to_dict()}
        return out


def verify_design(design, *, runs: int | None = None, seed: int | None = None,
                  monte_carlo: bool = True, controller=None, controllers=None,
                  progress: bool | None = None, workers: int | None = None,
                  maneuver: bool = False, bands: int = 0) -> Verdict:
    """Verify one design against its requirements.

    Parameters
    ----------
    design : Design
    runs, seed : int, optional
        Monte Carlo overrides (``[uncertainty] runs`` / ``seed``).
    monte_carlo : bool
        Run the Monte Carlo when the design declares ``[uncertainty]``.
    controller : optional
        A controller to verify instead of the synthesized one (e.g. a deliberately bad gain).
    controllers : ControllerSet, optional
        Already synthesized controllers.
    progress : bool, optional
        Monte Carlo progress bar (default: when stderr is a terminal).
    workers : int, optional
        Monte Carlo processes.
    maneuver : bool
        Also fly the design's ``[control.maneuver]`` when it declares one
        (:func:`fly_maneuver`); no requirement is checked on it.
    bands : int
        Keep the Monte Carlo envelopes over time on about this many samples
        (:class:`~fpcontrol.verify.montecarlo.MonteCarloBands`); 0 keeps none.

    Returns
    -------
    Verdict

    Raises
    ------
    DesignError
        The requirements name a controller the design does not declare; synthesis errors.
    """
    from ..controllers.synthesis import synthesize

    req = requirements_of(design)
    unc = uncertainty_of(design)
    where = str(design.source) if design.source is not None else f"design {design.name!r}"
    man = design.control.maneuver if maneuver else None
    wanted = {req.controller} | ({man.controller} if man is not None else set())
    cs = controllers if controllers is not None else synthesize(
        design, mpc="mpc" in wanted, nmpc="nmpc" in wanted)
    plant = cs.plant
    reference = cs.reference if req.reference is None else req.reference
    if controller is None:
        if req.controller not in cs:
            table = req.controller.lstrip("d")
            raise DesignError(f"{where}: [requirements] controller = {req.controller!r} is not declared "
                              f"(available: {', '.join(cs.names)}); add its [control.{table}] table "
                              "or pick one of those")
        ctrl = cs[req.controller]
        name = req.controller
    else:
        ctrl = controller
        name = getattr(controller, "name", "custom")
    verdict = Verdict(design=design.name, source=where, controller=name)
    limits = design.model.input_limits
    scales = getattr(cs.weights, "state_scale", None)
    if scales is not None and len(scales) != 12:
        scales = None
    # margins, both forms
    for disc in (True, False):
        m = loop_margins(plant, ctrl, discrete=disc, delay_samples=req.delay_samples,
                         input_scale=limits, state_scale=scales)
        verdict.margins[m.form] = m
        verdict.results.append(RequirementResult(
            name=f"closed_loop_stable[{m.form}]", measured=m.spectral_abscissa,
            threshold=1.0 if disc else 0.0, unit="1" if disc else "1/s", comparison="max",
            passed=m.stable, detail=("spectral radius" if disc else "largest real part")
            + f" of the linear loop with {req.delay_samples} sample(s) delay"))
    verdict.results += check_margins(verdict.margins, req)
    # nominal nonlinear run
    eq = loop_equilibrium(plant)  # for a free target: the chaser relative to the target
    x0 = state_from_deviation(np.r_[req.initial_offset, np.zeros(3), req.initial_rotation, np.zeros(3)], eq)
    scen = Scenario(duration=req.duration, x0=x0, reference=reference, delay_samples=req.delay_samples)
    nominal = simulate_closed_loop(design.model, plant, ctrl, scen, integrator="dop853",
                                   settling_band_pct=req.settling_band_pct, settling_band=req.settling_band,
                                   min_gap_required=req.min_gap)
    verdict.nominal = nominal
    verdict.results += check_metrics(nominal.metrics, req)
    # Monte Carlo
    if "min_pass_rate_pct" in req.thresholds:
        if unc is None:
            raise DesignError(f"{where}: [requirements] min_pass_rate_pct needs an [uncertainty] table")
        if monte_carlo:
            mc = run_monte_carlo(design, plant, ctrl, req, unc, runs=runs, seed=seed,
                                 reference=reference, progress=progress, workers=workers,
                                 bands=bands)
            verdict.monte_carlo = mc
            worst = [k for k, v in mc.per_requirement.items() if v["pass_rate_pct"] < 100.0]
            detail = f"{mc.runs} runs, seed {mc.seed}; {mc.lost_pinning} lost pinning"
            if worst:
                detail += "; failing: " + ", ".join(f"{k} {mc.per_requirement[k]['pass_rate_pct']:.3g} %"
                                                    for k in worst)
            verdict.results.append(judge("min_pass_rate_pct", "min_pass_rate_pct", mc.pass_rate_pct,
                                         req.thresholds["min_pass_rate_pct"], detail))
    elif unc is not None and monte_carlo and runs:
        verdict.monte_carlo = run_monte_carlo(design, plant, ctrl, req, unc, runs=runs, seed=seed,
                                              reference=reference, progress=progress, workers=workers,
                                              bands=bands)
    if man is not None:
        verdict.maneuver_controller = man.controller
        verdict.maneuver = fly_maneuver(design, cs, delay_samples=req.delay_samples)
    return verdict


def fly_maneuver(design, controllers, *, delay_samples: int = 0) -> ClosedLoopResult | None:
    """Fly the design's ``[control.maneuver]`` on the nonlinear model (DOP853).

    The named controller starts at the manoeuvre's offset and rotation from the equilibrium
    and is commanded to ``[control.reference]``, for the manoeuvre's duration, with the
    given computation delay; the linear prediction comes with the run.

    Parameters
    ----------
    design : Design
    controllers : ControllerSet
        Synthesized controllers of the design (with the manoeuvre's controller).
    delay_samples : int
        Computation delay, samples (``verify_design`` passes ``[requirements] delay_samples``).

    Returns
    -------
    ClosedLoopResult or None
        None when the design declares no manoeuvre.

    Raises
    ------
    DesignError
        The manoeuvre's controller was not synthesized.
    """
    man = design.control.maneuver
    if man is None:
        return None
    if man.controller not in controllers:
        where = str(design.source) if design.source is not None else f"design {design.name!r}"
        raise DesignError(f"{where}: [control.maneuver] controller = {man.controller!r} was not "
                          f"synthesized (available: {', '.join(controllers.names)})")
    plant = controllers.plant
    dx0 = np.r_[man.initial_offset, np.zeros(3), man.initial_rotation, np.zeros(3)]
    scen = Scenario(duration=man.duration, x0=state_from_deviation(dx0, loop_equilibrium(plant)),
                    reference=controllers.reference, delay_samples=int(delay_samples))
    return simulate_closed_loop(design.model, plant, controllers[man.controller], scen,
                                integrator="dop853")


def format_table(verdict: Verdict) -> str:
    """A plain-text table: requirement, measured, threshold, unit, verdict, detail."""
    rows = [("requirement", "measured", "threshold", "unit", "result", "detail")]
    for r in verdict.results:
        op = "<=" if r.comparison == "max" else ">="
        rows.append((r.name, _num(r.measured), f"{op} {_num(r.threshold)}", r.unit,
                     "PASS" if r.passed else "FAIL", r.detail))
    widths = [max(len(row[i]) for row in rows) for i in range(5)]
    lines = [f"{verdict.design} ({verdict.source}), controller {verdict.controller}: "
             f"{'PASS' if verdict.passed else 'FAIL'}"]
    for k, row in enumerate(rows):
        lines.append("  " + "  ".join(c.ljust(w) for c, w in zip(row[:5], widths, strict=True))
                     + "  " + row[5])
        if k == 0:
            lines.append("  " + "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _num(v: float) -> str:
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return f"{v:.4g}"


@dataclass
class GateResult:
    """The CI gate over several designs (:func:`check_designs`).

    Attributes
    ----------
    verdicts : list of Verdict
        One per design that could be verified.
    errors : list of (str, str)
        ``(design file, one-line message)`` for each design that could not be read or
        verified (bad input).
    """

    verdicts: list = field(default_factory=list)
    errors: list = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.errors and all(v.passed for v in self.verdicts)

    @property
    def exit_code(self) -> int:
        """0 all pass, 1 a requirement failed, 2 a design was bad input."""
        if self.errors:
            return 2
        return 0 if self.passed else 1


def check_designs(designs, *, runs: int | None = None, seed: int | None = None,
                  monte_carlo: bool = True, on_verdict=None, on_error=None) -> GateResult:
    """The CI gate: verify every design; a bad design is recorded and the others go on.

    Parameters
    ----------
    designs : sequence of Design, str or Path
        Loaded designs or design files.
    runs, seed : int, optional
        Monte Carlo overrides for every design.
    monte_carlo : bool
        Run the Monte Carlo where a design declares ``[uncertainty]``.
    on_verdict : callable, optional
        Called with each :class:`Verdict` as soon as it is known (the CLI prints it).
    on_error : callable, optional
        Called with ``(design file, message)`` for each design that is bad input.

    Returns
    -------
    GateResult
    """
    from ..design import Design, load_design
    from ..errors import FPControlError

    out = GateResult()
    for item in designs:
        where = str(getattr(item, "source", None) or getattr(item, "name", item))
        try:
            design = item if isinstance(item, Design) else load_design(item)
            v = verify_design(design, runs=runs, seed=seed, monte_carlo=monte_carlo)
        except FPControlError as e:
            out.errors.append((where, str(e)))
            if on_error is not None:
                on_error(where, str(e))
            continue
        out.verdicts.append(v)
        if on_verdict is not None:
            on_verdict(v)
    return out


def write_junit(verdicts, path, errors=()) -> Path:
    """JUnit XML: a testsuite per design, a testcase per requirement (failures named).

    Parameters
    ----------
    verdicts : sequence of Verdict
    path : str or Path
        The file to write (atomically; its directory is created).
    errors : sequence of (str, str), optional
        Designs that could not be verified: an errored ``load`` testcase each.
    """
    path = Path(path)
    root = ET.Element("testsuites", name="fpcontrol check")
    total = fails = 0
    for v in verdicts:
        suite = ET.SubElement(root, "testsuite", name=v.design, tests=str(len(v.results)),
                              failures=str(len(v.failures)), errors="0")
        ET.SubElement(ET.SubElement(suite, "properties"), "property", name="source", value=v.source)
        for r in v.results:
            case = ET.SubElement(suite, "testcase", classname=f"fpcontrol.check.{v.design}", name=r.name)
            if not r.passed:
                f = ET.SubElement(case, "failure", message=f"{r.name}: {r.text} failed", type="requirement")
                f.text = f"{r.name}: measured {_num(r.measured)} {r.unit}, required " \
                         f"{'<=' if r.comparison == 'max' else '>='} {_num(r.threshold)} {r.unit}. {r.detail}"
            else:
                ET.SubElement(case, "system-out").text = f"{r.text}. {r.detail}"
        total += len(v.results)
        fails += len(v.failures)
    for design, message in errors:
        suite = ET.SubElement(root, "testsuite", name=str(design), tests="1", failures="0", errors="1")
        case = ET.SubElement(suite, "testcase", classname=f"fpcontrol.check.{design}", name="load")
        ET.SubElement(case, "error", message=message, type="bad_input")
        total += 1
    root.set("tests", str(total))
    root.set("failures", str(fails))
    root.set("errors", str(len(errors)))
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".part")
    ET.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True)
    tmp.replace(path)
    return path
