"""CasADi Functions compiled to C once per content, cached on disk, loaded in milliseconds.

The NMPC's stage linearization (and any other CasADi Function a controller evaluates every
sample) is generated to C by CasADi's code generator, compiled to a shared library with the
system C compiler and loaded back with ``casadi.external``. The library is kept under
``fpcontrol._cache.cache_dir("casadi")`` with a file name that is the SHA-256 of the
generated source, the compiler, its flags and the CasADi and fpcontrol versions: the same
design in a later run (or another Dask worker) loads it instead of compiling again (seconds
for Table I, a minute for the cubesat at ``-O1``), and any change of the model produces a
different source and a new entry.

Without a cache (``FPCONTROL_CACHE_DIR=off``) the library is built in a temporary folder
for this process only. Without a working compiler :func:`compile_function` raises
:class:`JITError`; callers keep the interpreted Function and say so.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from .. import _cache

__all__ = ["JITError", "Compiled", "compile_function", "c_compiler", "DEFAULT_FLAGS"]

#: Optimization flags of the generated C (``-O1``: CasADi's own JIT default; the code is
#: straight-line arithmetic where -O2/-O3 gain little and cost minutes on big models).
DEFAULT_FLAGS = ("-O1",)


class JITError(RuntimeError):
    """The C compiler is missing or failed (the message says which and why)."""


@dataclass(frozen=True)
class Compiled:
    """A compiled CasADi Function and where it came from.

    Attributes
    ----------
    function : casadi.Function
        The external (compiled) Function, same inputs and outputs as the original.
    library : Path
        The shared library it was loaded from.
    cached : bool
        Loaded from the cache (no compilation in this process).
    compile_s : float
        Wall time of the compilation (0 when cached), s.
    """

    function: object
    library: Path
    cached: bool
    compile_s: float


def c_compiler(name: str | None = None) -> str | None:
    """Path of the C compiler ``name`` (default ``$CC``, else ``gcc``, else ``cc``), or None.

    Parameters
    ----------
    name : str, optional
        Compiler executable to look for.
    """
    for cand in ([name] if name else [os.environ.get("CC") or "", "gcc", "cc"]):
        if cand:
            path = shutil.which(cand)
            if path:
                return path
    return None


def compile_function(fun, *, compiler: str | None = None, flags=DEFAULT_FLAGS) -> Compiled:
    """``fun`` generated to C, compiled (or found in the cache) and loaded.

    Parameters
    ----------
    fun : casadi.Function
        An SX or MX Function without free variables.
    compiler : str, optional
        C compiler executable (see :func:`c_compiler`).
    flags : sequence of str
        Compiler flags besides ``-shared -fPIC``.

    Returns
    -------
    Compiled

    Raises
    ------
    JITError
        No such compiler, or it failed (its first lines of error output are in the message).
    """
    import casadi as ca

    from .. import __version__

    cc = c_compiler(compiler)
    if cc is None:
        raise JITError(f"no C compiler {compiler or '(gcc, cc or $CC)'} on PATH")
    name = fun.name()
    gen = ca.CodeGenerator(f"{name}.c", {"with_header": False, "with_mem": False})
    gen.add(fun)
    source = gen.dump()
    key = _cache.content_key(source, os.path.basename(cc), " ".join(flags), ca.__version__, __version__)
    folder = _cache.cache_dir("casadi")
    tmp_dir = None
    if folder is None:
        tmp_dir = tempfile.mkdtemp(prefix="fpcontrol-jit-")
        folder = Path(tmp_dir)
    lib = folder / f"{name}-{key[:24]}.so"
    cached = lib.exists()
    t0 = time.perf_counter()
    if not cached:
        _build(cc, flags, source, lib)
    try:
        ext = ca.external(name, str(lib))
    except Exception as e:  # noqa: BLE001 - a corrupt or foreign library: rebuild once
        if not cached:
            raise JITError(f"could not load the compiled {name}: {e}") from e
        _build(cc, flags, source, lib)
        cached = False
        ext = ca.external(name, str(lib))
    return Compiled(ext, lib, cached, 0.0 if cached else time.perf_counter() - t0)


def _build(cc: str, flags, source: str, lib: Path) -> None:
    """Compile ``source`` into ``lib`` (through a temporary name, then an atomic rename)."""
    with tempfile.TemporaryDirectory(prefix="fpcontrol-cc-") as d:
        src = Path(d) / "fun.c"
        src.write_text(source)
        out = Path(d) / "fun.so"
        cmd = [cc, *flags, "-shared", "-fPIC", str(src), "-o", str(out), "-lm"]
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, check=False)
        except OSError as e:
            raise JITError(f"C compiler {cc} could not run: {e}") from e
        if r.returncode != 0 or not out.exists():
            msg = " ".join((r.stderr or r.stdout or "").strip().splitlines()[:3])
            raise JITError(f"C compiler {cc} failed (exit {r.returncode}): {msg}"[:400])
        _cache.atomic_write_bytes(lib, out.read_bytes())


class CFunction:
    """A compiled CasADi Function called through ctypes on preallocated numpy arrays.

    ``casadi.external`` returns DM matrices, whose conversion to numpy costs more than the
    evaluation itself for the NMPC's stage Jacobians (about 0.2 ms per 13×260 output). This
    calls the generated C entry point ``int name(const double** arg, double** res,
    casadi_int* iw, double* w, int mem)`` directly: inputs and outputs are numpy arrays
    bound once (:meth:`bind`) and refilled in place, so a call allocates nothing.

    Parameters
    ----------
    compiled : Compiled
        From :func:`compile_function`; every input and output must be dense.

    Raises
    ------
    JITError
        A sparse input or output, or a library without the entry points.
    """

    def __init__(self, compiled: Compiled):
        import ctypes

        fun = compiled.function
        name = fun.name()
        for i in range(fun.n_in()):
            if not fun.sparsity_in(i).is_dense():
                raise JITError(f"{name}: input {i} is sparse; CFunction needs dense arrays")
        for i in range(fun.n_out()):
            if not fun.sparsity_out(i).is_dense():
                raise JITError(f"{name}: output {i} is sparse; CFunction needs dense arrays")
        try:
            lib = ctypes.CDLL(str(compiled.library))
            entry = getattr(lib, name)
            work = getattr(lib, f"{name}_work")
        except (OSError, AttributeError) as e:
            raise JITError(f"{compiled.library} has no entry point {name}: {e}") from e
        cint = ctypes.c_longlong  # casadi_int of the generated code
        sz = [cint(0) for _ in range(4)]
        work.argtypes = [ctypes.POINTER(cint)] * 4
        work.restype = ctypes.c_int
        work(*[ctypes.byref(s) for s in sz])
        self._lib = lib
        self._entry = entry
        entry.restype = ctypes.c_int
        entry.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int]
        import numpy as np

        self._arg = (ctypes.c_void_p * max(1, sz[0].value))()
        self._res = (ctypes.c_void_p * max(1, sz[1].value))()
        self._iw = np.zeros(max(1, sz[2].value), dtype=np.int64)
        self._w = np.zeros(max(1, sz[3].value), dtype=float)
        self.nnz_in = tuple(int(fun.nnz_in(i)) for i in range(fun.n_in()))
        self.nnz_out = tuple(int(fun.nnz_out(i)) for i in range(fun.n_out()))
        self.name = name
        self._keep: tuple = ()
        self._args = (ctypes.addressof(self._arg), ctypes.addressof(self._res), self._iw.ctypes.data,
                      self._w.ctypes.data, 0)

    def bind(self, inputs, outputs) -> None:
        """Bind contiguous float64 arrays (column-major data of each matrix) to the inputs
        and outputs; later calls read and write them in place.

        Parameters
        ----------
        inputs, outputs : sequences of numpy arrays
            One per input and output, each with exactly that many elements.

        Raises
        ------
        JITError
            A wrong count, size, dtype or layout.
        """
        import numpy as np

        if len(inputs) != len(self.nnz_in) or len(outputs) != len(self.nnz_out):
            raise JITError(f"{self.name}: bind needs {len(self.nnz_in)} inputs and "
                           f"{len(self.nnz_out)} outputs")
        for what, arrs, sizes, table in (("input", inputs, self.nnz_in, self._arg),
                                         ("output", outputs, self.nnz_out, self._res)):
            for i, (a, n) in enumerate(zip(arrs, sizes, strict=True)):
                if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous
                        and a.size == n):
                    raise JITError(f"{self.name}: {what} {i} must be a contiguous float64 array of {n}")
                table[i] = a.ctypes.data
        self._keep = (tuple(inputs), tuple(outputs))

    def call_rows(self, inputs, outputs) -> None:
        """Evaluate once per row of a batch: row ``i`` of every input array to row ``i`` of
        every output array (a serial map without generating one library per batch size).

        The arrays are left bound (their last rows): call :meth:`bind` again before a plain
        call.

        Parameters
        ----------
        inputs, outputs : sequences of numpy arrays
            ``(n, ...)`` contiguous float64 arrays, one per input and output, each row with
            exactly that many elements (column-major data of the matrix).

        Raises
        ------
        JITError
            A wrong count, size, dtype or layout, or the generated code's error flag.
        """
        import numpy as np

        if len(inputs) != len(self.nnz_in) or len(outputs) != len(self.nnz_out):
            raise JITError(f"{self.name}: call_rows needs {len(self.nnz_in)} inputs and "
                           f"{len(self.nnz_out)} outputs")
        n = None
        ptrs = []
        for what, arrs, sizes in (("input", inputs, self.nnz_in), ("output", outputs, self.nnz_out)):
            for i, (a, size) in enumerate(zip(arrs, sizes, strict=True)):
                if n is None and isinstance(a, np.ndarray) and a.ndim:
                    n = a.shape[0]
                if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.flags.c_contiguous
                        and a.ndim >= 1 and a.shape[0] == n and a[:1].size == min(n, 1) * size):
                    raise JITError(f"{self.name}: {what} {i} must be a contiguous float64 array of "
                                   f"{n} rows of {size}")
                ptrs.append((a.ctypes.data, a.strides[0]))
        self._keep = (tuple(inputs), tuple(outputs))
        n_in = len(self.nnz_in)
        self.run_rows(n or 0, ptrs[:n_in], ptrs[n_in:])

    def run_rows(self, n: int, inputs, outputs) -> None:
        """The row loop of :meth:`call_rows` on arrays already checked: ``inputs`` and
        ``outputs`` are ``(address, row stride)`` pairs of arrays the caller keeps alive
        (for a caller that binds its arrays once and calls per sample).

        Raises
        ------
        JITError
            The generated code's error flag.
        """
        arg, res, entry, args = self._arg, self._res, self._entry, self._args
        for r in range(n):
            for j, (p, st) in enumerate(inputs):
                arg[j] = p + r * st
            for j, (p, st) in enumerate(outputs):
                res[j] = p + r * st
            if entry(*args):
                raise JITError(f"{self.name} returned an error")

    def __call__(self) -> None:
        """Evaluate with the bound arrays.

        Raises
        ------
        JITError
            The generated code returned an error flag.
        """
        if self._entry(*self._args):
            raise JITError(f"{self.name} returned an error")
