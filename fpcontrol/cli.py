# PYTHON_ARGCOMPLETE_OK  (lets argcomplete's global completion find this entry point)
"""The ``fpcontrol`` command line.

Exit codes: 0 ok, 1 a check failed, 2 bad input, 3 the environment lacks a system library
or package (:class:`~fpcontrol.errors.SystemDependencyError`). Errors raised on purpose
(:class:`~fpcontrol.errors.FPControlError`) print one line on stderr, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

import argcomplete

from . import __version__
from ._progress import NORMAL, QUIET, VERBOSE, configure
from .commands import COMMANDS
from .errors import FPControlError, SystemDependencyError

__all__ = ["main", "build_parser"]

EXIT_OK, EXIT_FAIL, EXIT_BAD_INPUT, EXIT_ENVIRONMENT = 0, 1, 2, 3


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="fpcontrol",
        description="Control design for docking across flux-pinned interfaces.",
        epilog="Exit codes: 0 ok, 1 a check failed, 2 bad input, 3 a missing system library.",
    )
    parser.add_argument("--version", action="version", version=f"fpcontrol {__version__}")
    talk = argparse.ArgumentParser(add_help=False)
    loud = talk.add_mutually_exclusive_group()
    loud.add_argument("-q", "--quiet", dest="verbosity", action="store_const", const=QUIET,
                      default=NORMAL, help="print results and errors only (no stage log, no bars)")
    loud.add_argument("-v", "--verbose", dest="verbosity", action="store_const", const=VERBOSE,
                      help="also log when each stage starts")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    for name in COMMANDS:
        mod = importlib.import_module(f"fpcontrol.commands.{name}")
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP, parents=[talk])
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser



def main(argv: list[str] | None = None) -> int:
    """Run the ``fpcontrol`` command line.

    Parameters
    ----------
    argv : list of str, optional
        Arguments without the program name; ``sys.argv[1:]`` when None.

    Returns
    -------
    int
        Exit code: 0 ok, 1 a check failed, 2 bad input.
    """
    parser = build_parser()
    argcomplete.autocomplete(parser)  # answers a shell's tab key and exits; else a no-op
    try:
        args = parser.parse_args(argv)
    except SystemExit as e:  # argparse: --help exits 0, usage errors exit 2
        return int(e.code) if e.code is not None else EXIT_OK
    configure(args.verbosity)  # the stage log on stderr: bars on a terminal, timestamped lines otherwise
    try:
        return int(args._run(args))
    except SystemDependencyError as e:
        print(f"fpcontrol {args.command}: error: {e}", file=sys.stderr)
        return EXIT_ENVIRONMENT
    except FPControlError as e:
        print(f"fpcontrol {args.command}: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"fpcontrol {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
