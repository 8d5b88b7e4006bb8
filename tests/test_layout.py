"""The package layout mirrors the pipeline: imports point down only, private names stay home.

Every import statement of every module (top level and inside functions) is resolved to the
fpcontrol module it names and checked against the stage order::

    base (errors, _checks, _files, _json, _format) < plant < design < controllers < verify < report
    < commands < cli

so the physics never imports a controller, controllers never import verification or
reports, and nothing below the command line imports it.
"""

from __future__ import annotations

import ast
import importlib
import pkgutil
from pathlib import Path

import pytest

import fpcontrol

ROOT = Path(fpcontrol.__file__).parent
LAYERS = {
    "errors": 0, "_checks": 0, "_files": 0, "_json": 0, "_format": 0, "_display": 0, "_progress": 0,
    "plant": 1, "design": 2, "controllers": 3, "verify": 4, "report": 5, "plot": 5, "commands": 6,
    "cli": 7, "__main__": 8,
}


def _modules():
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield path, ["fpcontrol", *parts], path.name == "__init__.py"


def _imports(path: Path, modname: list[str], is_package: bool):
    """(line, absolute module, imported names) of every fpcontrol import in a file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = modname if is_package else modname[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - (node.level - 1)]
                target = base + (node.module.split(".") if node.module else [])
            else:
                target = (node.module or "").split(".")
            if target[:1] != ["fpcontrol"]:
                continue
            if len(target) == 1:  # "from fpcontrol import _checks": each name is a module
                for a in node.names:
                    yield node.lineno, (target if a.name == "__version__" else target + [a.name]), [a.name]
                continue
            yield node.lineno, target, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "fpcontrol":
                    yield node.lineno, a.name.split("."), []


def _layer(parts: list[str]) -> int | None:
    return LAYERS.get(parts[1]) if len(parts) > 1 else None


def test_every_module_is_in_a_layer():
    for _, mod, _ in _modules():
        if len(mod) == 1:
            continue
        assert _layer(mod) is not None, f"{'.'.join(mod)} is outside the pipeline layout"


def test_imports_point_down_the_pipeline():
    bad = []
    for path, mod, is_pkg in _modules():
        if len(mod) == 1:  # fpcontrol/__init__: the lazy curated API may name every stage
            continue
        here = _layer(mod)
        for line, target, _names in _imports(path, mod, is_pkg):
            if len(target) == 1:  # "from fpcontrol import __version__"
                continue
            there = _layer(target)
            if there is not None and there > here:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {'.'.join(target)} (up the pipeline)")
    assert not bad, "\n".join(bad)


def test_no_private_names_across_subpackages():
    bad = []
    for path, mod, is_pkg in _modules():
        for line, target, names in _imports(path, mod, is_pkg):
            if len(target) < 2 or len(mod) < 2 or target[1] == mod[1] or _layer(target) == 0:
                continue
            private = [p for p in target[2:] if p.startswith("_")] + [n for n in names if n.startswith("_")]
            if private:
                bad.append(f"{path.relative_to(ROOT)}:{line} uses private {private} of {'.'.join(target)}")
    assert not bad, "\n".join(bad)


def test_upward_import_is_caught(tmp_path):
    # the checker itself can fail: a plant module importing a controller is flagged
    f = tmp_path / "bad.py"
    f.write_text("from ..controllers.lqr import lqr\n")
    found = list(_imports(f, ["fpcontrol", "plant", "bad"], False))
    assert found and _layer(found[0][1]) > _layer(["fpcontrol", "plant"])


def test_no_module_is_shadowed_by_a_name():
    for info in pkgutil.walk_packages(fpcontrol.__path__, "fpcontrol."):
        if info.name.endswith("__main__"):
            continue
        mod = importlib.import_module(info.name)
        parent, _, leaf = info.name.rpartition(".")
        assert getattr(importlib.import_module(parent), leaf) is mod, (
            f"{parent}.{leaf} is not the module {info.name}")


CURATED = ("load_design", "Design", "Interface", "Magnet", "Superconductor", "RigidBody", "Actuator",
           "find_equilibrium", "linearize", "modal_analysis", "validity_envelope", "simulate",
           "synthesize", "verify_design", "run_monte_carlo", "check_designs", "write_report",
           "FPControlError", "DesignError", "ModelError", "SimulationError", "EquilibriumError",
           "SynthesisError", "__version__")


@pytest.mark.parametrize("name", CURATED)
def test_curated_api_is_importable(name):
    assert name in fpcontrol.__all__
    assert getattr(fpcontrol, name) is not None


def test_api_has_nothing_accidental():
    assert "annotations" not in dir(fpcontrol)
    for name in fpcontrol.__all__:
        if name != "__version__":
            assert not name.startswith("_")
    with pytest.raises(AttributeError):
        fpcontrol.no_such_name  # noqa: B018


def test_python_dash_m(capsys):
    import runpy

    with pytest.raises(SystemExit) as e:
        import sys

        argv, sys.argv = sys.argv, ["fpcontrol", "--version"]
        try:
            runpy.run_module("fpcontrol", run_name="__main__")
        finally:
            sys.argv = argv
    assert e.value.code == 0
    assert fpcontrol.__version__ in capsys.readouterr().out
