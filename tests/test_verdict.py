"""A verdict that can fail (issue 11): every flown run judged, requirements that bite,
neutral when nothing is declared, the envelope held against the runs, one formatter.

Each broken design is the Table I design with one change, checked through the command line
(``fpcontrol check``, in process) with the Monte Carlo off where it is not the point: it
must exit 1 and its JUnit file must carry a failure naming the requirement.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from conftest import ROOT

from fpcontrol.cli import main

TABLE1 = ROOT / "designs" / "zhu2018_table1.toml"
TEXT = TABLE1.read_text(encoding="utf-8")
#: A quick manoeuvre for the Table I design: the continuous LQR from a 0.05 mm offset.
MANEUVER = ('\n[control.maneuver]\ncontroller = "lqr"\ninitial_offset_mm = [0.05, 0.0, 0.02]\n'
            'duration_s = 0.2\n')


def _variant(tmp_path, name, text):
    path = tmp_path / f"{name}.toml"
    path.write_text(text.replace('name = "zhu2018_table1"', f'name = "{name}"'), encoding="utf-8")
    return path


def _with(text, old, new):
    assert old in text, old
    return text.replace(old, new)


def _check(path, tmp_path, *extra):
    junit = tmp_path / f"{path.stem}.xml"
    code = main(["check", str(path), "--no-monte-carlo", "--junit", str(junit), *extra])
    return code, ET.parse(junit).getroot()


def _failures(root):
    return {c.get("name"): c.find("failure").get("message") for c in root.iter("testcase")
            if c.find("failure") is not None}


def _insert_maneuver_table(text, table):
    """Put a [requirements.maneuver] table right after [requirements] (before [uncertainty])."""
    head, tail = text.split("[uncertainty]")
    return head + table + "\n[uncertainty]" + tail


# ---------------------------------------------------------------------------- the manoeuvre
@pytest.mark.slow
def test_a_maneuver_that_misses_its_requirements_fails_check(tmp_path, capsys):
    """Issue 11 defect 1: the manoeuvre was flown and never judged. Now a gap below the
    required minimum fails check, with its own JUnit testcases."""
    text = _insert_maneuver_table(TEXT + MANEUVER, "[requirements.maneuver]\nsettling_band_mm = 0.005\n"
                                  "min_gap_mm = 10.5\nmax_overshoot_pct = 25.0\n")
    path = _variant(tmp_path, "bad_maneuver", text)
    code, root = _check(path, tmp_path)
    out = capsys.readouterr().out
    assert code == 1, out
    fails = _failures(root)
    assert list(fails) == ["maneuver.min_gap_mm"]
    assert fails["maneuver.min_gap_mm"].startswith("maneuver.min_gap_mm failed: measured ")
    assert "required at least 10.5 mm" in fails["maneuver.min_gap_mm"]
    names = [c.get("name") for c in root.iter("testcase")]
    assert "maneuver.pinning" in names and "maneuver.max_overshoot_pct" in names
    assert re.search(r"maneuver\.min_gap_mm\s+\S+\s+>= 10\.5\s+mm\s+FAIL", out)


@pytest.mark.slow
def test_a_flown_maneuver_without_requirements_is_not_judged(tmp_path, capsys):
    path = _variant(tmp_path, "unjudged_maneuver", TEXT + MANEUVER)
    code, root = _check(path, tmp_path)
    out = capsys.readouterr().out
    assert code == 1 and "NOT JUDGED: [control.maneuver] is flown but no [requirements.maneuver]" in out
    assert "requirements_declared" in _failures(root)
    code, root = _check(path, tmp_path, "--allow-empty")
    assert code == 0
    case = next(c for c in root.iter("testcase") if c.get("name") == "requirements_declared")
    assert case.find("skipped") is not None


def test_fly_maneuver_is_given_the_required_gap():
    """The 'gap violation' of the manoeuvre was always 0 mm: fly_maneuver never got the
    required minimum. With [requirements.maneuver] it does."""
    from fpcontrol.controllers.synthesis import synthesize
    from fpcontrol.design import loads_design
    from fpcontrol.verify.gate import fly_maneuver

    text = _insert_maneuver_table(TEXT + MANEUVER, "[requirements.maneuver]\nmin_gap_mm = 10.5\n")
    d = loads_design(text, where="m.toml")
    cs = synthesize(d, mpc=False, nmpc=False)
    r = fly_maneuver(d, cs, delay_samples=1, requirements=d.requirements.maneuver)
    m = r.metrics
    assert m.min_gap_mm < 10.5
    assert m.gap_violation_mm == pytest.approx(10.5 - m.min_gap_mm, rel=1e-12)


def test_maneuver_requirements_need_a_maneuver():
    from fpcontrol.design import loads_design
    from fpcontrol.errors import DesignError

    with pytest.raises(DesignError, match=r"\[requirements.maneuver\] judges the \[control.maneuver\] run"):
        loads_design(_insert_maneuver_table(TEXT, "[requirements.maneuver]\nmin_gap_mm = 9.0\n"),
                     where="m.toml")
    with pytest.raises(DesignError, match=r"m.toml: \[requirements.maneuver\] unknown key 'min_gap'"):
        loads_design(_insert_maneuver_table(TEXT + MANEUVER, "[requirements.maneuver]\nmin_gap = 9.0\n"),
                     where="m.toml")


# ---------------------------------------------------------------------------- new requirements
def test_damping_below_min_damping_ratio_fails(tmp_path):
    """Issue 11 defect 3: no damping requirement existed. The Table I dlqr has zeta 0.71
    (discrete) and 0.68 (continuous); demanding 0.9 must fail both forms."""
    path = _variant(tmp_path, "underdamped",
                    _with(TEXT, "min_damping_ratio = 0.3", "min_damping_ratio = 0.9"))
    code, root = _check(path, tmp_path)
    assert code == 1
    fails = _failures(root)
    assert set(fails) == {"min_damping_ratio[discrete]", "min_damping_ratio[continuous]"}
    assert "required at least 0.9 (closed-loop pole at" in fails["min_damping_ratio[discrete]"]
    assert re.match(r"min_damping_ratio\[discrete\] failed: measured [0-9.]+, required", fails[
        "min_damping_ratio[discrete]"])  # dimensionless: no unit "1" after the number


def test_saturating_design_fails_max_saturation_pct(tmp_path):
    """A 1 mN force limit: the LQR (designed for 50 mN) rides its limits."""
    text = _with(TEXT, "force_limit_N = [0.05, 0.05, 0.05]", "force_limit_N = [0.05, 0.05, 0.001]")
    text = _with(text, "[control.weights]\n", "[control.weights]\nbryson_input_max = { fz_N = 0.05 }\n")
    path = _variant(tmp_path, "saturating", text)
    code, root = _check(path, tmp_path)
    assert code == 1
    fails = _failures(root)
    assert "max_saturation_pct" in fails and "max_effort_pct" in fails
    assert re.search(r"max_effort_pct failed: measured (\S+) %", fails["max_effort_pct"])
    effort = float(re.search(r"measured (\S+) %", fails["max_effort_pct"]).group(1))
    assert effort > 100.0  # the unclipped command, not the clipped 100


def test_max_effort_is_judged_on_the_unclipped_command():
    """Issue 11 defect 3: lab_gravity's Monte Carlo reported worst max_effort_pct = 100 (the
    clipped input) and passed. The metric is the law's command before clipping."""
    from fpcontrol.controllers.synthesis import synthesize
    from fpcontrol.design import loads_design
    from fpcontrol.verify.closedloop import Scenario, simulate_closed_loop, state_from_deviation

    d = loads_design(TEXT, where="t.toml")
    cs = synthesize(d, mpc=False, nmpc=False)
    ctrl = cs["dlqr"]
    x0 = state_from_deviation(np.r_[0.0, 0.0, 0.2e-3, np.zeros(9)], cs.plant.equilibrium)
    r = simulate_closed_loop(d.interface, cs.plant, ctrl, Scenario(duration=0.02, x0=x0),
                             linear_prediction=False)
    lim = d.interface.input_limits
    raw = -r.dx[:-1] @ ctrl.K.T  # the law u = -K dx (reference 0, no integrators)
    assert np.all(np.abs(r.u) <= lim * (1 + 1e-12))  # applied: clipped
    assert r.metrics.max_effort_pct == pytest.approx(100 * np.max(np.abs(raw) / lim), rel=1e-9)
    assert r.metrics.max_effort_pct > 100.0
    assert r.metrics.saturated_pct > 0.0


# ---------------------------------------------------------------------------- envelope
@pytest.mark.slow
def test_envelope_fraction_of_every_linear_run_and_its_requirement(tmp_path):
    """Issue 11 defect 4: the validity envelope was never held against a run. The nominal
    run (and every Monte Carlo run) reports its largest excursion per axis over the 5 %
    bound; max_envelope_fraction fails a design that leaves it."""
    from fpcontrol.design import loads_design
    from fpcontrol.plant import find_equilibrium, validity_envelope
    from fpcontrol.verify.gate import envelope_bound, verify_design

    d = loads_design(TEXT, where="t.toml")
    v = verify_design(d, runs=4, seed=3)
    bound = envelope_bound(validity_envelope(d.interface, find_equilibrium(d.interface)))
    np.testing.assert_allclose(v.envelope_bound, bound, rtol=1e-12)
    f = v.envelope_fractions()
    exc = v.nominal.metrics.peak_excursion
    # by hand from the run's own history: largest |deviation| per axis over the bound
    hand = np.max(np.abs(v.nominal.dx[:, [0, 1, 2, 6, 7, 8]]), axis=0)
    np.testing.assert_allclose(exc, hand, rtol=1e-9, atol=1e-15)  # two rotation-vector routes
    np.testing.assert_allclose(f[:5], hand[:5] / bound[:5], rtol=1e-9)
    worst, outside = v.monte_carlo_envelope()
    assert worst.shape == (6,) and outside == 0 and np.all(worst >= 0)
    # a 0.2 mm z offset is outside Table I's 0.13 mm z bound
    path = _variant(tmp_path, "outside", _with(TEXT, "initial_offset_mm = [0.05, -0.05, 0.0]",
                                              "initial_offset_mm = [0.05, -0.05, 0.2]"))
    code, root = _check(path, tmp_path)
    assert code == 1
    msg = _failures(root)["max_envelope_fraction"]
    assert "required at most 1 (axis z:" in msg and "5 % bound 0.131 mm" in msg


def test_run_monte_carlo_called_directly_judges_the_envelope_as_the_gate_does():
    """``fpcontrol.run_monte_carlo`` with the design's own ``[requirements]`` (not through the
    gate) read every run's envelope fraction as inf and gave Table I a 0 % pass rate (seen in
    the campaign benchmark). It now takes the bound from the design's validity envelope, as
    the gate does: the same per-run values; a bound the runs leave still fails them."""
    import dataclasses

    from fpcontrol import run_monte_carlo, synthesize
    from fpcontrol.design import loads_design
    from fpcontrol.verify.gate import verify_design

    d = loads_design(TEXT, where="t.toml")
    cs = synthesize(d, mpc=False, nmpc=False)
    req = dataclasses.replace(d.requirements, duration=0.1)
    assert req.envelope_bound is None and "max_envelope_fraction" in req.time_domain
    ref = cs.reference if req.reference is None else req.reference  # what the gate flies to
    mc = run_monte_carlo(d, cs.plant, cs["dlqr"], req, d.uncertainty, runs=6, seed=3, reference=ref,
                         progress=False)
    env = mc.per_requirement["max_envelope_fraction"]
    assert mc.pass_rate_pct == 100.0 and np.isfinite(env["worst"]) and 0.0 < env["worst"] < 1.0
    v = verify_design(dataclasses.replace(d, requirements=req), runs=6, seed=3, maneuver=False)
    assert v.monte_carlo.per_requirement["max_envelope_fraction"]["worst"] == pytest.approx(env["worst"],
                                                                                            rel=1e-12)
    tight = dataclasses.replace(req, thresholds={**req.thresholds, "max_envelope_fraction": 0.01})
    bad = run_monte_carlo(d, cs.plant, cs["dlqr"], tight, d.uncertainty, runs=6, seed=3, reference=ref,
                          progress=False)
    assert bad.per_requirement["max_envelope_fraction"]["pass_rate_pct"] == 0.0 and bad.pass_rate_pct == 0.0


def test_envelope_requirement_refused_for_the_nmpc():
    from fpcontrol.design import loads_design
    from fpcontrol.errors import DesignError

    with pytest.raises(DesignError, match="max_envelope_fraction = 1.0 applies to controllers designed"):
        loads_design(_with(TEXT, 'controller = "dlqr"', 'controller = "nmpc"'), where="t.toml")


# ---------------------------------------------------------------------------- neutral verdict
@pytest.mark.slow
def test_no_requirements_is_neutral_and_fails_check_unless_allowed(tmp_path, capsys):
    """Issue 11 defect 3: a design without [requirements] got a green 'PASS: 3 of 3'."""
    text = TEXT.split("# Closed-loop verification")[0]
    path = _variant(tmp_path, "empty", text)
    junit = tmp_path / "empty.xml"
    assert main(["check", str(path), "--junit", str(junit)]) == 1
    out = capsys.readouterr().out
    assert "NOT JUDGED: no requirements declared" in out and "PASS" not in out.splitlines()[0]
    assert "1 not judged" in out
    fails = _failures(ET.parse(junit).getroot())
    assert fails["requirements_declared"].startswith("Not judged: no requirements declared")
    assert main(["check", str(path), "--allow-empty"]) == 0
    assert main(["verify", str(path), "--runs", "0"]) == 1
    assert "NOT JUDGED: no requirements declared" in capsys.readouterr().out


@pytest.mark.slow
def test_check_writes_junit_only_when_asked(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["check", str(TABLE1), "--no-monte-carlo"]) == 0
    assert list(tmp_path.iterdir()) == []
    assert "wrote" not in capsys.readouterr().out


# ---------------------------------------------------------------------------- formatting
def test_one_formatter_and_sentences():
    from fpcontrol._format import fmt, quantity
    from fpcontrol.verify.requirements import judge

    assert fmt(0.5) == "0.5" and fmt(1.2275) == "1.228" and fmt(0.0) == "0"
    assert fmt(1e8) == "1e8" and fmt(1.5e-5) == "1.5e-5" and fmt(float("inf")) == "inf"
    assert fmt(-2.5e-7, typographic=True) == "−2.5e−7" and fmt(float("nan"), typographic=True) == "—"
    assert quantity(0.5, "1") == "0.5" and quantity(12.4, "dB") == "12.4 dB"
    r = judge("min_disk_margin[discrete]", "min_disk_margin", 0.4, 0.5, "at 3 rad/s")
    assert r.text == "0.4 >= 0.5"
    assert r.sentence == "min_disk_margin[discrete] failed: measured 0.4, required at least 0.5 (at 3 rad/s)."
    ok = judge("settling_time_s", "settling_time_s", 0.1, 0.2)
    assert ok.sentence == "settling_time_s passed: measured 0.1 s, required at most 0.2 s."


def test_a_measured_value_never_reads_the_same_as_its_threshold():
    """A spectral radius of 0.9999994 against the bound 1 read ``1 <= 1 PASS`` in the cubesat's
    output-feedback gate (a slow bias mode of the steady-state filter): the table, the JUnit
    sentence and the report show the digits that tell the two apart."""
    from fpcontrol._format import fmt_measured
    from fpcontrol.verify.gate import Verdict, format_table
    from fpcontrol.verify.requirements import RequirementResult

    assert fmt_measured(0.9999993639622572, 1.0) == "0.999999"
    assert fmt_measured(1.0000001, 1.0) == "1.0000001"  # a failing value just over the limit
    assert fmt_measured(0.5318, 0.5) == "0.5318" and fmt_measured(25.0, 25.0) == "25"
    assert fmt_measured(float("nan"), 1.0) == "nan"
    r = RequirementResult(name="closed_loop_stable[output]", measured=0.9999993639622572, threshold=1.0,
                          unit="1", comparison="max", passed=True, detail="spectral radius")
    assert r.text == "0.999999 <= 1" and "measured 0.999999, required at most 1" in r.sentence
    v = Verdict(design="d", source="d.toml", controller="dlqr")
    v.results.append(r)
    row = next(ln for ln in format_table(v).splitlines() if "closed_loop_stable" in ln)
    assert re.search(r"closed_loop_stable\[output\]\s+0\.999999\s+<= 1\s", row), row

@pytest.mark.slow
def test_cli_table_shows_no_unit_for_dimensionless_values(tmp_path, capsys):
    from fpcontrol.design import load_design
    from fpcontrol.verify.gate import format_table, verify_design

    v = verify_design(load_design(TABLE1), monte_carlo=False)
    table = format_table(v)
    row = next(line for line in table.splitlines() if line.strip().startswith("min_disk_margin[discrete]"))
    assert re.match(r"\s+min_disk_margin\[discrete\]\s+\S+\s+>= 0\.5\s+PASS", row)
    assert " 1 " not in row.split("PASS")[0]


def test_lab_gravity_monte_carlo_effort_is_not_clipped_at_100():
    """The issue's reproducer: lab_gravity's Monte Carlo reported a worst max_effort_pct of
    exactly 100 (the clipped input) and passed. Run 50 of seed 1 commands 100.8 % of a limit:
    it now fails max_effort_pct (run i is the same whatever the number of runs)."""
    from fpcontrol.controllers.synthesis import synthesize
    from fpcontrol.design import load_design
    from fpcontrol.verify.montecarlo import run_monte_carlo
    from fpcontrol.verify.requirements import check_metrics

    d = load_design(ROOT / "designs" / "lab_gravity.toml")
    cs = synthesize(d, mpc=False, nmpc=False)
    mc = run_monte_carlo(d, cs.plant, cs["dlqi"], d.requirements, d.uncertainty, runs=51, seed=1,
                         reference=cs.reference, progress=False)
    m = mc.metrics[50]
    assert m.max_effort_pct > 100.5  # measured 100.81 %: the law asks for more than the limit
    res = {r.name: r for r in check_metrics(m, d.requirements)}
    assert not res["max_effort_pct"].passed
    assert mc.per_requirement["max_effort_pct"]["worst"] == pytest.approx(m.max_effort_pct)


def test_every_requirement_group_names_where_it_was_caught():
    # a failure of any group must be sayable: the "caught by" sentence has a phrase per group
    from fpcontrol.design.requirements import (
        BASIN_KEYS,
        CAPTURE_REQUIREMENT_KEYS,
        REQUIREMENT_KEYS,
        ROBUST_KEYS,
    )
    from fpcontrol.verify import gate

    names = (list(REQUIREMENT_KEYS) + [f"{k}[discrete]" for k in REQUIREMENT_KEYS] + list(ROBUST_KEYS)
             + list(BASIN_KEYS) + [f"capture.{k}" for k in CAPTURE_REQUIREMENT_KEYS] + ["capture.captured"]
             + ["maneuver.min_gap_mm", "closed_loop_stable[discrete]", "pinning"])
    for name in names:
        assert gate.requirement_group(name) in gate._CAUGHT_BY, name
