"""Every public function and class documents every parameter (numpydoc ``Parameters``).

"Public" means listed in the ``__all__`` of a module whose dotted name has no private
part. A function's parameters are those of its signature (``self``/``cls`` and
``*args``/``**kwargs`` aside); a class's are those of its constructor, documented in the
class docstring's ``Parameters`` section — or, for a dataclass whose fields are its
parameters, in ``Attributes``. ``a, b : float`` documents both names.
"""

from __future__ import annotations

import dataclasses
import enum
import importlib
import inspect
import pkgutil

import pytest
from numpydoc.docscrape import NumpyDocString

import fpcontrol

SKIP_MODULES = ("fpcontrol.__main__",)


def _public_objects():
    seen = set()
    for info in pkgutil.walk_packages(fpcontrol.__path__, "fpcontrol."):
        if info.name in SKIP_MODULES or any(part.startswith("_") for part in info.name.split(".")):
            continue  # private modules (fpcontrol._checks, design._toml, ...) are not API
        mod = importlib.import_module(info.name)
        for name in getattr(mod, "__all__", ()):
            obj = getattr(mod, name, None)
            if not (inspect.isfunction(obj) or inspect.isclass(obj)):
                continue
            if getattr(obj, "__module__", "").split(".")[0] != "fpcontrol" or id(obj) in seen:
                continue
            if inspect.isclass(obj) and issubclass(obj, BaseException | enum.Enum):
                continue  # exceptions take a message; enums are their members
            seen.add(id(obj))
            yield f"{obj.__module__}.{obj.__qualname__}", obj


def _documented(doc: str, sections) -> set[str]:
    parsed = NumpyDocString(inspect.cleandoc(doc or ""))
    names = set()
    for section in sections:
        for p in parsed[section]:
            for n in p.name.replace("*", "").split(","):
                names.add(n.strip())
    return names


def _parameters(obj) -> list[str]:
    if inspect.isclass(obj):
        if obj.__init__ is object.__init__:
            return []
        try:
            sig = inspect.signature(obj)
        except (TypeError, ValueError):
            return []
    else:
        sig = inspect.signature(obj)
    return [p.name for p in sig.parameters.values()
            if p.name not in ("self", "cls")
            and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
            and not p.name.startswith("_")]


def _missing(obj) -> list[str]:
    sections = ("Parameters", "Other Parameters")
    if inspect.isclass(obj) and dataclasses.is_dataclass(obj):
        sections += ("Attributes",)
    documented = _documented(obj.__doc__, sections)
    return [p for p in _parameters(obj) if p not in documented]


OBJECTS = sorted(_public_objects())


@pytest.mark.parametrize("name, obj", OBJECTS, ids=[n for n, _ in OBJECTS])
def test_every_parameter_is_documented(name, obj):
    missing = _missing(obj)
    assert not missing, f"{name}: parameters {missing} are not in its numpydoc Parameters"


def test_the_checker_can_fail():
    def f(a, b):
        """Something.

        Parameters
        ----------
        a : float
        """

    assert _missing(f) == ["b"]
    assert len(OBJECTS) > 50  # the walk finds the package's public API
