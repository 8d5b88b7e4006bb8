"""Design reports: sections from the verification stage, PDF text, escaping, embedded
figures, no network, atomic writes.

One report is collected for the whole module (the Table I design with hostile user strings
in its description and a magnet name) and drawn once; the tests render from it.
"""

from __future__ import annotations

import dataclasses
import re
import shutil
from pathlib import Path

import numpy as np
import pypdf  # a dev dependency: the PDF checks always run
import pytest

from fpcontrol.design import loads_design
from fpcontrol.errors import ReportError
from fpcontrol.report import Unavailable, collect_report, render_html, write_report
from fpcontrol.report import render as render_mod
from fpcontrol.report.collect import PAPER_TABLE_II, available

ROOT = Path(__file__).resolve().parents[1]
ZHU = ROOT / "designs" / "zhu2018_table1.toml"
RUNS = 3  # Monte Carlo runs: enough to exercise the section, small to keep the test fast
EVIL = '<script>alert("x")</script> & <b>bold</b>'
EVIL_MAGNET = "<img src=x onerror=1>"


@pytest.fixture(scope="module")
def design_file(tmp_path_factory):
    """The Table I design with user strings that must show as text."""
    text = ZHU.read_text(encoding="utf-8")
    text = re.sub(r'^description = .*$', f"description = '{EVIL}'", text, flags=re.M)
    assert 'name = "m1"' in text
    text = text.replace('name = "m1"', f'name = "{EVIL_MAGNET}"')
    path = tmp_path_factory.mktemp("design") / "zhu2018_table1.toml"
    path.write_text(text, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def zhu_data(design_file):
    return collect_report(loads_design(design_file.read_text(encoding="utf-8"), where=str(design_file)),
                   runs=RUNS, seed=7)


@pytest.fixture(scope="module")
def zhu_figures(zhu_data):
    return render_mod.build_figures(zhu_data)


@pytest.fixture
def drawn(monkeypatch, zhu_data, zhu_figures):
    """Rendering reuses the module's figures for the module's data instead of drawing them
    again; other data is drawn."""
    original = render_mod.build_figures
    monkeypatch.setattr(render_mod, "build_figures",
                        lambda data: zhu_figures if data is zhu_data else original(data))


@pytest.fixture(scope="module")
def zhu_report(tmp_path_factory, design_file, zhu_data, zhu_figures):
    """The report written by the command line into its default directory (collect and the
    figures are the module's: the CLI's wiring, the rendering and the PDF are real)."""
    import fpcontrol.report as report_pkg
    from fpcontrol.cli import main

    cwd = tmp_path_factory.mktemp("cli")
    calls = []

    def fake_collect(design, *, runs, seed, campaign=None):
        calls.append((design.name, runs, seed, campaign.store, campaign.scheduler))
        return zhu_data

    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(cwd)
        mp.setattr(report_pkg, "collect_report", fake_collect)
        mp.setattr(render_mod, "build_figures", lambda data: zhu_figures)
        assert main(["report", str(design_file), "--runs", str(RUNS)]) == 0
    # seed: the design's, as for verify; no store, the scheduler chosen automatically
    assert calls == [("zhu2018_table1", RUNS, None, None, None)]
    out = cwd / "reports" / "zhu2018_table1"  # the default: reports/<design name>/
    assert out.is_dir()
    return out


def _pdf_text(path: Path) -> tuple[int, str]:
    reader = pypdf.PdfReader(str(path))
    return len(reader.pages), "\n".join(p.extract_text() or "" for p in reader.pages)


# ---------------------------------------------------------------------------- files
def test_report_files_exist_and_pdf_has_text(zhu_report):
    html = zhu_report / "report.html"
    pdf = zhu_report / "report.pdf"
    assert html.is_file() and pdf.is_file()
    assert pdf.read_bytes().startswith(b"%PDF")
    n, text = _pdf_text(pdf)
    assert n >= 8
    for needle in ("zhu2018_table1", "Equilibrium", "Validity envelope", "Table II",
                   "Stability margins", "Loop-at-a-time", "disk margin", "Monte Carlo envelopes",
                   "Requirements", "min_pass_rate_pct", "Provenance", "Capture basin",
                   "Energy certificate", "Robustness over the uncertainty box"):
        assert needle in text, f"{needle!r} missing from the PDF text"
    assert "Not available" not in text
    assert sorted(p.name for p in zhu_report.iterdir()) == ["report.html", "report.pdf"]


def test_html_is_self_contained_with_embedded_figures(zhu_report):
    html = (zhu_report / "report.html").read_text(encoding="utf-8")
    imgs = re.findall(r'<img src="([^"]+)"', html)
    ids = re.findall(r'<figure id="fig-([a-z_]+)"', html)
    assert ids == ["configuration", "envelope", "poles", "loops", "closed_loop", "monte_carlo",
                   "basin_z_mm_vz_mm_s", "robustness"]
    assert len(imgs) == len(ids)
    assert all(src.startswith("data:image/svg+xml;base64,") for src in imgs)  # vector figures
    # nothing to fetch: no external URLs, no linked stylesheets or scripts
    assert not re.search(r'(src|href)="(https?:|//|file:)', html)
    assert "<link" not in html and "<script" not in html
    reader = pypdf.PdfReader(str(zhu_report / "report.pdf"))
    # the figures are SVG, drawn in the PDF as vector paths: no raster image at all
    assert sum(len(page.images) for page in reader.pages) == 0


def test_pdf_outline_names_the_design_then_the_sections(zhu_report):
    outline = pypdf.PdfReader(str(zhu_report / "report.pdf")).outline
    top = outline[0]
    assert top.title == "zhu2018_table1 — fpcontrol design report"  # not "...reportzhu2018_table1"
    children = next(x for x in outline[1:] if isinstance(x, list))
    titles = [c.title for c in children if not isinstance(c, list)]
    assert titles[0].startswith("Contents") and any(t.startswith("1 Configuration") for t in titles)


def test_summary_page_has_key_figures(zhu_report, zhu_data):
    html = (zhu_report / "report.html").read_text(encoding="utf-8")
    head = html[: html.index("</header>")]
    v = zhu_data.verification
    for text in ("controller that flies", "worst margins", "disk margin", "95 % Wilson interval",
                 "open risks"):
        assert text in head, text
    lo, hi = v.monte_carlo.pass_interval_pct
    assert 0.0 <= lo <= v.monte_carlo.pass_rate_pct <= hi <= 100.0


def test_user_strings_are_escaped(zhu_report):
    html = (zhu_report / "report.html").read_text(encoding="utf-8")
    assert "<script>" not in html and "<img src=x" not in html
    assert "&lt;script&gt;alert(&#34;x&#34;)&lt;/script&gt; &amp; &lt;b&gt;bold&lt;/b&gt;" in html
    assert "&lt;img src=x onerror=1&gt;" in html
    _, pdf_text = _pdf_text(zhu_report / "report.pdf")
    assert EVIL in pdf_text.replace("\n", "")


# ---------------------------------------------------------------------------- sections
def test_verification_sections_are_views_of_one_verdict(zhu_data):
    from fpcontrol.verify.gate import Verdict

    v = zhu_data.verification
    assert isinstance(v, Verdict)
    for key in ("margins", "closed_loop", "monte_carlo", "requirements"):
        assert available(getattr(zhu_data, key)), key
    assert zhu_data.maneuver is None  # Table I declares no [control.maneuver]
    assert zhu_data.closed_loop.result is v.nominal
    assert zhu_data.monte_carlo.result is v.monte_carlo
    assert zhu_data.requirements == v.results
    assert all(zhu_data.margins.forms[f] is v.margins[f] for f in ("discrete", "continuous"))
    assert zhu_data.monte_carlo.result.runs == RUNS and zhu_data.monte_carlo.result.seed == 7
    assert zhu_data.provenance.seed == 7


def test_requirements_table_has_every_result_with_value_threshold_unit(zhu_data, drawn):
    html = render_html(zhu_data)
    section = html[html.index('id="requirements"'):html.index('id="provenance"')]
    rows = re.findall(r"<tr><td>([^<]+)</td><td class=\"n\">([^<]*)</td><td>[^<]*</td>"
                      r"<td class=\"n\">([^<]*)</td><td>([^<]*)</td>\s*<td><span class=\"(pass|fail)\">",
                      section)
    names = [r[0] for r in rows]
    assert names == [q.name for q in zhu_data.requirements]
    for want in ("closed_loop_stable[discrete]", "min_gain_margin_db[discrete]",
                 "min_phase_margin_deg[continuous]", "min_disk_margin[discrete]", "pinning",
                 "settling_time_s", "min_gap_mm", "min_pass_rate_pct"):
        assert want in names
    units = {r[0]: r[3] for r in rows}
    assert units["min_gain_margin_db[discrete]"] == "dB" and units["settling_time_s"] == "s"
    assert units["min_pass_rate_pct"] == "%" and units["min_phase_margin_deg[discrete]"] == "deg"
    verdicts = {r[0]: r[4] for r in rows}
    assert verdicts == {q.name: ("pass" if q.passed else "fail") for q in zhu_data.requirements}
    gm = next(q for q in zhu_data.requirements if q.name == "min_gain_margin_db[discrete]")
    assert (gm.name, render_mod._num(gm.measured), render_mod._num(gm.threshold), "dB") in \
        {(r[0], r[1], r[2], r[3]) for r in rows}


def test_margins_section_tables_and_loops_agree_with_the_margins(zhu_data, drawn):
    mg = zhu_data.margins
    disc = mg.forms["discrete"]
    assert mg.channels == ("fx", "fy", "fz", "tx", "ty", "tz")
    # the plotted loops are the ones the margins were taken on: |l(w_c)| = 1 and the
    # phase there is 180 deg - PM away from -180 deg
    for form, m in mg.forms.items():
        H = mg.response[form]
        assert H.shape == (6, mg.omega.size)
        for j, ch in enumerate(m.channels):
            k = int(np.argmin(np.abs(mg.omega - ch.crossover_rad_s)))
            assert abs(mg.omega[k] / ch.crossover_rad_s - 1.0) < 1e-12
            assert abs(abs(H[j, k]) - 1.0) < 1e-6
            assert abs(180.0 - abs(np.degrees(np.angle(H[j, k]))) - ch.phase_margin_deg) < 1e-6
    assert mg.omega.max() <= np.pi / disc.sample_time
    html = render_html(zhu_data)
    section = html[html.index('id="margins"'):html.index('id="closed_loop"')]
    assert "Not available" not in section
    assert 'id="fig-loops"' in section and "rad/s" in section and "(dB)" in section
    for m in mg.forms.values():
        assert render_mod._num(m.disk_margin, 4) in section
        assert render_mod._num(m.disk_margin_ab13md, 4) in section  # the check beside it
        assert render_mod._num(m.damping_ratio, 3) in section
        for ch in m.channels:
            assert render_mod._num(ch.phase_margin_deg, 3) in section


def test_monte_carlo_bands_and_pass_rates(zhu_data, drawn):
    mc = zhu_data.monte_carlo.result
    b = mc.bands
    req = zhu_data.monte_carlo.requirements
    assert b.t[0] == 0.0 and abs(b.t[-1] - req.duration) <= b.t[1] - b.t[0]
    assert b.position.shape == (3, b.t.size, 3) and b.gap.shape == (3, b.t.size)
    assert np.all(b.pinned == RUNS)
    assert np.all(b.position_min <= b.position[0] + 1e-15)
    assert np.all(b.position[0] <= b.position[1] + 1e-15)
    assert np.all(b.position[2] <= b.position_max + 1e-15)
    assert np.all(b.gap_min <= b.gap[0] + 1e-15)
    # the runs start at the perturbed offsets around the nominal start
    half = zhu_data.monte_carlo.uncertainty.initial_offset
    assert np.all(np.abs(b.position_max[0] - req.initial_offset) <= half + 1e-12)
    html = render_html(zhu_data)
    section = html[html.index('id="monte_carlo"'):html.index('id="requirements"')]
    assert "Not available" not in section and 'id="fig-monte_carlo"' in section
    for key, v in mc.per_requirement.items():
        assert f"<td>{key}</td>" in section
        assert render_mod._num(v["pass_rate_pct"], 4) in section


def test_capture_basin_and_robustness_sections(zhu_data, drawn):
    """Section 8.2 shows the atlas counts and the certificate the verdict judged; 8.3 the
    worst case of each margin with its parameters."""
    html = render_html(zhu_data)
    from fpcontrol.report.collect import available

    b, r = zhu_data.basin, zhu_data.robustness
    assert available(b) and available(r)
    cert = zhu_data.verification.certificate  # judged: min_certified_offset_mm is declared
    assert cert is not None and b.certificate.critical_energy_J == cert.critical_energy_J
    sec = html[html.index('id="basin"'):html.index('id="robustness"')]
    assert render_mod._num(cert.critical_energy_J, 6) in sec
    for name, ca in b.atlas.controllers.items():
        outcomes = ("held", "contact", "escaped", "undecided", "invalid_start")
        assert f"<td>{name}</td>" in sec and sum(ca.counts[o] for o in outcomes) == 225
    assert "sampled, not proved" in sec
    rob = html[html.index('id="robustness"'):html.index('id="requirements"')]
    import html as html_mod

    for p in r.result.parameters:
        assert html_mod.escape(p.label) in rob  # escaped: the magnet name is hostile
    assert "the report's short search" in rob  # no min_worst_case_* declared for Table I


def test_table_ii_beside_both_conventions(zhu_data):
    t2 = zhu_data.table_ii
    assert available(t2)
    rows = t2.frequency_rows()
    # paper, authors' convention, physical: the authors' reproduce Table II to 0.1 rad/s
    for paper, authors, _physical in rows:
        assert abs(authors - paper) < 0.1
    assert abs(rows[0][2] - 146.4) < 0.1  # the physical model agrees on z only
    assert abs(rows[2][2] - rows[2][0]) > 1.0
    html = render_html(zhu_data, figures={})
    assert "authors' convention (13 states)" in html and "physical (12 states)" in html
    assert len(t2.eigenpair_rows()) == 13 and len(PAPER_TABLE_II) == 12


def test_shipped_designs_declare_what_the_verification_sections_need():
    """Every shipped design gets margins, Monte Carlo and a requirements table: it declares
    [requirements] with min_pass_rate_pct and [uncertainty] (the Table I report above is
    built in full; the others take a minute, so ``make report`` builds them)."""
    from conftest import DESIGNS

    from fpcontrol.design import load_design

    for path in DESIGNS:
        d = load_design(path)
        assert d.requirements is not None and d.uncertainty is not None, path.name
        assert "min_pass_rate_pct" in d.requirements.thresholds, path.name


def test_maneuver_section_from_the_verification_stage(zhu_data, drawn):
    """A declared [control.maneuver] is flown by verify_design and shown as section 7.2."""
    from fpcontrol.design.control import ManeuverSettings
    from fpcontrol.report.collect import ManeuverRun

    r = zhu_data.closed_loop.result  # stands in for the manoeuvre's run (drawn the same way)
    man = ManeuverRun(controller="dlqr", settings=ManeuverSettings(
        controller="lqr", initial_offset=np.array([0.0, 0.0, 1e-4]), duration=2.0), result=r)
    gone = Unavailable("not drawn in this test")
    data = dataclasses.replace(zhu_data, maneuver=man, geometry=gone, envelope=gone,
                               margins=gone, monte_carlo=gone)
    html = render_html(data)
    assert "7.2 Docking manoeuvre" in html and "controller <b>dlqr</b> released [0, 0, 0.1] mm" in html
    assert 'id="fig-maneuver"' in html and "Docking manoeuvre ([control.maneuver])" in html
    assert "7.2 Docking manoeuvre</a>" in html  # in the contents
    html = render_html(dataclasses.replace(zhu_data, maneuver=Unavailable("not flown <here>")),
                       figures={})
    assert "Not available: docking manoeuvre" in html and "not flown &lt;here&gt;" in html


def test_fly_maneuver_runs_the_declared_maneuver(zhu_data):
    """fly_maneuver starts at the declared offset and commands [control.reference]."""
    from fpcontrol.design.control import ManeuverSettings
    from fpcontrol.verify.gate import fly_maneuver

    cs = zhu_data.controllers
    design = dataclasses.replace(zhu_data.design, control=dataclasses.replace(
        zhu_data.design.control, maneuver=ManeuverSettings(
            controller="dlqr", initial_offset=np.array([0.0, 0.0, 1e-4]), duration=0.05)))
    r = fly_maneuver(design, cs, delay_samples=1)
    assert r.dx[0, 2] == pytest.approx(1e-4) and r.t[-1] == pytest.approx(0.05)
    assert np.array_equal(r.reference, cs.reference)
    assert fly_maneuver(zhu_data.design, cs) is None


# ---------------------------------------------------------------------------- behaviour
def test_pdf_renderer_refuses_external_urls(tmp_path):
    html = '<html><body><p>x</p><img src="https://example.invalid/a.png"></body></html>'
    with pytest.raises(ReportError, match="self-contained"):
        render_mod.render_pdf(html, tmp_path / "x.pdf")
    html = '<html><head><link rel="stylesheet" href="file:///etc/passwd"></head><body></body></html>'
    with pytest.raises(ReportError, match="self-contained"):
        render_mod.render_pdf(html, tmp_path / "y.pdf")


def test_failed_run_keeps_the_old_report_and_leaves_nothing(tmp_path, zhu_report, zhu_data,
                                                            monkeypatch, drawn):
    out = tmp_path / "rep"
    shutil.copytree(zhu_report, out)  # an older, complete report
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def boom(html, target):
        Path(target).write_bytes(b"%PDF-half")  # a half-written file in the build directory
        raise ReportError("PDF stage failed on purpose")

    monkeypatch.setattr(render_mod, "render_pdf", boom)
    with pytest.raises(ReportError, match="on purpose"):
        write_report(zhu_data.design, out, data=zhu_data)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert [p.name for p in tmp_path.iterdir()] == ["rep"]  # no temporary directory left

    fresh = tmp_path / "fresh"
    with pytest.raises(ReportError):
        write_report(zhu_data.design, fresh, data=zhu_data)
    assert not fresh.exists()
    assert [p.name for p in tmp_path.iterdir()] == ["rep"]


def test_a_failed_verdict_says_which_check_caught_it(zhu_data):
    """Issue 20: the report names the checks that caught a failure (the linear loop, the
    nominal nonlinear run...), as the CLI table and JUnit do."""
    from fpcontrol.verify.requirements import RequirementResult

    bad = RequirementResult(name="closed_loop_stable[discrete]", measured=1.2, threshold=1.0, unit="1",
                            comparison="max", passed=False, detail="spectral radius")
    v = dataclasses.replace(zhu_data.verification, results=[bad, *zhu_data.verification.results[1:]])
    data = dataclasses.replace(zhu_data, verification=v, requirements=v.results)
    assert v.caught_by.startswith("caught by the linear loop (closed_loop_stable[discrete])")
    html = render_html(data, figures={})
    assert v.caught_by in html  # nothing in it needs HTML escaping


def test_missing_stage_shows_a_labelled_box(zhu_data):
    data = dataclasses.replace(zhu_data, controllers=Unavailable("controllers <not> landed"),
                               margins=Unavailable("margins: no slycot"))
    html = render_html(data, figures={})
    assert "Not available: controllers" in html
    assert "controllers &lt;not&gt; landed" in html
    assert "Not available: stability margins" in html


def test_cli_bad_input_is_one_line_exit_2(tmp_path, monkeypatch, capsys):
    from fpcontrol.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["report", str(ZHU), "--runs", "0"]) == 2
    assert "--runs = 0 must be in [1, 100000000]" in capsys.readouterr().err
    (tmp_path / "afile").write_text("x")
    assert main(["report", str(ZHU), "--out", "afile", "--runs", str(RUNS)]) == 2
    assert "not a directory" in capsys.readouterr().err


# ---------------------------------------------------------------------------- environment (issue 11)
class _NoPango:
    """An import hook that makes ``import weasyprint`` fail the way a machine without Pango
    does (cffi's dlopen raising OSError), without uninstalling anything."""

    def find_spec(self, name, path=None, target=None):
        if name == "weasyprint" or name.startswith("weasyprint."):
            raise OSError("cannot load library 'libpango-1.0-0': libpango-1.0-0: cannot open shared "
                          "object file: No such file or directory")
        return None


@pytest.fixture
def no_pango(monkeypatch):
    import sys

    for mod in [m for m in sys.modules if m == "weasyprint" or m.startswith("weasyprint.")]:
        monkeypatch.delitem(sys.modules, mod)
    monkeypatch.setattr(sys, "meta_path", [_NoPango(), *sys.meta_path])


def test_missing_pango_is_an_environment_error_before_any_computation(tmp_path, monkeypatch, capsys,
                                                                     no_pango):
    """Issue 11 defect 5: without Pango, report computed for 25 s, then exited 2 ("bad
    input") and wrote nothing. Now: exit 3 at once, one line naming the library and the
    Debian package."""
    import fpcontrol.report as report_pkg
    from fpcontrol.cli import main
    from fpcontrol.errors import SystemDependencyError

    def must_not_run(*a, **k):
        raise AssertionError("the computation started before the PDF renderer was probed")

    monkeypatch.setattr(report_pkg, "collect_report", must_not_run)
    monkeypatch.chdir(tmp_path)
    assert main(["report", str(ZHU), "--runs", str(RUNS)]) == 3
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "'libpango-1.0-0'" in err[0] and "apt-get install libpango-1.0-0" in err[0]
    assert "--html-only" in err[0] and list(tmp_path.iterdir()) == []
    with pytest.raises(SystemDependencyError):
        render_mod.probe_pdf_renderer()
    with pytest.raises(SystemDependencyError, match="libpango-1.0-0"):  # the API probes first too
        write_report(loads_design(ZHU.read_text(encoding="utf-8"), where=str(ZHU)), tmp_path / "r")


def test_html_only_writes_the_report_without_weasyprint(tmp_path, monkeypatch, capsys, no_pango,
                                                        zhu_data, zhu_figures):
    import fpcontrol.report as report_pkg
    from fpcontrol.cli import main

    monkeypatch.setattr(report_pkg, "collect_report", lambda design, *, runs, seed, campaign=None: zhu_data)
    monkeypatch.setattr(render_mod, "build_figures", lambda data: zhu_figures)
    out = tmp_path / "rep"
    assert main(["report", str(ZHU), "--out", str(out), "--html-only"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["report.html"]
    assert "fpcontrol design report" in (out / "report.html").read_text(encoding="utf-8")
    assert "report.pdf" not in capsys.readouterr().out


def test_controller_section_states_the_exported_c_figures(zhu_report, tmp_path):
    """The report shows bench_export's measured C figures for the design, or says where to get them."""
    import json

    from fpcontrol.report.c_export import RESULTS, c_export_rows

    html = (zhu_report / "report.html").read_text(encoding="utf-8")
    assert "Exported C controllers" in html
    rows = c_export_rows("zhu2018_table1")["rows"]
    expected = [r for r in json.loads(RESULTS.read_text())["rows"]
                if r["name"].startswith("export.step.zhu2018_table1.")]
    assert rows == expected and rows  # the checkout's results.json holds the design's rows
    for r in rows:  # each controller's line: its worst iterations and stack, as measured
        line = (rf"<td>{r['controller']}</td>(<td[^>]*>[^<]*</td>){{5}}<td class=\"n\">"
                rf"{r['worst_iterations']}</td><td class=\"n\">{r['stack_bytes']}</td>")
        assert re.search(line, html), r["name"]
    missing = c_export_rows("zhu2018_table1", tmp_path / "none.json")
    assert missing["rows"] == [] and "make bench" in missing["source"]
    other = c_export_rows("no_such_design")
    assert other["rows"] == [] and "no bench_export rows" in other["source"]


def test_free_target_section_shows_both_bodies(zhu_data):
    """A free target's §3.1: relative-plant modes beside the fixed target's, both bodies at
    rest, the target's recoil and attitude (the data of one short two-body run)."""
    from fpcontrol.design import load_design
    from fpcontrol.plant import find_two_body_equilibrium, linearize, modal_analysis, simulate
    from fpcontrol.report.collect import TwoBodyData, _parameters
    from fpcontrol.verify.target import target_motion

    d = load_design(ROOT / "designs" / "cubesat_free_target.toml")
    tgt = d.target.initial_state
    eq = find_two_body_equilibrium(d.model, target_pose=(tgt[0:3], tgt[6:10]))
    x0 = d.initial_state.copy()
    x0[1] += 1e-3  # 1 mm out along the docking axis (inertial y, V-bar)
    run = simulate(d.model, x0, 0.3, sample_time=0.01)
    tm = target_motion(run.t, run.x, d.model.chaser.mass, d.model.target.mass)
    tb = TwoBodyData(equilibrium=eq, relative_modes=modal_analysis(linearize(d, equilibrium=eq)),
                     fixed_modes=modal_analysis(linearize(d.interface)),
                     absolute_modes=modal_analysis(linearize(d, equilibrium=eq, frame="absolute")),
                     nominal_target=tm, maneuver_target=None)
    gone = Unavailable("not drawn in this test")
    data = dataclasses.replace(zhu_data, design=d, two_body=tb, parameters=_parameters(d),
                               equilibrium=eq.relative, gaps_eq=d.interface.gaps(eq.relative.position,
                                                                                 eq.relative.quaternion),
                               geometry=gone, modes=tb.relative_modes, table_ii=None)
    html = render_html(data, figures={})
    assert "3.1 Free target: relative plant and target motion" in html
    assert "free target, relative plant (12 states)" in html and "fixed target (12 states)" in html
    # the axial mode: the reduced mass 3 kg against the chaser's 4 kg, sqrt(4/3)
    assert "1.1547" in html and "reduced mass 3 kg" in html
    assert "peak recoil distance" in html and "peak drift of the pair" in html
    assert tm.peak_displacement_norm > 0  # the target moved
    # the target's rows of the parameter table
    assert any(g == "target" and q == "mass" for g, q, _, _ in data.parameters)
    assert any(g.startswith("coil ") for g, _, _, _ in data.parameters)


def test_capture_section_shows_the_sequence(zhu_data):
    """§7.3: the phase timeline, the capture results, the figure and the Monte Carlo line,
    from one short ballistic capture (1 cm out, 5 mm/s) and a two-run Monte Carlo."""
    from test_capture import _ballistic

    from fpcontrol.design.loader import loads_design
    from fpcontrol.report.collect import CaptureData
    from fpcontrol.report.figures import capture_figure
    from fpcontrol.verify.capture import CaptureMonteCarlo, check_capture, fly_sequence

    d = loads_design(_ballistic(0.005), where="capture.toml")
    run = fly_sequence(d)
    mc = CaptureMonteCarlo(runs=2, seed=1, outcomes=("captured", "contact"), captured=1,
                           probability=0.5, wilson_low=0.0945, wilson_high=0.9055,
                           failure_modes={"contact": 1})
    results = check_capture(run, d.requirements.capture, mc)
    data = dataclasses.replace(zhu_data, capture=CaptureData(run=run, monte_carlo=mc, results=results,
                                                             settings=d.capture))
    fig = capture_figure(run)
    assert fig.uri.startswith("data:image/svg+xml;base64,") and "captured" in fig.caption
    html = render_html(data, figures={"capture": fig})
    assert '<h3 id="capture">7.3 Capture sequence</h3>' in html and "Phase timeline" in html
    for p in run.records:
        assert f"<td>{p.name}</td><td>{p.kind}</td>" in html
    assert "capture.min_capture_probability_pct" in html and "failure modes" in html.lower()
    assert "contact 1" in html and "Wilson 95 % interval" in html
    assert "capture" in data.sections()


# ---------------------------------------------------------------------------- page layout
def test_no_half_empty_page_inside_a_section(zhu_report):
    # the layout check of the library (render.page_fill), on the report the CLI wrote
    html = (zhu_report / "report.html").read_text(encoding="utf-8")
    pages = render_mod.page_fill(html)
    assert len(pages) >= 8 and [p.page for p in pages] == list(range(1, len(pages) + 1))
    thin = [(p.page, round(p.fraction, 2)) for p in render_mod.thin_pages(pages)]
    assert not thin, f"pages under {render_mod.MIN_PAGE_FILL:.0%} filled inside a section: {thin}"
    assert pages[-1].ends_section


def test_the_fill_measure_sees_an_empty_page():
    # the checker can fail: a forced break after one line leaves a page ~3 % full in a section
    html = ("<html><body><h2>1 A</h2><p>one line</p><p style='break-before: page'>next</p>"
            + "<p>filler</p>" * 80 + "</body></html>")
    pages = render_mod.page_fill(html)
    assert pages[0].fraction < 0.1 and not pages[0].ends_section and pages[0].thin
    assert render_mod.thin_pages(pages) == [pages[0]]


def _forced_break(html):
    # a report page broken after its first section heading's next paragraph: a layout defect
    return html.replace("</h2>", "</h2><p>one line</p><div style='break-before: page'></div>", 1)


@pytest.mark.slow
def test_strict_layout_refuses_a_thin_page_and_writes_nothing(tmp_path, monkeypatch, design_file, zhu_data,
                                                              drawn):
    design = loads_design(design_file.read_text(encoding="utf-8"), where=str(design_file))
    real = render_mod.render_html
    monkeypatch.setattr(render_mod, "render_html", lambda data, **kw: _forced_break(real(data, **kw)))
    out = tmp_path / "r"
    thin = r"report pages under 60 % filled inside a section: \d+ \("
    with pytest.raises(render_mod.ReportLayoutError, match=thin):
        render_mod.write_report(design, out, data=zhu_data, strict_layout=True)
    assert not out.exists()  # nothing half-written
    # without strict_layout the report is written and the thin page is a warning on the log
    import logging

    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logging.getLogger("fpcontrol").addHandler(handler)
    try:
        render_mod.write_report(design, out, data=zhu_data)
    finally:
        logging.getLogger("fpcontrol").removeHandler(handler)
    assert (out / "report.pdf").is_file()
    assert any("report page" in r.getMessage() and "inside a section" in r.getMessage() for r in records)


@pytest.mark.slow
def test_report_command_strict_layout_exits_1(tmp_path, monkeypatch, capsys, design_file, zhu_data, drawn):
    import fpcontrol.report as report_pkg
    from fpcontrol.cli import main

    monkeypatch.setattr(report_pkg, "collect_report", lambda design, **kw: zhu_data)
    real = render_mod.render_html
    monkeypatch.setattr(render_mod, "render_html", lambda data, **kw: _forced_break(real(data, **kw)))
    rc = main(["report", "-q", str(design_file), "--out", str(tmp_path / "r"), "--strict-layout"])
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert rc == 1 and lines[-1].startswith("fpcontrol report: FAIL: ")  # a failed check, not bad input
    assert "filled inside a section" in lines[-1] and "nothing written" in lines[-1]
    assert any("report page" in line and "(layout check" in line for line in lines[:-1])  # -q keeps warnings
    assert not (tmp_path / "r").exists()


def test_round_off_is_shown_as_zero(zhu_report):
    # Table I's modes are undamped: Re λ is round-off (~1e-14 against |λ| ~ 146 rad/s) and
    # must read 0, as must the ~1e-18 deg attitude error of a run that never rotates
    html = re.sub(r'data:image/[^"]+', "", (zhu_report / "report.html").read_text(encoding="utf-8"))
    modes = html[html.index('id="modes"'):html.index('id="envelope"')]
    assert not re.search(r"e−1[3-9]", modes), re.findall(r"[-−\d.]+e−1[3-9]", modes)
    runs = html[html.index('id="closed_loop"'):]
    assert not re.search(r"e−1[6-9] deg|e−1[6-9]</td><td[^>]*>deg", runs)


def test_a_round_off_position_error_reads_zero(zhu_data, drawn):
    """A run that ends on its reference leaves a final position error of ~1e-13 mm (double
    round-off of metre-scale states): the table shows 0, while 1e-6 mm (a nanometre, a real
    residual) is still printed."""
    def html_with(err_mm):
        run = zhu_data.closed_loop
        m = dataclasses.replace(run.result.metrics, steady_state_error_mm=err_mm)
        cl = dataclasses.replace(run, result=dataclasses.replace(run.result, metrics=m))
        html = render_html(dataclasses.replace(zhu_data, closed_loop=cl), figures={})
        row = html[html.index("steady-state position error"):]
        return row[:row.index("</tr>")]

    assert re.search(r'<td class="n">0</td>', html_with(1.56e-13)), html_with(1.56e-13)
    assert "1e−6" in html_with(1e-6), html_with(1e-6)


def test_a_section_that_is_not_available_does_not_start_a_page(zhu_data, drawn):
    """A free target's basin and worst-case sections are one-line notes: each began a new
    page (two near-empty pages in cubesat_free_target's report); a shown section still does."""
    from fpcontrol.report.collect import Unavailable

    shown = render_html(zhu_data, figures={})
    assert '<section class="part newpage" id="basin">' in shown
    assert '<section class="part newpage" id="robustness">' in shown
    gone = render_html(dataclasses.replace(zhu_data, basin=Unavailable("capture basin: a free target"),
                                           robustness=Unavailable("worst case: a free target")),
                       figures={})
    assert '<section class="part" id="basin">' in gone and '<section class="part" id="robustness">' in gone
    assert "Not available: capture-basin atlas" in gone


def test_requirement_ids_and_rationale_in_the_table_and_the_risks(zhu_data, drawn):
    from fpcontrol.design.requirements import Trace

    req = zhu_data.design.requirements
    first = zhu_data.requirements[0].name  # a verdict row, suffix and all
    trace = {first.split("[")[0]: Trace(id="TAB1-007", rationale="the paper's <b>stiffness</b> claim"),
             "min_pass_rate_pct": Trace(rationale="most dispersed starts pass")}
    design = dataclasses.replace(zhu_data.design, requirements=dataclasses.replace(req, trace=trace))
    html = render_html(dataclasses.replace(zhu_data, design=design), figures={})
    part = html[html.index('<section class="part newpage" id="requirements">'):]
    assert "<th>ID</th>" in part and '<td class="mono reqid">TAB1-007</td>' in part
    assert "the paper&#39;s &lt;b&gt;stiffness&lt;/b&gt; claim" in part  # user text is escaped
    assert "most dispersed starts pass" in part and "detail · rationale" in part
    # every row of the traced requirement (both loop forms) shows its id; the others a dash
    with_id = sum(q.name.split("[")[0] == first.split("[")[0] for q in zhu_data.requirements)
    assert part.count('<td class="mono reqid">TAB1-007</td>') == with_id
    assert part.count('<td class="mono reqid">—</td>') == len(zhu_data.requirements) - with_id
    # without a trace the table has no ID column
    plain = render_html(zhu_data, figures={})
    assert "<th>ID</th>" not in plain[plain.index('id="requirements"'):]


def test_estimation_section_from_a_short_output_feedback_run(zhu_data):
    """§7.4 of a design with sensors flown on its EKF: the sensor table, the filter, the
    observability result, the full-state and LQG margins side by side and the estimation
    errors of the nominal run and the Monte Carlo, every number taken from the runs (a 0.3 s
    nominal run and a two-run batch of the shipped cubesat, which gates output feedback)."""
    import types

    from fpcontrol.controllers import synthesize
    from fpcontrol.design.loader import loads_design
    from fpcontrol.report.collect import _estimation
    from fpcontrol.report.figures import estimation_figure
    from fpcontrol.verify.closedloop import Scenario, loop_equilibrium, simulate_batch, simulate_closed_loop
    from fpcontrol.verify.closedloop import state_from_deviation as sfd

    path = ROOT / "designs" / "cubesat_docking.toml"
    text = path.read_text(encoding="utf-8")
    assert 'feedback = "output"' in text  # the shipped design: its gate flies the EKF
    for old, new in (("min_disk_margin = 0.5", "min_disk_margin = 0.5\nmax_estimation_error_mm = 0.25"),):
        assert old in text, old
        text = text.replace(old, new, 1)
    d = loads_design(text, where="cubesat_output.toml")
    cs = synthesize(d, mpc=False, nmpc=False)
    eq = loop_equilibrium(cs.plant)
    x0 = sfd(np.r_[5e-4, -5e-4, 0, np.zeros(3), np.radians(0.5), 0, 0, np.zeros(3)], eq)
    nominal = simulate_closed_loop(d.model, cs.plant, cs["dlqr"],
                                   Scenario(duration=0.3, x0=x0, reference=np.zeros(12), delay_samples=1),
                                   integrator="rk4", estimator=cs.estimator)
    batch = simulate_batch([d.interface] * 2, cs.plant, cs["dlqr"], np.array([x0, x0]), duration=0.3,
                           delay_samples=1, estimator=cs.estimator,
                           noise_seeds=[np.random.SeedSequence([1, i]) for i in range(2)])
    # margins of the two forms: stand-ins (the LQG loop's take 25 s; section 6 has the real ones)
    forms = (("discrete", 11.25, 52.5, 0.9512, 0.3161), ("output", 6.797, 37.04, 0.5318, 0.3))
    lm = {f: types.SimpleNamespace(gain_margin_db=g, phase_margin_deg=p, disk_margin=k, damping_ratio=z)
          for f, g, p, k, z in forms}
    verdict = types.SimpleNamespace(margins=lm, nominal=nominal,
                                    monte_carlo=types.SimpleNamespace(metrics=batch.metrics))
    est = _estimation(d, cs, verdict)
    assert est.feedback == "output" and est.observable and est.nominal is nominal.estimation
    fig = estimation_figure(est.nominal, ready_s=nominal.metrics.estimation_ready_s,
                            thresholds=est.thresholds)
    data = dataclasses.replace(zhu_data, estimation=est)
    html = render_html(data, figures={"estimation": fig})
    i = html.index('id="estimation"')
    sec = html[i:html.index("</section>", i)]
    assert "7.4 Estimation" in sec and "Estimation errors of the nominal run" in sec
    # the sensor table: every sensor with its rate, latency and noise in display units
    for name in ("pose", "gyro", "hall_ne", "hall_sw"):
        assert f"<td>{name}</td>" in sec
    assert "0.1 mm, 0.1 deg" in sec and "10 µT" in sec and "500 µT" in sec
    assert '<td class="n">20</td><td class="n">50</td>' in sec  # the pose sensor: 20 Hz, 50 ms
    assert "25 error states" in sec and "every mode is observable" in sec
    # the LQG loop's margins beside the full-state ones
    assert "full state (discrete)" in sec and "LQG (output)" in sec and "0.5318" in sec and "0.9512" in sec
    # the estimation errors: the nominal run's and the batch's, as measured, and the requirement
    m = nominal.metrics
    assert np.isfinite(m.estimation_error_mm) and m.estimation_error_mm > 0
    assert render_mod._num(m.estimation_error_mm, 4) in sec and render_mod._num(m.mean_nees, 4) in sec
    worst = max(r.estimation_error_mm for r in batch.metrics)
    assert render_mod._num(worst, 4) in sec and "Monte Carlo worst (2 runs)" in sec
    assert "Required: ≤ 0.25 mm" in sec
    # the steady-state filter's 1-sigma comes from its covariance
    assert render_mod._num(np.sqrt(cs.kalman.P[2, 2]) * 1e3, 3) in sec
    # a state-feedback design shows the sensors and the filter and says the gate does not fly them
    state = _estimation(d, cs, types.SimpleNamespace(margins={}, nominal=None, monte_carlo=None))
    assert state.feedback == "output"  # the design's own [requirements]
    plain = dataclasses.replace(est, feedback="state", margins=[], nominal=None, nominal_metrics=None,
                                monte_carlo=None)
    html2 = render_html(dataclasses.replace(zhu_data, estimation=plain), figures={})
    j = html2.index('id="estimation"')
    sec2 = html2[j:html2.index("</section>", j)]
    assert 'feedback = "state"' in sec2 and "LQG (output)" not in sec2 and "<td>hall_nw</td>" in sec2
