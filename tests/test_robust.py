"""Issue 14, worst-case margins: the margin screen held to ``loop_margins`` on perturbed
plants, and the worst-case search of a free target (the two bodies re-derived per sample:
the perturbed interface, the target's own mass and inertia, their equilibrium, the 12-state
relative plant) through the API, the CLI, the report and the gate."""

import json
import math
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from conftest import ROOT

from fpcontrol.cli import main
from fpcontrol.design import load_design, loads_design
from fpcontrol.verify.campaign import CampaignOptions

FREE = ROOT / "designs" / "cubesat_free_target.toml"
CUBESAT = ROOT / "designs" / "cubesat_docking.toml"
INPROC = CampaignOptions(scheduler="in-process", progress=False)


@pytest.fixture(scope="module")
def free():
    from fpcontrol.controllers.synthesis import synthesize

    design = load_design(FREE)
    return design, synthesize(design, mpc=False, nmpc=False)


def _task(design, cs, points=None):
    """The worst-case search's own payload for a design (fixed or free target)."""
    from fpcontrol.verify import robust as R
    from fpcontrol.verify.margins import controller_state_space

    plant = cs.plant
    dt = plant.sample_time
    model = design.model if design.free_target else design.interface
    params = R.uncertainty_box(model, design.uncertainty)
    ss = controller_state_space(cs["dlqr"], discrete=True, sample_time=dt, n_states=12)
    screen = R.MarginScreen(ss, sample_time=dt, delay_samples=design.requirements.delay_samples,
                            inputs=model.input_names, input_scale=model.input_limits)
    eq = plant.equilibrium
    x_t = design.target.initial_state if design.free_target else None
    pts = np.zeros((1, len(params))) if points is None else points
    return R.RobustTask(nominal=model, params=params, screen=screen, eq_position=eq.position.copy(),
                        eq_quaternion=eq.quaternion.copy(), points=pts,
                        target_pose=None if x_t is None else (x_t[0:3], x_t[6:10]))


# ---------------------------------------------------------------------------- the screen
@pytest.mark.parametrize("path, plants", [(CUBESAT, 2), (FREE, 1)],
                         ids=["cubesat_docking", "cubesat_free_target"])
def test_screen_is_held_to_loop_margins_on_perturbed_plants(path, plants):
    """The vectorized screen (modal sensitivity, Osborne bounds, refined crossings) against
    the reference ``loop_margins`` on re-derived plants of a Latin hypercube of the box. Its
    disk margin must never be above the reference (it is a bound of the same μ from above):
    lower-bound safe."""
    from fpcontrol.controllers.synthesis import synthesize
    from fpcontrol.plant.linearization import linearize
    from fpcontrol.verify import robust as R
    from fpcontrol.verify.margins import loop_margins

    design = load_design(path)
    cs = synthesize(design, mpc=False, nmpc=False)
    task = _task(design, cs)
    pts, _ = R._sample_points(task.params, plants, 5)  # (loop_margins: 1 to 5 s per plant here)
    for u in pts[1:]:
        model, eq, mats, why = R._plant_at(task, u)
        assert mats is not None, why
        s = task.screen.evaluate(mats[2], mats[3])
        plant = linearize(model, equilibrium=eq, sample_time=task.screen.dt)
        lm = loop_margins(plant, cs["dlqr"], discrete=True, delay_samples=task.screen.delay,
                          input_scale=model.input_limits)
        assert s.valid and s.stable and lm.stable
        # disk: the screen's μ bound is the 1-norm balance's σ̄ where loop_margins descends
        # further in D, and their refinements of the worst frequency sample different
        # sub-grids (measured gap <= 7e-5 relative on these loops)
        assert s.disk_margin <= lm.disk_margin * (1.0 + 1e-6)  # sub-grid points only
        assert s.disk_margin == pytest.approx(lm.disk_margin, rel=1e-3)
        # gain margin: loop_margins bisects the gain to 1e-4 relative (8.7e-4 dB)
        assert s.gain_margin_db == pytest.approx(lm.requirement_value("min_gain_margin_db")[0], abs=2e-3)
        # phase margin: brentq on a 3000-point grid against a 17-point sub-grid and linear
        # interpolation of the same crossover
        assert s.phase_margin_deg == pytest.approx(lm.requirement_value("min_phase_margin_deg")[0], abs=1e-3)


# ---------------------------------------------------------------------------- free target
def test_free_target_box_adds_the_targets_mass_and_inertia(free):
    from fpcontrol.verify.robust import uncertainty_box

    design, _ = free
    names = [p.name for p in uncertainty_box(design.model, design.uncertainty)]
    # the interface's 13 (4 moments, height, mass, 3 inertias, 2 tilts of 2 pucks), then the
    # target's, with the chaser's half-widths (the Monte Carlo draws the target that way)
    assert len(names) == 17 and names[-4:] == ["target_mass", "target_inertia[x]", "target_inertia[y]",
                                               "target_inertia[z]"]
    by = {p.name: p for p in uncertainty_box(design.model, design.uncertainty)}
    assert by["target_mass"].half_width == by["mass"].half_width == pytest.approx(2.0)
    assert by["target_inertia[z]"].half_width == pytest.approx(5.0) and by["target_inertia[z]"].unit == "%"


def test_free_target_nominal_sample_is_the_nominal_relative_plant(free):
    from fpcontrol.plant.twobody import TwoBody
    from fpcontrol.verify.robust import _plant_at

    design, cs = free
    task = _task(design, cs)
    model, eq, (A, B, Ad, Bd), why = _plant_at(task, np.zeros(len(task.params)))
    assert why == "" and isinstance(model, TwoBody)
    p = cs.plant
    assert A.shape == (12, 12) and B.shape == (12, len(p.inputs))
    # the centre of the box rebuilds the same two bodies and solves the same equilibrium from
    # the same start with the same closed-form Jacobians: round-off only
    np.testing.assert_allclose(A, p.A, rtol=0, atol=1e-12 * np.abs(p.A).max())
    np.testing.assert_allclose(B, p.B, rtol=0, atol=1e-12 * np.abs(p.B).max())
    np.testing.assert_allclose(eq.relative.position, p.equilibrium.position, rtol=0, atol=1e-15)
    # the ZOH: this module's block exponential against python-control's c2d of the same
    # matrices (both scipy expm of one augmented matrix; round-off of the two assemblies)
    np.testing.assert_allclose(Ad, p.discrete.A, rtol=0, atol=1e-12)
    np.testing.assert_allclose(Bd, p.discrete.B, rtol=0, atol=1e-12 * np.abs(p.discrete.B).max())


def test_heavier_target_moves_the_relative_stiffness_as_the_reduced_mass_predicts(free):
    """Relative translation: ρ̈ = F/m_c + F/m_t (+ terms of the target's inertia and the Hill
    terms, which no mass changes), so a target mass m_t → m_t' moves the block
    ∂ρ̈/∂ρ by (1/m_t' − 1/m_t)·∂F/∂ρ = −(1/m_t' − 1/m_t)·K_rr, K the equilibrium's own
    stiffness: a heavier target lowers the relative stiffness toward the fixed-target
    limit K/m_c."""
    from fpcontrol.verify.robust import _plant_at, model_at

    design, cs = free
    task = _task(design, cs)
    names = [p.name for p in task.params]
    u = np.zeros(len(names))
    u[names.index("target_mass")] = 1.0  # +2 %
    nominal = _plant_at(task, np.zeros(len(names)))
    heavy = _plant_at(task, u)
    mt, mt2 = design.model.target.mass, heavy[0].target.mass
    mc = design.model.chaser.mass
    assert mt2 == pytest.approx(1.02 * mt, rel=1e-14)
    assert model_at(task.nominal, task.params, u).target.mass == mt2
    assert heavy[0].chaser.mass == mc  # the chaser untouched
    T0, T1 = nominal[2][0][3:6, 0:3], heavy[2][0][3:6, 0:3]
    K = nominal[1].relative.stiffness[0:3, 0:3]
    predicted = -(1.0 / mt2 - 1.0 / mt) * K
    # the relative equilibrium does not move with the masses here (V-bar: no tidal load on
    # the along-track docking axis), so the difference is the mass term alone, to the
    # round-off of the two closed-form plants (entries of ~100 1/s^2)
    np.testing.assert_allclose(T1 - T0, predicted, rtol=0, atol=1e-9 * np.abs(T0).max())
    assert np.all(np.abs(np.diag(T1)) < np.abs(np.diag(T0)))  # heavier target: softer relative well
    # along the docking axis no lever arm couples the target's rotation in: the whole
    # stiffness scales as 1/m_c + 1/m_t
    assert T1[2, 2] / T0[2, 2] == pytest.approx((1 / mc + 1 / mt2) / (1 / mc + 1 / mt), rel=1e-12)
    # and the rotational blocks of the chaser do not see the target's mass (its inertia
    # unchanged): the chaser's own attitude rows move only through the equilibrium (not at all)
    np.testing.assert_allclose(heavy[2][0][9:12, 6:9], nominal[2][0][9:12, 6:9], rtol=0,
                               atol=1e-9 * np.abs(nominal[2][0][9:12, 6:9]).max())


def test_free_target_worst_case_search_agrees_with_loop_margins(free):
    from fpcontrol.verify.robust import worst_case_margins

    design, cs = free
    wc = worst_case_margins(design, cs["dlqr"], controller_name="dlqr", plant=cs.plant, samples=6,
                            refine_starts=0, campaign=INPROC)
    assert wc.table.num_rows == 7 and wc.invalid == 0 and len(wc.parameters) == 17
    assert "17-parameter box" in wc.method
    for metric in ("disk_margin", "gain_margin_db", "phase_margin_deg"):
        wp = wc.worst[metric]
        assert wp.margins is not None and wp.margins.stable
        assert wp.value <= getattr(wc.nominal, metric) + 1e-9  # the nominal is sample 0
        # the screen and loop_margins at the worst plant (tolerances of the test above)
        assert getattr(wp.screen, metric) == pytest.approx(wp.value, rel=1e-3)
        assert set(wp.values) >= {"target_mass", "target_inertia[x]"}
    # the requirement judged on the worst case
    req = loads_design(FREE.read_text(encoding="utf-8").replace(
        "min_pass_rate_pct = 95.0\n", "min_pass_rate_pct = 95.0\nmin_worst_case_disk_margin = 1.9\n", 1),
        where="ft.toml").requirements
    (r,) = wc.requirement_results(req)
    assert r.name == "min_worst_case_disk_margin" and not r.passed and "target_mass" in r.detail


def test_robust_command_runs_a_free_target(tmp_path, capsys):
    rc = main(["robust", str(FREE), "--samples", "1", "--refine", "0", "--scheduler", "in-process",
               "--out", str(tmp_path / "r")])
    out = capsys.readouterr().out
    assert rc == 0, out  # the shipped design declares no min_worst_case_* requirement
    assert re.search(r"disk_margin: worst \d\.\d+ \(nominal \d\.\d+\), sample \d", out)
    assert "target_mass" in out and "17-parameter box" in out
    doc = json.loads((tmp_path / "r" / "robust.json").read_text())
    assert "target_inertia[z]" in doc["worst"]["disk_margin"]["parameters"]
    assert len((tmp_path / "r" / "robust.csv").read_text().splitlines()) == 1 + 2  # header, nominal, sample


def test_report_robustness_section_for_a_free_target(free, monkeypatch):
    from fpcontrol.report import collect

    monkeypatch.setattr(collect, "REPORT_ROBUST_SAMPLES", 1)
    design, cs = free
    data = collect._robustness(design, cs, None, INPROC)
    assert not data.from_verdict and data.result.table.num_rows == 2
    assert data.result.parameters[-1].name == "target_inertia[z]"


@pytest.mark.slow
def test_free_target_below_its_worst_case_requirement_fails_check(tmp_path, monkeypatch, capsys):
    """A free-target design asking a worst-case disk margin no loop has (α ≥ 1.9, nominal
    α ≈ 1.13): check exits 1 and the JUnit names that failure alone. In-process, the search
    cut to a few samples without refinement, no Monte Carlo and no manoeuvre (40 s here: the
    6 s two-body nominal run and the ten-channel loop margins dominate; slow tier, as the
    fixed target's twin in tests/test_basin.py)."""
    from fpcontrol.verify import robust

    monkeypatch.setattr(robust, "DEFAULT_REFINE_STARTS", 0)
    monkeypatch.setattr(robust, "DEFAULT_SAMPLES", 4)
    text = FREE.read_text(encoding="utf-8")
    text = text.replace("min_pass_rate_pct = 95.0\n",
                        "min_pass_rate_pct = 95.0\nmin_worst_case_disk_margin = 1.9\n", 1)
    for cut, keep in (("# a docking approach with the MPC", "# Closed-loop verification"),
                      ("# The manoeuvre ([control.maneuver])", "# Monte Carlo")):
        text = text[: text.index(cut)] + text[text.index(keep):]
    p = tmp_path / "demanding.toml"
    p.write_text(text.replace('name = "cubesat_free_target"', 'name = "demanding"'), encoding="utf-8")
    junit = tmp_path / "j.xml"
    rc = main(["check", str(p), "--no-monte-carlo", "--scheduler", "in-process", "--junit", str(junit)])
    out = capsys.readouterr().out
    assert rc == 1, out
    root = ET.parse(junit).getroot()
    failures = root.findall(".//testcase[failure]")
    assert [f.get("name") for f in failures] == ["min_worst_case_disk_margin"], out
    msg = failures[0].find("failure").get("message")
    assert "min_worst_case_disk_margin" in msg and "target_mass" in msg
    passed = [c.get("name") for c in root.findall(".//testcase") if c.find("failure") is None]
    assert "min_disk_margin[discrete]" in passed


# ---------------------------------------------------------------------------- campaigns
@pytest.mark.slow
def test_worst_case_rows_are_identical_in_process_and_on_one_or_two_workers(free):
    from fpcontrol.verify.campaign import tables_identical
    from fpcontrol.verify.robust import worst_case_margins

    design, cs = free

    def run(**kw):
        opts = CampaignOptions(progress=False, chunk_size=3, **kw)
        return worst_case_margins(design, cs["dlqr"], controller_name="dlqr", plant=cs.plant, samples=9,
                                  refine_starts=0, campaign=opts)

    ref = run(scheduler="in-process")
    one = run(scheduler="local", workers=1)
    two = run(scheduler="local", workers=2)
    assert (two.campaign[0].mode, two.campaign[0].workers) == ("LocalCluster", 2)
    assert tables_identical(one.table, ref.table) and tables_identical(two.table, ref.table)  # every bit
    for metric in ("disk_margin", "gain_margin_db", "phase_margin_deg"):
        assert two.worst[metric].value == ref.worst[metric].value
        assert not math.isnan(two.worst[metric].value)
