"""Every shipped design's report through the command line with the layout check enforced
(``--strict-layout``, what ``make report`` runs): no page under the fill limit inside a
section. tests/test_report.py checks Table I's report in the quick tier; the other designs'
reports take one to three minutes each, so they run in the slow tier."""

from __future__ import annotations

import pypdf
import pytest
from conftest import DESIGNS

from fpcontrol.cli import main

pytestmark = pytest.mark.slow

OTHERS = [p for p in DESIGNS if p.stem != "zhu2018_table1"]


@pytest.mark.parametrize("path", OTHERS, ids=[p.stem for p in OTHERS])
def test_shipped_report_passes_the_layout_check(path, tmp_path, capsys):
    out = tmp_path / "r"
    # 5 Monte Carlo runs: the tables and figures have the same size as at 100 runs
    rc = main(["report", "-q", str(path), "--runs", "5", "--out", str(out), "--strict-layout"])
    err = capsys.readouterr().err
    assert rc == 0, err  # exit 1 with the thin pages named when the layout check fails
    pdf = pypdf.PdfReader(out / "report.pdf")
    assert len(pdf.pages) >= 10
    assert path.stem in pdf.pages[0].extract_text()
