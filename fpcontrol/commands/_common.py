"""Helpers shared by the CLI subcommands."""

from __future__ import annotations

import argparse

from .._limits import MAX_DESIGN_BYTES, MAX_MAGNETS, MAX_SUPERCONDUCTORS
from ..design import Design, load_design

__all__ = ["add_design_argument", "design_from_args"]

_LIMITS = (f"at most {MAX_DESIGN_BYTES // 1000} kB, {MAX_MAGNETS} magnets, {MAX_SUPERCONDUCTORS} "
           "superconductors; schema, physical ranges and limits in designs/README.md")


def add_design_argument(parser: argparse.ArgumentParser, *, many: bool = False) -> None:
    if many:
        parser.add_argument("designs", nargs="+", metavar="DESIGN",
                            help=f"design files (TOML, {_LIMITS})")
    else:
        parser.add_argument("design", metavar="DESIGN", help=f"design file (TOML, {_LIMITS})")


def design_from_args(args) -> Design:
    return load_design(args.design)
