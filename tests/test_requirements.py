"""[requirements] and [uncertainty] tables: reading, one-line errors, pass/fail checks."""

import numpy as np
import pytest
from conftest import DESIGNS, ROOT

from fpcontrol.design import loads_design
from fpcontrol.design.requirements import Requirements
from fpcontrol.errors import DesignError
from fpcontrol.verify.metrics import Metrics
from fpcontrol.verify.requirements import check_metrics, judge

BASE = (ROOT / "designs" / "zhu2018_table1.toml").read_text().split("[requirements]")[0]


def _load(extra: str):
    return loads_design(BASE + extra, where="d.toml")


def test_every_design_declares_requirements(design_path):
    from fpcontrol.design import load_design

    d = load_design(design_path)
    req = d.requirements
    assert isinstance(req, Requirements) and req.thresholds
    assert "min_pass_rate_pct" in req.thresholds and d.uncertainty is not None


def test_units_converted_to_si():
    d = _load("[requirements]\ninitial_offset_mm = [1.0, 0.0, 0.0]\ninitial_rotation_deg = [0.0, 90.0, 0.0]\n"
              "min_gap_mm = 9.0\n[uncertainty]\nfield_cooling_height_mm = 0.01\nmass_pct = 2.0\n"
              "attitude_noise_deg = 1.0\n")
    req, unc = d.requirements, d.uncertainty
    np.testing.assert_allclose(req.initial_offset, [1e-3, 0, 0])
    np.testing.assert_allclose(req.initial_rotation, [0, np.pi / 2, 0])
    assert req.min_gap == pytest.approx(9e-3) and req.thresholds["min_gap_mm"] == 9.0
    assert unc.field_cooling_height == pytest.approx(1e-5) and unc.mass == pytest.approx(0.02)
    assert unc.noise_std[6] == pytest.approx(np.pi / 180)


@pytest.mark.parametrize("extra, message", [
    ("[requirements]\nsettling_time = 1.0\n", "unknown key 'settling_time'; did you mean 'settling_time_s'"),
    ("[requirements]\ncontroller = \"pid\"\n", "controller = 'pid' must be one of"),
    ("[requirements]\nmin_pass_rate_pct = 120.0\n", "min_pass_rate_pct = 120.0 must be <= 100"),
    ("[requirements]\ndelay_samples = 1.5\n", "delay_samples = 1.5 must be an integer"),
    ("[requirements]\nsettling_time_s = 5.0\nduration_s = 2.0\n", "must be <= duration_s"),
    ("[requirements]\nmax_saturated_pct = 5.0\n",
     "max_saturated_pct = 5.0 is no longer a key: it was renamed to 'max_saturation_pct'"),
    ("[requirements]\nmin_damping_ratio = 1.5\n", "min_damping_ratio = 1.5 must be <= 1"),
    ("[requirements]\nmax_saturation_pct = 150.0\n", "max_saturation_pct = 150.0 must be <= 100"),
    ("[requirements]\nmax_envelope_fraction = 0.0\n", "max_envelope_fraction = 0.0 must be > 0"),
    ("[requirements.maneuver]\nmax_overshoot_pct = -1.0\n",
     "[requirements.maneuver] max_overshoot_pct = -1.0 must be >= 0"),
    ("[uncertainty]\nmass_pct = -1.0\n", "mass_pct = -1.0 must be >= 0"),
    ("[uncertainty]\ndistribution = \"cauchy\"\n", "distribution = 'cauchy' must be 'uniform' or 'normal'"),
    ("[uncertainty]\ninitial_offset_mm = [0.1, -0.1, 0.0]\n", "entries must be >= 0"),
])
def test_bad_tables_give_one_line_errors(extra, message):
    with pytest.raises(DesignError) as e:
        _load(extra)
    text = str(e.value)
    assert message in text and text.startswith("d.toml: [") and "\n" not in text


def _metrics(**kw):
    base = dict(settling_time_s=0.1, overshoot_pct=5.0, steady_state_error_mm=1e-3,
                steady_state_attitude_error_deg=0.0, peak_error_mm=0.1, peak_attitude_error_deg=0.1,
                settling_band_mm=0.005, min_gap_mm=9.9, gap_violation_mm=0.0, max_effort_pct=50.0,
                saturated_pct=0.0, impulse=np.zeros(6), fallbacks=0, solver_failures=0,
                lost_pinning=False, lost_reason="", t_end_s=2.0)
    base.update(kw)
    return Metrics(**base)


def test_checks_say_measured_threshold_and_verdict():
    req = Requirements(thresholds={"settling_time_s": 0.2, "min_gap_mm": 9.95, "max_fallbacks": 0.0})
    res = {r.name: r for r in check_metrics(_metrics(), req)}
    assert res["pinning"].passed
    assert res["settling_time_s"].passed and res["settling_time_s"].measured == 0.1
    assert not res["min_gap_mm"].passed and res["min_gap_mm"].threshold == 9.95
    assert res["min_gap_mm"].text == "9.9 mm >= 9.95 mm"
    # boundary values pass (<= and >=), NaN never does
    assert judge("x", "settling_time_s", 0.2, 0.2).passed
    assert not judge("x", "settling_time_s", float("nan"), 0.2).passed
    assert not judge("x", "settling_time_s", float("inf"), 0.2).passed


def test_lost_pinning_fails_everything_it_declares():
    req = Requirements(thresholds={"max_overshoot_pct": 50.0})
    lost = _metrics(lost_pinning=True, lost_reason="escaped", message="lost pinning at t = 0.1 s")
    res = check_metrics(lost, req)
    assert [r.passed for r in res] == [False, False]
    assert "lost pinning" in res[1].detail


def test_designs_list_is_not_empty():
    assert len(DESIGNS) >= 3


# ---------------------------------------------------------------------------- trace
_TRACED = ("[requirements]\nmin_disk_margin = 0.5\nmin_gap_mm = 9.0\n[requirements.trace]\n"
           'min_disk_margin = { id = "R-1", rationale = "gain and phase together" }\n'
           'min_gap_mm = { rationale = "no contact" }\npinning = { id = "R-0" }\n')


def test_trace_gives_ids_and_rationale_by_verdict_row():
    req = _load(_TRACED).requirements
    assert set(req.trace) == {"min_disk_margin", "min_gap_mm", "pinning"}
    # a verdict row's loop-form suffix is not part of the requirement's name
    assert req.trace_of("min_disk_margin[discrete]").id == "R-1"
    assert req.trace_of("min_disk_margin[continuous]").rationale == "gain and phase together"
    assert req.trace_of("min_gap_mm").id is None and req.trace_of("pinning").rationale is None
    assert req.trace_of("max_overshoot_pct") is None
    assert _load("[requirements]\nmin_gap_mm = 9.0\n").requirements.trace == {}


def test_the_shipped_docking_design_traces_its_requirements():
    from fpcontrol.design import load_design

    req = load_design(ROOT / "designs" / "cubesat_docking.toml").requirements
    assert req.trace_of("maneuver.max_overshoot_pct[discrete]").id == "DOCK-MAN-01"
    assert all(name.split(".")[-1] in req.thresholds or name.startswith("maneuver.") for name in req.trace)


@pytest.mark.parametrize("extra, message", [
    ('[requirements]\nmin_gap_mm = 9.0\n[requirements.trace]\nmin_gap = { id = "R" }\n',
     "unknown key 'min_gap'; did you mean 'min_gap_mm'"),
    ('[requirements]\nmin_gap_mm = 9.0\n[requirements.trace]\nmax_overshoot_pct = { id = "R" }\n',
     "unknown key 'max_overshoot_pct'"),  # a requirement the design does not declare
    ('[requirements]\nmin_gap_mm = 9.0\n[requirements.trace]\nmin_gap_mm = "R"\n',
     "[requirements.trace.min_gap_mm] must be a table"),
    ('[requirements]\nmin_gap_mm = 9.0\n[requirements.trace]\nmin_gap_mm = {}\n',
     "'min_gap_mm' needs an id or a rationale"),
    ('[requirements]\nmin_gap_mm = 9.0\n[requirements.trace]\nmin_gap_mm = { ref = "R" }\n',
     "unknown key 'ref'"),
    ('[requirements]\nmin_gap_mm = 9.0\n[requirements.trace]\nmin_gap_mm = { id = "" }\n',
     "must be printable text of 1 to 40 characters"),
    ('[requirements]\nmin_gap_mm = 9.0\n[requirements.trace]\nmin_gap_mm = { rationale = "' + "x" * 301
     + '" }\n', "must be printable text of 1 to 300 characters"),
    ('[requirements]\nmin_gap_mm = 9.0\nmin_disk_margin = 0.5\n[requirements.trace]\n'
     'min_gap_mm = { id = "R" }\nmin_disk_margin = { id = "R" }\n', "requirement id 'R' is given to more"),
    ('[requirements]\nmin_gap_mm = 9.0\n[requirements.trace]\n"maneuver.min_gap_mm" = { id = "R" }\n',
     "unknown key 'maneuver.min_gap_mm'"),  # no [requirements.maneuver] declared
])
def test_bad_trace_gives_one_line_errors(extra, message):
    with pytest.raises(DesignError) as e:
        _load(extra)
    text = str(e.value)
    assert message in text and text.startswith("d.toml: [") and "\n" not in text
