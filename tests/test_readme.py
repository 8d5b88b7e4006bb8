"""The README's Python example runs as written and prints what it says."""

import re
from pathlib import Path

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
    monkeypatch.chdir(ROOT)
    exec(compile(block, "README.md", "exec"), {})
    alpha = float(re.findall(r"disk margin (\d+\.\d+)", capsys.readouterr().out)[-1])
    # the README claims 0.53; printed to two decimals
    assert abs(alpha - 0.53) <= 0.005
