"""Compile an exported C library with the system C compiler and call it through ctypes.

:func:`compile_library` builds ``libfpcontrol.so`` from a library directory written by
:func:`~fpcontrol.controllers.export.ccode.write_c_library` (the same flags as its Makefile,
without needing ``make``); :class:`CController` loads it and presents the step interface of
every fpcontrol controller (``reset()``, ``step(x, reference) -> StepResult``), so the
closed-loop verification flies the C code exactly as it flies the Python controller.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import ExportError, SystemDependencyError
from ..base import StepResult
from ..status import SolveStatus

__all__ = ["find_compiler", "compile_library", "CController", "StackUsage", "stack_usage"]

_STATUS = list(SolveStatus)


def find_compiler(cc: str | None = None) -> str:
    """The C compiler: ``cc``, else ``$CC``, else the first of ``cc``, ``gcc``, ``clang`` on PATH.

    Parameters
    ----------
    cc : str, optional
        Compiler command or path.

    Raises
    ------
    SystemDependencyError
        None found (the message names the package to install).
    """
    candidates = [cc] if cc else ([os.environ["CC"]] if os.environ.get("CC") else ["cc", "gcc", "clang"])
    for c in candidates:
        path = shutil.which(c.split()[0]) if c else None
        if path:
            return path
    raise SystemDependencyError(
        f"no C compiler found ({', '.join(candidates)} not on PATH): install one, e.g. "
        "`apt-get install gcc` (Debian/Ubuntu), `dnf install gcc` (Fedora) or Xcode's command line "
        "tools (macOS), or set CC")


def _sources(lib_dir: Path):
    own = [lib_dir / "fpcontrol_common.c", lib_dir / "fpcontrol_step.c"]
    if (lib_dir / "fpcontrol_casadi.c").is_file():
        own.append(lib_dir / "fpcontrol_casadi.c")
    solver = sorted((lib_dir / "daqp" / "src").glob("*.c")) if (lib_dir / "daqp").is_dir() else []
    return own, solver


def compile_library(lib_dir, *, single: bool = False, cc: str | None = None, opt: str = "-O2",
                    casadi_opt: str = "-O1", extra_flags=(), build_dir=None, timing: bool = False,
                    object_cache=None) -> Path:
    """Compile ``lib_dir`` into a shared library and return its path.

    Parameters
    ----------
    lib_dir : str or Path
        A controller's library directory (``fpcontrol.h``, ``fpcontrol_step.c``, ...).
    single : bool, keyword-only
        Single precision (``-DFPCONTROL_FLOAT=float``).
    cc : str, optional, keyword-only
        Compiler (:func:`find_compiler`).
    opt : str, keyword-only
        Optimization flag of fpcontrol's C and DAQP.
    casadi_opt : str, keyword-only
        Optimization flag of the CasADi-generated NMPC functions: ``-O1`` by default, as in
        the Makefile (the CubeSat design's 12 MB of generated C take minutes at ``-O2``).
    extra_flags : sequence of str, keyword-only
        More compiler flags (``-fstack-usage``, ``-fcallgraph-info=su``).
    build_dir : str or Path, optional, keyword-only
        Where objects and the library go; ``lib_dir/build-double`` (or ``-float``) by
        default.
    timing : bool, keyword-only
        Build with ``-DFPCONTROL_TIMING`` (each step's wall time in
        ``fpcontrol_last_step_ns()``).
    object_cache : str or Path, optional, keyword-only
        A directory where the solver's (DAQP's) objects are kept by the hash of their
        source and flags, so that libraries of several controllers compile it once.

    Raises
    ------
    SystemDependencyError
        No C compiler.
    ExportError
        The directory is not a library, or compilation failed (the compiler's first lines).
    """
    lib_dir = Path(lib_dir).resolve()
    if not (lib_dir / "fpcontrol.h").is_file():
        raise ExportError(f"{lib_dir}: not an exported fpcontrol C library (no fpcontrol.h)")
    compiler = find_compiler(cc)
    tag = ("float" if single else "double") + ("-timing" if timing else "") + \
        ("" if casadi_opt == "-O1" else f"-casadi{casadi_opt.lstrip('-')}")
    out = Path(build_dir) if build_dir is not None else lib_dir / f"build-{tag}"
    out.mkdir(parents=True, exist_ok=True)
    flags = ["-std=c99", "-fPIC", opt, f"-I{lib_dir}", "-include", "fpcontrol_precision.h", *extra_flags]
    if (lib_dir / "daqp").is_dir():
        flags.append(f"-I{lib_dir / 'daqp' / 'include'}")
    if single:
        flags.append("-DFPCONTROL_FLOAT=float")
    if timing:
        flags.append("-DFPCONTROL_TIMING")
    own, solver = _sources(lib_dir)
    lib = out / "libfpcontrol.so"
    stamp = out / "flags.txt"
    key = "\n".join([compiler, *flags, casadi_opt])
    newest = max(p.stat().st_mtime for p in [*own, *solver, *lib_dir.glob("*.h")])
    if lib.is_file() and stamp.is_file() and stamp.read_text() == key and lib.stat().st_mtime >= newest:
        return lib  # built from these sources with these flags already
    objects = []
    for src in own + solver:
        obj = out / (src.stem + ".o")
        extra = ["-include", "fpcontrol_alloc.h", "-w"] if src in solver else (
            ["-w", casadi_opt] if src.name == "fpcontrol_casadi.c" else ["-Wall"])
        cached = None
        if object_cache is not None and src in solver:
            headers = b"".join(f.read_bytes() for f in sorted((lib_dir / "daqp" / "include").glob("*.h")))
            key_flags = [f for f in [compiler, *flags, *extra] if not f.startswith("-I")]
            h = hashlib.sha256(src.read_bytes() + headers + (lib_dir / "fpcontrol_alloc.h").read_bytes()
                               + (lib_dir / "fpcontrol_precision.h").read_bytes()
                               + " ".join(key_flags).encode()).hexdigest()[:24]
            cached = Path(object_cache) / f"{src.stem}-{h}.o"
            if cached.is_file():
                shutil.copy2(cached, obj)
                for ext in (".su", ".ci"):  # -fstack-usage / -fcallgraph-info output goes along
                    if cached.with_suffix(ext).is_file():
                        shutil.copy2(cached.with_suffix(ext), obj.with_suffix(ext))
                objects.append(obj)
                continue
        _run([compiler, *flags, *extra, "-c", str(src), "-o", str(obj)], cwd=out, what=src.name)
        if cached is not None:
            cached.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(obj, cached)
            for ext in (".su", ".ci"):
                if obj.with_suffix(ext).is_file():
                    shutil.copy2(obj.with_suffix(ext), cached.with_suffix(ext))
        objects.append(obj)
    _run([compiler, "-shared", "-o", str(lib), *map(str, objects), "-lm"], cwd=out, what="link")
    stamp.write_text(key)
    return lib


def _run(cmd, *, cwd, what):
    try:
        r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, check=False)
    except OSError as e:
        raise SystemDependencyError(f"cannot run the C compiler {cmd[0]}: {e.strerror}") from None
    if r.returncode != 0:
        first = "; ".join((r.stderr or r.stdout).strip().splitlines()[:4])
        raise ExportError(f"compiling {what} failed: {first}")


class _Info(ctypes.Structure):
    _fields_ = [("fallback", ctypes.c_int), ("iterations", ctypes.c_int), ("solver_flag", ctypes.c_int),
                ("saturated", ctypes.c_int), ("cold_start", ctypes.c_int)]


class CController:
    """An exported C controller loaded through ctypes, with fpcontrol's step interface.

    Parameters
    ----------
    library : str or Path
        ``libfpcontrol.so`` (from :func:`compile_library` or the library's Makefile).
    entry : dict
        The controller's entry of the export manifest (``name``, ``kind``, ``n_x``,
        ``n_u``, ``sample_time_s``, ``inputs``).
    library_sha256 : str, optional
        The SHA-256 the library's file must have (an unpickled controller passes the one
        it was loaded with); a differing file is refused.

    Notes
    -----
    One library holds one controller instance (its state is static): two
    ``CController`` objects on the same file share it. :func:`compile_library` builds
    each precision into its own file. A pickled ``CController`` is its library's path and
    manifest entry: unpickled (a campaign worker on the same file system) it loads the
    library again, freshly reset, and refuses a file whose content changed since.
    """

    def __init__(self, library, entry: dict, *, library_sha256: str | None = None):
        self.library = Path(library)
        self.entry = dict(entry)
        # a private copy: dlopen caches by path, and two builds of one file must not alias
        self.library_sha256 = hashlib.sha256(self.library.read_bytes()).hexdigest()
        if library_sha256 is not None and library_sha256 != self.library_sha256:
            raise ExportError(f"C controller {entry['name']}: {self.library} changed since it was "
                              f"loaded (sha256 {self.library_sha256[:12]}, expected {library_sha256[:12]})")
        digest = self.library_sha256[:16]
        self._copy = self.library.with_name(f".{self.library.stem}-{digest}.so")
        if not self._copy.exists():
            shutil.copy2(self.library, self._copy)
        self._lib = ctypes.CDLL(str(self._copy))
        self.name = entry["name"]
        self.kind = entry["kind"]
        self.sample_time = float(entry["sample_time_s"])
        self.inputs = tuple(entry.get("inputs", ()))
        self.n_x, self.n_u = int(entry["n_x"]), int(entry["n_u"])
        self.accepts_full_state = self.kind == "nmpc"
        self._eq_pos = np.asarray(entry.get("equilibrium_position_m", np.zeros(3)), dtype=float)
        self._eq_q = np.asarray(entry.get("equilibrium_quaternion_xyzw", [0.0, 0.0, 0.0, 1.0]), dtype=float)
        d = ctypes.POINTER(ctypes.c_double)
        self._step = self._lib.fpcontrol_step
        self._step.argtypes = [d, d, d, ctypes.POINTER(ctypes.c_int)]
        self._step.restype = ctypes.c_int
        self._lib.fpcontrol_reset.restype = None
        self._lib.fpcontrol_last_info.argtypes = [ctypes.POINTER(_Info)]
        self._lib.fpcontrol_last_step_ns.restype = ctypes.c_long
        self._lib.fpcontrol_arena_peak.restype = ctypes.c_long
        self._lib.fpcontrol_arena_size.restype = ctypes.c_long
        self.precision_bytes = int(self._lib.fpcontrol_sizeof_real())
        self._x = np.zeros(self.n_x)
        self._r = np.zeros(12)
        self._u = np.zeros(self.n_u)
        self._st = ctypes.c_int(0)
        self._info = _Info()
        self._px = self._x.ctypes.data_as(d)
        self._pr = self._r.ctypes.data_as(d)
        self._pu = self._u.ctypes.data_as(d)
        self.reset()

    def __getstate__(self):
        return {"library": str(self.library), "entry": self.entry, "library_sha256": self.library_sha256,
                "name": self.name}

    def __setstate__(self, state):
        self.__init__(state["library"], state["entry"], library_sha256=state["library_sha256"])
        self.name = state["name"]

    def reset(self) -> None:
        """``fpcontrol_reset()``: integrators, warm starts and plans forgotten."""
        self._lib.fpcontrol_reset()

    @property
    def last_step_ns(self) -> int:
        """Wall time of the last step measured inside the library, ns (-1 unless built with
        ``timing=True``)."""
        return int(self._lib.fpcontrol_last_step_ns())

    @property
    def arena_peak_bytes(self) -> int:
        """Peak use of the solver's static arena so far, bytes."""
        return int(self._lib.fpcontrol_arena_peak())

    @property
    def arena_bytes(self) -> int:
        """Size of the solver's static arena, bytes."""
        return int(self._lib.fpcontrol_arena_size())

    def step(self, x, reference=None) -> StepResult:
        """``fpcontrol_step``: input for the state ``x`` and commanded deviation ``reference``.

        Parameters
        ----------
        x : (n_x,) array
            The deviation (LQR, MPC) or the full 13-state (NMPC; a 12-element deviation
            from the equilibrium is also accepted), SI.
        reference : (12,) array, optional
            Commanded deviation; None for the equilibrium.

        Raises
        ------
        ExportError
            A wrong size, or the library refused the input (its return code).
        """
        t0 = time.perf_counter()
        xv = np.asarray(x, dtype=float).reshape(-1)
        if self.kind == "nmpc" and xv.size == 12:  # a deviation: the state it stands for
            from ...plant.rotations import compose_rotation_vector

            self._x[:] = np.r_[self._eq_pos + xv[0:3], xv[3:6],
                               compose_rotation_vector(self._eq_q, xv[6:9]), xv[9:12]]
        elif xv.size != self.n_x:
            raise ExportError(f"C controller {self.name}: x has {xv.size} entries, it takes {self.n_x}")
        else:
            self._x[:] = xv
        if reference is None:
            pr = None
        else:
            rv = np.asarray(reference, dtype=float).reshape(-1)
            if rv.size != 12:
                raise ExportError(f"C controller {self.name}: reference has {rv.size} entries, it takes 12")
            self._r[:] = rv
            pr = self._pr
        rc = self._step(self._px, pr, self._pu, ctypes.byref(self._st))
        if rc < 0:
            what = {-1: "a non-finite or zero-norm state or reference",
                    -2: "a moving or unholdable reference",
                    -3: "a solver flag that fpcontrol does not map"}.get(rc, f"code {rc}")
            raise ExportError(f"C controller {self.name}: fpcontrol_step refused the step ({what})")
        self._lib.fpcontrol_last_info(ctypes.byref(self._info))
        status = _STATUS[self._st.value]
        info = {"solver_flag": self._info.solver_flag, "saturated": bool(self._info.saturated),
                "cold_start": bool(self._info.cold_start), "library": str(self.library)}
        return StepResult(u=self._u.copy(), status=status, fallback=bool(self._info.fallback),
                          iterations=int(self._info.iterations), solve_time=time.perf_counter() - t0,
                          message=f"C {self.kind}: {status.value}", info=info)

    def __repr__(self) -> str:
        prec = "float" if self.precision_bytes == 4 else "double"
        return f"CController({self.name!r}, {self.kind}, {prec}, {self.library})"


@dataclass(frozen=True)
class StackUsage:
    """Stack use of ``fpcontrol_step`` from ``-fstack-usage``/``-fcallgraph-info=su`` (GCC).

    Parameters
    ----------
    worst_path_bytes : int
        The largest sum of static frames along any call chain from ``fpcontrol_step``.
    step_frame_bytes : int
        ``fpcontrol_step``'s own frame (with ``fpcontrol_step_law`` inlined or not).
    dynamic : bool
        Some frame on a path is dynamic or bounded (a VLA or ``alloca``): then the figure
        is a lower bound.
    path : tuple of str
        The functions of the worst chain.
    """

    worst_path_bytes: int
    step_frame_bytes: int
    dynamic: bool
    path: tuple


def stack_usage(build_dir) -> StackUsage:
    """Worst stack use of ``fpcontrol_step`` from the ``.ci`` call-graph files of a build
    made with ``extra_flags=("-fstack-usage", "-fcallgraph-info=su")``.

    Parameters
    ----------
    build_dir : str or Path
        The build directory of :func:`compile_library`.
    """
    import re

    frames: dict[str, int] = {}
    dyn: dict[str, bool] = {}
    edges: dict[str, set] = {}
    node = re.compile(r'node:\s*\{\s*title:\s*"([^"]+)"\s*label:\s*"([^"]*)"')
    edge = re.compile(r'edge:\s*\{\s*sourcename:\s*"([^"]+)"\s*targetname:\s*"([^"]+)"')
    for ci in Path(build_dir).glob("*.ci"):
        text = ci.read_text(errors="replace")
        for title, label in node.findall(text):
            name = title.split(":")[-1]
            m = re.search(r"(\d+) bytes \((\w+)", label.replace("\\n", "\n"))
            if m:
                frames[name] = max(frames.get(name, 0), int(m.group(1)))
                dyn[name] = dyn.get(name, False) or m.group(2) != "static"
        for src, dst in edge.findall(text):
            edges.setdefault(src.split(":")[-1], set()).add(dst.split(":")[-1])

    memo: dict[str, tuple[int, tuple, bool]] = {}

    def worst(f, seen=()):
        if f in memo:
            return memo[f]
        if f in seen:  # recursion: not bounded statically
            return 0, (f + " (recursive)",), True
        best = (0, (), False)
        for g in edges.get(f, ()):
            cand = worst(g, seen + (f,))
            if cand[0] > best[0]:
                best = cand
        out = (frames.get(f, 0) + best[0], (f,) + best[1], dyn.get(f, False) or best[2])
        memo[f] = out
        return out

    total, path, dynamic = worst("fpcontrol_step")
    return StackUsage(worst_path_bytes=total, step_frame_bytes=frames.get("fpcontrol_step", 0),
                      dynamic=dynamic, path=path)
