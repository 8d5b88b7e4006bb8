"""``fpcontrol init``: start a design from one of the designs shipped with fpcontrol.

The shipped designs are the files of the project's ``designs/`` directory. A wheel carries
them as package data in ``fpcontrol/designs/`` (the build copies them there, see
``_build_designs.py``); an editable install or a source checkout reads ``designs/`` itself.
"""

from __future__ import annotations

import tomllib
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path

from ..errors import DesignError, FPControlError

NAME = "init"
HELP = ("Copy a design shipped with fpcontrol into DIR to start from (default zhu2018_table1); "
        "--list shows them. Never overwrites a file.")

DEFAULT_DESIGN = "zhu2018_table1"


def design_directory() -> Traversable:
    """The directory that holds the shipped design files.

    Returns
    -------
    Traversable
        ``fpcontrol/designs/`` of an installed wheel, or ``designs/`` of the source checkout
        that an editable install points to.

    Raises
    ------
    FPControlError
        When neither exists (a broken installation).
    """
    packaged = files("fpcontrol") / "designs"
    if packaged.is_dir():
        return packaged
    root = Path(__file__).resolve().parents[2]
    checkout = root / "designs"
    if checkout.is_dir() and (root / "pyproject.toml").is_file():
        return checkout
    raise FPControlError(f"no shipped designs: neither {packaged} nor {checkout} exists "
                         "(reinstall fpcontrol)")


def shipped_designs() -> dict[str, Traversable]:
    """The shipped design files by name (the file stem), sorted by name.

    Returns
    -------
    dict of str to Traversable
        For example ``{"cubesat_docking": .../cubesat_docking.toml, ...}``.
    """
    found = [f for f in design_directory().iterdir() if f.is_file() and f.name.endswith(".toml")]
    return {f.name.removesuffix(".toml"): f for f in sorted(found, key=lambda f: f.name)}


def _description(f: Traversable) -> str:
    try:
        text = tomllib.loads(f.read_text(encoding="utf-8")).get("description", "")
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError) as e:  # pragma: no cover
        return f"(unreadable: {e})"
    return " ".join(str(text).split())


def _complete_design_or_dir(prefix: str, **_) -> list[str]:
    from argcomplete.completers import DirectoriesCompleter

    names = [n for n in shipped_designs() if n.startswith(prefix)]
    return names + list(DirectoriesCompleter()(prefix))


def _complete_dir(prefix: str, **_) -> list[str]:
    from argcomplete.completers import DirectoriesCompleter

    return list(DirectoriesCompleter()(prefix))


def add_arguments(p):
    p.usage = "fpcontrol init [-h] [DESIGN] DIR | fpcontrol init --list"
    a = p.add_argument("design", nargs="?", metavar="DESIGN",
                       help=f"name of a shipped design (default {DEFAULT_DESIGN}; --list shows them)")
    a.completer = _complete_design_or_dir
    a = p.add_argument("dir", nargs="?", metavar="DIR",
                       help="directory to copy it into (created when missing)")
    a.completer = _complete_dir
    p.add_argument("--list", action="store_true", help="list the shipped designs and exit")


def _resolve(args) -> tuple[str, Path]:
    design, target = args.design, args.dir
    if target is None:  # one positional: it is DIR, the design is the default
        design, target = DEFAULT_DESIGN, design
    if target is None:
        raise FPControlError("missing DIR: say where to copy the design "
                             f"(fpcontrol init [DESIGN] DIR, DESIGN defaults to {DEFAULT_DESIGN})")
    return design.removesuffix(".toml"), Path(target)


def run(args) -> int:
    designs = shipped_designs()
    if args.list:
        if args.design is not None or args.dir is not None:
            raise FPControlError("--list takes no DESIGN or DIR")
        width = max(len(n) for n in designs)
        for name, f in designs.items():
            print(f"{name.ljust(width)}  {_description(f)}")
        return 0
    name, target = _resolve(args)
    if name not in designs:
        raise DesignError(f"DESIGN = {name!r} is not a shipped design; choose one of "
                          f"{', '.join(designs)} (fpcontrol init --list)")
    dest = target / f"{name}.toml"
    if target.exists() and not target.is_dir():
        raise FPControlError(f"{target}: exists and is not a directory")
    if dest.exists():
        raise FPControlError(f"{dest}: exists; not overwritten (remove it or choose another DIR)")
    data = designs[name].read_bytes()
    try:
        target.mkdir(parents=True, exist_ok=True)
        with open(dest, "xb") as fh:  # exclusive: a file that appeared meanwhile is kept
            try:
                fh.write(data)
            except BaseException:
                fh.close()
                dest.unlink(missing_ok=True)  # never leave a half-written design behind
                raise
    except FileExistsError:
        raise FPControlError(f"{dest}: exists; not overwritten (remove it or choose another DIR)") from None
    except OSError as e:
        raise FPControlError(f"{dest}: cannot write ({e.strerror or e})") from None
    print(f"wrote {dest} ({_description(designs[name])})")
    print(f"next: edit it, then run  fpcontrol check {dest}")
    return 0
