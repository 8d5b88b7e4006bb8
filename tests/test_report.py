"""Design reports: files, PDF text, escaping, embedded figures, no network, atomic writes."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from fpcontrol.design import load_design, loads_design
from fpcontrol.report import ReportError, Unavailable, collect, render_html, write_report
from fpcontrol.report import render as render_mod
from fpcontrol.report.collect import PAPER_TABLE_II, available

pypdf = pytest.importorskip("pypdf")

ROOT = Path(__file__).resolve().parents[1]
ZHU = ROOT / "designs" / "zhu2018_table1.toml"
RUNS = 3  # Monte Carlo runs: enough to exercise the section, small to keep the test fast


@pytest.fixture(scope="module")
def zhu_data():
    return collect(load_design(ZHU), runs=RUNS, seed=7)


@pytest.fixture(scope="module")
def zhu_report(tmp_path_factory):
    """The report built by the command line into its default directory."""
    from fpcontrol.cli import main

    cwd = tmp_path_factory.mktemp("cli")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(cwd)
        assert main(["report", str(ZHU), "--runs", str(RUNS)]) == 0
    out = cwd / "reports" / "zhu2018_table1"  # the default: reports/<design name>/
    assert out.is_dir()
    return out


def _pdf_text(path: Path) -> tuple[int, str]:
    reader = pypdf.PdfReader(str(path))
    return len(reader.pages), "\n".join(p.extract_text() or "" for p in reader.pages)


def test_report_files_exist_and_pdf_has_text(zhu_report):
    html = zhu_report / "report.html"
    pdf = zhu_report / "report.pdf"
    assert html.is_file() and pdf.is_file()
    assert pdf.read_bytes().startswith(b"%PDF")
    n, text = _pdf_text(pdf)
    assert n >= 3
    for needle in ("zhu2018_table1", "Equilibrium", "Validity envelope", "Table II", "Provenance"):
        assert needle in text, f"{needle!r} missing from the PDF text"
    assert sorted(p.name for p in zhu_report.iterdir()) == ["report.html", "report.pdf"]


def test_html_is_self_contained_with_embedded_figures(zhu_report):
    html = (zhu_report / "report.html").read_text(encoding="utf-8")
    imgs = re.findall(r'<img src="([^"]+)"', html)
    assert len(imgs) >= 2  # configuration and envelope at least
    assert all(src.startswith("data:image/png;base64,") for src in imgs)
    # nothing to fetch: no external URLs, no linked stylesheets or scripts
    assert not re.search(r'(src|href)="(https?:|//|file:)', html)
    assert "<link" not in html and "<script" not in html
    reader = pypdf.PdfReader(str(zhu_report / "report.pdf"))
    assert sum(len(page.images) for page in reader.pages) >= len(imgs)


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


def test_user_strings_are_escaped(tmp_path):
    text = ZHU.read_text(encoding="utf-8")
    evil = '<script>alert("x")</script> & <b>bold</b>'
    text = re.sub(r'^description = .*$', f"description = '{evil}'", text, flags=re.M)
    text = text.replace('name = "m1"', 'name = "<img src=x onerror=1>"')
    design = loads_design(text, where="evil.toml")
    out = tmp_path / "evil"
    write_report(design, out, runs=RUNS)
    html = (out / "report.html").read_text(encoding="utf-8")
    assert "<script>" not in html and "<img src=x" not in html
    assert "&lt;script&gt;alert(&#34;x&#34;)&lt;/script&gt; &amp; &lt;b&gt;bold&lt;/b&gt;" in html
    _, pdf_text = _pdf_text(out / "report.pdf")
    assert '<script>alert("x")</script>' in pdf_text.replace("\n", "")


def test_pdf_renderer_refuses_external_urls(tmp_path):
    html = '<html><body><p>x</p><img src="https://example.invalid/a.png"></body></html>'
    with pytest.raises(ReportError, match="self-contained"):
        render_mod.render_pdf(html, tmp_path / "x.pdf")
    html = '<html><head><link rel="stylesheet" href="file:///etc/passwd"></head><body></body></html>'
    with pytest.raises(ReportError, match="self-contained"):
        render_mod.render_pdf(html, tmp_path / "y.pdf")


def test_failed_run_keeps_the_old_report_and_leaves_nothing(tmp_path, zhu_data, monkeypatch):
    out = tmp_path / "rep"
    write_report(zhu_data.design, out, data=zhu_data)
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


def test_missing_stage_shows_a_labelled_box(zhu_data):
    import dataclasses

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
    assert "runs = 0 must be an integer >= 1" in capsys.readouterr().err
    (tmp_path / "afile").write_text("x")
    assert main(["report", str(ZHU), "--out", "afile", "--runs", str(RUNS)]) == 2
    assert "not a directory" in capsys.readouterr().err
