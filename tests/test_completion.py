"""Shell completion: ``fpcontrol completion SHELL`` and the argcomplete hook in the CLI.

The bash tests source the printed script in a real bash and press "tab" by calling the
completion function it registers, so they fail if the script, the registration or the
hook in :func:`fpcontrol.cli.main` is broken.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from fpcontrol.cli import main
from fpcontrol.commands.completion import SHELLS

BIN = Path(sys.executable).parent  # the venv's bin/, where the fpcontrol script lives
BASH = shutil.which("bash")


def _script(shell: str, capsys) -> str:
    assert main(["completion", shell]) == 0
    return capsys.readouterr().out


def _tab(script_path: Path, line: str, cwd: Path) -> list[str]:
    """COMPREPLY after typing ``line`` in bash and pressing tab."""
    words = line.split(" ")
    prog = f"""
source {script_path}
COMP_LINE={line!r}; COMP_POINT=${{#COMP_LINE}}; COMP_TYPE=9
COMP_WORDS=({' '.join(repr(w) for w in words)}); COMP_CWORD={len(words) - 1}
_python_argcomplete fpcontrol {words[-1]!r} {words[-2]!r}
printf '%s\\n' "${{COMPREPLY[@]}}"
"""
    env = dict(os.environ, PATH=f"{BIN}{os.pathsep}{os.environ.get('PATH', '')}")
    r = subprocess.run([BASH, "--norc", "--noprofile", "-c", prog], capture_output=True, text=True,
                       cwd=cwd, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    return [w.strip() for w in r.stdout.splitlines() if w.strip()]


@pytest.fixture
def bash_script(tmp_path, capsys):
    path = tmp_path / "fpcontrol.bash"
    path.write_text(_script("bash", capsys))
    return path


def test_bash_script_is_valid_and_registers_fpcontrol(bash_script):
    r = subprocess.run([BASH, "-n", str(bash_script)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    r = subprocess.run([BASH, "--norc", "-c", f"source {bash_script} && complete -p fpcontrol"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "-F _python_argcomplete" in r.stdout and r.stdout.strip().endswith("fpcontrol")


def test_tab_completes_commands_options_and_design_names(bash_script, tmp_path):
    assert _tab(bash_script, "fpcontrol in", tmp_path) == ["init"]
    assert _tab(bash_script, "fpcontrol comp", tmp_path) == ["completion"]
    assert _tab(bash_script, "fpcontrol check --no-m", tmp_path) == ["--no-monte-carlo"]
    assert _tab(bash_script, "fpcontrol init zhu", tmp_path) == ["zhu2018_table1"]
    assert _tab(bash_script, "fpcontrol completion f", tmp_path) == ["fish"]


def test_tab_completes_design_files(bash_script, tmp_path):
    (tmp_path / "mydesign.toml").write_text("")
    assert _tab(bash_script, "fpcontrol check myd", tmp_path) == ["mydesign.toml"]


def test_hook_answers_without_a_shell(tmp_path):
    """argcomplete's protocol as the shell drives it: env vars in, candidates in a file."""
    out = tmp_path / "candidates"
    line = "fpcontrol li"
    env = dict(os.environ, _ARGCOMPLETE="1", COMP_LINE=line, COMP_POINT=str(len(line)),
               _ARGCOMPLETE_STDOUT_FILENAME=str(out), _ARGCOMPLETE_IFS="\n")
    r = subprocess.run([sys.executable, "-m", "fpcontrol"], capture_output=True, text=True,
                       env=env, cwd=tmp_path, timeout=120)
    assert r.returncode == 0, r.stderr
    assert out.read_text().split() == ["linearize"]


@pytest.mark.parametrize("shell, registration", [
    ("fish", "complete --command fpcontrol -f -a '(__fish_fpcontrol_complete)'"),
    ("powershell", "Register-ArgumentCompleter -Native -CommandName fpcontrol"),
])
def test_fish_and_powershell_register_fpcontrol(shell, registration, capsys):
    # no fish or PowerShell on this machine to run it: check the registration line
    code = _script(shell, capsys)
    assert registration in code
    assert "_ARGCOMPLETE" in code  # drives the hook in fpcontrol.cli.main


def test_every_offered_shell_prints_code(capsys):
    for shell in SHELLS:
        assert "fpcontrol" in _script(shell, capsys), shell


def test_zsh_code_is_valid_shell_syntax(capsys, tmp_path):
    # argcomplete serves zsh the same script, which branches on $ZSH_VERSION; bash parses both
    path = tmp_path / "fpcontrol.zsh"
    path.write_text(_script("zsh", capsys))
    assert "#compdef fpcontrol" in path.read_text()
    assert subprocess.run([BASH, "-n", str(path)]).returncode == 0


def test_unknown_shell_is_a_usage_error(capsys):
    assert main(["completion", "cmd.exe"]) == 2
    assert "invalid choice" in capsys.readouterr().err
