"""Monte Carlo: reproducible draws, perturbations that act, statistics."""

import numpy as np
import pytest
from conftest import ROOT

from fpcontrol.controllers.synthesis import synthesize
from fpcontrol.design import load_design
from fpcontrol.design.requirements import Requirements, Uncertainty
from fpcontrol.verify.campaign import Progress
from fpcontrol.verify.montecarlo import perturbed_interface, run_monte_carlo, sample_runs


@pytest.fixture(scope="module")
def table1():
    d = load_design(ROOT / "designs" / "zhu2018_table1.toml")
    return d, synthesize(d, mpc=False, nmpc=False)


def test_draws_are_reproducible_and_independent_of_n(table1):
    d, cs = table1
    unc, req = d.uncertainty, d.requirements
    a = sample_runs(d.interface, cs.plant.equilibrium, unc, req, 5, seed=7)
    b = sample_runs(d.interface, cs.plant.equilibrium, unc, req, 3, seed=7)
    c = sample_runs(d.interface, cs.plant.equilibrium, unc, req, 3, seed=8)
    np.testing.assert_array_equal(a[1][:3], b[1])  # run i does not depend on N
    assert a[0][2].magnets[0].moment[2] == b[0][2].magnets[0].moment[2]
    assert not np.array_equal(b[1], c[1])


def test_perturbations_stay_within_declared_bounds(table1):
    d, _ = table1
    unc = Uncertainty(magnet_moment=0.02, field_cooling_height=1e-5, mass=0.02, inertia=0.05,
                      superconductor_tilt=np.deg2rad(0.5))
    rng = np.random.default_rng(0)
    nominal = d.interface
    for _ in range(50):
        p = perturbed_interface(nominal, unc, rng)
        ratio = np.linalg.norm(p.magnets[0].moment) / np.linalg.norm(nominal.magnets[0].moment)
        assert abs(ratio - 1) <= 0.02
        assert abs(p.fc_position[2] - nominal.fc_position[2]) <= 1e-5 + 1e-15
        assert abs(p.body.mass / nominal.body.mass - 1) <= 0.02 + 1e-15
        cos = p.superconductors[0].normal @ nominal.superconductors[0].normal
        tilt = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        assert tilt <= 0.5 + 1e-9


def test_field_cooling_error_shows_up_as_steady_state_error(table1):
    """LQR has no integrator: a 5 um field-cooling error leaves a proportional offset."""
    d, cs = table1
    req = Requirements(duration=0.5, delay_samples=1, thresholds={"max_steady_state_error_mm": 1e-3})
    clean = run_monte_carlo(d, cs.plant, cs["dlqr"], req, Uncertainty(), runs=4, seed=1, progress=False)
    fc = run_monte_carlo(d, cs.plant, cs["dlqr"], req, Uncertainty(field_cooling_height=5e-6), runs=4,
                         seed=1, progress=False)
    e_clean = max(m.steady_state_error_mm for m in clean.metrics)
    e_fc = max(m.steady_state_error_mm for m in fc.metrics)
    assert e_clean < 1e-6 and 1e-4 < e_fc < 5e-3
    assert clean.pass_rate_pct == 100.0


def test_statistics_and_seed(table1):
    d, cs = table1
    req, unc = d.requirements, d.uncertainty
    short = Requirements(**{**req.__dict__, "duration": 0.3, "thresholds": {"settling_time_s": 0.2,
                                                                            "min_gap_mm": 9.0}})
    a = run_monte_carlo(d, cs.plant, cs["dlqr"], short, unc, runs=6, seed=3, progress=False)
    b = run_monte_carlo(d, cs.plant, cs["dlqr"], short, unc, runs=6, seed=3, progress=False)
    assert [m.settling_time_s for m in a.metrics] == [m.settling_time_s for m in b.metrics]
    s = a.per_requirement["settling_time_s"]
    vals = [m.settling_time_s for m in a.metrics]
    assert s["worst"] == max(vals) and s["p50"] == pytest.approx(np.median(vals))
    assert s["p5"] <= s["p50"] <= s["p95"] <= s["worst"]
    assert a.to_dict()["runs"] == 6


def test_progress_log_lines_without_a_terminal_and_silent_when_off():
    import io

    buf = io.StringIO()  # not a TTY: one line per 10 %
    p = Progress("mc", 100, "run", stream=buf)
    for _ in range(4):
        p.advance(25)
    p.close()
    lines = buf.getvalue().splitlines()
    assert [ln.split(":")[1].split("%")[0].strip() for ln in lines] == ["25", "50", "75", "100"]
    assert "runs/s" in lines[0] and "(100/100 runs)" in lines[-1]
    quiet = io.StringIO()
    q = Progress("mc", 10, stream=quiet, enabled=False)
    q.advance(10)
    q.message("dashboard")
    assert quiet.getvalue() == ""
    bar = io.StringIO()
    b = Progress("mc", 10, stream=bar, enabled=True)  # forced: the tqdm bar with its rate
    b.advance(5)
    b.close()
    assert "5/10" in bar.getvalue() and "run/s" in bar.getvalue()
