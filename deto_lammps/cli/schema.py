"""``deto schema``: the case file's JSON Schema, for editors that complete and check TOML."""

from __future__ import annotations

import json

from deto_lammps.cli.common import EXIT_OK


def add_parser(sub) -> None:
    sub.add_parser(
        "schema", help="print the case file's JSON Schema (for editor completion and checks)",
        description="Print the JSON Schema of a case file on stdout. Save it (deto schema > deto-case.schema.json) "
        "and start a case file with the line '#:schema ./deto-case.schema.json': TOML language servers (taplo, "
        "tombi) then complete keys and check values as you type.")


def case_schema() -> dict:
    """The JSON Schema (draft 2020-12) of a case file, from the pydantic model that validates it."""
    from deto_lammps.setup.case import Case

    schema = Case.model_json_schema()
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema.setdefault("title", "deto_lammps case file")
    return schema


def main(args, parser) -> int:
    print(json.dumps(case_schema(), indent=2))
    return EXIT_OK
