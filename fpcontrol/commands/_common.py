"""Helpers shared by the CLI subcommands."""

from __future__ import annotations

import argparse

from ..design import Design, load_design

__all__ = ["add_design_argument", "design_from_args"]


def add_design_argument(parser: argparse.ArgumentParser, *, many: bool = False) -> None:
    if many:
        parser.add_argument("designs", nargs="+", metavar="DESIGN", help="design files (TOML)")
    else:
        parser.add_argument("design", metavar="DESIGN", help="design file (TOML)")


def design_from_args(args) -> Design:
    return load_design(args.design)
