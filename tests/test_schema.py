"""The design file's JSON Schema: recorded from the loader, shipped, and validating.

The committed copy must equal a fresh recording (so loader and schema cannot drift), every
shipped design validates with check-jsonschema, and the schema refuses what an editor
should underline: an unknown key, a wrong type, a negative mass.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest

from fpcontrol.cli import main
from fpcontrol.design.schema import design_schema, shipped_schema

ROOT = Path(__file__).resolve().parents[1]
DESIGNS = sorted((ROOT / "designs").glob("*.toml"))
CHECK = shutil.which("check-jsonschema") or str(Path(sys.executable).parent / "check-jsonschema")


@pytest.fixture(scope="module")
def schema_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("schema") / "design.schema.json"
    path.write_text(json.dumps(shipped_schema()), encoding="utf-8")
    return path


def _validate(schema_file, *files) -> subprocess.CompletedProcess:
    return subprocess.run([CHECK, "--schemafile", str(schema_file), *map(str, files)],
                          capture_output=True, text=True)


def test_shipped_schema_is_the_loaders(tmp_path):
    fresh = design_schema()
    assert fresh == shipped_schema(), (
        "fpcontrol/design/design.schema.json is stale: regenerate it with "
        "`fpcontrol schema --fresh > fpcontrol/design/design.schema.json`")


def test_schema_is_a_valid_2020_12_schema():
    jsonschema.Draft202012Validator.check_schema(shipped_schema())


def test_every_shipped_design_validates(schema_file):
    r = _validate(schema_file, *DESIGNS)
    assert r.returncode == 0, r.stdout + r.stderr


@pytest.mark.parametrize("old, new, why", [
    ("[body]\n", "[body]\nmass_kgg = 1.0\n", "unknown key"),
    ('mass_kg = ', 'mass_kg = "heavy"  # ', "wrong type"),
])
def test_schema_refuses_what_the_loader_refuses(schema_file, tmp_path, old, new, why):
    text = (ROOT / "designs" / "zhu2018_table1.toml").read_text(encoding="utf-8")
    assert old in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(old, new, 1), encoding="utf-8")
    r = _validate(schema_file, bad)
    assert r.returncode == 1, f"{why}: {r.stdout}"
    assert "mass_kg" in r.stdout, r.stdout


def test_negative_mass_is_refused(schema_file, tmp_path):
    import re

    text = (ROOT / "designs" / "zhu2018_table1.toml").read_text(encoding="utf-8")
    bad = tmp_path / "bad.toml"
    bad.write_text(re.sub(r"^mass_kg = .*$", "mass_kg = -1.0", text, count=1, flags=re.M), encoding="utf-8")
    assert _validate(schema_file, bad).returncode == 1


def test_schema_command_prints_the_shipped_schema(capsys):
    assert main(["schema", "-q"]) == 0
    assert json.loads(capsys.readouterr().out) == shipped_schema()
