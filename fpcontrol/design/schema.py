"""A JSON Schema of the design file, recorded from the loader itself.

The loader reads every key through :class:`~fpcontrol.design._toml.Table`, whose typed
accessors (``number(key, positive=True)``, ``vector(key, 3)``, ``names(key, allowed)``,
``check_keys(allowed)``, …) *are* the definition of the format. :func:`design_schema`
runs the loader over the reference designs with those accessors recording what they are
asked for - table path, key, kind and bounds - and turns the record into a JSON Schema
(draft 2020-12). So the schema and the loader cannot drift: a key the loader learns to
read appears in the schema the next time it is generated, and the committed copy
(``design.schema.json``, shipped in the package, printed by ``fpcontrol schema``) is
checked against a fresh recording by the tests.

What a schema cannot say (a magnet in front of its superconductor, an inertia that is
positive definite, sample times that divide each other) stays with the loader, whose
one-line errors name the file, the key and what is allowed.

Limit: a key read only on a code path that no reference design takes is not recorded;
the reference designs are the shipped ones plus the test designs, and the schema test
fails when a shipped design does not validate.
"""

from __future__ import annotations

import contextlib
import functools
import json
import re
from importlib import resources
from pathlib import Path

from ._toml import Table

__all__ = ["design_schema", "shipped_schema", "SCHEMA_FILE", "SCHEMA_ID"]

#: The schema shipped in the package (``fpcontrol/design/design.schema.json``).
SCHEMA_FILE = "design.schema.json"
SCHEMA_ID = "https://fpcontrol.invalid/design.schema.json"

_ACCESSORS = ("string", "number", "integer", "boolean", "vector", "direction", "names", "table",
              "array_of_tables", "raw", "check_keys")


def _path_of(label: str) -> tuple[str, ...]:
    """Table path of a label: ``[top]`` -> (), ``[control.mpc]`` -> ("control", "mpc"),
    ``[[target.coils]] #2 "c2"`` -> ("target", "coils[]")."""
    if label == "[top]":
        return ()
    m = re.match(r"^\[\[([^\]]+)\]\]", label)
    if m:
        parts = m.group(1).split(".")
        return (*parts[:-1], parts[-1] + "[]")
    m = re.match(r"^\[([^\]]+)\]", label)
    if m:
        inner = m.group(1)
        # a sub-table of an array item: "[[magnets]] #1 ... .sub]" does not occur; keep dotted
        return tuple(p for p in inner.split("."))
    return (label,)


class _Recorder:
    def __init__(self):
        self.keys: dict[tuple, dict[str, dict]] = {}
        self.closed: dict[tuple, tuple[str, ...]] = {}
        self.depth = 0

    def note(self, label: str, key: str, spec: dict) -> None:
        slot = self.keys.setdefault(_path_of(label), {})
        old = slot.get(key)
        if old is None or old == {} or (old.get("type") is None and spec.get("type") is not None):
            slot[key] = spec

    def close(self, label: str, allowed) -> None:
        path = _path_of(label)
        self.closed[path] = tuple(sorted(set(self.closed.get(path, ())) | set(allowed)))


def _spec(kind: str, args: tuple, kwargs: dict) -> dict:
    if kind == "string":
        return {"type": "string"}
    if kind == "number":
        out = {"type": "number"}
        if kwargs.get("positive"):
            out["exclusiveMinimum"] = 0
        elif kwargs.get("nonneg"):
            out["minimum"] = 0
        return out
    if kind == "integer":
        out = {"type": "integer"}
        if kwargs.get("minimum") is not None:
            out["minimum"] = int(kwargs["minimum"])
        return out
    if kind == "boolean":
        return {"type": "boolean"}
    if kind == "vector":
        n = int(args[0]) if args else int(kwargs.get("n"))
        return {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n}
    if kind == "direction":
        return {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3}
    if kind == "names":
        allowed = list(args[0] if args else kwargs.get("allowed", ()))
        return {"type": "array", "items": {"type": "string", "enum": allowed}}
    if kind == "table":
        return {"type": "object"}
    if kind == "array_of_tables":
        return {"type": "array", "items": {"type": "object"}}
    return {}


@contextlib.contextmanager
def _recording(rec: _Recorder):
    originals = {name: getattr(Table, name) for name in _ACCESSORS if hasattr(Table, name)}

    def wrap(name, fn):
        @functools.wraps(fn)
        def inner(self, *args, **kwargs):
            if name == "check_keys":
                rec.close(self.label, args[0] if args else kwargs["allowed"])
            elif args:
                key = args[0]
                if name != "raw" or rec.depth == 0:  # raw inside a typed accessor: no news
                    rec.note(self.label, key, _spec(name, args[1:], kwargs))
            rec.depth += 1
            try:
                return fn(self, *args, **kwargs)
            finally:
                rec.depth -= 1
        return inner

    try:
        for name, fn in originals.items():
            setattr(Table, name, wrap(name, fn))
        yield rec
    finally:
        for name, fn in originals.items():
            setattr(Table, name, fn)


def _reference_designs() -> list[Path]:
    root = Path(__file__).resolve().parents[2]
    files = sorted((root / "designs").glob("*.toml")) + sorted((root / "tests" / "designs").glob("*.toml"))
    if not files:  # an installed wheel: the packaged designs
        from .. import _files

        files = [Path(p) for p in _files.shipped_designs()] if hasattr(_files, "shipped_designs") else []
    return files


def _node(rec: _Recorder, path: tuple) -> dict:
    props = {}
    for key, spec in sorted(rec.keys.get(path, {}).items()):
        of_tables = spec.get("type") == "array" and spec.get("items") == {"type": "object"}
        child = (*path, key + "[]") if of_tables else (*path, key)
        if spec.get("type") == "object" or child in rec.keys or child in rec.closed:
            sub = _node(rec, child)
            props[key] = ({"type": "array", "items": sub} if child[-1].endswith("[]") else sub)
        else:
            props[key] = dict(spec)
    for key in rec.closed.get(path, ()):
        props.setdefault(key, {})
    out = {"type": "object", "properties": props}
    if props:
        out["additionalProperties"] = False
    return out


def design_schema(designs=None) -> dict:
    """The JSON Schema of a design file, recorded from the loader reading ``designs``.

    Parameters
    ----------
    designs : iterable of path, optional
        Design files the loader reads while recording (default: the shipped designs and the
        test designs of a source checkout).

    Returns
    -------
    dict
        A JSON Schema (draft 2020-12) object.
    """
    from .loader import load_design

    rec = _Recorder()
    with _recording(rec):
        for path in (designs if designs is not None else _reference_designs()):
            with contextlib.suppress(Exception):  # a test design may be refused on purpose later
                load_design(path)
    schema = _node(rec, ())
    req = schema["properties"].get("requirements")
    if req is not None:  # keys chosen by the design: one shape for every entry
        from .requirements import TRACE_SCHEMA

        req.setdefault("properties", {})["trace"] = TRACE_SCHEMA
    sensors = schema["properties"].get("sensors")
    if sensors is not None and sensors.get("type") == "array":  # the legacy [sensors] table too
        schema["properties"]["sensors"] = {"anyOf": [sensors, {"type": "object"}]}
    schema = {"$schema": "https://json-schema.org/draft/2020-12/schema", "$id": SCHEMA_ID,
              "title": "fpcontrol design file",
              "description": "Recorded from the fpcontrol design loader (fpcontrol.design.schema); "
                             "the loader's one-line errors remain the authority.",
              **schema}
    return schema


def shipped_schema() -> dict:
    """The schema committed in the package (``fpcontrol schema`` prints it).

    Returns
    -------
    dict
    """
    text = resources.files("fpcontrol.design").joinpath(SCHEMA_FILE).read_text(encoding="utf-8")
    return json.loads(text)
