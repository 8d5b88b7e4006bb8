"""Issue 14: the capture-basin atlas, the passive energy certificate, the worst-case margins
over the [uncertainty] box, their requirements in the gate, the CLI and bad input."""

import json
import math
import re
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from conftest import ROOT

from fpcontrol.cli import main
from fpcontrol.design import loads_design
from fpcontrol.errors import DesignError, FPControlError
from fpcontrol.plant.equilibrium import find_equilibrium
from fpcontrol.verify.basin import OUTCOMES, run_basin_atlas
from fpcontrol.verify.campaign import CampaignOptions
from fpcontrol.verify.certificate import certificate_test, energy_certificate, sample_inside
from fpcontrol.verify.closedloop import loss_thresholds, simulate_batch

TABLE1 = ROOT / "designs" / "zhu2018_table1.toml"
INPROC = CampaignOptions(scheduler="in-process", progress=False)


def _text(basin: str | None = None, **replace) -> str:
    """The Table I design with its [basin] table replaced (or removed with basin='')."""
    text = TABLE1.read_text(encoding="utf-8")
    text = text[: text.index("# Capture-basin atlas")]
    for old, new in replace.items():
        old = old.replace("__", " ")
        assert old in text, old
        text = text.replace(old, new)
    return text + (basin or "")


SMALL_BASIN = """
[basin]
points = 5
time_limit_s = 0.2
controllers = ["passive", "dlqr"]

[basin.axes]
z_mm = [-6.0, 6.0]
vz_mm_s = [-300.0, 300.0]
"""


@pytest.fixture(scope="module")
def table1():
    return loads_design(TABLE1.read_text(encoding="utf-8"), where=str(TABLE1))


@pytest.fixture(scope="module")
def cert(table1):
    return energy_certificate(table1.interface)


# ---------------------------------------------------------------------------- certificate
def test_critical_energy_is_no_higher_than_an_independent_boundary_sample(table1, cert):
    """Random poses on the escape sphere and on the contact surface, drawn here (not by the
    certificate's own check): none has an energy below the critical energy."""
    itf = table1.interface
    cg, esc = loss_thresholds(itf)
    rng = np.random.default_rng(2024)
    n = 20000
    from scipy.spatial.transform import Rotation

    q = Rotation.random(n, random_state=rng).as_quat()  # scalar-last, the model's convention
    d = rng.standard_normal((n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r_escape = itf.fc_position + esc * d
    r_contact = np.column_stack([rng.uniform(-0.05, 0.05, (n, 2)), np.full(n, cg)])  # plane z = 0
    lowest = math.inf
    for r in (r_escape, r_contact):
        X = np.zeros((n, 13))
        X[:, 0:3], X[:, 6:10] = r, q
        keep = r[:, 2] > cg * (1 - 1e-12)  # the escape sphere dips below the plane: not on ∂S there
        lowest = min(lowest, float(np.min(itf.energy(X[keep]))))
    # 1e-12 J: round-off of energies of order 1e-2 J
    assert cert.critical_energy_J <= lowest + 1e-12
    assert cert.check_passed and cert.margin_J > 0


def test_certified_offset_along_z_is_where_the_energy_at_rest_reaches_the_critical_energy(table1, cert):
    """Table I: the smallest certified offset at rest is toward the superconductor, and the
    energy at rest there equals E_c (a bisection on V(z) written here)."""
    itf = table1.interface
    eq = find_equilibrium(itf)
    assert cert.certified_offset_axis == "-z"

    def V(dz):
        X = eq.state.copy()
        X[2] += dz
        return float(itf.energy(X[None, :])[0])

    lo, hi = 0.0, -(eq.position[2] - loss_thresholds(itf)[0])  # from the equilibrium to contact
    assert V(hi) > cert.critical_energy_J > V(lo)
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if V(mid) < cert.critical_energy_J else (lo, mid)
    # 1e-6 mm: the certificate's own ray search resolves the crossing to well below a micron
    assert abs(-lo * 1e3 - cert.offsets_at_rest_m["z"][0] * 1e3) < 1e-3
    assert cert.certified_offset_m == pytest.approx(cert.offsets_at_rest_m["z"][0], rel=1e-12)


@pytest.mark.slow
def test_no_certified_state_reaches_contact_or_escape_in_10000_runs(table1, cert):
    """The issue's soundness test: 10 000 states drawn inside the certified set (half of them
    within 0.1 % of the critical energy), flown without control: none is lost."""
    rng = np.random.default_rng(5)
    X = sample_inside(cert, 500, rng)
    assert np.all(cert.contains(X)) and np.all(cert.energy(X) < cert.critical_energy_J)
    # 0.1 s each: at the certified speeds (up to ~0.8 m/s) a state that could leave reaches
    # the 3-9 mm to contact or the escape sphere well within it (the control case below
    # escapes in a few tens of ms); the campaign runs chunks of 1000 on the batched RK4
    t = certificate_test(table1, cert, runs=10_000, duration=0.1, seed=3, campaign=INPROC)
    assert t.runs == 10_000
    assert t.lost == 0 and t.non_finite == 0 and t.passed
    assert t.min_gap_mm > loss_thresholds(table1.interface)[0] * 1e3
    # the model has no damping, so the energy is conserved: 1e-3 of the margin bounds the
    # RK4 energy error at the test's step (resolving the stiffest motion at 0.2/omega)
    assert abs(t.max_energy_rise) < 1e-3


@pytest.mark.slow
def test_just_outside_the_certificate_the_well_is_left(table1, cert):
    """The control case: at rest 1 mm beyond the certified offset toward the superconductor
    the magnet is thrown out of the well within 0.1 s, so the test above can see a loss."""
    itf = table1.interface
    eq = find_equilibrium(itf)
    X = eq.state.copy()[None, :]
    X[0, 2] -= cert.offsets_at_rest_m["z"][0] + 1e-3
    assert not cert.contains(X)[0]
    from fpcontrol.plant.linearization import linearize

    res = simulate_batch([itf], linearize(table1), np.zeros((6, 12)), X, duration=0.1, sample_time=1e-3,
                         substeps=4, delay_samples=0)
    assert res.metrics[0].lost_pinning and res.metrics[0].lost_reason == "escaped"


# ---------------------------------------------------------------------------- the atlas
def test_atlas_outcomes_certificate_and_files(tmp_path):
    design = loads_design(_text(SMALL_BASIN), where="t1.toml")
    atlas = run_basin_atlas(design, campaign=INPROC)
    assert set(atlas.controllers) == {"passive", "dlqr"}
    for name, ca in atlas.controllers.items():
        assert sum(ca.counts[o] for o in OUTCOMES) == 25, name
        # every certified start stays pinned, whichever law flies it passively
        if name == "passive":
            assert np.all(ca.outcome[ca.certified] == 0)
    # the equilibrium at rest (grid centre) is held by both; z = -6 mm at rest (beyond the
    # 3.4 mm certified offset) escapes passively
    grid = atlas.cells.grid_values()
    centre = int(np.ravel_multi_index((2, 2), (5, 5)))
    low_z = int(np.ravel_multi_index((0, 2), (5, 5)))
    assert grid[0][0] == pytest.approx(-6e-3) and grid[1][2] == 0.0
    assert atlas.controllers["passive"].outcome[centre] == 0
    assert atlas.controllers["dlqr"].outcome[centre] == 0
    assert OUTCOMES[atlas.controllers["passive"].outcome[low_z]] == "escaped"
    box = atlas.controllers["passive"].box
    assert box.held and box.low[0] <= 0.0 <= box.high[0]
    out = atlas.save(tmp_path / "b")
    z = np.load(out / "basin.npz", allow_pickle=False)
    assert list(z["axes"]) == ["z_mm", "vz_mm_s"] and list(z["outcome_names"]) == list(OUTCOMES)
    assert z["grid_z_mm"][0] == pytest.approx(-6.0) and z["outcome[dlqr]"].shape == (25,)
    s = json.loads((out / "basin.json").read_text())
    assert s["cells"]["seed"] == 1 and s["cells"]["axes"][0]["unit"] == "mm"
    assert s["controllers"]["passive"]["counts"]["escaped"] >= 1
    assert s["certificate"]["certified_offset_axis"] == "-z"
    # the slice as a script's figure (fpcontrol.plot): one panel per controller, axes in file units
    import fpcontrol.plot

    fig = fpcontrol.plot.basin(atlas)
    panels = [ax for ax in fig.axes if ax.get_title()]
    assert [ax.get_title().split(" ")[0] for ax in panels] == ["passive", "dlqr"]
    assert "mm" in panels[0].get_xlabel() and "mm/s" in panels[0].get_ylabel()
    with pytest.raises(FPControlError, match=r"pair = \(0, 2\) must name two different axes"):
        fpcontrol.plot.basin(atlas, pair=(0, 2))


def test_invalid_starts_are_counted_not_dropped():
    """An off-centre magnet: z = -9 mm or theta_y = 60 deg alone keep it in front of the
    plane, together they put it behind: counted as invalid start."""
    text = _text("""
[basin]
points = 3
time_limit_s = 0.01
controllers = ["passive"]

[basin.axes]
z_mm = [-9.0, 0.0]
theta_y_deg = [-60.0, 60.0]
""", **{"position_m = [0.0, 0.0, 0.0]\ndirection": "position_m = [0.01, 0.0, 0.0]\ndirection"})
    design = loads_design(text, where="offcentre.toml")
    atlas = run_basin_atlas(design, campaign=INPROC)
    ca = atlas.controllers["passive"]
    assert sum(ca.counts[o] for o in OUTCOMES) == 9
    # magnet height 10 mm + z -+ 10 mm sin 60 deg: behind the plane at z = -9 and -4.5 mm with
    # the tilt that lowers it, in front everywhere else
    assert ca.counts["invalid_start"] == 2
    invalid = np.flatnonzero(ca.outcome == OUTCOMES.index("invalid_start"))
    bad = [np.unravel_index(int(i), (3, 3)) for i in invalid]
    assert sorted(int(r) for r, _ in bad) == [0, 1] and bad[0][1] == bad[1][1] != 1
    assert np.all(np.isnan(ca.min_gap_mm[ca.outcome == OUTCOMES.index("invalid_start")]))


@pytest.mark.parametrize("axes, message", [
    ("z_mm = [2.0, 2.0]", "[basin.axes] z_mm = [2.0, 2.0] is an empty range"),
    ("z_mm = [2.0, -2.0]", "[basin.axes] z_mm = [2.0, -2.0] is inverted"),
    ("zz_mm = [-1.0, 1.0]", "zz_mm"),
    ("z_mm = [-1.0]", "[basin.axes] z_mm = [-1.0] must be a range [low, high]"),
])
def test_bad_basin_tables_are_one_line(axes, message):
    with pytest.raises(DesignError) as e:
        loads_design(_text(f"\n[basin]\n[basin.axes]\n{axes}\n"), where="bad.toml")
    assert message in str(e.value) and "bad.toml" in str(e.value) and "\n" not in str(e.value)


def test_range_into_the_superconductor_and_too_many_runs_name_the_key(tmp_path, capsys):
    deep = '\n[basin]\ncontrollers = ["passive"]\n[basin.axes]\nz_mm = [-12.0, 1.0]\n'
    design = loads_design(_text(deep),
                          where="deep.toml")
    with pytest.raises(DesignError,
                       match=r"deep.toml: \[basin.axes\] z_mm = \[-12, 1\]: the start z = -12 mm"):
        run_basin_atlas(design, campaign=INPROC)
    big = loads_design(_text("\n[basin]\npoints = 400\n[basin.axes]\nz_mm = [-1.0, 1.0]\n"
                             "vz_mm_s = [-1.0, 1.0]\n"
                             "x_mm = [-1.0, 1.0]\n"), where="big.toml")
    with pytest.raises(DesignError, match=r"big.toml: \[basin\] points = 400: 1.28e\+08 runs"):
        run_basin_atlas(big, campaign=INPROC)
    # the CLI: one line, exit 2
    p = tmp_path / "deep.toml"
    p.write_text(_text("\n[basin]\n[basin.axes]\nz_mm = [-12.0, 1.0]\n"), encoding="utf-8")
    assert main(["basin", str(p), "--out", str(tmp_path / "o"), "--scheduler", "in-process"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "[basin.axes] z_mm" in err[0] and not (tmp_path / "o").exists()


@pytest.mark.slow
def test_basin_command_writes_the_atlas_and_runs_the_certificate_test(tmp_path, capsys):
    p = tmp_path / "t1.toml"
    p.write_text(_text(SMALL_BASIN.replace('["passive", "dlqr"]', '["passive"]')), encoding="utf-8")
    rc = main(["basin", str(p), "--out", str(tmp_path / "o"), "--scheduler", "in-process",
               "--certificate-runs", "200", "--certificate-duration", "0.05"])
    out = capsys.readouterr().out
    assert rc == 0, out
    files = {f.name for f in (tmp_path / "o").iterdir()}
    assert files == {"basin.npz", "basin.json", "basin_z_mm_vz_mm_s.png"}
    # a PNG (it was the report's SVG under a .png name)
    assert (tmp_path / "o" / "basin_z_mm_vz_mm_s.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert re.search(r"smallest certified offset at rest: 3\.\d+ mm along -z", out)
    assert "critical energy" in out and "200 states inside the certified set" in out and "passed" in out


# ---------------------------------------------------------------------------- worst case
ROBUST_UNC = dict(**{
    "magnet_moment_pct = 2.0": "magnet_moment_pct = 10.0",
    "field_cooling_height_mm = 0.002\n": "",
    "inertia_pct = 5.0\n": "",
    "superconductor_tilt_deg = 0.2\n": "",
})


def test_worst_case_over_the_vertices_agrees_with_loop_margins(tmp_path):
    from fpcontrol.controllers.synthesis import synthesize
    from fpcontrol.verify.margins import loop_margins
    from fpcontrol.verify.robust import worst_case_margins

    design = loads_design(_text(**ROBUST_UNC), where="unc.toml")
    cs = synthesize(design)
    wc = worst_case_margins(design, cs["dlqr"], controller_name="dlqr", plant=cs.plant, refine_starts=0,
                            campaign=INPROC)
    assert [p.name for p in wc.parameters] == ["moment[m1]", "mass"]
    assert wc.table.num_rows == 1 + 4 and "vertices" in wc.method  # the nominal and the 4 corners
    corners = {tuple(np.sign(u)) for u in wc.points[1:]}
    assert corners == {(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)}
    nominal = loop_margins(cs.plant, cs["dlqr"], delay_samples=1, input_scale=design.interface.input_limits)
    for metric in ("disk_margin", "gain_margin_db", "phase_margin_deg"):
        wp = wc.worst[metric]
        assert wp.margins is not None and wp.value <= getattr(wc.nominal, metric) + 1e-9
        # the screen (vectorized) and loop_margins agree at the worst plant: 2 % for the
        # frequency-gridded searches of the two implementations
        assert getattr(wp.screen, metric) == pytest.approx(wp.value, rel=0.02)
    # a +-10 % moment changes the well's stiffness, so the worst disk margin is below the
    # nominal one from loop_margins (the nominal plant is not the worst corner)
    assert wc.worst["disk_margin"].value < nominal.requirement_value("min_disk_margin")[0]
    import fpcontrol.plot

    fig = fpcontrol.plot.robustness(wc, {"min_worst_case_disk_margin": 0.5})
    assert [ax.get_xlabel() for ax in fig.axes] == ["disk margin α", "gain margin (dB)", "phase margin (deg)"]
    assert sum(len(ax.patches) for ax in fig.axes) > 0  # the histogram bars are drawn


def test_robust_command_prints_the_worst_case_with_its_parameters(tmp_path, capsys):
    p = tmp_path / "unc.toml"
    p.write_text(_text(**ROBUST_UNC), encoding="utf-8")
    rc = main(["robust", str(p), "--refine", "0", "--scheduler", "in-process", "--out", str(tmp_path / "r")])
    out = capsys.readouterr().out
    assert rc == 0, out  # no min_worst_case_* declared: nothing to fail
    assert re.search(r"disk_margin: worst \d\.\d+ \(nominal \d\.\d+\), sample \d", out)
    assert "moment[m1]" in out
    doc = json.loads((tmp_path / "r" / "robust.json").read_text())
    assert doc["worst"]["disk_margin"]["parameters"].keys() == {"moment[m1]", "mass"}
    assert len((tmp_path / "r" / "robust.csv").read_text().splitlines()) == 1 + 5


# ---------------------------------------------------------------------------- the gate
NEW_KEYS = ("min_worst_case_disk_margin", "min_worst_case_gain_margin_db", "min_worst_case_phase_margin_deg",
            "min_certified_offset_mm", "min_basin_box_mm")


@pytest.mark.slow
def test_each_new_requirement_fails_check_when_the_design_misses_it(tmp_path, monkeypatch, capsys):
    """Thresholds the design cannot meet, one per new key: check exits 1 and the JUnit file
    names exactly these five failures (the other requirements still pass). In-process with
    the worst-case search cut to the box's vertices (no local refinement) to keep it short."""
    from fpcontrol.verify import robust

    monkeypatch.setattr(robust, "DEFAULT_REFINE_STARTS", 0)
    text = _text(SMALL_BASIN, **ROBUST_UNC,
                 **{"duration_s = 2.0": "duration_s = 0.5",  # the nominal run: settles in 0.2 s
                    "min_certified_offset_mm = 2.0": "min_certified_offset_mm = 50.0",
                    "min_basin_box_mm = 1.0": "min_basin_box_mm = 50.0",
                    "min_pass_rate_pct = 95.0\n": "min_pass_rate_pct = 95.0\n"
                                                  "min_worst_case_disk_margin = 1.9\n"
                                                  "min_worst_case_gain_margin_db = 60.0\n"
                                                  "min_worst_case_phase_margin_deg = 170.0\n"})
    p = tmp_path / "impossible.toml"
    p.write_text(text.replace('name = "zhu2018_table1"', 'name = "impossible"'), encoding="utf-8")
    junit = tmp_path / "j.xml"
    rc = main(["check", str(p), "--no-monte-carlo", "--scheduler", "in-process", "--junit", str(junit)])
    out = capsys.readouterr().out
    assert rc == 1, out
    failures = ET.parse(junit).getroot().findall(".//testcase[failure]")
    assert sorted(f.get("name") for f in failures) == sorted(NEW_KEYS)
    for f in failures:
        assert f.get("name") in f.find("failure").get("message")
    passed = [c.get("name") for c in ET.parse(junit).getroot().findall(".//testcase")
              if c.find("failure") is None]
    assert "min_disk_margin[discrete]" in passed and "pinning" in passed


def test_shipped_table1_passes_its_certificate_and_basin_requirements(table1):
    from fpcontrol.controllers.synthesis import synthesize
    from fpcontrol.verify.basin import judge_basin

    cs = synthesize(table1)
    # the shipped requirements and time limit on a 7 x 7 grid with a 1 mm step in z
    small = loads_design(_text(SMALL_BASIN.replace("points = 5", "points = 7").replace("0.2", "0.5")
                               .replace("[-6.0, 6.0]", "[-3.0, 3.0]")), where="t1.toml")
    cert, atlas, results = judge_basin(small, cs, table1.requirements, campaign=INPROC)
    by = {r.name: r for r in results}
    assert set(by) == {"min_certified_offset_mm", "min_basin_box_mm"}
    assert by["min_certified_offset_mm"].passed and by["min_certified_offset_mm"].measured == pytest.approx(
        cert.certified_offset_m * 1e3)
    assert "critical energy" in by["min_certified_offset_mm"].detail
    assert by["min_basin_box_mm"].passed and by["min_basin_box_mm"].measured in (1.0, 2.0, 3.0)  # grid points


@pytest.mark.parametrize("line, message", [
    ("min_worst_case_disk_margin = 2.5", "must be < 2"),
    ("min_worst_case_phase_margin_deg = 190.0", "must be in [0, 180)"),
    ("min_worst_case_gain_margin_db = nan", "min_worst_case_gain_margin_db"),
])
def test_bad_new_requirement_values_are_one_line(line, message):
    with pytest.raises(DesignError) as e:
        loads_design(_text(**{"min_pass_rate_pct = 95.0\n": f"min_pass_rate_pct = 95.0\n{line}\n"}),
                     where="bad.toml")
    assert message in str(e.value) and line.split(" =")[0] in str(e.value)


def test_basin_requirement_without_a_basin_table_names_the_key(tmp_path):
    from fpcontrol.controllers.synthesis import synthesize
    from fpcontrol.verify.basin import judge_basin

    design = loads_design(_text(""), where="nobasin.toml")
    with pytest.raises(DesignError,
                       match=r"nobasin.toml: \[requirements\] min_basin_box_mm needs a \[basin\]"):
        judge_basin(design, synthesize(design), design.requirements, campaign=INPROC)


def test_shipped_designs_declare_a_valid_basin_table():
    """The atlas of every shipped design is in its report: each declares a [basin] table
    whose ranges keep every magnet in front of every surface (for a free target: relative to
    the target, about the two-body equilibrium)."""
    from conftest import DESIGNS

    from fpcontrol.design import load_design
    from fpcontrol.plant import find_two_body_equilibrium
    from fpcontrol.verify.basin import _check_ranges

    designs = list(map(load_design, DESIGNS))
    assert len(designs) >= 5 and sum(d.free_target for d in designs) >= 2
    for d in designs:
        assert d.basin is not None, d.name
        eq = find_two_body_equilibrium(d.model) if d.free_target else find_equilibrium(d.interface)
        _check_ranges(d, d.basin, eq)  # raises DesignError otherwise


def test_a_free_target_atlas_flies_both_bodies():
    """With [target] free the atlas flies the two-body model from starts relative to the
    target (at rest at its equilibrium): a cell's final offset is that of the two-body run
    from its start, and not that of the one-body model with the target held (its recoil
    matters at 20 mm out); no energy certificate or level set, with the reason; a
    min_certified_offset_mm requirement on it is refused in one line."""
    import dataclasses

    from fpcontrol.controllers import synthesize
    from fpcontrol.plant.twobody import relative_states
    from fpcontrol.verify.basin import judge_basin, starts_of
    from fpcontrol.verify.closedloop import loop_equilibrium

    text = (ROOT / "designs" / "cubesat_free_target.toml").read_text(encoding="utf-8")
    text = text[: text.index("[basin]")] + ("[basin]\npoints = 3\ntime_limit_s = 0.5\n"
                                             'controllers = ["passive", "dlqr"]\n\n[basin.axes]\n'
                                             "x_mm = [-20.0, 20.0]\nz_mm = [-5.0, 5.0]\n")
    d = loads_design(text, where="ft.toml")
    cs = synthesize(d, mpc=False, nmpc=False)
    atlas = run_basin_atlas(d, controller_set=cs, campaign=CampaignOptions(scheduler="in-process",
                                                                           progress=False))
    assert atlas.certificate is None and "fixed target" in atlas.certificate_reason
    assert atlas.level_set is None and "free target" in atlas.level_set_reason
    for name in ("passive", "dlqr"):
        ca = atlas.controllers[name]
        assert sum(v for k, v in ca.counts.items() if k != "non_finite") == 9
        assert ca.outcome[4] == OUTCOMES.index("held") or name == "passive"  # the equilibrium cell
    # cell 7: +20 mm along x, passive: the two-body run from the same start
    cell = 7
    dx = atlas.cells.deviations(cell, cell + 1)
    eq = loop_equilibrium(cs.plant)
    X0 = starts_of(d, eq, dx)
    assert X0.shape == (1, 26) and abs(X0[0, 0] - 0.02 - eq.relative.position[0]) < 1e-12
    zero = np.zeros((cs.plant.B.shape[1], 12))
    two = simulate_batch([d.model], cs.plant, zero, X0, duration=0.5, sample_time=atlas_dt(d, cs),
                         substeps=atlas_sub(d, cs))
    rel = relative_states(two.final_state)[0]
    off_two = 1e3 * np.linalg.norm(rel[0:3] - eq.relative.position)
    got = atlas.controllers["passive"].final_offset_mm[cell]
    assert got == pytest.approx(off_two, rel=1e-9)  # the same integration
    one = simulate_batch([d.interface], cs.plant, zero, X0[:, :13], duration=0.5, sample_time=atlas_dt(d, cs),
                         substeps=atlas_sub(d, cs))
    off_one = 1e3 * np.linalg.norm(one.final_state[0, 0:3] - eq.relative.position)
    assert abs(off_one - off_two) > 0.05  # mm: the target's recoil is not negligible here
    req = d.requirements
    bad = dataclasses.replace(req, thresholds={**req.thresholds, "min_certified_offset_mm": 1.0})
    with pytest.raises(DesignError, match="min_certified_offset_mm is for a fixed target") as e:
        judge_basin(d, cs, bad)
    assert "\n" not in str(e.value)


def atlas_dt(d, cs):
    from fpcontrol.verify.basin import _passive_step

    return _passive_step(d, cs.plant)[0]


def atlas_sub(d, cs):
    from fpcontrol.verify.basin import _passive_step

    return _passive_step(d, cs.plant)[1]
