"""Writing groups of output files so that a reader sees all of them or none of them.

Used by the controller export and the design report: files are built in a private sibling
directory and published only when every one exists. A failure at any point leaves the
target as it was (an older report or export stays intact) and removes the staging
directory.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from .errors import FPControlError

__all__ = ["staged_directory"]


@contextmanager
def staged_directory(target, names: Sequence[str], error: type[FPControlError]) -> Iterator[Path]:
    """Yield a staging directory; on normal exit publish ``names`` from it into ``target``.

    Parameters
    ----------
    target : str or Path
        Directory that receives the files; created when missing.
    names : sequence of str
        The files the caller writes into the staging directory; all must exist at exit.
    error : FPControlError subclass
        Raised (one line) when the target cannot be created or written.

    Notes
    -----
    A new target appears with one rename. An existing target receives each file by an
    atomic replace, and only after all of them have been written.
    """
    target = Path(target)
    if target.exists() and not target.is_dir():
        raise error(f"{target}: exists and is not a directory")
    parent = target.parent if str(target.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=parent))
    except OSError as e:
        raise error(f"{parent}: cannot create the output directory ({e.strerror})") from None
    try:
        yield tmp
        missing = [n for n in names if not (tmp / n).is_file()]
        if missing:  # pragma: no cover - a caller bug, not user input
            raise error(f"{target}: internal error, {', '.join(missing)} not written")
        if not target.exists():
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes it private; outputs are not
            os.replace(tmp, target)
        else:
            for name in names:
                os.replace(tmp / name, target / name)
    except OSError as e:
        raise error(f"{target}: cannot write ({e.strerror or e})") from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
