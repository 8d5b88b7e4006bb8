"""Writing outputs so that a reader sees a whole result or the previous one, never a part.

Two writers share one staging convention:

* :func:`staged_directory` (the design report, the controller export): the files are built
  in a private sibling directory ``.<target>.tmp-<pid>-<token>`` and published as **one
  unit**: a new target appears by one rename, an existing one is exchanged with the staging
  directory by one atomic ``renameat2(RENAME_EXCHANGE)`` (Linux), so ``report.html`` and
  ``report.pdf`` always come from the same run. Where the exchange is not available the
  old target is first renamed aside (``.<target>.old-<pid>-<token>``) and the next writer
  puts it back if a kill struck between the two renames.
* :func:`atomic_file` (a CSV, a JUnit file): written to ``.<name>.tmp-<pid>-<token>`` beside
  the target, then renamed over it.

A failure at any point leaves the target as it was and removes the staging entry. A
process killed outright (SIGKILL, power loss) cannot clean up after itself: every writer
first removes the staging entries of its target whose owning process is gone
(:func:`clean_stale`), so debris never outlives the next write.

Every problem becomes one line of the caller's error type, naming the path.
"""

from __future__ import annotations

import ctypes
import errno
import os
import secrets
import shutil
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from ._checks import printable
from .errors import FPControlError

__all__ = ["staged_directory", "atomic_file", "clean_stale", "check_output_path", "STALE_AFTER_S"]

#: A staging entry whose name carries no process id (an older fpcontrol's) is removed once it
#: is this old, s.
STALE_AFTER_S = 3600.0

_TMP, _OLD = "tmp", "old"


def _staging_name(name: str, kind: str = _TMP) -> str:
    return f".{name}.{kind}-{os.getpid()}-{secrets.token_hex(4)}"


def _alive(pid: int) -> bool:
    """Whether a process with this id exists (signal 0 probes without sending anything)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by another user
        return True
    except OSError:  # pragma: no cover - platform without kill(pid, 0)
        return True
    return True


def _owner(entry: Path, prefix: str) -> int | None:
    head = entry.name[len(prefix):].split("-", 1)[0]
    return int(head) if head.isdigit() else None


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        try:
            path.unlink()
        except OSError:
            pass


def clean_stale(parent, name: str) -> list[Path]:
    """Remove the staging entries of ``parent/name`` that no live process owns.

    A ``.<name>.old-*`` directory (the previous target, renamed aside by a writer that was
    killed before its second rename) is moved back into place when ``name`` is missing.

    Parameters
    ----------
    parent : str or Path
        The directory holding the target.
    name : str
        The target's file or directory name.

    Returns
    -------
    list of Path
        What was removed or restored.
    """
    parent = Path(parent)
    done = []
    try:
        entries = list(parent.iterdir())
    except OSError:
        return done
    now = time.time()
    for kind in (_OLD, _TMP):  # restore an old target before anything else is judged
        prefix = f".{name}.{kind}-"
        for entry in entries:
            if not entry.name.startswith(prefix):
                continue
            pid = _owner(entry, prefix)
            if pid is not None and _alive(pid):
                continue
            if pid is None:
                try:
                    if now - entry.lstat().st_mtime < STALE_AFTER_S:
                        continue
                except OSError:
                    continue
            target = parent / name
            if kind == _OLD and not target.exists():
                try:
                    os.rename(entry, target)
                    done.append(entry)
                    continue
                except OSError:
                    pass
            _remove(entry)
            done.append(entry)
    return done


def check_output_path(path, error: type[FPControlError], *, directory: bool = False) -> Path:
    """Refuse an output path that cannot be written, before any computation.

    Parameters
    ----------
    path : str or Path
        The file (or, with ``directory``, the directory) to be written.
    error : FPControlError subclass
        Raised with one line naming the path.
    directory : bool
        ``path`` is a directory to be created or replaced.

    Returns
    -------
    Path
    """
    path = Path(path)
    label = printable(str(path))
    if path.name in ("", ".", ".."):
        raise error(f"{label!r} names no {'directory' if directory else 'file'} of its own: give a new name")
    try:
        if directory:
            if path.exists() and not path.is_dir():
                raise error(f"{label}: exists and is not a directory")
        elif path.is_dir():
            raise error(f"{label}: is a directory; give a file name")
        ancestor = path.parent if str(path.parent) else Path(".")
        while not ancestor.exists():
            if ancestor.is_symlink():
                raise error(f"{label}: cannot be created ({printable(str(ancestor))} is a broken link)")
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            raise error(f"{label}: cannot be created ({printable(str(ancestor))} is not a directory)")
        if not os.access(ancestor, os.W_OK | os.X_OK):
            raise error(f"{label}: cannot be written ({printable(str(ancestor))} is not writable)")
        if len(path.name.encode()) > 200:  # the staging name adds 20 bytes; most systems allow 255
            raise error(f"{label[:80]}...: the name is {len(path.name.encode())} bytes long, at most 200")
        # os.access answers from the permission bits, and for root always yes: /proc, a FUSE
        # mount or a quota still refuse. Create (and at once remove) a staging entry where
        # the output will be staged, so the refusal comes before the computation.
        below = path.relative_to(ancestor).parts[0] if ancestor != path.parent else path.name
        _probe(ancestor, below)
    except OSError as e:  # a name too long for the system, a loop of links...
        if isinstance(e, FPControlError):  # OutputError and ExportError are OSErrors: ours
            raise
        raise error(f"{label[:120]}: cannot be written ({e.strerror or e})") from None
    return path


def _probe(directory: Path, name: str) -> None:
    """Create and remove an empty staging file for ``name`` in ``directory`` (OSError when
    the directory cannot take a new entry). Named like a staging entry of this process, so
    a kill between the two calls leaves what the next writer cleans."""
    probe = directory / _staging_name(name)
    fd = os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
    os.close(fd)
    os.unlink(probe)


def _mkdir_parent(parent: Path, error) -> None:
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise error(f"{parent}: cannot create the output directory ({e.strerror or e})") from None


def _renameat2_exchange():
    """libc's ``renameat2`` bound for RENAME_EXCHANGE, or None where it is missing."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_AT_FDCWD, _RENAME_EXCHANGE = -100, 2
_EXCHANGE = _renameat2_exchange() if os.name == "posix" else None


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two directories; False where the system cannot (then nothing moved)."""
    if _EXCHANGE is None:
        return False
    rc = _EXCHANGE(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _publish(tmp: Path, target: Path) -> None:
    """Make ``tmp`` the target as one unit (see the module docstring)."""
    if not target.exists():
        try:
            os.rename(tmp, target)
            return
        except OSError as e:
            if e.errno not in (errno.ENOTEMPTY, errno.EEXIST):  # else: appeared meanwhile
                raise
    if _exchange(tmp, target):
        return  # tmp now holds the old target; the caller removes it
    old = target.parent / _staging_name(target.name, _OLD)
    os.rename(target, old)
    try:
        os.rename(tmp, target)
    except OSError:
        os.rename(old, target)
        raise
    shutil.rmtree(old, ignore_errors=True)


@contextmanager
def staged_directory(target, names: Sequence[str], error: type[FPControlError], *,
                     replaces: Sequence[str] | None = None) -> Iterator[Path]:
    """Yield a staging directory; on normal exit publish it as ``target``, as one unit.

    Parameters
    ----------
    target : str or Path
        The directory that receives the files; created when missing. An existing one may
        hold only files of ``names`` (a previous result): it is replaced as a whole, so
        anything else in it would be lost and is refused up front.
    names : sequence of str
        The files the caller writes into the staging directory; all must exist at exit.
    error : FPControlError subclass
        Raised (one line) when the target cannot be created or written.
    replaces : sequence of str, optional
        The files an existing target may hold (default ``names``): a previous result with
        files this one does not write (a PDF beside an HTML-only report) goes with it.
    """
    target = check_output_path(target, error, directory=True)
    owned = set(names if replaces is None else replaces) | set(names)
    parent = target.parent if str(target.parent) else Path(".")
    _mkdir_parent(parent, error)
    clean_stale(parent, target.name)
    if target.is_dir():
        foreign = sorted(p.name for p in target.iterdir() if p.name not in owned)
        if foreign:
            shown = ", ".join(printable(f) for f in foreign[:3])
            shown += f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
            raise error(f"{target}: holds files other than {', '.join(sorted(owned))} ({shown}); it is "
                        "replaced as a whole, so choose a new or empty directory")
    tmp = parent / _staging_name(target.name)
    try:
        os.mkdir(tmp)  # mode 0o777 minus the umask, as a directory made by hand
    except OSError as e:
        raise error(f"{parent}: cannot create the output directory ({e.strerror or e})") from None
    try:
        yield tmp
        missing = [n for n in names if not (tmp / n).is_file()]
        if missing:  # pragma: no cover - a caller bug, not user input
            raise error(f"{target}: internal error, {', '.join(missing)} not written")
        _publish(tmp, target)
    except OSError as e:
        if isinstance(e, FPControlError):
            raise
        raise error(f"{target}: cannot write ({e.strerror or e})") from None
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


@contextmanager
def atomic_file(path, error: type[FPControlError]) -> Iterator[Path]:
    """Yield a staging file path; on normal exit rename it over ``path``.

    Parameters
    ----------
    path : str or Path
        The file to write; its directory is created when missing.
    error : FPControlError subclass
        Raised (one line) when the file cannot be written.
    """
    path = check_output_path(path, error)
    parent = path.parent if str(path.parent) else Path(".")
    _mkdir_parent(parent, error)
    clean_stale(parent, path.name)
    tmp = parent / _staging_name(path.name)
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as e:
        if isinstance(e, FPControlError):
            raise
        raise error(f"{path}: cannot write ({e.strerror or e})") from None
    finally:
        if tmp.exists() or tmp.is_symlink():
            _remove(tmp)
