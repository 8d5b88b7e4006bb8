"""``fpcontrol schema``: print the JSON Schema of the design file.

For editors and pre-commit: save it and point Even Better TOML (taplo) or
``check-jsonschema`` at it (see ``designs/README.md``). The schema is recorded from the
loader (:mod:`fpcontrol.design.schema`); the loader's one-line errors stay the authority.
"""

from __future__ import annotations

import json

NAME = "schema"
HELP = ("Print the JSON Schema (draft 2020-12) of the design file, for editors and "
        "pre-commit: fpcontrol schema > design.schema.json. --fresh records it from the "
        "loader instead of printing the shipped copy.")


def add_arguments(p):
    p.add_argument("--fresh", action="store_true",
                   help="record the schema from the loader now (a source checkout's designs) "
                        "instead of printing the copy shipped in the package")


def run(args) -> int:
    from ..design.schema import design_schema, shipped_schema

    schema = design_schema() if args.fresh else shipped_schema()
    print(json.dumps(schema, indent=2, sort_keys=True, ensure_ascii=False))
    return 0
