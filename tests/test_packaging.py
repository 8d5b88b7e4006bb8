"""Packaging: license metadata, citation, pinned lint, and a real sdist -> wheel build.

The build test copies the project to a temporary directory, runs ``python -m build
--no-isolation`` there (an sdist, then the wheel built *from the sdist*, as a user's
``pip install`` of the sdist would) and checks that the output carries no warning, that
the wheel ships the designs, ``py.typed`` and the license, and that the installed wheel
finds its designs without the checkout.
"""

from __future__ import annotations

import importlib.metadata
import os
import re
import shutil
import subprocess
import sys
import tarfile
import tomllib
import zipfile
from pathlib import Path

import pytest
import yaml
from packaging.requirements import Requirement
from packaging.version import Version

import fpcontrol

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
PROJECT = PYPROJECT["project"]
DESIGNS = sorted((ROOT / "designs").glob("*.toml"))

#: Not copied into the build: the venv, caches, build products and generated reports.
_IGNORE = shutil.ignore_patterns(".git", ".venv", "build", "dist", "reports", "__pycache__",
                                 "*.egg-info", ".pytest_cache", ".ruff_cache", ".hypothesis",
                                 "_scratch", "*.pyc")


def _requirements(key: str) -> dict[str, Requirement]:
    section = PROJECT["optional-dependencies"][key] if key != "dependencies" else PROJECT[key]
    return {Requirement(r).name: Requirement(r) for r in section}


def _build_env() -> dict[str, str]:
    env = dict(os.environ)
    # This machine sets PYTHONDONTWRITEBYTECODE, which makes setuptools print "warning:
    # byte-compiling is disabled" — a property of the environment, not of the package.
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


# -- metadata ---------------------------------------------------------------------------

def test_license_is_an_spdx_expression_with_its_file():
    assert PROJECT["license"] == "BSD-3-Clause"  # a string, not the deprecated table
    assert PROJECT["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("BSD 3-Clause License")
    assert "fpcontrol developers" in text.splitlines()[2]
    # the three clauses of BSD-3-Clause, the third being the no-endorsement one
    assert "1. Redistributions of source code" in text and "2. Redistributions in binary form" in text
    assert "3. Neither the name of the copyright holder" in text
    # PEP 639: with a license expression, License :: classifiers are an error
    assert not [c for c in PROJECT["classifiers"] if c.startswith("License ::")]


def test_build_backend_floor_supports_license_expressions():
    (req,) = [Requirement(r) for r in PYPROJECT["build-system"]["requires"]
              if Requirement(r).name == "setuptools"]
    floor = min(Version(s.version) for s in req.specifier if s.operator == ">=")
    # setuptools 77.0.0 introduced PEP 639 license expressions; 77.0.3 fixed license-files
    assert floor >= Version("77.0.3")
    assert PYPROJECT["build-system"]["build-backend"] == "setuptools.build_meta"


def test_classifiers_and_typed_marker():
    classifiers = set(PROJECT["classifiers"])
    assert "Typing :: Typed" in classifiers
    assert "Programming Language :: Python :: 3.11" in classifiers
    assert "Intended Audience :: Science/Research" in classifiers
    assert (ROOT / "fpcontrol" / "py.typed").is_file()
    assert "py.typed" in PYPROJECT["tool"]["setuptools"]["package-data"]["fpcontrol"]


def test_ruff_is_pinned_exactly_and_installed_at_that_version():
    ruff = _requirements("dev")["ruff"]
    (spec,) = list(ruff.specifier)
    assert spec.operator == "==", f"ruff must be pinned exactly, not {ruff}"
    # the venv that runs this suite was built from the same pyproject
    assert importlib.metadata.version("ruff") == spec.version


def test_other_dependencies_keep_floors_not_pins():
    for key in ("dependencies", "dev", "bench"):
        for name, req in _requirements(key).items():
            if name == "ruff":
                continue
            ops = {s.operator for s in req.specifier}
            assert ops == {">="}, f"{key}: {req} should be a floor (>=), not {ops}"
    assert "argcomplete" in _requirements("dependencies")


def test_citation_cites_the_software_and_the_seed_paper():
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    # the keys CFF 1.2.0 requires, with their types
    assert cff["cff-version"] == "1.2.0"
    assert isinstance(cff["message"], str) and cff["message"]
    assert cff["type"] == "software" and "fpcontrol" in cff["title"]
    assert cff["authors"] == [{"name": "fpcontrol developers"}]
    assert str(cff["version"]) == PROJECT["version"] == fpcontrol.__version__
    assert cff["license"] == PROJECT["license"]
    paper = cff["preferred-citation"]
    assert paper["type"] == "article"
    assert paper["title"] == "Linearized Dynamics of General Flux-Pinned Interfaces"
    assert [a["family-names"] for a in paper["authors"]] == ["Zhu", "Peck"]
    assert paper["journal"] == "IEEE Transactions on Applied Superconductivity"
    assert paper["year"] == 2018
    # the DOI printed on the paper's first page ("Digital Object Identifier ...")
    assert paper["doi"] == "10.1109/TASC.2018.2844375"


# -- a real build -----------------------------------------------------------------------

@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """(source copy, dist dir, build log) of one sdist -> wheel build of this checkout."""
    tmp = tmp_path_factory.mktemp("build")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=_IGNORE)
    dist = tmp / "dist"
    r = subprocess.run([sys.executable, "-m", "build", "--no-isolation", "--outdir", str(dist), str(src)],
                       capture_output=True, text=True, env=_build_env(), timeout=300)
    log = r.stdout + r.stderr
    assert r.returncode == 0, log
    return src, dist, log


def test_build_prints_no_warning(built):
    _, _, log = built
    bad = [line for line in log.splitlines() if re.search(r"warn|deprecat|!!", line, re.I)]
    assert not bad, "\n".join(bad)


def test_wheel_ships_designs_typed_marker_and_license(built):
    _, dist, _ = built
    (wheel,) = dist.glob("fpcontrol-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        for d in DESIGNS:  # byte for byte the files of designs/: one source
            assert z.read(f"fpcontrol/designs/{d.name}") == d.read_bytes(), d.name
        shipped = {n for n in names if n.startswith("fpcontrol/designs/")}
        assert shipped == {f"fpcontrol/designs/{d.name}" for d in DESIGNS}
        assert "fpcontrol/py.typed" in names
        info = f"fpcontrol-{PROJECT['version']}.dist-info"
        assert z.read(f"{info}/licenses/LICENSE") == (ROOT / "LICENSE").read_bytes()
        meta = z.read(f"{info}/METADATA").decode()
    assert "License-Expression: BSD-3-Clause" in meta.splitlines()
    assert "License-File: LICENSE" in meta.splitlines()
    assert not re.search(r"^License:", meta, re.M)  # the legacy field is gone
    assert "Classifier: Typing :: Typed" in meta
    assert re.search(r"^Requires-Dist: argcomplete>=", meta, re.M)


def test_sdist_carries_the_designs_and_the_build_hook(built):
    _, dist, _ = built
    (sdist,) = dist.glob("fpcontrol-*.tar.gz")
    with tarfile.open(sdist) as t:
        names = {n.split("/", 1)[1] for n in t.getnames() if "/" in n}
    for need in ("LICENSE", "CITATION.cff", "_build_designs.py", "pyproject.toml",
                 *(f"designs/{d.name}" for d in DESIGNS)):
        assert need in names, need


def test_installed_wheel_finds_its_designs_without_the_checkout(built, tmp_path):
    _, dist, _ = built
    (wheel,) = dist.glob("fpcontrol-*.whl")
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:  # what an installer lays out in site-packages
        z.extractall(site)
    work = tmp_path / "empty"
    work.mkdir()
    env = dict(os.environ, PYTHONPATH=str(site))
    probe = ("import fpcontrol.commands.init as m; print(m.__file__); "
             "print(m.design_directory()); print(sorted(m.shipped_designs()))")
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd=work,
                       env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    module, directory, names = r.stdout.splitlines()
    assert Path(module).is_relative_to(site)  # the wheel's fpcontrol, not the checkout's
    assert Path(directory) == site / "fpcontrol" / "designs"
    assert names == str(sorted(d.stem for d in DESIGNS))
    r = subprocess.run([sys.executable, "-m", "fpcontrol", "init", "lab_gravity", "start"],
                       capture_output=True, text=True, cwd=work, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    copied = (work / "start" / "lab_gravity.toml").read_bytes()
    assert copied == (ROOT / "designs" / "lab_gravity.toml").read_bytes()


def test_editable_build_uses_a_plain_pth_and_warns_nothing(built, tmp_path):
    """``pip install -e .`` shows the backend's warnings; the editable build must issue none.

    A meta-path-finder editable install (what setuptools picks for a flat layout without
    ``package-dir``) always issues an "Editable installation" notice.
    """
    src, _, _ = built
    out = tmp_path / "editable"
    out.mkdir()
    script = (
        "import sys, warnings\n"
        "from setuptools import build_meta\n"
        "with warnings.catch_warnings(record=True) as caught:\n"
        "    warnings.simplefilter('always')\n"
        "    name = build_meta.build_editable(sys.argv[1])\n"
        "for w in caught:\n"
        "    print('WARNING', w.category.__name__, str(w.message).splitlines()[0])\n"
        "print('WHEEL', name)\n"
    )
    r = subprocess.run([sys.executable, "-c", script, str(out)], capture_output=True, text=True,
                       cwd=src, env=_build_env(), timeout=120)
    assert r.returncode == 0, r.stderr
    warned = [line for line in r.stdout.splitlines() if line.startswith("WARNING")]
    assert not warned, "\n".join(warned)
    (wheel,) = out.glob("*.whl")
    with zipfile.ZipFile(wheel) as z:
        pth = [n for n in z.namelist() if n.endswith(".pth")]
        assert pth == [f"__editable__.fpcontrol-{PROJECT['version']}.pth"], z.namelist()
        assert Path(z.read(pth[0]).decode().strip()) == src.resolve()
        assert not [n for n in z.namelist() if n.endswith("finder.py")]
