"""The verdict on one design: margins, nominal nonlinear run, Monte Carlo, manoeuvre.

:func:`verify_design` synthesizes the controllers (:func:`fpcontrol.controllers.synthesis.synthesize`),
picks the one named by ``[requirements] controller`` and checks, each as a
:class:`~fpcontrol.verify.requirements.RequirementResult`:

* ``closed_loop_stable[discrete]`` and ``[continuous]`` — the linear loop with the delay
  (always);
* the declared margin requirements on both loop forms (``min_gain_margin_db[discrete]``...,
  ``min_damping_ratio[...]``);
* ``pinning`` (always) and the declared time-domain requirements on the **nominal
  nonlinear** run (fixed-step RK4 on the compiled image model, the step chosen by
  :func:`~fpcontrol.verify.closedloop.rk4_substeps` to hold the error below 1e-6 of the
  motion against DOP853 at rtol 1e-12; :data:`NOMINAL_INTEGRATOR`);
* ``min_pass_rate_pct`` on the Monte Carlo runs when declared (and ``[uncertainty]``);
* the design's ``[control.maneuver]``, flown on the nonlinear model (:func:`fly_maneuver`,
  integrated as the nominal run) and judged by ``[requirements.maneuver]``
  (``maneuver.pinning``, ``maneuver.max_overshoot_pct``...).

Every run that is flown is judged: a design that declares no thresholds, or flies a
manoeuvre without ``[requirements.maneuver]``, is *not judged* (neither pass nor fail;
:attr:`Verdict.status`), and the CI gate treats that as a failure unless told to allow it.

Runs of controllers designed on the linear model (LQR, LQI, linear MPC) carry their largest
excursion per axis as a fraction of the linear model's 5 % validity bound
(:meth:`Verdict.envelope_fractions`); ``max_envelope_fraction`` can gate it.

:func:`write_junit` writes one JUnit testcase per design × requirement.
"""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._display import Display, displayed
from .._format import fmt, fmt_measured, unit_text
from .._progress import Steps, stage
from ..design.requirements import BASIN_KEYS, ROBUST_KEYS, Requirements, Uncertainty
from ..errors import DesignError
from .closedloop import (
    ClosedLoopResult,
    Scenario,
    loop_equilibrium,
    rk4_substeps,
    simulate_closed_loop,
    state_from_deviation,
)
from .margins import loop_margins
from .montecarlo import MonteCarloResult, run_monte_carlo
from .requirements import (
    RequirementResult,
    check_margins,
    check_metrics,
    envelope_bound,
    envelope_fractions,
    judge,
)

#: How the nominal run and the manoeuvre integrate the nonlinear model: ``"rk4"`` (steps from
#: :func:`~fpcontrol.verify.closedloop.rk4_substeps`, compiled image model where it serves)
#: or ``"dop853"`` (rtol 1e-10 per sample, the integrator before issue 18: 3 to 50 ms per
#: sample against 0.1 to 1 ms).
NOMINAL_INTEGRATOR = "rk4"


def _integration(plant, controller) -> dict:
    """``simulate_closed_loop`` keywords of the nominal run and the manoeuvre."""
    if NOMINAL_INTEGRATOR == "dop853":
        return {"integrator": "dop853"}
    dt = getattr(controller, "sample_time", None) or plant.sample_time
    return {"integrator": "rk4", "substeps": rk4_substeps(plant, dt)}


__all__ = ["Verdict", "GateResult", "verify_design", "check_designs", "fly_maneuver", "write_junit",
           "format_table", "requirements_of", "uncertainty_of", "requirement_group", "PASS", "FAIL",
           "NOT_JUDGED", "LINEAR_CONTROLLERS", "envelope_bound", "NOMINAL_INTEGRATOR"]

#: Verdict statuses.
PASS, FAIL, NOT_JUDGED = "PASS", "FAIL", "NOT JUDGED"
#: Controllers designed on the linear model: their runs are held against its envelope.
LINEAR_CONTROLLERS = ("dlqr", "lqr", "dlqi", "lqi", "mpc")


def requirements_of(design) -> Requirements:
    """The design's ``[requirements]`` (defaults when the table is absent).

    Parameters
    ----------
    design : Design
    """
    return design.requirements or Requirements()


def uncertainty_of(design) -> Uncertainty | None:
    """The design's ``[uncertainty]``, or None.

    Parameters
    ----------
    design : Design
    """
    return design.uncertainty


def requirement_group(name: str) -> str:
    """The group a requirement result belongs to (the report's summary rows).

    Parameters
    ----------
    name : str
        A requirement result's name (``min_gain_margin_db[discrete]``, ``maneuver.min_gap_mm``).

    ``"stability"``, ``"margins"``, ``"robustness"``, ``"capture basin"``, ``"nominal run"``,
    ``"Monte Carlo"``, ``"manoeuvre"`` or ``"capture"`` (every one has its entry in the
    verdict's "caught by" sentence).
    """
    if name.startswith("maneuver."):
        return "manoeuvre"
    if name.startswith("capture."):
        return "capture"
    if name.startswith("closed_loop_stable"):
        return "stability"
    if name in ROBUST_KEYS:
        return "robustness"
    if name in BASIN_KEYS:
        return "capture basin"
    if "[" in name:
        return "margins"
    if name == "min_pass_rate_pct":
        return "Monte Carlo"
    return "nominal run"


def _names_by_form(names) -> str:
    """Requirement names with the loop forms they failed in, shortly:
    ``a[discrete], a[continuous], b`` -> ``a[discrete+continuous], b``."""
    forms: dict = {}
    for n in names:
        base, _, form = n.partition("[")
        forms.setdefault(base, []).append(form.rstrip("]"))
    return ", ".join(base if not any(fs) else f"{base}[{'+'.join(f for f in fs if f)}]"
                     for base, fs in forms.items())


#: Where each requirement group is judged, for :attr:`Verdict.caught_by`.
_CAUGHT_BY = {"stability": "the linear loop", "margins": "the linear loop",
              "robustness": "the worst-case search over the uncertainty box",
              "capture basin": "the energy certificate and the capture-basin atlas",
              "nominal run": "the nominal nonlinear run", "Monte Carlo": "the Monte Carlo runs",
              "manoeuvre": "the manoeuvre", "capture": "the capture sequence"}


@displayed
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
        In order: stability, margins, nominal run, Monte Carlo, manoeuvre (``maneuver.*``).
    margins : dict of str to LoopMargins
    nominal : ClosedLoopResult
    monte_carlo : MonteCarloResult or None
    maneuver : ClosedLoopResult or None
        The ``[control.maneuver]`` run (flown whenever the design declares one, unless
        ``verify_design(..., maneuver=False)``).
    maneuver_controller : str
        The controller that flew it.
    unjudged : list of str
        Runs flown without requirements to judge them (one sentence each); a verdict with
        any is :data:`NOT_JUDGED` unless something failed.
    envelope_bound : (6,) array or None
        The linear model's 5 % validity bound per axis (m, m, m, rad, rad, rad).
    robustness : WorstCaseMargins or None
        The worst-case search, when a worst-case margin requirement is declared.
    certificate : EnergyCertificate or None
        The passive energy certificate, when a basin requirement is declared.
    basin : BasinAtlas or None
        The ``[basin]`` atlas of the verified controller, when ``min_basin_box_mm`` is declared.
    feedback : str
        ``"state"`` or ``"output"`` (the controller flew on the estimator; the margin
        requirements judged the LQG loop, form ``"output"``).
    capture : CaptureRun or None
        The flown ``[[sequence]]`` (:func:`~fpcontrol.verify.capture.fly_sequence`).
    capture_monte_carlo : CaptureMonteCarlo or None
        Its Monte Carlo over the approach dispersions of ``[requirements.capture]``.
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
    unjudged: list = field(default_factory=list)
    envelope_bound: np.ndarray | None = None
    robustness: object = None
    certificate: object = None
    basin: object = None
    feedback: str = "state"
    capture: object = None
    capture_monte_carlo: object = None

    @property
    def failures(self) -> list[RequirementResult]:
        return [r for r in self.results if not r.passed]

    @property
    def status(self) -> str:
        """:data:`FAIL` when a requirement failed, else :data:`NOT_JUDGED` when a flown run
        has no requirements, else :data:`PASS`."""
        if self.failures:
            return FAIL
        return NOT_JUDGED if self.unjudged else PASS

    @property
    def passed(self) -> bool:
        """Every run judged and every requirement met."""
        return self.status == PASS

    @property
    def status_text(self) -> str:
        """The status with its reason: ``"NOT JUDGED: no requirements declared"``."""
        if self.status == NOT_JUDGED:
            return f"{NOT_JUDGED}: " + "; ".join(self.unjudged)
        n = len(self.results)
        return f"{self.status}: {n - len(self.failures)} of {n} requirement(s) met"

    @property
    def caught_by(self) -> str:
        """Which checks failed, by where they were judged; ``""`` when nothing failed.

        For example ``"caught by the linear loop (closed_loop_stable[discrete],
        min_gain_margin_db[discrete]); the nominal nonlinear run met its requirements (inputs
        at their limits on 93 % of samples)"``: a gain that destabilizes the linear loop can
        stay bounded on the nonlinear model when the actuators saturate, and the verdict
        says which check held the line.
        """
        fails = self.failures
        if not fails:
            return ""
        by: dict = {}
        for r in fails:
            by.setdefault(_CAUGHT_BY[requirement_group(r.name)], []).append(r.name)
        parts = {where: _names_by_form(names) for where, names in by.items()}
        tail = ""
        nominal = _CAUGHT_BY["nominal run"]
        if self.nominal is not None:
            m = self.nominal.metrics
            sat = getattr(m, "saturated_pct", None)
            how = "pinning " + ("lost" if getattr(m, "lost_pinning", False) else "held")
            if sat is not None:
                how += f", inputs at their limits on {fmt(sat, 3)} % of samples"
            if nominal in parts:
                parts[nominal] += f"; {how}"
            else:
                tail = f"; {nominal} met its requirements ({how})"
        return "caught by " + "; ".join(f"{where} ({what})" for where, what in parts.items()) + tail

    def groups(self) -> dict:
        """Requirement group -> ``(met, checked)`` in report order (:func:`requirement_group`)."""
        out: dict = {}
        for r in self.results:
            met, n = out.get(requirement_group(r.name), (0, 0))
            out[requirement_group(r.name)] = (met + int(r.passed), n + 1)
        return out

    def envelope_fractions(self, run: ClosedLoopResult | None = None) -> np.ndarray | None:
        """Largest excursion per axis over the 5 % validity bound of a run (the nominal run
        by default), or None without an envelope."""
        run = self.nominal if run is None else run
        if self.envelope_bound is None or run is None:
            return None
        return envelope_fractions(run.metrics, self.envelope_bound)

    def monte_carlo_envelope(self) -> tuple[np.ndarray, int] | None:
        """Worst Monte Carlo excursion per axis over the 5 % bound and the number of runs
        outside it on some axis (None without Monte Carlo or envelope)."""
        if self.monte_carlo is None or self.envelope_bound is None:
            return None
        f = np.array([envelope_fractions(m, self.envelope_bound) for m in self.monte_carlo.metrics])
        return np.nanmax(f, axis=0), int(np.sum(np.nanmax(f, axis=1) > 1.0))

    def to_dict(self) -> dict:
        from .._json import jsonable

        def run(r):
            if r is None:
                return None
            f = self.envelope_fractions(r) if self.linear_controller(r is self.maneuver) else None
            return {"status": r.status.value, "message": r.message, "integrator": r.integrator,
                    "metrics": r.metrics.to_dict(),
                    "linear_prediction_max_position_difference_m": r.linear_error(),
                    "envelope_fraction": None if f is None else jsonable(f)}

        out = {
            "design": self.design, "source": self.source, "controller": self.controller,
            "feedback": self.feedback,
            "status": self.status, "passed": self.passed, "unjudged": list(self.unjudged),
            "caught_by": self.caught_by,
            "requirements": [r.to_dict() for r in self.results],
            "margins": {k: v.to_dict() for k, v in self.margins.items()}, "nominal_run": run(self.nominal),
            "monte_carlo": None if self.monte_carlo is None else self.monte_carlo.to_dict(),
            "envelope_bound": None if self.envelope_bound is None else jsonable(self.envelope_bound),
        }
        if self.maneuver is not None:
            out["maneuver"] = {"controller": self.maneuver_controller, **run(self.maneuver)}
        if self.robustness is not None:
            out["worst_case_margins"] = self.robustness.to_dict()
        if self.certificate is not None:
            out["energy_certificate"] = self.certificate.to_dict()
        if self.basin is not None:
            out["basin"] = self.basin.summary()
        if self.capture is not None:
            out["capture"] = self.capture.to_dict()
            if self.capture_monte_carlo is not None:
                out["capture"]["monte_carlo"] = self.capture_monte_carlo.to_dict()
        return out

    def linear_controller(self, maneuver: bool = False) -> bool:
        """Whether the verified (or the manoeuvre's) controller is designed on the linear
        model: anything but the nonlinear MPC (a custom gain is linear)."""
        return (self.maneuver_controller if maneuver else self.controller) != "nmpc"

    def _display(self):
        failed = self.failures
        brief = [repr(self.design), self.status_text, f"{len(self.results)} requirement(s)",
                 f"controller {self.controller}"]
        if failed:
            brief.insert(2, "failed: " + ", ".join(r.name for r in failed[:3])
                         + (" …" if len(failed) > 3 else ""))
        return Display("Verdict", brief, [("design", self.design), ("status", self.status_text),
                                          ("controller", self.controller)]
                       + [(r.name, ("pass" if r.passed else "FAIL") + f": {r.text}")
                          for r in self.results])


def verify_design(design, *, runs: int | None = None, seed: int | None = None,
                  monte_carlo: bool = True, controller=None, controllers=None,
                  progress: bool | None = None, workers: int | None = None,
                  maneuver: bool = True, bands: int = 0, campaign=None) -> Verdict:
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
        Monte Carlo LocalCluster workers.
    maneuver : bool
        Fly and judge the design's ``[control.maneuver]`` when it declares one
        (:func:`fly_maneuver`, ``[requirements.maneuver]``) and its capture ``[[sequence]]``
        (:func:`~fpcontrol.verify.capture.fly_sequence`, ``[requirements.capture]``, with the
        capture Monte Carlo when ``monte_carlo``); False skips them (and says so in
        :attr:`Verdict.unjudged`).
    bands : int
        Keep the Monte Carlo envelopes over time on about this many samples
        (:class:`~fpcontrol.verify.montecarlo.MonteCarloBands`); 0 keeps none.
    campaign : CampaignOptions, optional
        Where the Monte Carlo runs and its store (:mod:`fpcontrol.verify.campaign`).

    Returns
    -------
    Verdict

    Raises
    ------
    DesignError
        The requirements name a controller the design does not declare; synthesis errors.
    """
    from ..controllers.synthesis import synthesize
    from ..plant.envelope import validity_envelope

    req = requirements_of(design)
    unc = uncertainty_of(design)
    where = str(design.source) if design.source is not None else f"design {design.name!r}"
    man = design.control.maneuver
    fly = man is not None and maneuver
    wanted = {req.controller} | ({man.controller} if fly else set())
    if design.capture is not None:
        wanted |= {p.controller for p in design.capture.phases}
    if controllers is not None:
        cs = controllers
    else:
        with stage("synthesize"):
            cs = synthesize(design, mpc="mpc" in wanted, nmpc="nmpc" in wanted)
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
    bound = envelope_bound(validity_envelope(design.interface, plant.equilibrium))
    req = dataclasses.replace(req, envelope_bound=bound)
    verdict = Verdict(design=design.name, source=where, controller=name, envelope_bound=bound)
    if not req.thresholds:
        verdict.unjudged.append("no requirements declared" if design.requirements is None else
                                "no requirements declared ([requirements] sets no threshold)")
    limits = design.model.input_limits
    scales = getattr(cs.weights, "state_scale", None)
    if scales is not None and len(scales) != 12:
        scales = None
    output = req.feedback == "output"
    if output and cs.kalman is None:
        raise DesignError(f"{where}: [requirements] feedback = 'output' needs [[sensors]] that see every "
                          "mode (synthesis built no Kalman filter)")
    estimator = cs.estimator if output else None
    verdict.feedback = req.feedback
    # margins: both state-feedback forms, and the sampled loop with the estimator (LQG)
    forms = [(True, None), (False, None)] + ([(True, cs.kalman)] if output else [])
    for disc, kf in forms:
        label = ("discrete" if disc else "continuous") + ("" if kf is None else ", with the Kalman filter")
        with stage(f"margins ({label})"):
            m = loop_margins(plant, ctrl, discrete=disc, delay_samples=req.delay_samples,
                             input_scale=limits, state_scale=scales, estimator=kf)
        verdict.margins[m.form] = m
        what = "spectral radius" if disc else "largest real part"
        loop = "linear loop" if kf is None else "LQG loop (steady-state Kalman filter)"
        verdict.results.append(RequirementResult(
            name=f"closed_loop_stable[{m.form}]", measured=m.spectral_abscissa,
            threshold=1.0 if disc else 0.0, unit="1" if disc else "1/s", comparison="max",
            passed=m.stable, detail=f"{what}, {loop}, {req.delay_samples}-sample delay"
            + _slowest_mode(m.spectral_abscissa, disc, m.sample_time)))
    # the margin requirements judge the loop that flies: with output feedback the LQG loop
    # (the state-feedback margins are reported beside it, not gated)
    gated = {k: v for k, v in verdict.margins.items() if (k == "output") == output}
    verdict.results += check_margins(gated, req)
    # worst case over the [uncertainty] box, the energy certificate and the capture basin
    # (their campaigns keep no store: the Monte Carlo's --store is its own)
    side = None if campaign is None else dataclasses.replace(campaign, store=None, fresh=False)
    if req.robust:
        from .robust import judge_worst_case

        with stage("worst-case margins"):
            verdict.robustness, found = judge_worst_case(design, ctrl, plant, req, controller_name=name,
                                                         campaign=side, state_scale=scales)
        verdict.results += found
    if req.basin:
        from .basin import judge_basin

        with stage("energy certificate and capture basin"):
            verdict.certificate, verdict.basin, found = judge_basin(design, cs, req, campaign=side)
        verdict.results += found
    # nominal nonlinear run
    eq = loop_equilibrium(plant)  # for a free target: the chaser relative to the target
    x0 = state_from_deviation(np.r_[req.initial_offset, np.zeros(3), req.initial_rotation, np.zeros(3)], eq)
    scen = Scenario(duration=req.duration, x0=x0, reference=reference, delay_samples=req.delay_samples)
    with stage(f"nominal run ({name}, {req.duration:g} s)"):
        nominal = simulate_closed_loop(design.model, plant, ctrl, scen, **_integration(plant, ctrl),
                                       settling_band_pct=req.settling_band_pct,
                                       settling_band=req.settling_band, min_gap_required=req.min_gap,
                                       progress=Steps("nominal run"), estimator=estimator)
    verdict.nominal = nominal
    verdict.results += check_metrics(nominal.metrics, req)
    # Monte Carlo
    if "min_pass_rate_pct" in req.thresholds:
        if unc is None:
            raise DesignError(f"{where}: [requirements] min_pass_rate_pct needs an [uncertainty] table")
        if monte_carlo:
            with stage("Monte Carlo"):
                mc = run_monte_carlo(design, plant, ctrl, req, unc, runs=runs, seed=seed,
                                     reference=reference, progress=progress, workers=workers,
                                     bands=bands, campaign=campaign, estimator=estimator)
            verdict.monte_carlo = mc
            worst = [k for k, v in mc.per_requirement.items() if v["pass_rate_pct"] < 100.0]
            detail = f"{mc.runs} runs, seed {mc.seed}; {mc.lost_pinning} lost pinning"
            if worst:
                detail += "; failing: " + ", ".join(f"{k} {fmt(mc.per_requirement[k]['pass_rate_pct'])} %"
                                                    for k in worst)
            verdict.results.append(judge("min_pass_rate_pct", "min_pass_rate_pct", mc.pass_rate_pct,
                                         req.thresholds["min_pass_rate_pct"], detail))
    elif unc is not None and monte_carlo and runs:
        with stage("Monte Carlo"):
            verdict.monte_carlo = run_monte_carlo(design, plant, ctrl, req, unc, runs=runs, seed=seed,
                                                  reference=reference, progress=progress,
                                                  workers=workers, bands=bands, campaign=campaign,
                                                  estimator=estimator)
    # the manoeuvre
    if man is not None and not maneuver:
        verdict.unjudged.append("[control.maneuver] was not flown (maneuver=False)")
    elif man is not None:
        mreq = req.maneuver
        verdict.maneuver_controller = man.controller
        # with output feedback the manoeuvre flies on the EKF too (initialized from the
        # first pose fix: see MultiplicativeEKF's acquisition)
        with stage(f"manoeuvre ({man.controller}, {man.duration:g} s)"):
            verdict.maneuver = fly_maneuver(design, cs, delay_samples=req.delay_samples,
                                            requirements=mreq, progress=Steps("manoeuvre"),
                                            output_feedback=output)
        if mreq is None or not mreq.thresholds:
            verdict.unjudged.append("[control.maneuver] is flown but no [requirements.maneuver] "
                                    "thresholds judge it")
        bound_m = bound if man.controller in LINEAR_CONTROLLERS else None
        if mreq is not None:
            if "max_envelope_fraction" in mreq.thresholds and bound_m is None:
                raise DesignError(f"{where}: [requirements.maneuver] max_envelope_fraction applies to "
                                  f"controllers designed on the linear model, not [control.maneuver] "
                                  f"controller = {man.controller!r}")
            verdict.results += check_metrics(verdict.maneuver.metrics, mreq, prefix="maneuver.",
                                             envelope_bound=bound_m)
    # the capture sequence
    if design.capture is not None and not maneuver:
        verdict.unjudged.append("the capture [[sequence]] was not flown (maneuver=False)")
    elif design.capture is not None:
        from .capture import capture_monte_carlo, check_capture, fly_sequence

        verdict.capture = fly_sequence(design, cs)
        creq = req.capture
        if creq is None:
            verdict.unjudged.append("the capture [[sequence]] is flown but no [requirements.capture] "
                                    "judges it")
        else:
            n_mc = creq.runs if runs is None else min(int(runs), creq.runs)
            if monte_carlo and n_mc:
                verdict.capture_monte_carlo = capture_monte_carlo(design, cs, runs=n_mc, seed=seed,
                                                                  requirements=creq)
            verdict.results += check_capture(verdict.capture, creq, verdict.capture_monte_carlo)
    return verdict


def fly_maneuver(design, controllers, *, delay_samples: int = 0,
                 requirements=None, output_feedback: bool = False,
                 progress=None) -> ClosedLoopResult | None:
    """Fly the design's ``[control.maneuver]`` on the nonlinear model (integrated as the
    nominal run: :data:`NOMINAL_INTEGRATOR`).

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
    requirements : ManeuverRequirements, optional
        ``[requirements.maneuver]``: its reference band and required gap set the run's
        metrics (settling into the band, the gap violation); the defaults otherwise.
    output_feedback : bool
        Fly the controller on the estimate of the design's sensors and EKF
        (:attr:`ControllerSet.estimator`) instead of the true state.
    progress : callable, optional
        ``progress(done_fraction)`` during the run (see :func:`simulate_closed_loop`).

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
    band = {} if requirements is None else {
        "settling_band_pct": requirements.settling_band_pct, "settling_band": requirements.settling_band,
        "min_gap_required": requirements.min_gap}
    est = controllers.estimator if output_feedback else None
    ctrl = controllers[man.controller]
    return simulate_closed_loop(design.model, plant, ctrl, scen, **_integration(plant, ctrl),
                                estimator=est, progress=progress, **band)


def _slowest_mode(abscissa: float, discrete: bool, dt) -> str:
    """``"; slowest time constant ... s"`` for a stable loop (the spectral radius of a
    slow filter mode reads 0.9999994: its time constant says what it means)."""
    if discrete:
        if not (0.0 < abscissa < 1.0) or not dt:
            return ""
        tau = -float(dt) / math.log(abscissa)
    else:
        if not abscissa < 0.0:
            return ""
        tau = -1.0 / abscissa
    return f"; slowest time constant {fmt(tau, 3)} s" if math.isfinite(tau) else ""


def format_table(verdict: Verdict) -> str:
    """A plain-text table: requirement, measured, threshold, unit, verdict, detail.

    Parameters
    ----------
    verdict : Verdict
        One design's verdict.

    The first line is the design's status (:attr:`Verdict.status_text`); numbers come from
    the one formatter of CLI, JUnit and report (:func:`fpcontrol._format.fmt`), and a
    dimensionless value shows no unit.
    """
    rows = [("requirement", "measured", "threshold", "unit", "result", "detail")]
    for r in verdict.results:
        op = "<=" if r.comparison == "max" else ">="
        if r.name.endswith("pinning"):
            measured, threshold = ("held" if r.passed else "lost"), "held"
        elif r.name == "capture.captured":
            measured, threshold = ("captured" if r.passed else "not captured"), "captured"
        else:
            measured, threshold = fmt_measured(r.measured, r.threshold), f"{op} {fmt(r.threshold)}"
        rows.append((r.name, measured, threshold, unit_text(r.unit), "PASS" if r.passed else "FAIL",
                     r.detail))
    widths = [max(len(row[i]) for row in rows) for i in range(5)]
    lines = [f"{verdict.design} ({verdict.source}), controller {verdict.controller}: {verdict.status_text}"]
    if verdict.caught_by:
        lines.append(f"  {verdict.caught_by}")
    for k, row in enumerate(rows):
        lines.append(("  " + "  ".join(c.ljust(w) for c, w in zip(row[:5], widths, strict=True))
                      + "  " + row[5]).rstrip())
        if k == 0:
            lines.append("  " + "  ".join("-" * w for w in widths))
    return "\n".join(lines)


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
    allow_empty : bool
        A design that is :data:`NOT_JUDGED` (no requirements, or a flown run without
        them) does not fail the gate.
    """

    verdicts: list = field(default_factory=list)
    errors: list = field(default_factory=list)
    allow_empty: bool = False

    @property
    def passed(self) -> bool:
        return self.exit_code == 0

    @property
    def exit_code(self) -> int:
        """0 all pass, 1 a requirement failed (or a design is not judged, unless allowed),
        2 a design was bad input."""
        if self.errors:
            return 2
        if any(v.status == FAIL for v in self.verdicts):
            return 1
        if not self.allow_empty and any(v.status == NOT_JUDGED for v in self.verdicts):
            return 1
        return 0


def check_designs(designs, *, runs: int | None = None, seed: int | None = None,
                  monte_carlo: bool = True, on_verdict=None, on_error=None,
                  allow_empty: bool = False, campaign=None) -> GateResult:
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
    allow_empty : bool
        Let designs that are not judged (no requirements declared) pass the gate.
    campaign : CampaignOptions, optional
        Where the Monte Carlo runs; a store gets one sub-directory per design name.

    Returns
    -------
    GateResult
    """
    from ..design import Design, load_design
    from ..errors import FPControlError

    out = GateResult(allow_empty=allow_empty)
    for item in designs:
        where = str(getattr(item, "source", None) or getattr(item, "name", item))
        try:
            design = item if isinstance(item, Design) else load_design(item)
            v = verify_design(design, runs=runs, seed=seed, monte_carlo=monte_carlo,
                              campaign=None if campaign is None else campaign.for_design(design.name))
        except FPControlError as e:
            out.errors.append((where, str(e)))
            if on_error is not None:
                on_error(where, str(e))
            continue
        out.verdicts.append(v)
        if on_verdict is not None:
            on_verdict(v)
    return out


def write_junit(verdicts, path, errors=(), *, allow_empty: bool = False) -> Path:
    """JUnit XML: a testsuite per design, a testcase per requirement (failures named).

    A design that is not judged gets a ``requirements_declared`` testcase: a failure
    naming what is missing, or skipped with ``allow_empty``. The texts are sentences
    (:attr:`RequirementResult.sentence`).

    Parameters
    ----------
    verdicts : sequence of Verdict
    path : str or Path
        The file to write (atomically; its directory is created).
    errors : sequence of (str, str), optional
        Designs that could not be verified: an errored ``load`` testcase each.
    allow_empty : bool
        Designs without requirements are skipped rather than failed (``check --allow-empty``).

    Raises
    ------
    OutputError
        ``path`` is a directory or cannot be written (one line; nothing partial is left).
    """
    from .._checks import printable
    from .._files import atomic_file
    from ..errors import OutputError

    def x(text) -> str:
        # ElementTree escapes & < > and quotes, not the characters XML 1.0 forbids (NUL, ESC,
        # BEL, U+FFFE...): those are written as visible escapes, so any name parses
        return printable(str(text))

    def sub(parent, tag, **attrs):
        return ET.SubElement(parent, tag, {k: x(v) for k, v in attrs.items()})

    path = Path(path)
    root = ET.Element("testsuites", name="fpcontrol check")
    total = fails = skipped = 0
    for v in verdicts:
        n_fail = len(v.failures)
        extra = 1 if v.unjudged else 0
        unjudged_fails = extra if (extra and not allow_empty) else 0
        suite = sub(root, "testsuite", name=v.design, tests=str(len(v.results) + extra),
                    failures=str(n_fail + unjudged_fails), errors="0", skipped=str(extra - unjudged_fails))
        sub(sub(suite, "properties"), "property", name="source", value=v.source)
        for r in v.results:
            case = sub(suite, "testcase", classname=f"fpcontrol.check.{v.design}", name=r.name)
            if not r.passed:
                f = sub(case, "failure", message=r.sentence, type="requirement")
                f.text = x(r.sentence)
            else:
                sub(case, "system-out").text = x(r.sentence)
        if extra:
            case = sub(suite, "testcase", classname=f"fpcontrol.check.{v.design}",
                       name="requirements_declared")
            text = "Not judged: " + "; ".join(v.unjudged) + "."
            if allow_empty:
                sub(case, "skipped", message=text)
            else:
                f = sub(case, "failure", message=text, type="not_judged")
                f.text = x(text + " Declare thresholds in [requirements] (and [requirements.maneuver]) "
                           "or run fpcontrol check --allow-empty.")
        if v.caught_by:
            sub(suite, "system-out").text = x(v.caught_by)
        total += len(v.results) + extra
        fails += n_fail + unjudged_fails
        skipped += extra - unjudged_fails
    for design, message in errors:
        suite = sub(root, "testsuite", name=str(design), tests="1", failures="0", errors="1")
        case = sub(suite, "testcase", classname=f"fpcontrol.check.{design}", name="load")
        sub(case, "error", message=message, type="bad_input")
        total += 1
    root.set("tests", str(total))
    root.set("failures", str(fails))
    root.set("errors", str(len(errors)))
    root.set("skipped", str(skipped))
    with atomic_file(path, OutputError) as tmp:
        ET.ElementTree(root).write(tmp, encoding="utf-8", xml_declaration=True)
    return path
