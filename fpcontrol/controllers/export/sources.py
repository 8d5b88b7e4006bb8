"""Where the exported C libraries get the QP solver's own C sources.

The linear MPC and the NMPC compile DAQP in. Its C sources are not in the binary wheel
(the installed package is the compiled extension only) but they are in its source
distribution, ``daqp-<version>.tar.gz``, which fpcontrol copies into each exported
library (``<controller>/daqp/``) at export time. fpcontrol commits none of it. The sdist
must be the version installed here, so that the C solver is the one the Python controller
ran.

Looked up, in order: the ``daqp_source`` argument (``--daqp-source``), the environment
variable ``FPCONTROL_DAQP_SOURCE`` (an sdist or an unpacked source tree), then
``<sys.prefix>/share/fpcontrol/sources/`` (where ``make sources`` of an fpcontrol checkout
puts it) and ``$XDG_CACHE_HOME/fpcontrol/sources/`` (``~/.cache`` by default). Missing
sources are an environment error (:class:`~fpcontrol.errors.SystemDependencyError`, exit
code 3) that says how to fetch them.
"""

from __future__ import annotations

import os
import sys
import tarfile
from importlib import metadata
from pathlib import Path

from ...errors import SystemDependencyError

__all__ = ["daqp_version", "daqp_search_paths", "find_daqp_sources", "copy_daqp_sources"]

#: The C files of DAQP that the exported libraries compile (``csrc/src``, ``csrc/include``).
_C_DIRS = ("src", "include")


def daqp_version() -> str:
    """Version of the installed DAQP package (the one the Python controllers use)."""
    try:
        return metadata.version("daqp")
    except metadata.PackageNotFoundError:  # pragma: no cover - a runtime dependency
        raise SystemDependencyError("the Python package daqp is not installed: pip install daqp") from None


def _cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "fpcontrol" / "sources"


def daqp_search_paths() -> list[Path]:
    """The directories searched for ``daqp-<version>.tar.gz``, in order."""
    return [Path(sys.prefix) / "share" / "fpcontrol" / "sources", _cache_dir()]


def _fetch_hint(version: str) -> str:
    return (f"pip download daqp=={version} --no-binary daqp --no-deps -d {_cache_dir()} "
            "(or `make sources` in an fpcontrol checkout)")


def find_daqp_sources(daqp_source=None) -> Path:
    """The DAQP sdist (``.tar.gz``) or unpacked source tree to copy into an export.

    Parameters
    ----------
    daqp_source : str or Path, optional
        An sdist or a source tree (a directory holding ``csrc/src`` or ``src`` and
        ``include``); overrides the search.

    Raises
    ------
    SystemDependencyError
        Nothing found (the message says where it looked and how to fetch the sdist), or a
        given path that is neither an sdist nor a DAQP source tree.
    """
    version = daqp_version()
    given = daqp_source or os.environ.get("FPCONTROL_DAQP_SOURCE")
    if given:
        path = Path(given)
        if path.is_file() and path.name.endswith((".tar.gz", ".tgz")):
            return path
        if path.is_dir() and _tree_root(path) is not None:
            return path
        raise SystemDependencyError(
            f"DAQP sources {path}: not a daqp sdist (.tar.gz) nor a source tree with csrc/src and "
            f"csrc/include; get the daqp {version} sdist with {_fetch_hint(version)}")
    name = f"daqp-{version}.tar.gz"
    for d in daqp_search_paths():
        if (d / name).is_file():
            return d / name
    where = ", ".join(str(d) for d in daqp_search_paths())
    raise SystemDependencyError(
        f"DAQP's C sources are needed to export an MPC or NMPC to C, and the daqp {version} sdist "
        f"({name}) is not in {where}: fetch it with {_fetch_hint(version)}, or give --daqp-source")


def _tree_root(path: Path) -> Path | None:
    for root in (path / "csrc", path):
        if all((root / d).is_dir() for d in _C_DIRS) and (root / "include" / "daqp.h").is_file():
            return root
    return None


def copy_daqp_sources(dest, daqp_source=None) -> Path:
    """Copy DAQP's ``src/*.c``, ``include/*.h`` and licence into ``dest`` (created).

    Parameters
    ----------
    dest : str or Path
        Directory that receives ``src/``, ``include/`` and ``LICENSE``.
    daqp_source : str or Path, optional
        As :func:`find_daqp_sources`.

    Returns
    -------
    Path
        The sdist or tree copied from.

    Raises
    ------
    SystemDependencyError
        As :func:`find_daqp_sources`, or an sdist without DAQP's C sources.
    """
    src = find_daqp_sources(daqp_source)
    dest = Path(dest)
    for d in _C_DIRS:
        (dest / d).mkdir(parents=True, exist_ok=True)
    copied = 0
    if src.is_file():
        with tarfile.open(src, "r:gz") as tar:
            for member in tar.getmembers():
                parts = Path(member.name).parts
                if not member.isfile() or len(parts) < 3:
                    continue
                if parts[-1] == "LICENSE" and len(parts) == 2:
                    continue
                if len(parts) == 4 and parts[1] == "csrc" and parts[2] in _C_DIRS \
                        and parts[3].endswith((".c", ".h")):
                    data = tar.extractfile(member).read()
                    (dest / parts[2] / parts[3]).write_bytes(data)
                    copied += 1
            lic = [m for m in tar.getmembers() if Path(m.name).parts[1:] == ("LICENSE",)]
            if lic:
                (dest / "LICENSE").write_bytes(tar.extractfile(lic[0]).read())
    else:
        root = _tree_root(src)
        for d in _C_DIRS:
            for f in sorted((root / d).iterdir()):
                if f.suffix in (".c", ".h"):
                    (dest / d / f.name).write_bytes(f.read_bytes())
                    copied += 1
        for lic in (root / "LICENSE", root.parent / "LICENSE"):
            if lic.is_file():
                (dest / "LICENSE").write_bytes(lic.read_bytes())
                break
    if not (dest / "include" / "daqp.h").is_file() or copied < 10:
        raise SystemDependencyError(f"{src}: holds no DAQP C sources (csrc/src, csrc/include)")
    return src

