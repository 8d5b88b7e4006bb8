"""A capture from a distance, flown as the design's ``[[sequence]]`` on the nonlinear model.

The chaser starts at the design's ``[initial]`` state with the superconductors in
``[capture] thermal_states`` (warm: no force). Each phase of the sequence
(:mod:`fpcontrol.design.capture`) flies its controller at its own sample time (ZOH) while
the nonlinear model is integrated by the package's one event-aware integrator
(:class:`~fpcontrol.plant.simulation.EventIntegrator`, DOP853); the phase's exit guard and
its timeout are integrator events, so a transition happens at the instant the guard holds,
not at a sample boundary. The ``cool`` phase ends with the cooling event
(:func:`~fpcontrol.plant.thermal.cool`): the frozen images are set from the relative pose at
that instant, the model becomes the field-cooled one, and the pinned-phase controller
(designed on the ``[field_cooling]`` plant) takes over about the **new** equilibrium with a
bumpless transfer — the step between the last approach input and the pinned law's first
one is added back and decays with the time constant ``[capture] transfer_time_s``.

A ``release`` phase warms the superconductors at its entry (the well is gone; the chaser
leaves on its thrusters or its momentum). A run ends ``"captured"`` (the last phase
completed with the well formed), ``"timeout"``
(a phase timed out with ``on_timeout = "fail"``), ``"contact"`` or ``"escaped"`` (the
integrator's terminal events), and records every phase's entry and exit times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .._format import fmt
from ..errors import DesignError
from ..plant.rotations import rotation_matrix
from ..plant.simulation import EventIntegrator, image_interface, pose_in_superconductor_frame
from ..plant.thermal import CoolingGuard, cool, relative_speed
from ..plant.twobody import TwoBody, find_two_body_equilibrium
from .closedloop import as_policy, deviation_from_state
from .requirements import RequirementResult

__all__ = ["PhaseRecord", "CaptureRun", "CaptureMonteCarlo", "fly_sequence",
           "check_capture", "capture_monte_carlo", "wilson_interval", "OUTCOMES",
           "CAPTURE_MC_METHODS", "perturbed_plants"]

#: How a sequence ends.
OUTCOMES = ("captured", "timeout", "contact", "escaped", "failed")


@dataclass(frozen=True)
class PhaseRecord:
    """One phase flown.

    Attributes
    ----------
    name : str
        The phase's name.
    kind : str
        Its kind (``approach``, ``cool``, ...).
    t_start, t_end : float, s
        Entry and exit times.
    ended : str
        ``"exit"`` (its guard held), ``"timeout"``, ``"contact"``, ``"escaped"`` or
        ``"failed"``.
    """

    name: str
    kind: str
    t_start: float
    t_end: float
    ended: str

    def to_dict(self) -> dict:
        return {"name": self.name, "kind": self.kind, "t_start_s": self.t_start,
                "t_end_s": self.t_end, "ended": self.ended}


@dataclass(frozen=True)
class CaptureRun:
    """A flown sequence (:func:`fly_sequence`).

    Attributes
    ----------
    t : (n,) array, s
        Control instants and event instants.
    x : (n, 13) or (n, 26) array
        States at ``t``.
    rel : (n, 13) array
        The chaser relative to the superconductors (their frame).
    u : (n, m) array
        The input applied from ``t[k]`` (the last row repeats the one before).
    phase : (n,) int array
        Index into ``records`` of the phase each sample belongs to.
    energy : (n,) array, J
        Mechanical energy of each sample on its phase's model (the well's energy after
        cooling).
    records : tuple of PhaseRecord
    outcome : str
        One of :data:`OUTCOMES`.
    message : str
    t_cool : float or None, s
    speed_at_cooling : float or None, m/s
    cooling_position : (3,) array or None, m
        The relative position at the cooling instant (superconductors' frame).
    docked_position : (3,) array, m
        The nominal cooling (docked) pose of the design.
    min_gap : float, m
        Smallest magnet-to-superconductor gap over the samples (and 0 at a contact).
    delta_v : float, m/s
        Thruster impulse over the chaser's mass.
    time_to_capture : float, s
        End of the ``capture`` phase (``inf`` if never reached).
    final_position_error : float, m
    final_attitude_error : float, rad
    """

    t: np.ndarray
    x: np.ndarray
    rel: np.ndarray
    u: np.ndarray
    phase: np.ndarray
    energy: np.ndarray
    records: tuple
    outcome: str
    message: str
    t_cool: float | None
    speed_at_cooling: float | None
    cooling_position: np.ndarray | None
    docked_position: np.ndarray
    min_gap: float
    delta_v: float
    time_to_capture: float
    final_position_error: float
    final_attitude_error: float

    @property
    def captured(self) -> bool:
        return self.outcome == "captured"

    def to_dict(self) -> dict:
        """JSON-ready summary (no time histories)."""
        def num(v):
            return None if v is None or not np.isfinite(v) else float(v)

        return {"outcome": self.outcome, "message": self.message,
                "phases": [r.to_dict() for r in self.records], "t_cool_s": num(self.t_cool),
                "speed_at_cooling_mm_s": None if self.speed_at_cooling is None
                else 1e3 * self.speed_at_cooling,
                "min_gap_mm": 1e3 * self.min_gap, "delta_v_mm_s": 1e3 * self.delta_v,
                "time_to_capture_s": num(self.time_to_capture),
                "final_position_error_mm": 1e3 * self.final_position_error,
                "final_attitude_error_deg": math.degrees(self.final_attitude_error)}


@dataclass(frozen=True)
class _Pose:
    position: np.ndarray
    quaternion: np.ndarray


def _angle(q1, q2) -> float:
    d = abs(float(np.dot(q1, q2)) / (np.linalg.norm(q1) * np.linalg.norm(q2)))
    return 2.0 * float(np.arccos(min(1.0, d)))


class _Setup:
    """What every run of one design shares: the warm model, the guidance, the pinned
    controllers, the docked pose."""

    def __init__(self, design, controllers=None):
        from ..controllers.approach import ApproachGuidance, approach_plant
        from ..controllers.synthesis import synthesize

        cap = design.capture
        if cap is None:
            raise DesignError(f"design {design.name!r} declares no [capture] / [[sequence]]")
        self.design, self.cap = design, cap
        model = design.model
        itf = image_interface(model)
        warm_itf = itf.with_thermal_states(cap.thermal_states)
        self.warm = model.with_interface(warm_itf) if isinstance(model, TwoBody) else warm_itf
        cp = cap.cool_phase
        self.docked = _Pose(np.asarray(cp.cooling_position if cp.cooling_position is not None
                                       else itf.fc_position, dtype=float), itf.fc_quaternion.copy())
        CoolingGuard(position=self.docked.position, quaternion=self.docked.quaternion,
                     where=cp.where + " cooling_position_m").check_against(self.warm)
        # pinned controllers the sequence names
        pinned = {p.controller for p in cap.phases if p.controller not in ("approach", "none")}
        self.cs = controllers
        if pinned and self.cs is None:
            self.cs = synthesize(design, mpc="mpc" in pinned, nmpc="nmpc" in pinned)
        self.pinned = {}
        for name in pinned:
            if name not in self.cs:
                raise DesignError(f"{cp.where}: controller {name!r} was not synthesized "
                                  f"(available: {', '.join(self.cs.names)})")
            self.pinned[name] = self.cs[name]
        self.pinned_dt = float(design.sample_time or (self.cs.plant.sample_time if self.cs else 0.01))
        # the approach guidance on the force and torque inputs of the chaser
        alloc = model.input_allocation()
        Fa, Ta = alloc[0], alloc[1]
        limits = model.input_limits
        self.guided = np.array([i for i in range(model.n_inputs)
                                if (np.any(Fa[:, i]) or np.any(Ta[:, i])) and np.isfinite(limits[i])])
        if self.guided.size == 0:
            raise DesignError(f"{cap.phases[0].where}: the approach needs force and torque actuators "
                              "with limits ([actuators])")
        mean_motion = getattr(model, "mean_motion", 0.0)
        Rt = rotation_matrix(design.initial_state[19:23]) if isinstance(model, TwoBody) else np.eye(3)
        A, B = approach_plant(itf.body.mass, itf.body.inertia, Fa[:, self.guided], Ta[:, self.guided],
                              mean_motion=mean_motion, target_rotation=Rt,
                              chaser_rotation=rotation_matrix(self.docked.quaternion))
        normals = np.array([s.normal for s in itf.superconductors])
        axis = normals.mean(axis=0)
        self.axis = axis / np.linalg.norm(axis)
        self.guidance = ApproachGuidance(
            A, B, limits[self.guided], sample_time=cap.approach_sample_time,
            horizon=cap.approach_horizon, state_max=cap.approach_state_max, axis=self.axis,
            cone_half_angle=cap.cone_half_angle, apex_behind=cap.cone_apex_behind,
            terminal_speed=cap.terminal_speed, glide_slope=cap.glide_slope,
            inputs=[model.input_names[i] for i in self.guided])
        self.force_alloc = Fa
        self.limits = limits
        self.warm_integrator = None


def fly_sequence(design, controllers=None, *, x0=None, navigation_error=None,
                 cooling_delay: float = 0.0, rtol: float = 1e-9, atol: float = 1e-12,
                 setup=None, model=None) -> CaptureRun:
    """Fly the design's ``[[sequence]]`` on the nonlinear model.

    Parameters
    ----------
    design : Design
        A design with ``[capture]`` and ``[[sequence]]``.
    controllers : ControllerSet, optional
        Synthesized controllers (the pinned phases'); synthesized when needed.
    x0 : (13,) or (26,) array, optional
        Initial state; the design's ``[initial]`` state by default.
    navigation_error : (3,) array, m, optional
        Error of the relative position the approach believes (constant): the guidance
        and the cooling guard fly to the cooling pose minus this.
    cooling_delay : float, s
        Extra delay of the cooling event after the ``cool`` phase's ``delay_s``.
    rtol, atol : float
        DOP853 tolerances.
    setup : optional
        A shared set-up of an earlier call (Monte Carlo); built here by default.
    model : Interface or TwoBody, optional
        The plant flown, warm as ``[capture] thermal_states`` says (a Monte Carlo run's
        perturbed plant); the design's by default. The guidance and the pinned controllers
        stay those designed on the nominal plant.

    Returns
    -------
    CaptureRun

    Raises
    ------
    DesignError
        No ``[capture]``, or a phase's controller that was not synthesized.
    """
    S = setup if setup is not None else _Setup(design, controllers)
    cap = S.cap
    if model is None or model is S.warm:
        model = S.warm
        if S.warm_integrator is None:
            S.warm_integrator = EventIntegrator(model, rtol=rtol, atol=atol)
        warm, warm_integ = model, S.warm_integrator
    else:
        warm, warm_integ = model, EventIntegrator(model, rtol=rtol, atol=atol)
    integ = warm_integ
    itf = image_interface(model)
    x = np.array(design.initial_state if x0 is None else x0, dtype=float)
    nav = np.zeros(3) if navigation_error is None else np.asarray(navigation_error, dtype=float)
    aim = _Pose(S.docked.position - nav, S.docked.quaternion)
    nu = model.n_inputs
    mass = float(itf.body.mass)
    T, X, U, P, models = [0.0], [x.copy()], [], [], []
    records, outcome, message = [], None, ""
    t, eq, t_cool, v_cool, r_cool = 0.0, None, None, None, None
    u_prev = np.zeros(nu)
    bump = None  # (offset (nu,), t_switch)
    delta_v = 0.0
    min_gap = float(np.min(itf.gaps(*pose_in_superconductor_frame(model, x))))
    time_to_capture = math.inf
    ph = cap.phases[0]
    visits = 0
    while outcome is None:
        visits += 1
        if visits > 10 * len(cap.phases):  # on_timeout loops: a reported failure, not a hang
            outcome, message = "timeout", "the sequence re-entered its phases too often"
            break
        t_enter = t
        ctrl = ph.controller
        if ph.kind == "release" and eq is not None:
            # warming: the superconductors go normal, the well is gone
            model, integ = warm, warm_integ
            itf = image_interface(model)
        if ctrl == "approach":
            S.guidance.reset()
            dt = cap.approach_sample_time
        elif ctrl == "none":
            dt = cap.approach_sample_time if eq is None else S.pinned_dt
        else:
            policy = as_policy(S.pinned[ctrl])
            policy.reset(1)
            dt = float(getattr(policy, "sample_time", None) or S.pinned_dt)
        # the phase's exit guard and its timeout, as integrator events
        if ph.kind == "approach":
            exit_g = CoolingGuard(position=aim.position, quaternion=aim.quaternion,
                                  position_tolerance=ph.position_tolerance,
                                  attitude_tolerance=ph.attitude_tolerance,
                                  speed_limit=ph.speed_limit, where=ph.where).function(model)
        elif ph.kind == "cool":
            exit_g = _at_time(t_enter + ph.delay + float(cooling_delay))
        elif ph.kind == "capture":
            if eq is None:
                raise DesignError(f"{ph.where}: a 'capture' phase needs the well: put it after 'cool'")
            rp = getattr(eq, "relative", eq)
            exit_g = CoolingGuard(position=rp.position, quaternion=rp.quaternion,
                                  position_tolerance=ph.position_tolerance,
                                  attitude_tolerance=ph.attitude_tolerance,
                                  speed_limit=ph.speed_limit, where=ph.where).function(model)
        else:
            exit_g = _at_time(t_enter + ph.duration)
        t_out = t_enter + ph.timeout
        guards = (exit_g, _at_time(t_out))
        ended = None
        while ended is None:
            if exit_g(t, x) <= 0.0:
                ended = "exit"
                break
            if t >= t_out:
                ended = "timeout"
                break
            # the control law at this instant
            if ctrl == "approach":
                dx = deviation_from_state(x, aim)
                res = S.guidance.step(dx)
                u = np.zeros(nu)
                u[S.guided] = res.u
            elif ctrl == "none":
                u = np.zeros(nu)
            else:
                dx = deviation_from_state(x, eq)
                xr = model.relative_states(x) if isinstance(model, TwoBody) else x
                u = np.asarray(policy.step(dx[None], xr[None], np.zeros(12))[0], dtype=float).ravel()
                if bump is None and t_cool is not None:
                    bump = (u_prev - u, t)
                if bump is not None:
                    u = u + bump[0] * math.exp(-(t - bump[1]) / cap.transfer_time)
            u = np.clip(u, -S.limits, S.limits)
            seg = integ.integrate(x, (t, min(t + dt, t_out)), u, guards=guards, max_step=dt)
            if seg.x.shape[0] > 1:
                pose = pose_in_superconductor_frame(model, seg.x[1:])
                min_gap = min(min_gap, float(np.min(itf.gaps(*pose))))
            t_new = float(seg.t[-1])
            F = S.force_alloc @ u
            delta_v += float(np.linalg.norm(F)) / mass * (t_new - t)
            x, t = seg.x_final.copy(), t_new
            u_prev = u
            U.append(u)
            P.append(len(records))
            models.append(model)
            T.append(t)
            X.append(x.copy())
            if seg.status in ("contact", "escaped", "failed"):
                ended = seg.status
                if seg.status == "contact":
                    min_gap = 0.0
                break
            if seg.status == "guard":
                ended = "exit" if seg.guard == 0 else "timeout"
        records.append(PhaseRecord(ph.name, ph.kind, t_enter, t, ended))
        if ended in ("contact", "escaped", "failed"):
            outcome = ended
            message = f"{ended} in phase {ph.name!r} at t = {fmt(t)} s"
            break
        if ended == "timeout":
            if ph.on_timeout == "fail":
                outcome = "timeout"
                message = f"phase {ph.name!r} timed out after {fmt(ph.timeout)} s"
                break
            ph = cap.phase(ph.on_timeout)
            continue
        if ph.kind == "cool":
            t_cool, v_cool = t, relative_speed(model, x)
            r_cool = pose_in_superconductor_frame(model, x)[0].copy()
            model = cool(model, x)
            itf = image_interface(model)
            integ = EventIntegrator(model, rtol=rtol, atol=atol)
            eq = _pinned_equilibrium(model, x)
        if ph.kind == "capture":
            time_to_capture = t
        if ph.next is None:
            outcome = "captured" if eq is not None else "timeout"
            released = any(r.kind == "release" for r in records)
            message = ("the sequence ended without cooling" if eq is None else
                       "captured, then released" if released else "held in the well at the end")
            break
        ph = cap.phase(ph.next)
    models.append(model)
    U.append(U[-1] if U else np.zeros(nu))
    P.append(max(len(records) - 1, 0))
    Xa = np.array(X)
    rel = model.relative_states(Xa) if isinstance(model, TwoBody) else Xa
    # the energy of each sample on the model of its interval, one batched call per model
    # (at a contact a magnet sits on the surface, on its own mirror image: that sample's
    # energy is not finite, and says so with nan rather than a warning)
    E = np.zeros(len(X))
    for m in {id(mm): mm for mm in models}.values():
        idx = np.array([k for k, mm in enumerate(models) if mm is m])
        with np.errstate(divide="ignore", invalid="ignore"):
            E[idx] = np.atleast_1d(m.energy(Xa[idx], np.zeros((idx.size, nu))))
    if outcome != "captured":
        time_to_capture = math.inf
    return CaptureRun(
        t=np.array(T), x=Xa, rel=rel, u=np.array(U), phase=np.array(P), energy=E,
        records=tuple(records), outcome=outcome, message=message, t_cool=t_cool,
        speed_at_cooling=v_cool, cooling_position=r_cool, docked_position=S.docked.position.copy(),
        min_gap=min_gap, delta_v=delta_v, time_to_capture=time_to_capture,
        final_position_error=float(np.linalg.norm(rel[-1, 0:3] - S.docked.position)),
        final_attitude_error=_angle(rel[-1, 6:10], S.docked.quaternion))


def _at_time(t_fire: float):
    """A guard that falls through zero at ``t_fire`` (s)."""
    def guard(t, _x):
        return t_fire - t
    return guard


def _pinned_equilibrium(model, x):
    """The equilibrium of the just-cooled model (the pinned controller's new origin)."""
    from ..plant.equilibrium import find_equilibrium

    if isinstance(model, TwoBody):
        return find_two_body_equilibrium(model, target_pose=(x[13:16], x[19:23]))
    return find_equilibrium(model)


# ---------------------------------------------------------------------------- judging
def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95 % by default).

    Parameters
    ----------
    successes : int
        Number of successes.
    n : int
        Number of trials (> 0).
    z : float
        Standard-normal quantile (1.96 for 95 %).

    Returns
    -------
    (low, high) : floats in [0, 1]
    """
    if n <= 0:
        raise ValueError(f"wilson_interval needs n > 0, got {n}")
    p = successes / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


@dataclass(frozen=True)
class CaptureMonteCarlo:
    """The capture Monte Carlo (:func:`capture_monte_carlo`).

    Attributes
    ----------
    runs : int
    seed : int
    outcomes : tuple of str
        Each run's outcome.
    captured : int
    probability : float
        Captured share (0..1).
    wilson_low, wilson_high : float
        Wilson 95 % interval of the probability.
    failure_modes : dict of str to int
        Non-captured outcomes by name.
    speeds_at_cooling : (runs,) array, m/s (nan where not cooled)
    method : str
        How the runs were flown (:data:`CAPTURE_MC_METHODS`).
    final_position_errors : (runs,) array, m
        Each run's final distance from the docked pose.
    delta_v : (runs,) array, m/s
        Each run's thruster impulse over its mass.
    plant_perturbed : bool
        Whether each run flew its own ``[uncertainty]`` draw of the plant.
    """

    runs: int
    seed: int
    outcomes: tuple
    captured: int
    probability: float
    wilson_low: float
    wilson_high: float
    failure_modes: dict = field(default_factory=dict)
    speeds_at_cooling: np.ndarray = None
    method: str = "one at a time"
    final_position_errors: np.ndarray = None
    delta_v: np.ndarray = None
    plant_perturbed: bool = False

    def to_dict(self) -> dict:
        return {"runs": self.runs, "seed": self.seed, "captured": self.captured,
                "capture_probability_pct": 100 * self.probability,
                "wilson95_pct": [100 * self.wilson_low, 100 * self.wilson_high],
                "failure_modes": dict(self.failure_modes), "method": self.method,
                "plant_perturbed": self.plant_perturbed}


def _dispersions(design, req, n: int, s0: int):
    """Run ``i``'s draws from ``numpy.random.SeedSequence([seed, i])`` alone: initial state,
    navigation error (m) and extra cooling delay (s)."""
    from ..plant.rotations import compose_rotation_vector

    X0, NAV, DELAY = [], [], []
    for i in range(n):
        rng = np.random.default_rng(np.random.SeedSequence([s0, i]))
        nav = rng.uniform(-1, 1, 3) * req.navigation_error
        dv = rng.uniform(-1, 1, 3) * req.speed_error
        dth = rng.uniform(-1, 1, 3) * req.attitude_error
        delay = rng.uniform(0, 1) * req.cooling_delay
        x0 = np.array(design.initial_state, dtype=float)
        x0[3:6] += dv
        x0[6:10] = compose_rotation_vector(x0[6:10], dth)
        X0.append(x0)
        NAV.append(nav)
        DELAY.append(delay)
    return np.array(X0), np.array(NAV).reshape(n, 3), np.array(DELAY)


#: How the capture Monte Carlo flies its runs.
CAPTURE_MC_METHODS = ("batched", "one at a time")


def capture_monte_carlo(design, controllers=None, *, runs: int | None = None,
                        seed: int | None = None, requirements=None,
                        method: str = "batched", perturb_plant: bool = True) -> CaptureMonteCarlo:
    """Fly the sequence over the approach dispersions of ``[requirements.capture]``.

    Run ``i`` draws from ``numpy.random.SeedSequence([seed, i])`` alone (uniform,
    half-widths): the navigation error at cooling (per axis), the start velocity error
    (per axis), the start attitude error (rotation vector, per axis) and the extra cooling
    delay in ``[0, cooling_delay_s]``.

    Parameters
    ----------
    design : Design
    controllers : ControllerSet, optional
    runs, seed : int, optional
        Overrides of ``[requirements.capture] runs`` / ``seed``.
    requirements : CaptureRequirements, optional
        The dispersions; the design's ``[requirements.capture]`` by default.
    method : str
        ``"batched"`` (every run advanced together: RK4 at the control rate, guards by
        root finding inside the step, the approach MPC by certified active sets; see
        :mod:`fpcontrol.verify._capture_batch`) or ``"one at a time"``
        (:func:`fly_sequence` per run, DOP853). The batched path needs gain laws in the
        pinned phases; with another controller the runs fly one at a time.
    perturb_plant : bool
        With an ``[uncertainty]`` table, fly each run on its own perturbed plant
        (:func:`perturbed_plants`); the controllers stay the nominal design's.

    Returns
    -------
    CaptureMonteCarlo

    Raises
    ------
    DesignError
        An unknown ``method``.
    """
    if method not in CAPTURE_MC_METHODS:
        raise DesignError(f"capture Monte Carlo method = {method!r} must be one of "
                          f"{', '.join(CAPTURE_MC_METHODS)}")
    req = requirements or design.requirements.capture
    n = int(req.runs if runs is None else runs)
    s0 = int(req.seed if seed is None else seed)
    S = _Setup(design, controllers)
    X0, NAV, DELAY = _dispersions(design, req, n, s0)
    unc = design.uncertainty if perturb_plant else None
    models = perturbed_plants(design, unc, n, s0) if unc is not None else None
    if method == "batched" and n and not _batchable(S):
        method = "one at a time"
    if method == "batched" and n:
        from ._capture_batch import fly_sequences

        b = fly_sequences(S, X0, NAV, DELAY, models=models)
        outcomes = [str(o) for o in b.outcome]
        speeds = list(b.speed_at_cooling)
        errors, dvs = b.final_position_error, b.delta_v
    else:
        outcomes, speeds, errors, dvs = [], [], [], []
        for i in range(n):
            run = fly_sequence(design, x0=X0[i], navigation_error=NAV[i], cooling_delay=DELAY[i],
                               setup=S, model=None if models is None else models[i])
            outcomes.append(run.outcome)
            speeds.append(np.nan if run.speed_at_cooling is None else run.speed_at_cooling)
            errors.append(run.final_position_error)
            dvs.append(run.delta_v)
    k = sum(o == "captured" for o in outcomes)
    lo, hi = wilson_interval(k, n) if n else (0.0, 0.0)
    modes = {}
    for o in outcomes:
        if o != "captured":
            modes[o] = modes.get(o, 0) + 1
    return CaptureMonteCarlo(runs=n, seed=s0, outcomes=tuple(outcomes), captured=k,
                             probability=k / n if n else 0.0, wilson_low=lo, wilson_high=hi,
                             failure_modes=modes, speeds_at_cooling=np.array(speeds),
                             method=method, final_position_errors=np.asarray(errors, dtype=float),
                             delta_v=np.asarray(dvs, dtype=float), plant_perturbed=unc is not None)


def perturbed_plants(design, uncertainty, n: int, seed: int) -> list:
    """Run ``i``'s plant: the ``[uncertainty]`` draw of the LQR Monte Carlo
    (:func:`~fpcontrol.verify.montecarlo.perturbed_interface`: magnet moments, superconductor
    tilts, masses and inertias; the field-cooling height draw has no effect here, the
    cooling event sets the frozen images) from ``SeedSequence([seed, i, 2])`` (a stream of
    its own: the approach dispersions of ``SeedSequence([seed, i])`` do not change), warm as
    ``[capture] thermal_states`` says.

    Parameters
    ----------
    design : Design
    uncertainty : Uncertainty
    n, seed : int

    Returns
    -------
    list of Interface or TwoBody
    """
    from .montecarlo import perturbed_interface

    out = []
    for i in range(n):
        rng = np.random.default_rng(np.random.SeedSequence([seed, i, 2]))
        m = perturbed_interface(design.model, uncertainty, rng)
        itf = image_interface(m).with_thermal_states(design.capture.thermal_states)
        out.append(m.with_interface(itf) if isinstance(m, TwoBody) else itf)
    return out


def _batchable(S) -> bool:
    """Whether every pinned-phase controller of the set-up is a batched gain law."""
    return all(getattr(as_policy(c), "batched", False) for c in S.pinned.values())


def check_capture(run: CaptureRun, requirements, monte_carlo: CaptureMonteCarlo | None = None
                  ) -> list[RequirementResult]:
    """Judge a flown sequence (and its Monte Carlo) against ``[requirements.capture]``.

    Parameters
    ----------
    run : CaptureRun
        The nominal sequence.
    requirements : CaptureRequirements
        The thresholds.
    monte_carlo : CaptureMonteCarlo, optional
        Judged by ``min_capture_probability_pct`` (its Wilson 95 % lower bound).

    Returns
    -------
    list of RequirementResult
        ``capture.captured`` (always) and one per declared threshold, names prefixed
        ``capture.``.
    """
    from ..design.requirements import CAPTURE_REQUIREMENT_KEYS

    out = [RequirementResult(
        name="capture.captured", measured=1.0 if run.captured else 0.0, threshold=1.0, unit="1",
        comparison="min", passed=run.captured,
        detail=f"outcome {run.outcome}: {run.message}" + ("" if run.captured else
                                                          f" (failure mode: {run.outcome})"))]
    measured = {
        "max_time_to_capture_s": (run.time_to_capture, "end of the capture phase"),
        "max_speed_at_cooling_mm_s": (math.inf if run.speed_at_cooling is None
                                      else 1e3 * run.speed_at_cooling,
                                      "never cooled" if run.t_cool is None
                                      else f"at t = {fmt(run.t_cool)} s"),
        "min_gap_mm": (1e3 * run.min_gap, "whole sequence"),
        "max_final_position_error_mm": (1e3 * run.final_position_error, "from the docked pose"),
        "max_final_attitude_error_deg": (math.degrees(run.final_attitude_error),
                                         "from the docked attitude"),
        "max_delta_v_mm_s": (1e3 * run.delta_v, "thruster impulse / chaser mass"),
    }
    for key, thr in requirements.thresholds.items():
        cmp, unit, _ = CAPTURE_REQUIREMENT_KEYS[key]
        if key == "min_capture_probability_pct":
            if monte_carlo is None:
                continue
            m = 100.0 * monte_carlo.wilson_low
            modes = ", ".join(f"{k} {v}" for k, v in monte_carlo.failure_modes.items()) or "none"
            detail = (f"{monte_carlo.captured}/{monte_carlo.runs} captured "
                      f"({fmt(100 * monte_carlo.probability)} %, Wilson 95 % "
                      f"[{fmt(100 * monte_carlo.wilson_low)}, {fmt(100 * monte_carlo.wilson_high)}] %); "
                      f"failure modes: {modes}")
        else:
            m, detail = measured[key]
            if not run.captured and key != "min_gap_mm":
                detail += f" (sequence ended: {run.outcome})"
        m = float(m)
        passed = (not math.isnan(m)) and (m <= thr if cmp == "max" else m >= thr)
        out.append(RequirementResult(name=f"capture.{key}", measured=m, threshold=thr, unit=unit,
                                     comparison=cmp, passed=bool(passed), detail=detail))
    return out
