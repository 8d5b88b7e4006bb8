"""Capture from a distance: the [[sequence]] settings, the flown sequence and its gate
(issue 13, parts 2-5)."""

import math
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from conftest import ROOT

from fpcontrol.design.loader import loads_design
from fpcontrol.errors import DesignError
from fpcontrol.verify.capture import fly_sequence, wilson_interval

CAPTURE = ROOT / "designs" / "cubesat_capture.toml"
TEXT = CAPTURE.read_text()


def _variant(old, new, text=TEXT):
    assert old in text, old
    return text.replace(old, new, 1)


@pytest.mark.parametrize("old, new, match", [
    ('phase = "capture"\ncontroller = "dlqr"', 'phase = "capture"\ncontroller = "pid"',
     r"\[\[sequence\]\] #3 \(capture\) controller = 'pid' is not a known controller"),
    ('duration_s = 3.0\ntimeout_s = 3.0', 'duration_s = 3.0\ntimeout_s = 3.0\nnext = "capture"',
     r"#4 \(hold\) next = 'capture': the phases approach -> cool -> capture -> hold -> capture form a cycle"),
    ("speed_limit_mm_s = 1.5", "speed_limit_mm_s = 0.0",
     r"#1 \(approach\) speed_limit_mm_s = 0.0 must be > 0"),
    ("delay_s = 0.5", "delay_s = 0.5\ncooling_position_m = [0.0, 0.0, 0.05]",
     r"#2 \(cool\) cooling_position_m: at the cooling pose .* inside the superconductor"),
    ('thermal_states = ["warm", "warm"]', 'thermal_states = ["field_cooled", "field_cooled"]',
     r"#2 \(cool\) phase = 'cool': every superconductor is already field-cooled"),
    ('phase = "approach"\ncontroller = "approach"', 'phase = "approach"\ncontroller = "dlqr"',
     r"#1 \(approach\) controller = 'dlqr' is a pinned-phase controller"),
    ("timeout_s = 200.0\n", "\n", r"#1 \(approach\): timeout_s is required"),
    ('phase = "hold"', 'phase = "dwell"', r"#4 phase = 'dwell' must be one of approach, cool"),
])
def test_bad_sequences_are_one_line_design_errors(old, new, match):
    with pytest.raises(DesignError, match=match) as e:
        loads_design(_variant(old, new), where="cap.toml")
    assert "\n" not in str(e.value) and str(e.value).startswith("cap.toml: ")


def test_wilson_interval_reference_values():
    # Wilson (1927) score interval, 95 %: 0 of 10 -> [0, 0.2775], 8 of 10 -> [0.4902, 0.9433]
    # (Newcombe 1998, Table I method 3 for 0/10; closed form for 8/10)
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.27753, abs=1e-5)  # 5 digits of the table
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.49016, abs=1e-5) and hi == pytest.approx(0.94332, abs=1e-5)
    lo, _ = wilson_interval(4, 4)
    assert lo == pytest.approx(0.51010, abs=1e-5)


@pytest.fixture(scope="module")
def nominal():
    d = loads_design(TEXT, where=str(CAPTURE))
    return d, fly_sequence(d)


def test_the_capture_design_flies_its_sequence(nominal):
    d, run = nominal
    assert run.outcome == "captured", run.message
    kinds = [r.kind for r in run.records]
    assert kinds == ["approach", "cool", "capture", "hold"]
    assert all(r.ended == "exit" for r in run.records)
    for a, b in zip(run.records, run.records[1:], strict=False):
        assert b.t_start == a.t_end  # each phase starts where the one before ended
    ap = run.records[0]
    # the cooling event comes delay_s after the approach's exit, exactly (a time guard's root)
    assert run.t_cool == pytest.approx(ap.t_end + 0.5, abs=1e-9)  # event location, round-off
    # the approach's exit is located by root finding: at that instant the guard is on its
    # boundary (distance = tolerance or speed = limit), not somewhere inside it
    k = int(np.searchsorted(run.t, ap.t_end))
    rel = run.rel[k]
    dist = np.linalg.norm(rel[0:3] - run.docked_position) / 2e-3 - 1.0
    speed = np.linalg.norm(rel[3:6]) / 1.5e-3 - 1.0
    assert max(dist, speed) == pytest.approx(0.0, abs=1e-6)  # solve_ivp's event root, xtol
    # the frozen images are set from the pose at the cooling instant, not the design's
    assert run.cooling_position is not None
    assert 0.0 < np.linalg.norm(run.cooling_position - d.interface.fc_position) <= 2.1e-3
    # the approach respected its cone and glide slope on the nonlinear model
    before = run.t <= run.t_cool
    along = (run.rel[before, 2] - 0.33)
    closing = -run.rel[before, 5]
    assert np.all(closing <= 1e-3 + 0.05 * along + 2e-4)  # soft rows: 0.2 mm/s slack allowed
    lateral = np.linalg.norm(run.rel[before, 0:2], axis=1)
    assert np.all(lateral <= math.tan(math.radians(10.0)) * (along + 0.02) + 1e-3)  # 1 mm slack
    assert run.speed_at_cooling < 1.5e-3 and run.min_gap > 0.025


def test_a_timed_out_phase_is_a_reported_failure_never_a_hang():
    d = loads_design(_variant("timeout_s = 200.0", "timeout_s = 3.0"), where="short.toml")
    run = fly_sequence(d)
    assert run.outcome == "timeout" and run.records[-1].ended == "timeout"
    assert run.records[-1].t_end == pytest.approx(3.0, abs=1e-9)  # the timeout is an event
    assert not run.captured and run.t_cool is None


def _check(tmp_path, text, name):
    path = tmp_path / f"{name}.toml"
    path.write_text(text.replace('name = "cubesat_capture"', f'name = "{name}"'))
    junit = tmp_path / f"{name}.xml"
    r = subprocess.run([sys.executable, "-m", "fpcontrol.cli", "check", str(path), "--no-monte-carlo",
                        "--junit", str(junit)], capture_output=True, text=True, cwd=ROOT, timeout=900)
    return r, ET.parse(junit).getroot()


def _ballistic(speed_m_s):
    """The approach flown without guidance (controller "none") from 1 cm outside the cooling
    pose, the cooling guard taking any speed below 10 mm/s; a 1 s hold."""
    text = _variant('phase = "approach"\ncontroller = "approach"\nposition_tolerance_mm = 2.0\n'
                    'speed_limit_mm_s = 1.5',
                    'phase = "approach"\ncontroller = "none"\nposition_tolerance_mm = 2.0\n'
                    'speed_limit_mm_s = 10.0')
    text = _variant("duration_s = 3.0\ntimeout_s = 3.0", "duration_s = 1.0\ntimeout_s = 1.0", text)
    return _variant("position_m = [0.02, 0.0, 0.83]\nvelocity_m_s = [0.0, 0.0, -0.005]",
                    f"position_m = [0.0, 0.0, 0.34]\nvelocity_m_s = [0.0, 0.0, {-speed_m_s!r}]", text)


@pytest.mark.slow
def test_a_ballistic_approach_ten_times_too_fast_fails_the_gate_by_contact(tmp_path):
    """At 5 mm/s the ballistic chaser cools inside the speed limit and is captured; at 50 mm/s
    the guard never holds and it hits the pucks. The gate fails and names the failure mode."""
    assert fly_sequence(loads_design(_ballistic(0.005), where="slow.toml")).captured
    r, root = _check(tmp_path, _ballistic(0.05), "too_fast")
    assert r.returncode == 1, r.stdout + r.stderr
    failed = {c.get("name"): c.find("failure").get("message")
              for c in root.findall(".//testcase[failure]")}
    assert "capture.captured" in failed and "failure mode: contact" in failed["capture.captured"]
    assert "capture.min_gap_mm" in failed
    assert "capture.captured" in r.stdout and "FAIL" in r.stdout


def test_the_guided_approach_ten_times_faster_fails_its_delta_v_budget(tmp_path):
    """With guidance the approach MPC brakes a 50 mm/s closing speed inside its glide slope
    (0.1 N on 4 kg stops it in 5 cm): the chaser is still captured, but the braking costs
    Δv beyond the design's budget, and the gate says so."""
    fast = _variant("velocity_m_s = [0.0, 0.0, -0.005]", "velocity_m_s = [0.0, 0.0, -0.05]")
    d = loads_design(fast, where="fast.toml")
    run = fly_sequence(d)
    from fpcontrol.verify.capture import check_capture

    res = {r.name: r for r in check_capture(run, d.requirements.capture)}
    assert res["capture.captured"].passed
    assert not res["capture.max_delta_v_mm_s"].passed
    assert res["capture.max_delta_v_mm_s"].measured > 60.0


def test_the_capture_monte_carlo_counts_outcomes():
    from fpcontrol.verify.capture import capture_monte_carlo

    d = loads_design(_ballistic(0.005), where="slow.toml")
    mc = capture_monte_carlo(d, runs=3, seed=3)
    assert mc.runs == 3 and mc.captured + sum(mc.failure_modes.values()) == 3
    assert (mc.wilson_low, mc.wilson_high) == wilson_interval(mc.captured, 3)
    again = capture_monte_carlo(d, runs=3, seed=3)
    assert again.outcomes == mc.outcomes  # seeded: same runs


def test_release_warms_the_superconductors():
    """A release phase after the hold: the pucks go warm, no force acts, the chaser coasts
    (free drift: its relative velocity stays what it was, up to the Hill terms)."""
    text = _variant("duration_s = 1.0\ntimeout_s = 1.0\n",
                    'duration_s = 1.0\ntimeout_s = 1.0\n\n[[sequence]]\nphase = "release"\n'
                    'controller = "none"\nduration_s = 1.0\ntimeout_s = 1.0\n', _ballistic(0.005))
    run = fly_sequence(loads_design(text, where="rel.toml"))
    assert [r.kind for r in run.records][-1] == "release" and run.message == "captured, then released"
    k = run.t >= run.records[-1].t_start
    v = run.rel[k, 3:6]
    # n = 0.0011 rad/s over 1 s changes a ~0.1 mm/s drift by ~n * v * 1 s: 1e-7 m/s is ample
    assert np.abs(v - v[0]).max() < 1e-7


# ---------------------------------------------------------------------------- batched runs
# The batched capture Monte Carlo (fpcontrol.verify._capture_batch) against the one-at-a-time
# DOP853 sequence. Tolerances: RK4 at 0.5 s before cooling (free drift at constant thrust:
# the translational motion is polynomial in time, which RK4 integrates exactly, the attitude
# turns by < 1e-2 rad a step: local error ~ (ω h)^5 / 120 < 1e-12) and at 10 ms in the well
# (the well's fastest mode, ~2 Hz: ω h ~ 0.13, local error ~ 3e-7 of the state's swing per
# step), against DOP853 at rtol 1e-9. Both locate the guards by root finding (solve_ivp's
# event root; regula falsi to 1e-9 of the step here). What differs beyond integration error:
# the smallest gap is a minimum over samples, which the two take at different instants (RK4
# step ends every 10 ms, DOP853's own steps); near its minimum the gap is quadratic in time,
# so the sampled minima differ by up to ½|g̈|Δt² ~ ½ · 1e-2 m/s² · (10 ms)² = 5e-7 m.
BATCH_TOL = {"t_cool": 1e-6,                 # s: root location and RK4 error along 75 s
             "min_gap": 1e-6,                # m: the sampled minimum (above)
             "final_position_error": 1e-6,   # m: RK4 in the well, 3 s of hold
             "delta_v": 1e-6}                # m/s: the same inputs over intervals ending at
#                                              the same instants to within t_cool's tolerance


def _batched(d, x0, nav=None, delay=None):
    from fpcontrol.verify._capture_batch import fly_sequences
    from fpcontrol.verify.capture import _Setup

    x0 = np.atleast_2d(x0)
    n = x0.shape[0]
    return fly_sequences(_Setup(d), x0, np.zeros((n, 3)) if nav is None else nav,
                         np.zeros(n) if delay is None else delay)


def _agree(b, i, run):
    assert b.outcome[i] == run.outcome, (b.message[i], run.message)
    assert [(r.name, r.ended) for r in b.records[i]] == [(r.name, r.ended) for r in run.records]
    if run.t_cool is not None:
        assert abs(b.t_cool[i] - run.t_cool) <= BATCH_TOL["t_cool"]
        assert abs(b.speed_at_cooling[i] - run.speed_at_cooling) <= 1e-9  # m/s: the same instant
    for key in ("min_gap", "final_position_error", "delta_v"):
        assert abs(getattr(b, key)[i] - getattr(run, key)) <= BATCH_TOL[key], key


def test_the_batched_sequence_agrees_with_dop853_on_the_guided_approach(nominal):
    """The approach MPC (certified active sets in the batch, DAQP one at a time), the cooling
    event, the pinned LQR with its bumpless transfer: the nominal run, batched."""
    d, run = nominal
    b = _batched(d, np.array(d.initial_state))
    _agree(b, 0, run)
    assert b.outcome[0] == "captured"


def test_the_batched_sequence_agrees_with_dop853_run_by_run():
    """Dispersed ballistic runs in one batch, one closing ten times too fast (contact): each
    batched run has the outcome, the phases and the figures of its own DOP853 sequence."""
    from fpcontrol.plant.rotations import compose_rotation_vector

    d = loads_design(_ballistic(0.005), where="slow.toml")
    rng = np.random.default_rng(7)
    x0 = np.tile(np.array(d.initial_state, dtype=float), (4, 1))
    x0[:, 3:6] += rng.uniform(-1e-3, 1e-3, (4, 3))
    x0[3] = loads_design(_ballistic(0.05), where="fast.toml").initial_state  # ten times too fast
    for i in range(4):
        x0[i, 6:10] = compose_rotation_vector(x0[i, 6:10], rng.uniform(-0.005, 0.005, 3))
    nav = rng.uniform(-1e-3, 1e-3, (4, 3))
    delay = rng.uniform(0.0, 0.5, 4)
    b = _batched(d, x0, nav, delay)
    for i in range(4):
        run = fly_sequence(d, x0=x0[i], navigation_error=nav[i], cooling_delay=float(delay[i]))
        _agree(b, i, run)
    # both outcomes are in the batch (the draws leave run 2 touching the pucks as well)
    assert "captured" in list(b.outcome) and b.outcome[3] == "contact"
    assert b.min_gap[3] == 0.0


def test_a_broken_design_fails_the_capture_gate_through_the_batched_monte_carlo():
    from fpcontrol.verify.capture import capture_monte_carlo, check_capture

    d = loads_design(_ballistic(0.05), where="too_fast.toml")
    mc = capture_monte_carlo(d, runs=3, seed=2)
    assert mc.method == "batched"
    assert mc.captured == 0 and mc.failure_modes == {"contact": 3}
    res = {r.name: r for r in check_capture(fly_sequence(d), d.requirements.capture, mc)}
    assert not res["capture.min_capture_probability_pct"].passed
    assert "contact 3" in res["capture.min_capture_probability_pct"].detail
    # the runs flown one at a time end the same way
    again = capture_monte_carlo(d, runs=3, seed=2, method="one at a time")
    assert again.method == "one at a time" and again.outcomes == mc.outcomes


def test_the_batched_release_agrees_with_dop853():
    """A release after the hold, batched: the pucks go warm for that run, it coasts on the
    model without superconductors, and ends as its DOP853 sequence does."""
    text = _variant("duration_s = 1.0\ntimeout_s = 1.0\n",
                    'duration_s = 1.0\ntimeout_s = 1.0\n\n[[sequence]]\nphase = "release"\n'
                    'controller = "none"\nduration_s = 1.0\ntimeout_s = 1.0\n', _ballistic(0.005))
    d = loads_design(text, where="rel.toml")
    run = fly_sequence(d)
    b = _batched(d, np.array(d.initial_state))
    _agree(b, 0, run)
    assert b.records[0][-1].kind == "release" and b.message[0] == "captured, then released"
    # coasting: the final relative velocity is the one at the release's start, as DOP853 has it
    rel = b.final_state[0:1]
    from fpcontrol.plant.twobody import relative_states

    v_b = relative_states(rel)[0, 3:6]
    assert np.abs(v_b - run.rel[-1, 3:6]).max() < 1e-8  # m/s: RK4 in the well before release


def test_the_capture_monte_carlo_perturbs_the_plant():
    """With [uncertainty], every run flies its own draw of the plant (the LQR Monte Carlo's):
    the figures move off the nominal plant's, and the batched and one-at-a-time runs agree."""
    from fpcontrol.verify.capture import capture_monte_carlo

    d = loads_design(_ballistic(0.005), where="slow.toml")
    assert d.uncertainty is not None
    kw = dict(runs=2, seed=5)
    nominal_plant = capture_monte_carlo(d, perturb_plant=False, **kw)
    batched = capture_monte_carlo(d, **kw)
    one = capture_monte_carlo(d, method="one at a time", **kw)
    assert batched.plant_perturbed and one.plant_perturbed and not nominal_plant.plant_perturbed
    assert batched.outcomes == one.outcomes
    np.testing.assert_allclose(batched.final_position_errors, one.final_position_errors, rtol=0,
                               atol=BATCH_TOL["final_position_error"])
    np.testing.assert_allclose(batched.delta_v, one.delta_v, rtol=0, atol=BATCH_TOL["delta_v"])
    # 3 % moments and 2 % masses move the pinned phase's end by far more than the tolerance
    assert np.abs(batched.final_position_errors - nominal_plant.final_position_errors).max() > 1e-5
