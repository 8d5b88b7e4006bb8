"""Hostile design files and command lines: the generator behind ``tests/test_fuzz.py`` and
``make fuzz``.

Every case starts from a design the project ships (``designs/*.toml`` and the test designs
in ``tests/designs/``) and applies one to four mutations, as a hostile or careless user
would: structure (deep nesting, duplicate keys and tables, tables turned into values and
back, a table moved or copied from another design, truncation), values (wrong types, huge
and tiny numbers, integers beyond float range, NaN and inf, long arrays, wrong lengths,
unicode and control characters, path-like names), near-miss and unknown keys, and geometry
(coincident magnets, inverted normals, a superconductor moved past the magnets, many
magnets). Every table and key of every base design can be hit (``paths_of``).

The oracle (:func:`check_case`): within :data:`DEADLINE_S` each input either loads and
gives finite results (the equilibrium, the linear model and its discrete form, strict JSON
of it), or raises one of the project's own errors (:class:`~fpcontrol.errors.FPControlError`)
with a one-line message under 300 characters naming the file. Anything else is a defect:
an uncaught exception, a non-finite result, a bad message, a hang. A design that loads must
also validate against the shipped JSON Schema (``fpcontrol schema``: an editor must not
underline a file the loader accepts) and show itself in one short printable line
(``repr`` of the design and its plant, :mod:`fpcontrol._display`).

The draws go through a :class:`Source`: :class:`RandomSource` (a seeded
:class:`random.Random`, for ``make fuzz``) or :class:`HypothesisSource` (``st.data()``, for
the test suite: hypothesis shrinks a failing case to a small one).

Run ``python tests/fuzz_designs.py --cases 100000 --seed 20`` (``make fuzz``); it prints the
count of every class and the first cases of each defect class, and exits 1 when there is
any.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import datetime
import functools
import math
import random
import re
import signal
import sys
import time
import tomllib
import warnings
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
BASE_FILES = sorted((ROOT / "designs").glob("*.toml")) + sorted((ROOT / "tests" / "designs").glob("*.toml"))
WHERE = "fuzz.toml"
MESSAGE_LIMIT = 300  # characters of a one-line error message (issue 20)
DEADLINE_S = 20.0  # a case taking longer is a hang (typical cases take 5-50 ms)

#: Outcome classes. The first three are fine; the others are defects.
LOADED, REFUSED, REFUSED_LATER = "loaded ok", "refused (DesignError)", "refused later (FPControlError)"
UNCAUGHT, NONFINITE, BAD_MESSAGE, TIMEOUT = "uncaught", "non-finite", "bad message", "timeout"
ESCAPED = "wrote outside its directory"
SCHEMA_LIE = "schema refuses a loaded design"
DEFECTS = (UNCAUGHT, NONFINITE, BAD_MESSAGE, TIMEOUT, ESCAPED, SCHEMA_LIE)
CLASSES = (LOADED, REFUSED, REFUSED_LATER, *DEFECTS)


# ---------------------------------------------------------------------------- sources of draws
class Source:
    """Where a generator's choices come from."""

    def integer(self, lo: int, hi: int) -> int:  # pragma: no cover - interface
        raise NotImplementedError

    def unit(self) -> float:  # pragma: no cover - interface
        """A float in [0, 1)."""
        raise NotImplementedError

    def choice(self, seq):
        seq = list(seq)
        return seq[self.integer(0, len(seq) - 1)]

    def chance(self, p: float) -> bool:
        return self.unit() < p

    def weighted(self, pairs):
        """One of ``(weight, value)`` pairs, with probability proportional to its weight."""
        total = sum(w for w, _ in pairs)
        x = self.unit() * total
        for w, v in pairs:
            x -= w
            if x < 0:
                return v
        return pairs[-1][1]


class RandomSource(Source):
    """Draws from a seeded :class:`random.Random` (reproducible by seed and case index)."""

    def __init__(self, seed):
        self.rng = random.Random(seed)

    def integer(self, lo, hi):
        return self.rng.randint(lo, hi)

    def unit(self):
        return self.rng.random()


class HypothesisSource(Source):
    """Draws from hypothesis' ``st.data()``: failing cases shrink toward small integers."""

    def __init__(self, data):
        from hypothesis import strategies as st

        self.data, self.st = data, st

    def integer(self, lo, hi):
        return self.data.draw(self.st.integers(lo, hi))

    def unit(self):
        return self.data.draw(self.st.integers(0, 2**20 - 1)) / 2**20


# ---------------------------------------------------------------------------- TOML out
_BARE = set("ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-")


def _key(k: str) -> str:
    return k if k and set(k) <= _BARE else _string(k)


def _string(s: str) -> str:
    out = []
    for ch in s:
        o = ord(ch)
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif o < 0x20 or o == 0x7F or 0xD800 <= o <= 0xDFFF:
            out.append(f"\\u{o:04X}" if not 0xD800 <= o <= 0xDFFF else "\\uFFFD")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return _string(v)
    if isinstance(v, datetime.date):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dump_toml(doc: dict) -> str:
    """TOML text of a parsed document (tables as sections, arrays of tables as ``[[...]]``)."""
    lines: list[str] = []

    def section(d: dict, path: list[str]):
        plain = {k: v for k, v in d.items() if not _is_table(v) and not _is_table_array(v)}
        for k, v in plain.items():
            lines.append(f"{_key(k)} = {_value(v)}")
        for k, v in d.items():
            if _is_table(v):
                lines.append("")
                lines.append("[" + ".".join(_key(p) for p in [*path, k]) + "]")
                section(v, [*path, k])
            elif _is_table_array(v):
                for item in v:
                    lines.append("")
                    lines.append("[[" + ".".join(_key(p) for p in [*path, k]) + "]]")
                    for ik, iv in item.items():  # nested tables of an element: inline
                        lines.append(f"{_key(ik)} = {_value(iv)}")

    section(doc, [])
    return "\n".join(lines) + "\n"


def _is_table(v) -> bool:
    return isinstance(v, dict)


def _is_table_array(v) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


# ---------------------------------------------------------------------------- the bases
@dataclass(frozen=True)
class Base:
    name: str
    text: str
    doc: dict


BASES = tuple(
    Base(p.stem, p.read_text(encoding="utf-8"), tomllib.loads(p.read_text(encoding="utf-8")))
    for p in BASE_FILES
)


def paths_of(doc, prefix=()) -> list[tuple]:
    """Every key path of a document: tables, arrays-of-tables elements (an int step) and
    values, depth first."""
    out = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            p = (*prefix, k)
            out.append(p)
            if isinstance(v, dict):
                out += paths_of(v, p)
            elif _is_table_array(v):
                for i, item in enumerate(v):
                    out += paths_of(item, (*p, i))
    return out


def table_paths(doc) -> set[tuple]:
    """The tables of a document (``("control", "mpc")``; an array of tables without index)."""
    return {
        tuple(s for s in p if not isinstance(s, int))
        for p in paths_of(doc)
        if isinstance(_get(doc, p), dict) or _is_table_array(_get(doc, p))
    }


def _get(doc, path):
    for step in path:
        doc = doc[step]
    return doc


def _parent(doc, path):
    return _get(doc, path[:-1]), path[-1]


#: (base design, table) pairs a mutation touched, recorded while :data:`RECORD` is on (the
#: coverage test reads them: every table of every base design gets mutated).
HITS: set = set()
RECORD = False
_CURRENT = {"base": ""}


def _pick(src: Source, paths: list, *, tables: bool = False):
    """One of ``paths``, recorded in :data:`HITS` when recording: the table it is (with
    ``tables``) or the table it lies in."""
    p = src.choice(paths)
    if RECORD:
        steps = tuple(s for s in p if not isinstance(s, int))
        HITS.add((_CURRENT["base"], steps if tables else steps[:-1]))
    return p


# ---------------------------------------------------------------------------- hostile values
HOSTILE_FLOATS = (
    math.nan,
    math.inf,
    -math.inf,
    0.0,
    -0.0,
    5e-324,
    -5e-324,
    1e-300,
    1e-30,
    1e-12,
    1e-6,
    1.0,
    -1.0,
    1e6,
    1e9,
    1e10,
    1e30,
    1e300,
    1.7976931348623157e308,
    -1e308,
)
HOSTILE_INTS = (
    0,
    -1,
    1,
    2,
    7,
    100,
    10**6,
    10**9,
    2**31,
    2**53 + 1,
    2**63 - 1,
    -(2**63),
    10**20,
    10**400,
    -(10**400),
)
HOSTILE_STRINGS = (
    "",
    "x",
    "theta_z",
    "osqp",
    "../x",
    "/abs/dir",
    "..",
    ".hidden",
    "-rf",
    "a b",
    "µ∞ré",
    "\x00",
    "nul\x00x",
    "esc\x1b[31m",
    "bel\x07",
    "tab\tx",
    "line\nbreak",
    "\ufffe",
    "\uffff",
    "\u202e",
    "<script>",
    "x" * 70,
    "y" * 5000,
    "1.0",
    "nan",
    "true",
)
STATE_NAMES = (
    "x",
    "y",
    "z",
    "vx",
    "vy",
    "vz",
    "theta_x",
    "theta_y",
    "theta_z",
    "omega_x",
    "omega_y",
    "omega_z",
)


def hostile_value(src: Source, like=None, depth: int = 0):
    """A value a careless or hostile user might write where ``like`` was."""
    kind = src.weighted(
        [
            (5, "float"),
            (3, "int"),
            (1, "bool"),
            (3, "string"),
            (4, "list"),
            (1, "dict"),
            (0.3, "date"),
            (3, "near"),
        ]
    )
    if kind == "near" and like is not None:
        return near_value(src, like)
    if kind in ("float", "near"):
        if src.chance(0.5):
            return src.choice(HOSTILE_FLOATS)
        return (-1.0 if src.chance(0.3) else 1.0) * 10.0 ** (src.unit() * 80 - 40)
    if kind == "int":
        return src.choice(HOSTILE_INTS)
    if kind == "bool":
        return src.chance(0.5)
    if kind == "string":
        return src.choice(HOSTILE_STRINGS + STATE_NAMES)
    if kind == "date":
        return datetime.date(2020, 1, 1)
    if kind == "dict" or depth > 3:
        if src.chance(0.5) or depth > 3:
            return {}
        return {src.choice(("bogus", "x", "x_m", "fx_N", "")): hostile_value(src, depth=depth + 1)}
    n = src.weighted([(1, 0), (2, 1), (2, 2), (4, 3), (2, 4), (1, 5), (0.3, 9), (0.2, 1000), (0.04, 100_000)])
    if n >= 1000:
        return [1.0] * n
    shape = src.weighted([(4, "floats"), (1, "mixed"), (1, "strings"), (1, "nested"), (0.5, "deep")])
    if shape == "floats":
        return [src.choice(HOSTILE_FLOATS) if src.chance(0.3) else src.unit() for _ in range(n)]
    if shape == "strings":
        return [src.choice(STATE_NAMES + HOSTILE_STRINGS[:8]) for _ in range(n)]
    if shape == "nested":
        return [[src.unit() for _ in range(src.integer(0, 4))] for _ in range(n)]
    if shape == "deep":
        v = [1.0]
        for _ in range(src.integer(3, 12)):
            v = [v]
        return v
    return [hostile_value(src, depth=depth + 1) for _ in range(n)]


def near_value(src: Source, like):
    """A plausible mistake on a valid value: scaled, negated, one entry changed, wrong length."""
    if isinstance(like, bool):
        return not like
    if isinstance(like, int | float):
        factor = src.choice(
            (0.0, -1.0, 1e-30, 1e-12, 1e-6, 1e-3, 0.5, 2.0, 10.0, 1e3, 1e6, 1e12, 1e30, 1.0 + 1e-12)
        )
        if isinstance(like, int) and abs(like) > 10**300:  # beyond float: keep it an integer
            return -like if factor < 0 else like * 10
        v = float(like) * factor
        if isinstance(like, int) and src.chance(0.5) and abs(v) < 1e18:
            return int(v)
        return v
    if isinstance(like, str):
        return src.choice((like.upper(), like + "x", like[:-1], like * 2, "", like + "\x1b"))
    if isinstance(like, list):
        v = copy.deepcopy(like)
        op = src.choice(("entry", "drop", "add", "scale", "zero", "swap"))
        if op == "entry" and v:
            i = src.integer(0, len(v) - 1)
            v[i] = near_value(src, v[i]) if not isinstance(v[i], list | dict) else hostile_value(src)
        elif op == "drop" and v:
            v.pop()
        elif op == "add":
            v.append(v[-1] if v else 0.0)
        elif op == "scale":
            f = src.choice((-1.0, 1e-9, 1e9, 0.0))
            v = [x * f if isinstance(x, int | float) and not isinstance(x, bool) else x for x in v]
        elif op == "zero":
            v = [0.0 if isinstance(x, int | float) else x for x in v]
        elif op == "swap" and len(v) > 1:
            v[0], v[-1] = v[-1], v[0]
        return v
    if isinstance(like, dict):
        v = dict(like)
        if v and src.chance(0.5):
            k = src.choice(list(v))
            v[k] = near_value(src, v[k]) if not isinstance(v[k], dict | list) else hostile_value(src)
        else:
            v[src.choice(("bogus", "x", "theta_z", "fx", "x_m", "i_m1_A"))] = hostile_value(src)
        return v
    return hostile_value(src)


def near_miss_key(src: Source, key: str) -> str:
    op = src.choice(("drop", "double", "case", "unit", "space", "unicode", "long", "empty", "control"))
    if op == "drop" and len(key) > 1:
        i = src.integer(0, len(key) - 1)
        return key[:i] + key[i + 1 :]
    if op == "double":
        return key + key[-1:]
    if op == "case":
        return key.upper()
    if op == "unit":
        for a, b in (
            ("_mm", "_m"),
            ("_m", "_mm"),
            ("_deg", "_rad"),
            ("_s", "_ms"),
            ("_kg", "_g"),
            ("_N", "_kN"),
        ):
            if key.endswith(a):
                return key[: -len(a)] + b
        return key + "_m"
    if op == "space":
        return key + " "
    if op == "unicode":
        return key + "µ"
    if op == "long":
        return key * 200
    if op == "empty":
        return ""
    return key + "\x1b"


# ---------------------------------------------------------------------------- mutations
def _numeric_leaf_paths(doc):
    return [
        p
        for p in paths_of(doc)
        if isinstance(_get(doc, p), int | float | list)
        and not isinstance(_get(doc, p), bool)
        and not _is_table_array(_get(doc, p))
    ]


def m_replace(src, doc):
    """A value becomes a hostile one (or a table becomes a value)."""
    paths = paths_of(doc)
    if not paths:
        return
    p = _pick(src, paths)
    par, k = _parent(doc, p)
    par[k] = hostile_value(src, like=par[k])


def m_near(src, doc):
    """A plausible slip on a number: scaled, negated, zeroed, one vector entry changed."""
    paths = _numeric_leaf_paths(doc)
    if not paths:
        return
    p = _pick(src, paths)
    par, k = _parent(doc, p)
    par[k] = near_value(src, par[k])


def m_delete(src, doc):
    paths = paths_of(doc)
    if paths:
        p = _pick(src, paths)
        par, k = _parent(doc, p)
        del par[k]


def _table_paths_with_elements(doc) -> list[tuple]:
    """Paths of every table: the top (``()``), sub-tables and each ``[[array]]`` element."""
    out = [()]
    for p in paths_of(doc):
        v = _get(doc, p)
        if isinstance(v, dict):
            out.append(p)
        elif _is_table_array(v):
            out += [(*p, i) for i in range(len(v))]
    return out


def m_unknown_key(src, doc):
    tables = _table_paths_with_elements(doc)
    t = _get(doc, _pick(src, tables, tables=True))
    if t and src.chance(0.6):
        key = near_miss_key(src, src.choice(list(t)))
    else:
        key = src.choice(("bogus", "mass", "Mass_kg", "x" * 300, "\u00e9", "a.b", "\x07", "", "_"))
    t[key] = hostile_value(src)


def m_rename(src, doc):
    tables = [p for p in _table_paths_with_elements(doc) if _get(doc, p)]
    t = _get(doc, _pick(src, tables, tables=True))
    if t:
        k = src.choice(list(t))
        t[near_miss_key(src, k)] = t.pop(k)


def m_type_swap(src, doc):
    """A table becomes an array of tables or a value, an array of tables a single table."""
    paths = [p for p in paths_of(doc) if isinstance(_get(doc, p), dict) or _is_table_array(_get(doc, p))]
    if not paths:
        return
    p = _pick(src, paths)
    par, k = _parent(doc, p)
    v = par[k]
    if isinstance(v, dict):
        par[k] = src.choice(([v, v], [v], [], "table", 1.0, [1.0, 2.0]))
    else:
        par[k] = src.choice((v[0], {}, [], "tables", [v[0], 1.0]))


def m_move(src, doc):
    """A key lands in another table (a [body] key under [environment], ...)."""
    paths = [p for p in paths_of(doc) if not isinstance(_get(doc, p), dict)]
    tables = _table_paths_with_elements(doc)
    if not paths:
        return
    p = _pick(src, paths)
    dest = _get(doc, src.choice([t for t in tables if t[: len(p)] != p]))
    par, k = _parent(doc, p)
    dest[k] = par.pop(k)


def m_copy_table(src, doc):
    """A table of another shipped design replaces (or is added to) this one's."""
    other = src.choice(BASES).doc
    tops = [k for k in other if isinstance(other[k], dict | list)]
    if tops:
        k = src.choice(tops)
        doc[k] = copy.deepcopy(other[k])


def m_add_table(src, doc):
    """An optional table that the base lacks, with plausible or hostile keys."""
    name, keys = src.choice(OPTIONAL_TABLES)
    t = doc
    for step in name[:-1]:
        t = t.setdefault(step, {}) if isinstance(t.get(step, {}), dict) else {}
    body = {}
    for key, like in keys:
        if src.chance(0.7):
            body[key] = (
                like if src.chance(0.5) else near_value(src, like) if src.chance(0.6) else hostile_value(src)
            )
    if isinstance(t, dict):
        t[name[-1]] = body


OPTIONAL_TABLES = (
    (("sensors",), (("outputs", ["x", "y", "z"]),)),
    (
        ("environment",),
        (
            ("gravity_m_s2", [0.0, 0.0, -9.81]),
            ("translational_damping_N_s_m", 0.01),
            ("rotational_damping_N_m_s_rad", 1e-6),
            ("external_force_N", [0.0, 0.0, 0.01]),
            ("external_torque_N_m", [0.0, 0.0, 1e-5]),
        ),
    ),
    (
        ("initial",),
        (
            ("position_m", [0.0, 0.0, 0.011]),
            ("quaternion_xyzw", [0.0, 0.0, 0.0, 1.0]),
            ("velocity_m_s", [0.0, 0.0, 0.01]),
            ("angular_rate_rad_s", [0.0, 0.1, 0.0]),
        ),
    ),
    (("actuators",), (("force_limit_N", [0.05, 0.05, 0.05]), ("torque_limit_N_m", [2e-4, 2e-4, 0.0]))),
    (("control",), (("sample_time_s", 0.001),)),
    (
        ("control", "mpc"),
        (
            ("horizon", 20),
            ("solver", "daqp"),
            ("min_gap_mm", 2.0),
            ("max_iterations", 100),
            ("corridor_half_angle_deg", 20.0),
            ("corridor_axis", [0.0, 0.0, 1.0]),
        ),
    ),
    (("control", "nmpc"), (("horizon", 10), ("solver", "ipopt"), ("integrator_steps", 2), ("jit", False))),
    (("control", "lqi"), (("outputs", ["x", "z"]), ("bryson_integral_max", {"x_m_s": 1e-5}))),
    (("control", "reference"), (("offset_mm", [0.0, 0.0, 0.05]), ("rotation_deg", [0.0, 0.0, 1.0]))),
    (
        ("control", "maneuver"),
        (("controller", "lqr"), ("initial_offset_mm", [0.0, 0.0, 1.0]), ("duration_s", 1.0)),
    ),
    (("control", "weights"), (("state", {"x": 1e6}), ("input", {"fx": 400.0}), ("drop_states", ["theta_z"]))),
    (
        ("requirements",),
        (
            ("duration_s", 1.0),
            ("settling_time_s", 0.5),
            ("min_gap_mm", 1.0),
            ("delay_samples", 1),
            ("min_pass_rate_pct", 90.0),
        ),
    ),
    (("requirements", "maneuver"), (("settling_time_s", 1.0), ("max_overshoot_pct", 10.0))),
    (
        ("uncertainty",),
        (
            ("runs", 10),
            ("seed", 3),
            ("mass_pct", 2.0),
            ("distribution", "normal"),
            ("initial_offset_mm", [0.01, 0.01, 0.01]),
        ),
    ),
)


def m_geometry(src, doc):
    """Coincident or duplicated magnets, inverted or zero normals, a plane moved past the
    magnets, field cooling on or behind a surface, many magnets or planes."""
    mags, scs = doc.get("magnets"), doc.get("superconductors")
    ok_m = _is_table_array(mags)
    ok_s = _is_table_array(scs)
    op = src.choice(
        (
            "coincide",
            "duplicate",
            "invert",
            "zero_normal",
            "plane_past",
            "fc_on_surface",
            "many_magnets",
            "many_planes",
            "tilt",
            "far",
        )
    )
    if op == "coincide" and ok_m and len(mags) > 1:
        mags[-1]["position_m"] = copy.deepcopy(mags[0].get("position_m"))
    elif op == "duplicate" and ok_m:
        m = copy.deepcopy(src.choice(mags))
        if src.chance(0.5) and "name" in m:
            m["name"] = f"{m['name']}_copy"
        mags.append(m)
    elif op == "invert" and ok_s:
        s = src.choice(scs)
        if isinstance(s.get("normal"), list):
            s["normal"] = [-x if isinstance(x, int | float) else x for x in s["normal"]]
    elif op == "zero_normal" and ok_s:
        src.choice(scs)["normal"] = [0.0, 0.0, 0.0]
    elif op == "plane_past" and ok_s:
        s = src.choice(scs)
        s["point_m"] = [0.0, 0.0, src.choice((0.0099, 0.01, 0.0100001, 0.02, 1.0, -1e-7))]
    elif op == "fc_on_surface":
        fc = doc.setdefault("field_cooling", {})
        if isinstance(fc, dict):
            fc["position_m"] = [0.0, 0.0, src.choice((0.0, 1e-9, 1e-7, 1e-6, -0.01, 1e3))]
    elif op == "many_magnets" and ok_m:
        n = src.choice((5, 12, 33, 40))
        base = mags[0]
        doc["magnets"] = [dict(base, name=f"m{i}", position_m=[0.001 * i, 0.0, 0.0]) for i in range(n)]
    elif op == "many_planes" and ok_s:
        n = src.choice((3, 8, 9, 20))
        doc["superconductors"] = [
            dict(scs[0], name=f"s{i}", point_m=[0.0, 0.0, -0.001 * i]) for i in range(n)
        ]
    elif op == "tilt" and ok_s:
        s = src.choice(scs)
        s["normal"] = [src.unit() - 0.5, src.unit() - 0.5, src.choice((1.0, 1e-3, 1e-12, 0.0))]
    elif op == "far" and ok_m:
        src.choice(mags)["position_m"] = [0.0, 0.0, src.choice((-0.02, 1.0, 1e3, 1e4, 1e9))]


def m_name(src, doc):
    key = src.choice(("name", "description"))
    target = doc
    if src.chance(0.4) and _is_table_array(doc.get("magnets")):
        target = src.choice(doc["magnets"])
        key = "name"
    target[key] = src.choice(HOSTILE_STRINGS)


DICT_MUTATIONS = (
    (6, m_replace),
    (8, m_near),
    (2, m_delete),
    (2, m_unknown_key),
    (1, m_rename),
    (1, m_type_swap),
    (1, m_move),
    (1, m_copy_table),
    (3, m_add_table),
    (4, m_geometry),
    (1, m_name),
)


# text mutations: what no parsed document can express
def t_truncate(src, text):
    return text[: src.integer(0, len(text))]


def t_duplicate_line(src, text):
    lines = text.splitlines()
    i = src.integer(0, max(0, len(lines) - 1))
    return "\n".join(lines[: i + 1] + lines[i:] if lines else ["x = 1", "x = 1"])


def t_duplicate_table(src, text):
    headers = [ln for ln in text.splitlines() if ln.startswith("[") and not ln.startswith("[[")]
    return text + "\n" + (src.choice(headers) if headers else "[body]") + "\nmass_kg = 1.0\n"


def t_deep(src, text):
    depth = src.choice((9, 30, 100, 300, 600, 1000, 3000))
    if src.chance(0.5):
        value = "[" * depth + "1" + "]" * depth
    else:
        value = "{a = " * depth + "1" + "}" * depth
    return f"deep = {value}\n" + text


def t_raw_chars(src, text):
    i = src.integer(0, len(text))
    ch = src.choice(("\x00", "\x1b", "\x07", "\ufffe", "\r", "\ufeff", "\u2028", "é", "\t", "\\", '"', "'"))
    return text[:i] + ch + text[i:]


def t_token(src, text):
    """A number token becomes a hostile literal tomllib accepts or refuses."""
    import re

    nums = list(re.finditer(r"(?<=[=\[, ])-?\d[\d.eE+-]*", text))
    if not nums:
        return text
    m = src.choice(nums)
    tok = src.choice(
        (
            "nan",
            "-nan",
            "inf",
            "+inf",
            "1e400",
            "-1e400",
            "0x7fffffffffffffff",
            "1_000",
            "9" * 30,
            "1" + "0" * 400,
            "0.0",
            "-0.0",
            "1e-400",
            "5e-324",
            "1979-05-27",
            "true",
            '"1"',
        )
    )
    return text[: m.start()] + tok + text[m.end() :]


def t_line_endings(src, text):
    return src.choice(("\ufeff" + text, text.replace("\n", "\r\n"), text.replace("\n", "\r")))


TEXT_MUTATIONS = (
    (1, t_truncate),
    (2, t_duplicate_line),
    (1, t_duplicate_table),
    (1, t_deep),
    (1, t_raw_chars),
    (3, t_token),
    (0.5, t_line_endings),
)


def generate(src: Source) -> tuple[str, str]:
    """One hostile design text and a short description of how it was made."""
    base = src.choice(BASES)
    _CURRENT["base"] = base.name
    if src.chance(0.85):
        doc = copy.deepcopy(base.doc)
        names = []
        for _ in range(src.weighted([(5, 1), (3, 2), (1, 3), (1, 4)])):
            mut = src.weighted(DICT_MUTATIONS)
            names.append(mut.__name__)
            mut(src, doc)
        text = dump_toml(doc)
        how = f"{base.name}: " + ", ".join(names)
        if src.chance(0.1):
            mut = src.weighted(TEXT_MUTATIONS)
            text = mut(src, text)
            how += f", {mut.__name__}"
        return text, how
    mut = src.weighted(TEXT_MUTATIONS)
    return mut(src, base.text), f"{base.name}: {mut.__name__}"


# ---------------------------------------------------------------------------- the oracle
class _Timeout(BaseException):
    """Raised by the alarm when a case runs past the deadline."""


@contextlib.contextmanager
def time_limit(seconds: float):
    """Raise :class:`_Timeout` in the main thread after ``seconds`` (SIGALRM, POSIX)."""
    if not hasattr(signal, "setitimer"):  # pragma: no cover - not POSIX
        yield
        return

    def fire(signum, frame):
        raise _Timeout()

    old = signal.signal(signal.SIGALRM, fire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def warm_up() -> None:
    """Import what the cases reach, outside any time limit: every base design through the
    oracle (one of them deep) and the command line's parser. The first case to linearize
    imports python-control; under load that took past the deadline, the alarm struck inside
    the import, and every later case met a half-initialized ``control`` module (make fuzz,
    seed 20: 1 039 false "uncaught"). The deadline is for a case, not for the imports."""
    from fpcontrol.cli import build_parser

    build_parser()  # imports every command module
    for i, base in enumerate(BASES):
        check_case(base.text, deadline_s=1e6, deep=i == 0)


@dataclass
class Outcome:
    """What one case did: its class and, for a defect, what went wrong."""

    kind: str
    detail: str = ""
    seconds: float = 0.0

    @property
    def ok(self) -> bool:
        return self.kind not in DEFECTS


def _message_problem(e: BaseException, *, named: bool) -> str | None:
    msg = str(e)
    if "\n" in msg:
        return f"multi-line message: {msg[:200]!r}"
    if len(msg) >= MESSAGE_LIMIT:
        return f"message of {len(msg)} characters: {msg[:200]!r}"
    if named and not msg.startswith(WHERE):
        return f"message does not name the file: {msg[:200]!r}"
    if not msg.strip():
        return "empty message"
    return None


@functools.cache
def _schema_validator():
    import jsonschema

    from fpcontrol.design.schema import shipped_schema

    return jsonschema.Draft202012Validator(shipped_schema())


def _repr_problem(obj) -> str | None:
    """Why ``obj``'s notebook display is unfit, or None: the ``repr`` must be one printable
    line of at most ``MAX_REPR_CHARS``, the HTML table one escaped ``<table>``."""
    from fpcontrol._checks import unprintable
    from fpcontrol._display import MAX_REPR_CHARS

    text = repr(obj)
    if len(text) > MAX_REPR_CHARS or "\n" in text or any(unprintable(ch) for ch in text):
        return f"repr of {type(obj).__name__}: {text[:200]!r}"
    html = getattr(obj, "_repr_html_", lambda: "<table></table>")()
    if not html.startswith("<table") or html.count("<table") != 1 or html.count("<script") \
            or any(unprintable(ch) for ch in html):
        return f"HTML of {type(obj).__name__}: {html[:200]!r}"
    return None


def _finite(*arrays) -> bool:
    return all(np.all(np.isfinite(np.asarray(a, dtype=complex))) for a in arrays)


def check_case(text: str, *, deadline_s: float = DEADLINE_S, deep: bool = False) -> Outcome:
    """Load ``text``; when it loads, find the equilibrium (the relative one, both bodies at
    rest, for a free target) and linearize (continuous and discrete) and write the plant as
    strict JSON; with ``deep``, also synthesize the LQR,
    LQI and linear MPC controllers. Classify what happened."""
    from fpcontrol._json import dumps
    from fpcontrol.design import loads_design
    from fpcontrol.errors import DesignError, FPControlError
    from fpcontrol.plant.equilibrium import find_equilibrium
    from fpcontrol.plant.linearization import linearize

    t0 = time.perf_counter()
    stage = "load"
    try:
        with time_limit(deadline_s), warnings.catch_warnings():
            warnings.simplefilter("error", RuntimeWarning)  # an overflow warning is a silent inf
            try:
                design = loads_design(text, where=WHERE)
            except DesignError as e:
                bad = _message_problem(e, named=True)
                return Outcome(BAD_MESSAGE if bad else REFUSED, bad or str(e), time.perf_counter() - t0)
            stage = "schema"
            errors = list(_schema_validator().iter_errors(tomllib.loads(text)))
            if errors:
                e = errors[0]
                where = "/".join(map(str, e.absolute_path))
                return Outcome(SCHEMA_LIE, f"{where}: {e.message[:200]}", time.perf_counter() - t0)
            stage = "model"
            x0 = design.initial_state
            if design.free_target:  # 26 states: the chaser's and the target's, inertial
                wrench = design.model.wrench(x0)
            else:
                wrench = design.interface.wrench(x0[:3], x0[6:10])
            if not _finite(x0, *wrench):
                return Outcome(NONFINITE, "initial state or wrench", time.perf_counter() - t0)
            try:
                stage = "equilibrium"
                extra = []
                if design.free_target:  # the relative equilibrium, both bodies at rest
                    from fpcontrol.plant.twobody import find_two_body_equilibrium

                    t = design.target.initial_state
                    eq2 = find_two_body_equilibrium(design.model, target_pose=(t[0:3], t[6:10]))
                    eq = eq2.relative
                    extra = [eq2.state, eq2.target_state]
                    stage = "linearize"
                    plant = linearize(design, equilibrium=eq2)
                else:
                    eq = find_equilibrium(design.interface)
                    stage = "linearize"
                    plant = linearize(design, equilibrium=eq)
                stage = "json"
                dumps(plant.to_dict())
                stage = "repr"
                for obj in (design, plant):
                    bad = _repr_problem(obj)
                    if bad:
                        return Outcome(BAD_MESSAGE, bad, time.perf_counter() - t0)
                if deep:
                    from fpcontrol.controllers.synthesis import synthesize

                    stage = "synthesis"
                    cs = synthesize(design, mpc=True, nmpc=False)
                    gains = [getattr(c, "K", 0.0) for c in cs.controllers.values()]
                    if not _finite(*gains):
                        return Outcome(NONFINITE, "a controller gain", time.perf_counter() - t0)
                    from fpcontrol import plot
                    from fpcontrol.plant import modal_analysis

                    stage = "plot"  # the report's figures, built on what a script holds
                    plot.configuration(design)
                    plot.modes(modal_analysis(plant))
            except FPControlError as e:
                bad = _message_problem(e, named=False)
                return Outcome(
                    BAD_MESSAGE if bad else REFUSED_LATER, bad or f"{stage}: {e}", time.perf_counter() - t0
                )
            arrays = extra + [
                eq.position,
                eq.quaternion,
                eq.stiffness,
                plant.A,
                plant.B,
                plant.C,
                plant.D,
                plant.eigenvalues,
            ]
            if plant.discrete is not None:
                arrays += [plant.discrete.A, plant.discrete.B]
            if not _finite(*arrays):
                return Outcome(NONFINITE, "equilibrium or linear model", time.perf_counter() - t0)
            return Outcome(LOADED, "", time.perf_counter() - t0)
    except _Timeout:
        return Outcome(TIMEOUT, f"{stage} ran past {deadline_s:g} s", time.perf_counter() - t0)
    except Exception as e:  # noqa: BLE001 - anything else (RecursionError, MemoryError...) is a defect
        return Outcome(UNCAUGHT, f"{stage}: {type(e).__name__}: {str(e)[:200]}", time.perf_counter() - t0)


# ---------------------------------------------------------------------------- command lines
class Reached(BaseException):
    """Raised by the stand-ins of the expensive stages: the command line got through every
    up-front check with these arguments (which the stand-in has just checked)."""


COMMANDS = ("simulate", "linearize", "modes", "design", "report", "verify", "check", "sweep", "init",
            "completion", "schema", "export", "basin", "robust")
NUMBERS = (
    "0",
    "-1",
    "1",
    "0.001",
    "2",
    "1e-300",
    "1e-9",
    "1e-6",
    "3600",
    "3601",
    "1e7",
    "1e308",
    "inf",
    "-inf",
    "nan",
    "1" + "0" * 400,
    "100000000",
    "100000001",
    "1e9",
    "abc",
    "",
    "0x10",
    "1_0",
)
OPTIONS = {
    "simulate": (
        ("--duration", 1),
        ("--sample-time", 1),
        ("--initial-offset", 3),
        ("--initial-rotation", 3),
        ("--out", "path"),
        ("--allow-large", 0),
    ),
    "linearize": (
        ("--json", 0),
        ("--method", ("closed_form", "casadi", "finite_difference", "x")),
        ("--convention", ("physical", "zhu2018", "bogus")),
        ("--frame", ("relative", "absolute", "inertial", "")),
    ),
    "modes": (
        ("--json", 0),
        ("--convention", ("physical", "zhu2018", "")),
        ("--frame", ("relative", "absolute", "x")),
    ),
    "design": (("--out", "path"), ("--riccati", ("auto", "scipy", "slycot", "x")), ("--no-mpc", 0)),
    "report": (("--out", "path"), ("--runs", 1), ("--seed", 1), ("--html-only", 0), ("--strict-layout", 0)),
    "verify": (
        ("--runs", 1),
        ("--seed", 1),
        ("--json", 0),
        ("--junit", "path"),
        ("--no-maneuver", 0),
        ("--allow-empty", 0),
    ),
    "check": (
        ("--runs", 1),
        ("--seed", 1),
        ("--junit", "path"),
        ("--no-monte-carlo", 0),
        ("--allow-empty", 0),
        ("--exported", "path"),
        ("--c-precision", ("double", "float", "half", "")),
    ),
    "sweep": (
        ("--param", "param"),
        ("--param", "param"),
        ("--runs", 1),
        ("--seed", 1),
        ("--out", "path"),
    ),
    "init": (("--list", 0),),
    "completion": (),
    "schema": (("--fresh", 0),),
    "export": (
        ("--out", "path"),
        ("--c", "path"),
        ("--controller", ("lqr", "dlqr", "lqi", "dlqi", "mpc", "nmpc", "nope", "", "../x")),
        ("--daqp-source", "path"),
        ("--no-build", 0),
    ),
    "basin": (
        ("--controller", ("dlqr", "lqr", "passive", "nope", "")),
        ("--out", "path"),
        ("--certificate-runs", 1),
        ("--certificate-duration", 1),
    ),
    "robust": (
        ("--controller", ("dlqr", "lqi", "nope", "")),
        ("--samples", 1),
        ("--refine", 1),
        ("--seed", 1),
        ("--out", "path"),
        ("--json", 0),
    ),
}
for _cmd in COMMANDS:  # the stage log's switches, on every command (mutually exclusive)
    OPTIONS[_cmd] = OPTIONS[_cmd] + (("-q", 0), ("--quiet", 0), ("-v", 0), ("--verbose", 0))
#: Options a command needs (argparse refuses the command line without them).
REQUIRED = {
    "simulate": (("--duration", 1), ("--out", "path")),
    "sweep": (("--param", "param"),),
}
#: The campaign options of verify, check, report and sweep (issue 15); the addresses are
#: ones that answer or fail at once (no address that would wait for a network timeout).
CAMPAIGN_OPTIONS = (
    ("--scheduler", ("in-process", "local", "tcp://127.0.0.1:1", "tcp://", "tcp://127.0.0.1:99999",
                     "bogus", "")),
    ("--workers", 1),
    ("--store", "path"),
    ("--fresh", 0),
    ("--chunk", 1),
)
for _cmd in ("verify", "check", "report", "sweep", "basin", "robust"):
    OPTIONS[_cmd] = OPTIONS[_cmd] + CAMPAIGN_OPTIONS
#: --param KEY=START:STOP:N of a sweep: valid, out of range, malformed, unknown keys.
SWEEP_PARAMS = (
    "body.mass_kg=0.5:2:3",
    "magnets[0].moment_Am2=0.6:1.0:2",
    "field_cooling.position_m[2]=0.005:0.02:2",
    "body.mass_kg=0:1:2",
    "body.mass_kg=-1:1:2",
    "body.mass_kg=nan:1:2",
    "body.mass_kg=1:inf:2",
    "body.mass_kg=1e308:1e309:2",
    "body.mass_kg=1:2:0",
    "body.mass_kg=1:2:-1",
    "body.mass_kg=1:2:1e9",
    "body.mass_kg=1:2:100001",
    "body.mass_kg=1:2:" + "9" * 400,
    "body.mass_kg=1:2",
    "body.mass_kg",
    "body=1:2:2",
    "magnets[99].moment_Am2=1:2:2",
    "magnets[-1].moment_Am2=1:2:2",
    "magnets[x].moment_Am2=1:2:2",
    "magnets[0].position_m[7]=0:1:2",
    "name=1:2:2",
    "nope.key=1:2:2",
    "=::",
    "",
    "body.mass_kg=1:2:2\x1b[31m",
    "a" * 400 + "=1:2:2",
)


def generate_argv(src: Source, workdir: Path) -> list[str]:
    """A hostile command line; paths point into ``workdir``."""
    cmd = src.choice(COMMANDS)

    def path():
        return src.choice(
            (
                str(workdir / "out.x"),
                str(workdir / "adir"),
                str(workdir / "afile" / "x"),
                str(workdir / "new" / "deep" / "f.x"),
                str(workdir / "esc\x1b.x"),
                "",
                "-",
                str(workdir / ("n" * 300)),
            )
        )

    argv = [cmd]
    if cmd == "init":
        argv += [src.choice(("zhu2018_table1", "nope", "../x", "")) for _ in range(src.integer(0, 2))]
    elif cmd == "completion":
        argv += [src.choice(("bash", "zsh", "fish", "powershell", "cmd", ""))][: src.integer(0, 1)]
    elif cmd == "schema":
        argv += [str(BASE_FILES[0])][: src.weighted([(9, 0), (1, 1)])]  # takes none
    else:
        designs = [str(p) for p in BASE_FILES] + [
            str(workdir / "hostile.toml"),
            str(workdir / "missing.toml"),
            str(workdir / "adir"),
            "",
        ]
        argv += [src.choice(designs) for _ in range(src.weighted([(1, 0), (8, 1), (1, 2)]))]

    def option(name, kind):
        argv.append(name)
        if kind == "path":
            argv.append(path())
        elif kind == "param":
            argv.append(src.choice(SWEEP_PARAMS))
        elif isinstance(kind, tuple):
            argv.append(src.choice(kind))
        else:
            argv.extend(src.choice(NUMBERS) for _ in range(kind))

    for name, kind in REQUIRED.get(cmd, ()):  # mostly given, so that the rest gets checked
        if src.chance(0.85):
            option(name, kind)
    for _ in range(src.integer(0, 4)):
        opts = OPTIONS[cmd]
        if not opts or src.chance(0.05):
            argv.append(src.choice(("--bogus", "-x", "--runs", "--", "--help" if src.chance(0.1) else "-v")))
            continue
        option(*src.choice(opts))
    return argv


@contextlib.contextmanager
def stand_ins():
    """Replace the expensive stages the command line reaches with checks of their inputs
    that raise :class:`Reached`: the fuzz looks at what gets through, not at a computation."""
    import fpcontrol.commands.design as design_cmd
    import fpcontrol.commands.simulate as simulate_cmd
    import fpcontrol.controllers.synthesis as synthesis_mod
    import fpcontrol.report as report_pkg
    import fpcontrol.verify.basin as basin_mod
    from fpcontrol._limits import MAX_CSV_ROWS, MAX_DURATION_S, MAX_RUNS, MAX_SEED
    from fpcontrol.verify import gate
    from fpcontrol.verify import sweep as sweep_mod

    def sim(interface, x0, duration, *, sample_time, **k):
        assert np.all(np.isfinite(x0)) and 0 < duration <= MAX_DURATION_S, (x0, duration)
        assert 1e-6 <= sample_time <= 10.0, sample_time
        raise Reached("simulate")

    def counts(runs=None, seed=None, **k):
        assert runs is None or 0 <= runs <= MAX_RUNS, runs
        assert seed is None or 0 <= seed <= MAX_SEED, seed
        raise Reached("verify")

    def collect(design, *, runs, seed, **k):
        assert 1 <= runs <= MAX_RUNS and (seed is None or 0 <= seed <= MAX_SEED), (runs, seed)
        raise Reached("report")

    def synth(design, **k):
        raise Reached("design")

    def sweep(camp, opts=None):
        from fpcontrol.verify.sweep import MAX_POINTS

        assert 1 <= camp.size <= MAX_POINTS, camp.size
        raise Reached("sweep")

    saved = [
        (simulate_cmd, "simulate", simulate_cmd.simulate),
        (gate, "verify_design", gate.verify_design),
        (gate, "check_designs", gate.check_designs),
        (report_pkg, "collect_report", report_pkg.collect_report),
        (design_cmd, "synthesize", design_cmd.synthesize),
        (synthesis_mod, "synthesize", synthesis_mod.synthesize),  # export's
        (sweep_mod, "run_campaign", sweep_mod.run_campaign),
        (basin_mod, "run_basin_atlas", basin_mod.run_basin_atlas),
    ]
    simulate_cmd.simulate = sim
    gate.verify_design = lambda design, **k: counts(**k)
    gate.check_designs = lambda designs, **k: counts(**k)
    report_pkg.collect_report = collect
    design_cmd.synthesize = synth
    synthesis_mod.synthesize = synth
    sweep_mod.run_campaign = sweep

    def atlas(*a, **k):
        raise Reached("basin")

    basin_mod.run_basin_atlas = atlas
    _ = MAX_CSV_ROWS
    try:
        yield
    finally:
        for mod, name, value in saved:
            setattr(mod, name, value)


#: A line of the stage log the command line prints on stderr when it is no terminal
#: (:mod:`fpcontrol._progress`): ``2026-12-22T03:44:02Z fpcontrol: synthesize 0.4 s``. Only
#: this exact form is progress, not part of an error; an error line starts with
#: ``fpcontrol <command>: error:``.
LOG_LINE = re.compile(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ fpcontrol: \S")


def split_stderr(text: str) -> tuple[list[str], list[str]]:
    """The non-blank lines of stderr as (stage log lines, the others)."""
    lines = [ln for ln in text.splitlines() if ln.strip()]
    log = [ln for ln in lines if LOG_LINE.match(ln)]
    return log, [ln for ln in lines if not LOG_LINE.match(ln)]


def check_argv(argv: list[str], workdir: Path, *, deadline_s: float = DEADLINE_S) -> Outcome:
    """Run ``fpcontrol`` on ``argv`` (inside :func:`stand_ins`): it must return an exit code,
    say what was wrong in one line (argparse's usage message aside), print no traceback and
    leave no staging debris in ``workdir``. Stage log lines (:data:`LOG_LINE`) may come
    before the error line; each is one printable line under 300 characters, and with
    ``-q``/``--quiet`` there is none.

    The command runs in ``workdir/cwd`` (made by :func:`prepare_workdir`), so what it writes to
    a relative path (``init``'s DIR, ``../x``, a default ``reports/``) stays inside
    ``workdir``; a new entry in the caller's working directory is a defect (:data:`ESCAPED`).
    """
    import io
    import os

    from fpcontrol._checks import unprintable
    from fpcontrol.cli import main

    err, out = io.StringIO(), io.StringIO()
    here = Path.cwd()
    before = set(os.listdir(here))
    t0 = time.perf_counter()
    try:
        with (
            contextlib.chdir(workdir / "cwd"),
            time_limit(deadline_s),
            contextlib.redirect_stderr(err),
            contextlib.redirect_stdout(out),
            warnings.catch_warnings(),
        ):
            warnings.simplefilter("error", RuntimeWarning)
            code = main(argv)
    except Reached:
        code = None
    except SystemExit as e:  # argcomplete or a command calling sys.exit
        return Outcome(UNCAUGHT, f"SystemExit({e.code}) escaped main", time.perf_counter() - t0)
    except _Timeout:
        return Outcome(TIMEOUT, f"ran past {deadline_s:g} s", time.perf_counter() - t0)
    except Exception as e:  # noqa: BLE001
        return Outcome(UNCAUGHT, f"{type(e).__name__}: {str(e)[:200]}", time.perf_counter() - t0)
    dt = time.perf_counter() - t0
    new = sorted(set(os.listdir(here)) - before)
    if new:
        return Outcome(ESCAPED, f"created {new} in {here}", dt)
    log, lines = split_stderr(err.getvalue())
    debris = [
        p.name
        for p in workdir.rglob("*")
        if ".tmp-" in p.name or ".old-" in p.name or p.name.endswith(".part")
    ]
    if debris:
        return Outcome(BAD_MESSAGE, f"staging debris left: {debris}", dt)
    if code is None:
        return Outcome(LOADED, "reached the computation", dt)
    if code not in (0, 1, 2, 3):
        return Outcome(UNCAUGHT, f"exit code {code}", dt)
    if "Traceback" in err.getvalue():
        return Outcome(UNCAUGHT, "traceback on stderr", dt)
    if log and ({"-q", "--quiet"} & set(argv[1:])):
        return Outcome(BAD_MESSAGE, f"stage log despite --quiet: {log[:2]!r}", dt)
    for ln in log:
        if len(ln) >= MESSAGE_LIMIT + 30 or any(unprintable(ch) for ch in ln):  # + the timestamp
            return Outcome(BAD_MESSAGE, f"stage log line: {ln[:200]!r}", dt)
    if code == 2 and lines and lines[0].startswith("usage:"):
        return Outcome(REFUSED, lines[-1], dt)  # argparse: usage, then one error line
    if code != 0 and code != 1:
        if len(lines) != 1 or len(lines[0]) >= MESSAGE_LIMIT + 40:  # + "fpcontrol <command>: error: "
            return Outcome(BAD_MESSAGE, f"stderr: {lines[:3]!r}", dt)
        return Outcome(REFUSED, lines[0], dt)
    return Outcome(LOADED, f"exit {code}", dt)


def prepare_workdir(workdir: Path) -> None:
    """The files the command lines point at: a directory, a file where a directory would be
    needed, a hostile design."""
    (workdir / "adir").mkdir(exist_ok=True)
    (workdir / "cwd").mkdir(exist_ok=True)
    (workdir / "afile").write_text("a file")
    (workdir / "hostile.toml").write_text(generate(RandomSource(1))[0], encoding="utf-8")


# ---------------------------------------------------------------------------- make fuzz
def run(
    cases: int,
    seed: int,
    *,
    cli_cases: int = 0,
    deep_every: int = 0,
    report_every: int = 10_000,
    out=sys.stdout,
) -> Counter:
    """Generate and check ``cases`` designs (and ``cli_cases`` command lines); print counts.

    Case ``i`` draws from ``random.Random(f"{seed}:{i}")``: any case can be replayed alone
    (``--replay I``). Every ``deep_every``-th case (0: none) also synthesizes its
    controllers when it loads.
    """
    import tempfile

    warm_up()
    counts: Counter = Counter()
    examples: dict = {}
    slowest = (0.0, -1)
    t0 = time.perf_counter()
    for i in range(cases):
        text, how = generate(RandomSource(f"{seed}:{i}"))
        o = check_case(text, deep=bool(deep_every) and i % deep_every == 0)
        counts[o.kind] += 1
        slowest = max(slowest, (o.seconds, i))
        if not o.ok and len(examples.setdefault(o.kind, [])) < 5:
            examples[o.kind].append((i, how, o.detail))
        if report_every and (i + 1) % report_every == 0:
            print(
                f"  {i + 1} cases, {time.perf_counter() - t0:.0f} s: {_summary(counts)}", file=out, flush=True
            )
    design_s = time.perf_counter() - t0
    cli_counts: Counter = Counter()
    if cli_cases:
        with tempfile.TemporaryDirectory() as tmp, stand_ins():
            work = Path(tmp)
            prepare_workdir(work)
            for i in range(cli_cases):
                argv = generate_argv(RandomSource(f"{seed}:cli:{i}"), work)
                o = check_argv(argv, work)
                cli_counts[o.kind] += 1
                if not o.ok and len(examples.setdefault(f"cli {o.kind}", [])) < 5:
                    examples[f"cli {o.kind}"].append((i, repr(argv), o.detail))
    total_s = time.perf_counter() - t0
    print(
        f"fuzz: {cases} generated designs, seed {seed}, {design_s:.0f} s "
        f"({1e3 * design_s / max(cases, 1):.1f} ms per case; slowest case {slowest[1]}: {slowest[0]:.2f} s)",
        file=out,
    )
    for k in CLASSES:
        print(f"  {k:32s} {counts.get(k, 0):8d}", file=out)
    if cli_cases:
        print(f"fuzz: {cli_cases} command lines, seed {seed}, {total_s - design_s:.0f} s", file=out)
        for k in CLASSES:
            label = {LOADED: "got through (or exit 0/1)", REFUSED: "refused (one line, exit 2)"}.get(k, k)
            print(f"  {label:32s} {cli_counts.get(k, 0):8d}", file=out)
    for kind, items in examples.items():
        print(f"first cases of class {kind!r}:", file=out)
        for i, how, detail in items:  # shortened: a case may carry a 100 000-entry array
            print(f"  case {i} ({_clip(how)}): {_clip(detail)}", file=out)
    counts.update({f"cli {k}": v for k, v in cli_counts.items()})
    return counts


def _clip(text: str, limit: int = 300) -> str:
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _summary(counts: Counter) -> str:
    return ", ".join(f"{k} {counts[k]}" for k in CLASSES if counts.get(k))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description="Fuzz fpcontrol's design loader and command line.")
    p.add_argument("--cases", type=int, default=100_000, help="generated designs (default 100000)")
    p.add_argument("--cli", type=int, default=2000, help="generated command lines (default 2000)")
    p.add_argument("--seed", type=int, default=20, help="seed (default 20)")
    p.add_argument(
        "--deep-every",
        type=int,
        default=20,
        metavar="N",
        help="every N-th design that loads also synthesizes its controllers (default 20, 0: none)",
    )
    p.add_argument(
        "--replay",
        type=int,
        default=None,
        metavar="I",
        help="print case I of the seed and its outcome instead",
    )
    args = p.parse_args(argv)
    if args.replay is not None:
        text, how = generate(RandomSource(f"{args.seed}:{args.replay}"))
        print(f"# case {args.replay} of seed {args.seed}: {how}")
        print(text if len(text) < 20_000 else text[:20_000] + "\n# ... truncated")
        print(f"# outcome: {check_case(text, deep=True)}")
        return 0
    counts = run(args.cases, args.seed, cli_cases=args.cli, deep_every=args.deep_every)
    bad = sum(v for k, v in counts.items() if any(k.endswith(d) for d in DEFECTS))
    print(f"fuzz: {'FAIL' if bad else 'OK'}: {bad} defect(s)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
