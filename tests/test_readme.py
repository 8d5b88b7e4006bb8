"""The README's Python example runs as written and prints what it says."""

import re
from pathlib import Path

import pytest

# end-to-end: `make test-slow` (CI runs it after `make test`)
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]


def test_readme_python_example_runs(monkeypatch, capsys):
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    monkeypatch.chdir(ROOT)
    exec(compile(block, "README.md", "exec"), {})
    out = capsys.readouterr().out
    fz = float(re.findall(r"[-+]?\d*\.\d+(?:e[-+]?\d+)?", out)[-1])
    # the README claims "about -0.0561 N": the pinning spring pulls the magnet back down
    assert abs(fz - (-0.0561)) < 5e-4


def test_readme_output_feedback_example_runs(monkeypatch, capsys):
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    block = next(b for b in blocks if "estimator=cs.kalman" in b)
    assert len(block.strip().splitlines()) <= 5  # issue 16: a five-line output-feedback example
    monkeypatch.chdir(ROOT)
    exec(compile(block, "README.md", "exec"), {})
    alpha = float(re.findall(r"disk margin (\d+\.\d+)", capsys.readouterr().out)[-1])
    # the README claims 0.53; printed to two decimals
    assert abs(alpha - 0.53) <= 0.005


def test_readme_pipeline_example_runs_as_written(monkeypatch, capsys):
    # the second block: load -> linearize -> synthesize -> verify -> report, in at most 15 lines
    import fpcontrol

    text = (ROOT / "README.md").read_text()
    block = re.findall(r"```python\n(.*?)```", text, re.S)[1]
    assert len(block.strip().splitlines()) <= 15
    written = []
    monkeypatch.setattr(fpcontrol, "write_report",  # the report itself is tested in test_report
                        lambda design, out_dir=None, **kw: written.append((design.name, out_dir)))
    monkeypatch.chdir(ROOT)
    exec(compile(block, "README.md", "exec"), {})
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("<ModalAnalysis: 12 eigenvalues")
    assert out[1].startswith("<LQRController: 'dlqr'")
    assert out[2].startswith("<Verdict: 'zhu2018_table1', PASS")
    assert float(out[3]) >= 95.0  # the design's own min_pass_rate_pct
    assert written == [("zhu2018_table1", "reports/zhu2018_table1")]
