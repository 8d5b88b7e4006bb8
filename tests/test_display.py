"""Results read well in a terminal and a notebook: one short line, one compact table.

Every object a design script holds has a one-line ``repr`` (what, sizes, key numbers -
never an array dump) and an ``_repr_html_`` table with its cells escaped; importing the
report does not switch the user's matplotlib back end.
"""

from __future__ import annotations

import html
import subprocess
import sys
from pathlib import Path

import pytest

from fpcontrol._display import MAX_REPR_CHARS, Display, displayed

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def pipeline(table1_pipeline):
    p = table1_pipeline
    verdict, controllers = p["verdict"], p["controllers"]
    objects = {"Design": p["design"], "Interface": p["design"].interface, "LinearPlant": p["plant"],
               "ModalAnalysis": p["modes"], "Envelope": p["envelope"], "ControllerSet": controllers,
               "Verdict": verdict, "ClosedLoopResult": verdict.nominal}
    if verdict.monte_carlo is not None:
        objects["MonteCarloResult"] = verdict.monte_carlo
    for name in controllers:
        objects[f"controller {name}"] = controllers[name]
    return objects


def test_every_pipeline_object_is_covered(pipeline):
    # the list: a missing one here means the fixture lost it, not that it passes
    for kind in ("Design", "Interface", "LinearPlant", "ModalAnalysis", "Envelope",
                 "ControllerSet", "Verdict", "MonteCarloResult", "ClosedLoopResult"):
        assert kind in pipeline
    assert any(k.startswith("controller ") for k in pipeline)


def test_repr_is_one_short_line(pipeline):
    for label, obj in pipeline.items():
        text = repr(obj)
        assert "\n" not in text, f"{label}: {text!r}"
        assert len(text) <= MAX_REPR_CHARS, f"{label}: {len(text)} characters"
        assert "object at 0x" not in text, f"{label}: default repr"
        assert "array(" not in text, f"{label}: prints an array"


def test_repr_says_what_and_key_numbers(pipeline):
    plant = pipeline["LinearPlant"]
    assert repr(plant).startswith("<LinearPlant: 12 states")
    cs = pipeline["ControllerSet"]
    for name in cs:
        assert name in repr(cs)
    v = pipeline["Verdict"]
    assert v.status_text.split(":")[0] in repr(v)
    mc = pipeline["MonteCarloResult"]
    assert f"{mc.runs} runs" in repr(mc)


def test_html_is_a_table_of_escaped_cells(pipeline):
    for label, obj in pipeline.items():
        page = obj._repr_html_()
        assert page.startswith("<table") and page.endswith("</table>"), label
        assert page.count("<tr>") >= 1, label


def test_html_escapes_what_a_user_wrote():
    @displayed
    class Probe:
        def _display(self):
            return Display("Probe", ["<b>bold</b>"], [("<script>", "a & b"), ("n", 1.0e-20)])

    page = Probe()._repr_html_()
    assert "<script>" not in page and html.escape("<script>") in page
    assert "a &amp; b" in page
    assert "1e−20" in page or "1.000e−20" in page or "e−20" in page  # the one formatter's minus


def test_long_repr_is_cut_visibly():
    @displayed
    class Long:
        def _display(self):
            return Display("Long", ["x" * 500])

    text = repr(Long())
    assert len(text) == MAX_REPR_CHARS and text.endswith("…>")


def test_importing_the_report_keeps_the_backend():
    # a notebook's inline backend must survive `import fpcontrol.report`
    code = ("import matplotlib; matplotlib.use('svg'); import fpcontrol.report, "
            "fpcontrol.report.figures, fpcontrol.report.sweep; "
            "print(matplotlib.get_backend())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().lower() == "svg"
