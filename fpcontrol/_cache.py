"""The on-disk cache of compiled code: where it lives and how an entry is keyed.

Compiled artefacts (the NMPC's CasADi-generated C, compiled once per design; numba's
machine code of the batched closed-loop kernel) cost seconds to build and milliseconds to
load, so they are kept between runs under one directory:

* ``$FPCONTROL_CACHE_DIR`` when set (an empty value or ``off`` disables the cache: every
  process compiles again),
* else ``$XDG_CACHE_HOME/fpcontrol``,
* else ``~/.cache/fpcontrol``.

Every entry sits in a folder named by the package version, and its file name is the
SHA-256 of everything its content depends on (the generated source, the compiler and its
flags, the versions of the code generator), so a changed design, a new compiler flag or a
new release never loads a stale binary; old entries are simply never read again. Writes go
to a temporary name first and are renamed into place, so concurrent processes (Dask
workers) never see a half-written file.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

__all__ = ["cache_root", "cache_dir", "content_key", "atomic_write_bytes", "CACHE_ENV"]

#: Environment variable overriding the cache location (``off`` or empty: no cache).
CACHE_ENV = "FPCONTROL_CACHE_DIR"


def _version() -> str:
    from . import __version__

    return str(__version__)


def cache_root() -> Path | None:
    """The cache's root directory, or None when ``$FPCONTROL_CACHE_DIR`` disables it."""
    env = os.environ.get(CACHE_ENV)
    if env is not None:
        if env.strip() in ("", "off", "0", "none"):
            return None
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "fpcontrol"


def cache_dir(kind: str) -> Path | None:
    """``<root>/<package version>/<kind>``, created on first use; None without a cache or
    where it cannot be created (read-only home): the caller then compiles in memory.

    Parameters
    ----------
    kind : str
        Sub-folder per kind of artefact (``"nmpc"``, ``"numba"``).
    """
    root = cache_root()
    if root is None:
        return None
    path = root / _version() / kind
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    return path


def content_key(*parts) -> str:
    """SHA-256 (hex) of the parts (str or bytes), each length-prefixed so that no two
    different sequences collide by concatenation.

    Parameters
    ----------
    *parts : str or bytes
        Everything the cached artefact depends on.
    """
    h = hashlib.sha256()
    for p in parts:
        b = p if isinstance(p, bytes) else str(p).encode("utf-8")
        h.update(len(b).to_bytes(8, "little"))
        h.update(b)
    return h.hexdigest()


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder and a rename.

    Parameters
    ----------
    path : Path
        Destination.
    data : bytes
        Content.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
