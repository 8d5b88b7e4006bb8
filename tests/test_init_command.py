"""``fpcontrol init``: copy a shipped design to start from; never overwrite; one-line errors."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from fpcontrol.cli import main
from fpcontrol.commands import init as init_command

ROOT = Path(__file__).resolve().parents[1]
DESIGNS = sorted((ROOT / "designs").glob("*.toml"))
TABLE1 = ROOT / "designs" / "zhu2018_table1.toml"


def _fpcontrol(*args, cwd):
    return subprocess.run([sys.executable, "-m", "fpcontrol", *args], capture_output=True,
                          text=True, cwd=cwd, timeout=300)


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith("fpcontrol init: error: ")
    return err[0]


def test_a_checkout_reads_its_own_designs_directory():
    # this suite runs from the checkout (editable install): no second copy is involved
    assert Path(str(init_command.design_directory())) == ROOT / "designs"
    assert list(init_command.shipped_designs()) == [d.stem for d in DESIGNS]


def test_list_shows_every_shipped_design_with_its_description(capsys):
    assert main(["init", "--list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(DESIGNS)
    for line, path in zip(lines, DESIGNS, strict=True):
        description = " ".join(tomllib.loads(path.read_text())["description"].split())
        assert line.split()[0] == path.stem
        assert line.endswith(description)


def test_init_copies_the_design_byte_for_byte_into_a_new_directory(tmp_path, capsys):
    target = tmp_path / "a" / "b"
    assert main(["init", "cubesat_docking", str(target)]) == 0
    copied = target / "cubesat_docking.toml"
    assert copied.read_bytes() == (ROOT / "designs" / "cubesat_docking.toml").read_bytes()
    out = capsys.readouterr().out
    assert f"wrote {copied}" in out and f"fpcontrol check {copied}" in out


def test_one_positional_is_the_directory_and_the_default_design_is_table1(tmp_path):
    assert main(["init", str(tmp_path / "start")]) == 0
    assert [p.name for p in (tmp_path / "start").iterdir()] == ["zhu2018_table1.toml"]
    assert (tmp_path / "start" / "zhu2018_table1.toml").read_bytes() == TABLE1.read_bytes()


def test_a_design_may_be_named_with_its_suffix(tmp_path):
    assert main(["init", "lab_gravity.toml", str(tmp_path)]) == 0
    assert (tmp_path / "lab_gravity.toml").is_file()


def test_never_overwrites_an_existing_file(tmp_path, capsys):
    mine = tmp_path / "zhu2018_table1.toml"
    mine.write_text("# my edited design\n")
    assert main(["init", "zhu2018_table1", str(tmp_path)]) == 2
    line = _one_error_line(capsys)
    assert str(mine) in line and "not overwritten" in line
    assert mine.read_text() == "# my edited design\n"


def test_unknown_design_names_the_value_and_the_choices(tmp_path, capsys):
    assert main(["init", "zhu2019", str(tmp_path / "d")]) == 2
    line = _one_error_line(capsys)
    assert "'zhu2019'" in line
    for d in DESIGNS:
        assert d.stem in line
    assert not (tmp_path / "d").exists()  # nothing created for a bad request


@pytest.mark.parametrize("argv, words", [
    (["init"], "missing DIR"),
    (["init", "--list", "x"], "--list takes no DESIGN or DIR"),
])
def test_bad_usage_is_one_line_exit_2(argv, words, capsys):
    assert main(argv) == 2
    assert words in _one_error_line(capsys)


def test_dir_that_is_a_file_is_refused(tmp_path, capsys):
    f = tmp_path / "notadir"
    f.write_text("x")
    assert main(["init", str(f)]) == 2
    assert "exists and is not a directory" in _one_error_line(capsys)
    assert f.read_text() == "x"


def test_a_failed_write_leaves_no_half_written_file(tmp_path, monkeypatch, capsys):
    class FullDisk:
        """A file object whose write fails as on a full disk."""

        def __init__(self, path, mode):
            self._fh = open(path, mode)  # closed in __exit__

        def write(self, data):
            self._fh.write(data[:10])
            raise OSError(28, "No space left on device")

        def close(self):
            self._fh.close()

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self._fh.close()

    monkeypatch.setattr(init_command, "open", FullDisk, raising=False)
    assert main(["init", str(tmp_path)]) == 2
    line = _one_error_line(capsys)
    assert "cannot write (No space left on device)" in line
    assert not (tmp_path / "zhu2018_table1.toml").exists()


@pytest.mark.slow
def test_init_then_check_from_an_empty_directory(tmp_path):
    """The issue's done-when: ``fpcontrol init zhu2018_table1 mydesign/ && fpcontrol check
    mydesign/zhu2018_table1.toml`` from an empty directory (Monte Carlo skipped for time;
    the full command was run by hand)."""
    r = _fpcontrol("init", "zhu2018_table1", "mydesign/", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    r = _fpcontrol("check", "mydesign/zhu2018_table1.toml", "--no-monte-carlo", cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "zhu2018_table1 (mydesign/zhu2018_table1.toml), controller" in r.stdout
    assert "1 passed, 0 failed, 0 bad input" in r.stdout
