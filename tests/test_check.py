"""``fpcontrol check`` (the CI gate) and ``fpcontrol verify`` on the shipped designs."""

import json
import subprocess
import sys
import xml.etree.ElementTree as ET

import pytest
from conftest import DESIGNS, ROOT

TABLE1 = ROOT / "designs" / "zhu2018_table1.toml"


def _run(*args):
    return subprocess.run([sys.executable, "-m", "fpcontrol.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=600)


@pytest.mark.slow
def test_every_design_passes_check(tmp_path):
    junit = tmp_path / "check.xml"
    # the declared Monte Carlo (100 runs each, a few seconds batched): the shipped gate itself;
    # fewer runs would judge a different pass rate (cubesat run 1 of seed 1 fails max_effort_pct)
    r = _run("check", *map(str, DESIGNS), "--junit", str(junit))
    assert r.returncode == 0, r.stdout + r.stderr
    root = ET.parse(junit).getroot()
    suites = root.findall("testsuite")
    assert {s.get("name") for s in suites} == {p.stem for p in DESIGNS}
    for s in suites:
        names = [c.get("name") for c in s.findall("testcase")]
        assert "pinning" in names and "closed_loop_stable[discrete]" in names
        # the margins gated are those of the loop that flies: the cubesat's dlqr on its EKF
        # (issue 16), the full-state loop elsewhere
        form = "output" if s.get("name") == "cubesat_docking" else "discrete"
        assert f"min_disk_margin[{form}]" in names and "min_pass_rate_pct" in names
        assert f"min_damping_ratio[{form}]" in names and "max_saturation_pct" in names
        if form == "output":
            assert "closed_loop_stable[output]" in names and "min_disk_margin[discrete]" not in names
        assert not s.findall("testcase/failure")
        # the manoeuvre is judged, in its own testcases (the free target's MPC approach too)
        if s.get("name") in ("cubesat_docking", "cubesat_free_target"):
            for want in ("maneuver.pinning", "maneuver.max_overshoot_pct", "maneuver.min_gap_mm",
                         "maneuver.settling_time_s", "maneuver.max_saturation_pct",
                         "maneuver.max_steady_state_error_mm"):
                assert want in names, want
    assert "min_gain_margin_db[discrete]" in r.stdout and "PASS" in r.stdout
    assert "maneuver.max_overshoot_pct" in r.stdout


@pytest.mark.slow
def test_impossible_requirement_exits_1_and_junit_names_it(tmp_path):
    bad = tmp_path / "impossible.toml"
    bad.write_text(TABLE1.read_text().replace("settling_time_s = 0.2", "settling_time_s = 0.001")
                   .replace('name = "zhu2018_table1"', 'name = "impossible"'))
    junit = tmp_path / "j.xml"
    r = _run("check", str(bad), "--no-monte-carlo", "--junit", str(junit))
    assert r.returncode == 1, r.stdout + r.stderr
    failures = ET.parse(junit).getroot().findall(".//testcase[failure]")
    assert [f.get("name") for f in failures] == ["settling_time_s"]
    assert "settling_time_s" in failures[0].find("failure").get("message")
    assert "FAIL" in r.stdout


def test_bad_input_exits_2_with_one_line(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(TABLE1.read_text().replace("min_disk_margin = 0.5", "min_disk_margin = -1.0"))
    junit = tmp_path / "j.xml"
    r = _run("check", str(bad), "--junit", str(junit))
    assert r.returncode == 2
    err = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(err) == 1 and "min_disk_margin = -1.0 must be >= 0" in err[0] and str(bad) in err[0]
    assert ET.parse(junit).getroot().find(".//testcase/error") is not None


@pytest.mark.slow
def test_verify_json_reports_margins_nominal_run_and_monte_carlo(tmp_path):
    r = _run("verify", str(TABLE1), "--runs", "4", "--seed", "5", "--json",
             "--junit", str(tmp_path / "v.xml"))
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["passed"] and out["controller"] == "dlqr"
    assert out["monte_carlo"]["runs"] == 4 and out["monte_carlo"]["seed"] == 5
    assert out["nominal_run"]["status"] == "completed"
    assert out["margins"]["discrete"]["stable"] and out["margins"]["continuous"]["stable"]
    assert (tmp_path / "v.xml").exists()


@pytest.mark.slow
def test_flipped_gain_fails_on_the_nonlinear_model_of_table1():
    """A flipped-sign LQR: the linear loop is unstable and the nonlinear Table I run shows it."""
    from fpcontrol.controllers.synthesis import synthesize
    from fpcontrol.design import load_design
    from fpcontrol.verify.gate import verify_design

    d = load_design(TABLE1)
    cs = synthesize(d, mpc=False, nmpc=False)
    v = verify_design(d, controller=-cs["dlqr"].K, controllers=cs, monte_carlo=False, maneuver=False)
    failed = {r.name for r in v.failures}
    assert "closed_loop_stable[discrete]" in failed
    assert failed & {"settling_time_s", "max_steady_state_error_mm", "max_steady_state_attitude_error_deg"}


@pytest.mark.slow
def test_twenty_times_the_lqr_gain_fails_the_gate_on_every_design(design_path):
    """Issue 20: 20x the LQR gain (with its one-sample delay) fails the gate on EVERY shipped
    design, and the verdict says which checks caught it. The nonlinear run need not diverge:
    saturating actuators can keep it pinned (the cubesat's nominal run holds pinning and fails
    only on effort and saturation), so the linear loop is the check that must always catch it."""
    from fpcontrol.controllers.synthesis import synthesize
    from fpcontrol.design import load_design
    from fpcontrol.verify.gate import FAIL, format_table, requirement_group, verify_design

    d = load_design(design_path)
    cs = synthesize(d, mpc=False, nmpc=False)
    v = verify_design(d, controller=20.0 * cs["dlqr"].K, controllers=cs, monte_carlo=False, maneuver=False)
    assert v.status == FAIL
    failed = [r.name for r in v.failures]
    assert "closed_loop_stable[discrete]" in failed, failed
    sentence = v.caught_by
    assert sentence.startswith("caught by the linear loop (closed_loop_stable[discrete")
    nominal = [n for n in failed if requirement_group(n) == "nominal run"]
    for name in nominal:  # every failed nonlinear check is named in the sentence
        assert name in sentence, (name, sentence)
    if nominal:
        assert "the nominal nonlinear run (" in sentence
    else:
        assert "the nominal nonlinear run met its requirements" in sentence
    held = not v.nominal.metrics.lost_pinning
    assert ("pinning held" if held else "pinning lost") in sentence
    assert sentence in format_table(v).splitlines()[1]  # the CLI table says it under the status
    assert v.to_dict()["caught_by"] == sentence


@pytest.mark.slow
def test_verify_flies_the_maneuver(tmp_path, capsys):
    """A declared [control.maneuver] is flown by verify (unless --no-maneuver); without
    [requirements.maneuver] it is shown but not judged, which is not a pass."""
    from fpcontrol.cli import main

    text = TABLE1.read_text()
    path = tmp_path / "man.toml"
    path.write_text(text + '\n[control.maneuver]\ncontroller = "lqr"\ninitial_offset_mm = [0.05, 0.0, 0.02]\n'
                    'duration_s = 0.2\n')
    assert main(["verify", str(path), "--runs", "0"]) == 1
    out = capsys.readouterr().out
    assert "manoeuvre (lqr): completed" in out and "min gap" in out
    assert "NOT JUDGED: [control.maneuver] is flown but no [requirements.maneuver]" in out
    assert main(["verify", str(path), "--runs", "0", "--allow-empty"]) == 0
    capsys.readouterr()
    assert main(["verify", str(path), "--runs", "0", "--no-maneuver", "--allow-empty"]) == 0
    assert "manoeuvre (lqr)" not in capsys.readouterr().out
