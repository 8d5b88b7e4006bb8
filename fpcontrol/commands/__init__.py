"""CLI subcommands. Each module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int`` (exit code 0 ok, 1 a check failed, 2 bad input).

To add a subcommand, write its module here and list it in :data:`COMMANDS`.
"""

COMMANDS = [
    "simulate",
    "linearize",
    "modes",
    "design",
    "export",
    "report",
    "verify",
    "check",
    "sweep",
    "init",
    "completion",
    "schema",
]
