"""The ``[capture]`` table and the ``[[sequence]]`` phases of a design file, as typed settings.

A capture from a distance is flown as a small explicit state machine::

    [capture]
    thermal_states = ["warm", "warm"]   # every superconductor at the start
    approach_sample_time_s = 0.5         # the approach MPC (DAQP, thrusters and wheels)
    approach_horizon = 40
    cone_half_angle_deg = 10.0           # approach cone about the docking axis ...
    cone_apex_behind_mm = 20.0           # ... its apex this far behind the cooling pose
    terminal_speed_mm_s = 1.0            # closing speed allowed at the cooling pose ...
    glide_slope_per_s = 0.05             # ... growing by this (mm/s per mm) with the distance
    transfer_time_s = 1.0                # bumpless transfer: the input step decays this fast

    [[sequence]]
    phase = "approach"                   # approach | cool | capture | hold | release
    controller = "approach"              # "approach", "none", or a [control] controller
    position_tolerance_mm = 2.0          # exit guard: at the cooling pose ...
    speed_limit_mm_s = 1.0               # ... and slower than this
    timeout_s = 200.0
    on_timeout = "fail"                  # the failure outcome: "fail", or a phase to go to

Each phase has an exit guard (``approach``: within the tolerance of the cooling pose and
below the speed limit; ``cool``: the cooling event, ``delay_s`` after entry; ``capture``:
within the tolerance of the new equilibrium and below the speed limit; ``hold`` and
``release``: ``duration_s`` elapsed), a ``timeout_s`` and a failure outcome. ``next`` names
the phase that follows (the next table by default; the last phase ends the sequence).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import DesignError
from ..plant.interface import THERMAL_STATES

__all__ = ["Phase", "CaptureSettings", "PHASE_KINDS", "read_capture", "read_sequence",
           "check_sequence"]

#: Phase kinds of a ``[[sequence]]``.
PHASE_KINDS = ("approach", "cool", "capture", "hold", "release")
#: Controllers a phase may name besides the design's synthesized ones.
SEQUENCE_CONTROLLERS = ("approach", "none")
_PHASE_KEYS = ("phase", "name", "controller", "reference", "position_tolerance_mm",
               "attitude_tolerance_deg", "speed_limit_mm_s", "timeout_s", "on_timeout", "next",
               "delay_s", "duration_s", "cooling_position_m")
_CAPTURE_KEYS = ("thermal_states", "approach_sample_time_s", "approach_horizon",
                 "cone_half_angle_deg", "cone_apex_behind_mm", "terminal_speed_mm_s",
                 "glide_slope_per_s", "transfer_time_s", "approach_position_max_mm",
                 "approach_speed_max_mm_s", "approach_attitude_max_deg",
                 "approach_rate_max_deg_s")
_REFERENCES = ("cooling_pose", "equilibrium")
_DEFAULT_CONTROLLER = {"approach": "approach", "cool": "approach", "capture": "dlqr",
                       "hold": "dlqr", "release": "none"}


@dataclass(frozen=True)
class Phase:
    """One phase of a ``[[sequence]]``.

    Attributes
    ----------
    kind : str
        One of :data:`PHASE_KINDS`.
    name : str
        Unique name (the kind by default).
    controller : str
        ``"approach"`` (the approach MPC), ``"none"``, or a synthesized controller name.
    reference : str
        ``"cooling_pose"`` or ``"equilibrium"`` (the pinned equilibrium after cooling).
    position_tolerance : float, m
        Exit guard of ``approach`` and ``capture``.
    attitude_tolerance : float, rad
        Exit guard on attitude (``inf``: not checked).
    speed_limit : float, m/s
        Exit guard on relative speed.
    timeout : float, s
        Longest time in the phase.
    on_timeout : str
        ``"fail"`` (the sequence ends with outcome ``"timeout"``) or a phase name.
    next : str or None
        The phase after a successful exit; None ends the sequence.
    delay : float, s
        ``cool``: time from entry to the cooling event.
    duration : float, s
        ``hold`` / ``release``: time in the phase.
    cooling_position : (3,) array or None, m
        ``cool``: the cooling pose (superconductors' frame); the ``[field_cooling]`` pose
        by default.
    where : str
        ``file: [[sequence]] #i (kind)`` for messages.
    """

    kind: str
    name: str
    controller: str
    reference: str
    position_tolerance: float
    attitude_tolerance: float
    speed_limit: float
    timeout: float
    on_timeout: str
    next: str | None
    delay: float = 0.0
    duration: float = 0.0
    cooling_position: np.ndarray | None = None
    where: str = ""


@dataclass(frozen=True)
class CaptureSettings:
    """The ``[capture]`` table with its ``[[sequence]]``.

    Attributes
    ----------
    thermal_states : tuple of str
        Thermal state of every superconductor at the start.
    phases : tuple of Phase
        The sequence, in file order (the first phase starts).
    approach_sample_time : float, s
    approach_horizon : int
    cone_half_angle : float, rad
    cone_apex_behind : float, m
    terminal_speed : float, m/s
    glide_slope : float, 1/s
    transfer_time : float, s
    approach_state_max : (4,) array
        Bryson maxima of the approach MPC: position (m), speed (m/s), attitude (rad),
        rate (rad/s).
    """

    thermal_states: tuple
    phases: tuple
    approach_sample_time: float = 0.5
    approach_horizon: int = 40
    cone_half_angle: float = math.radians(10.0)
    cone_apex_behind: float = 0.02
    terminal_speed: float = 1e-3
    glide_slope: float = 0.05
    transfer_time: float = 1.0
    approach_state_max: np.ndarray = None

    def phase(self, name: str) -> Phase:
        """The phase called ``name``.

        Parameters
        ----------
        name : str
            A phase name.
        """
        for p in self.phases:
            if p.name == name:
                return p
        raise KeyError(name)

    @property
    def cool_phase(self) -> Phase | None:
        """The (first) ``cool`` phase, None without one."""
        return next((p for p in self.phases if p.kind == "cool"), None)


def read_capture(t, sequence_tables, n_superconductors: int) -> CaptureSettings:
    """Read ``[capture]`` and the ``[[sequence]]`` tables.

    Parameters
    ----------
    t : Table or None
        The ``[capture]`` table (defaults: every superconductor warm).
    sequence_tables : list of Table
        The ``[[sequence]]`` tables, in file order.
    n_superconductors : int
        Superconductors of the design (one thermal state each).

    Raises
    ------
    DesignError
        One line naming the table, the key, the value and what is allowed.
    """
    where = sequence_tables[0].where if sequence_tables else (t.where if t is not None else "")
    states = ("warm",) * n_superconductors
    kw = {}
    if t is not None:
        t.check_keys(_CAPTURE_KEYS)
        raw = t.raw("thermal_states")
        if raw is not None:
            if (not isinstance(raw, list) or len(raw) != n_superconductors
                    or any(s not in THERMAL_STATES for s in raw)):
                raise t.error("thermal_states", raw, f"must list one of {', '.join(THERMAL_STATES)} "
                              f"for each of the {n_superconductors} superconductor(s)")
            states = tuple(raw)
        kw["approach_sample_time"] = t.number("approach_sample_time_s", 0.5, positive=True)
        kw["approach_horizon"] = t.integer("approach_horizon", 40, minimum=1)
        cone = t.number("cone_half_angle_deg", 10.0, positive=True)
        if not cone < 90.0:
            raise t.error("cone_half_angle_deg", cone, "must be in (0, 90)")
        kw["cone_half_angle"] = math.radians(cone)
        kw["cone_apex_behind"] = 1e-3 * t.number("cone_apex_behind_mm", 20.0, nonneg=True)
        kw["terminal_speed"] = 1e-3 * t.number("terminal_speed_mm_s", 1.0, positive=True)
        kw["glide_slope"] = t.number("glide_slope_per_s", 0.05, positive=True)
        kw["transfer_time"] = t.number("transfer_time_s", 1.0, positive=True)
        kw["approach_state_max"] = np.array([
            1e-3 * t.number("approach_position_max_mm", 50.0, positive=True),
            1e-3 * t.number("approach_speed_max_mm_s", 5.0, positive=True),
            math.radians(t.number("approach_attitude_max_deg", 2.0, positive=True)),
            math.radians(t.number("approach_rate_max_deg_s", 1.0, positive=True))])
        t.finish(_CAPTURE_KEYS)
    if kw.get("approach_state_max") is None:
        kw["approach_state_max"] = np.array([0.05, 5e-3, math.radians(2.0), math.radians(1.0)])
    if not sequence_tables:
        raise DesignError(f"{where}: [capture] needs a [[sequence]] of phases (approach, cool, "
                          "capture, hold)")
    phases = read_sequence(sequence_tables)
    return CaptureSettings(thermal_states=states, phases=phases, **kw)


def read_sequence(tables) -> tuple:
    """The ``[[sequence]]`` phases, each checked on its own (see :func:`check_sequence`).

    Parameters
    ----------
    tables : list of Table
        The ``[[sequence]]`` tables, in file order.
    """
    raw = []
    for i, t in enumerate(tables):
        t.check_keys(_PHASE_KEYS)
        kind = t.string("phase")
        if kind not in PHASE_KINDS:
            raise t.error("phase", kind, f"must be one of {', '.join(PHASE_KINDS)}")
        raw.append((i, t, kind, t.string("name", kind)))
    names = [r[3] for r in raw]
    for i, _, _kind, name in raw:
        if names.count(name) > 1:
            raise tables[i].error("name", name, "is used by two phases: give each a unique name")
    phases = []
    for i, t, kind, name in raw:
        label = f"[[sequence]] #{i + 1} ({name})"
        w = f"{t.where}: {label}"

        def err(key, value, msg, w=w):
            return DesignError(f"{w} {key} = {value!r} {msg}")

        ctrl = t.string("controller", _DEFAULT_CONTROLLER[kind])
        ref = t.string("reference", "cooling_pose" if kind in ("approach", "cool") else "equilibrium")
        if ref not in _REFERENCES:
            raise err("reference", ref, f"must be one of {', '.join(_REFERENCES)}")
        if kind in ("approach", "cool") and ref == "equilibrium":
            raise err("reference", ref, "has no equilibrium before cooling: use 'cooling_pose'")
        tol = t.number("position_tolerance_mm", 2.0 if kind == "approach" else 0.5)
        if not tol > 0:
            raise err("position_tolerance_mm", tol, "must be > 0 (a zero tolerance can never be met)")
        att = t.number("attitude_tolerance_deg", math.inf)
        if not att > 0:
            raise err("attitude_tolerance_deg", att, "must be > 0")
        speed = t.number("speed_limit_mm_s", 1.0 if kind == "approach" else 0.5)
        if not speed > 0:
            raise err("speed_limit_mm_s", speed, "must be > 0 (the guard needs a speed below it, "
                      "which can never happen)")
        timeout = t.number("timeout_s")
        if timeout is None:
            raise DesignError(f"{w}: timeout_s is required (a phase that cannot time out could "
                              "hang the sequence)")
        if not (math.isfinite(timeout) and timeout > 0):
            raise err("timeout_s", timeout, "must be finite and > 0")
        on_timeout = t.string("on_timeout", "fail")
        nxt_default = names[i + 1] if i + 1 < len(names) else ""
        nxt = t.string("next", nxt_default) or None
        delay = t.number("delay_s", 0.0, nonneg=True) if kind == "cool" else None
        duration = t.number("duration_s") if kind in ("hold", "release") else None
        for key, ok in (("delay_s", kind == "cool"), ("duration_s", kind in ("hold", "release")),
                        ("cooling_position_m", kind == "cool")):
            if not ok and t.has(key):
                raise err(key, t.raw(key), f"does not apply to a {kind!r} phase")
        if kind in ("hold", "release"):
            if duration is None or not (math.isfinite(duration) and duration > 0):
                raise err("duration_s", duration, "is required and must be finite and > 0")
            if duration > timeout:
                raise err("duration_s", duration, f"must be <= timeout_s = {timeout:g}")
        if kind == "cool" and delay >= timeout:
            raise err("delay_s", delay, f"must be < timeout_s = {timeout:g} (the cooling event "
                      "would never come before the timeout)")
        cpos = t.vector("cooling_position_m", 3) if kind == "cool" else None
        t.finish(_PHASE_KEYS)
        phases.append(Phase(kind=kind, name=name, controller=ctrl, reference=ref,
                            position_tolerance=1e-3 * tol, attitude_tolerance=math.radians(att),
                            speed_limit=1e-3 * speed, timeout=float(timeout), on_timeout=on_timeout,
                            next=nxt, delay=float(delay or 0.0), duration=float(duration or 0.0),
                            cooling_position=cpos, where=w))
    return tuple(phases)


def check_sequence(capture: CaptureSettings, controllers, *, where: str = "") -> None:
    """Check a sequence against the design: controllers, phase names, cycles, cooling.

    Parameters
    ----------
    capture : CaptureSettings
        The settings read.
    controllers : sequence of str
        The controller names the design declares (``dlqr``, ``lqr``, ``mpc``...).
    where : str
        The design file, for messages.

    Raises
    ------
    DesignError
        A phase naming an unknown controller, ``next`` or ``on_timeout``; ``next``
        pointers that cycle without reaching the end; no ``cool`` phase, two of them, or
        a ``cool`` phase with every superconductor already field-cooled; a pinned-phase
        controller before cooling.
    """
    names = [p.name for p in capture.phases]
    allowed = tuple(SEQUENCE_CONTROLLERS) + tuple(controllers)
    for p in capture.phases:
        if p.controller not in allowed:
            raise DesignError(f"{p.where} controller = {p.controller!r} is not a known controller "
                              f"(allowed: {', '.join(allowed)})")
        if p.next is not None and p.next not in names:
            raise DesignError(f"{p.where} next = {p.next!r} names no phase (phases: {', '.join(names)})")
        if p.on_timeout != "fail" and p.on_timeout not in names:
            raise DesignError(f"{p.where} on_timeout = {p.on_timeout!r} must be 'fail' or a phase "
                              f"name ({', '.join(names)})")
    cools = [p for p in capture.phases if p.kind == "cool"]
    if not cools:
        raise DesignError(f"{where}: [[sequence]] has no 'cool' phase: the well never forms")
    if len(cools) > 1:
        raise DesignError(f"{cools[1].where} phase = 'cool': one cooling event per sequence")
    if not any(s != "field_cooled" for s in capture.thermal_states):
        raise DesignError(f"{cools[0].where} phase = 'cool': every superconductor is already "
                          "field-cooled ([capture] thermal_states): there is nothing to cool")
    # follow next from the first phase: it must reach the end without a cycle
    seen, p, prev = [], capture.phases[0], None
    while p is not None:
        if p.name in seen:
            raise DesignError(f"{prev.where} next = {prev.next!r}: the phases "
                              f"{' -> '.join(seen + [p.name])} form a cycle without an exit "
                              "(the sequence could never end)")
        seen.append(p.name)
        prev, p = p, (capture.phase(p.next) if p.next is not None else None)
    # pinned controllers only once the well exists
    cooled = False
    for name in seen:
        p = capture.phase(name)
        if p.kind == "cool":
            cooled = True
            continue
        if not cooled and p.controller not in SEQUENCE_CONTROLLERS:
            raise DesignError(f"{p.where} controller = {p.controller!r} is a pinned-phase controller "
                              "(designed about the field-cooled equilibrium), flown before the "
                              "'cool' phase: use 'approach' or 'none'")
    if capture.cool_phase.name not in seen:
        raise DesignError(f"{capture.cool_phase.where}: the 'cool' phase is never reached by "
                          "following next from the first phase")
