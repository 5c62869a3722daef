"""The generated reference pages of the documentation site, built from the code at every build.

* ``case_file_reference()``: every key of the case file, walked from the JSON Schema of
  ``deto_lammps.Case`` (pydantic v2, ``Case.model_json_schema()``): type, default, allowed values
  and description. No key is written here by hand.
* ``cli_reference()``: every command and option of ``deto``, walked from the argparse parser
  ``deto_lammps.cli.build_parser()``.

mkdocs loads this file as a hook (``hooks:`` in mkdocs.yml): ``on_files`` adds the two pages
to the site as generated files (they are never written into docs/). tests/test_docs.py imports
it by path and checks the pages against the schema and the parser, without mkdocs.
"""

from __future__ import annotations

import argparse
import json
import re
from typing import Any

# site path -> generator (name of a function of this module)
PAGES = {
    "reference/case-file.md": "case_file_reference",
    "reference/cli.md": "cli_reference",
}

GENERATED_NOTE = ("<!-- Generated at every build by docs/gen_reference.py from the code; "
                  "do not edit (it is not kept in the repository). -->")


# ---------------------------------------------------------------------------------------------
# Markdown helpers

_CODE_SPAN = re.compile(r"(`+)(.+?)\1")


def _cell(text: str) -> str:
    """Text safe inside a Markdown table cell: one line; pipes, '*' and '<' escaped outside code
    spans (Python-Markdown's tables leave pipes inside code spans alone)."""
    text = " ".join(str(text).split())
    out, last = [], 0
    for m in _CODE_SPAN.finditer(text):
        out.append(_escape(text[last:m.start()]))
        out.append(m.group(0))
        last = m.end()
    out.append(_escape(text[last:]))
    return "".join(out)


def _escape(text: str) -> str:
    return text.replace("\\", "\\\\").replace("|", "\\|").replace("<", "&lt;").replace("*", "\\*")


def _code(text: str) -> str:
    """Inline code (backticks chosen around backticks)."""
    text = str(text)
    fence = "``" if "`" in text else "`"
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{fence}{pad}{text}{pad}{fence}"


# The class of the block around each reference table: docs/stylesheets/reference.css keeps the
# names in its first column whole (material's `code { word-break: break-word }` would otherwise
# break a key in a narrow column mid-word, "descriptio" / "n").
KEY_TABLE_CLASS = "reference-keys"


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown table inside ``<div class="reference-keys" markdown>`` (md_in_html), blank
    lines around it so that the table is parsed as Markdown."""
    lines = [f'<div class="{KEY_TABLE_CLASS}" markdown>', ""]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    lines += ["", "</div>"]
    return lines


# ---------------------------------------------------------------------------------------------
# Case file, from the JSON Schema

def case_schema() -> dict[str, Any]:
    """The JSON Schema of the case file (what ``deto schema`` prints)."""
    from deto_lammps import Case

    return Case.model_json_schema()


def _ref_name(node: dict) -> str | None:
    ref = node.get("$ref")
    return ref.rsplit("/", 1)[-1] if isinstance(ref, str) else None


def _toml_value(value: Any) -> str:
    """A JSON value as TOML would spell it."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + "}"
    return repr(value)


class _CaseWalker:
    """Walks the schema from the top-level object into every table it references."""

    def __init__(self, schema: dict):
        self.schema = schema
        self.defs: dict[str, dict] = schema.get("$defs", {})
        self.sections: list[dict] = []  # {"path", "array", "defn", "rows"}
        self.seen_defs: set[str] = set()

    # -- types and constraints -----------------------------------------------------------------

    def _resolve(self, node: dict) -> dict:
        name = _ref_name(node)
        return self.defs.get(name, node) if name else node

    def _table_of(self, node: dict) -> tuple[str, bool] | None:
        """(definition name, is an array of tables) when ``node`` holds a table or tables."""
        for alt in node.get("anyOf", [node]):
            if _ref_name(alt):
                return _ref_name(alt), False
            items = alt.get("items")
            if isinstance(items, dict) and _ref_name(items):
                return _ref_name(items), True
        return None

    def type_text(self, node: dict) -> str:
        if "anyOf" in node or "oneOf" in node:
            alts = [a for a in node.get("anyOf", node.get("oneOf", [])) if a.get("type") != "null"]
            return " or ".join(dict.fromkeys(self.type_text(a) for a in alts))
        if "allOf" in node and len(node["allOf"]) == 1:
            return self.type_text(node["allOf"][0])
        name = _ref_name(node)
        if name:
            return "table"
        if "const" in node:
            return _code(_toml_value(node["const"]))
        t = node.get("type")
        if t == "array":
            items = node.get("items")
            if isinstance(items, dict) and _ref_name(items):
                return "array of tables"
            if isinstance(items, dict) and items:
                return f"array of {self.type_text(items)}"
            if isinstance(items, list):  # prefixItems-style tuples
                return "array [" + ", ".join(self.type_text(i) for i in items) + "]"
            return "array"
        names = {"string": "string", "number": "float", "integer": "integer", "boolean": "boolean",
                 "object": "table", "null": "none"}
        if isinstance(t, list):
            return " or ".join(names.get(x, x) for x in t if x != "null")
        if "enum" in node and t is None:
            return "one of the values"
        return names.get(t, t or "any")

    def constraints(self, node: dict) -> list[str]:
        """Bounds and allowed values of one node; of each anyOf alternative in turn (a null
        alternative means the key may be left out: its default, none, says so)."""
        if "anyOf" in node or "oneOf" in node:
            alts = [a for a in node.get("anyOf", node.get("oneOf", [])) if a.get("type") != "null"]
            if len(alts) == 1:
                return self.constraints(alts[0])
            parts = []
            for alt in alts:
                sub = self.constraints(alt)
                parts.append(self.type_text(alt) + (" " + ", ".join(sub) if sub else ""))
            return [" or ".join(parts)] if any(self.constraints(a) for a in alts) else []
        out: list[str] = []
        if "enum" in node:
            out.append("one of " + ", ".join(_code(_toml_value(v)) for v in node["enum"]))
        for key, symbol in (("minimum", ">="), ("exclusiveMinimum", ">"), ("maximum", "<="),
                            ("exclusiveMaximum", "<")):
            if key in node:
                out.append(f"{symbol} {node[key]!r}")
        for lo, hi, unit in (("minLength", "maxLength", "characters"), ("minItems", "maxItems", "items"),
                             ("minProperties", "maxProperties", "keys")):
            def counted(n, unit=unit):
                return f"{n} {unit[:-1] if n == 1 else unit}"

            if lo in node and hi in node:
                out.append(counted(node[lo]) if node[lo] == node[hi] else f"{node[lo]} to {counted(node[hi])}")
            elif lo in node:
                out.append(f"at least {counted(node[lo])}")
            elif hi in node:
                out.append(f"at most {counted(node[hi])}")
        if "multipleOf" in node:
            out.append(f"a multiple of {node['multipleOf']}")
        if "pattern" in node:
            out.append("matches " + _code(node["pattern"]))
        if "format" in node:
            out.append(f"format {node['format']}")
        items = node.get("items")
        if isinstance(items, dict) and not _ref_name(items):
            inner = self.constraints(items)
            if inner:
                out.append("each item " + ", ".join(inner))
        return out

    def default_text(self, name: str, node: dict, required: set[str]) -> str:
        if name in required:
            return "**required**"
        if "default" not in node or node["default"] is None:
            return "none"
        table = self._table_of(node)
        if table and isinstance(node["default"], dict):
            return "see its table"
        if table and node["default"] == []:
            return "none"
        return _code(_toml_value(node["default"]))

    # -- walking -------------------------------------------------------------------------------

    def walk(self, path: str, defn: dict, array: bool, defn_name: str | None) -> None:
        if defn_name:
            self.seen_defs.add(defn_name)
        section = {"path": path, "array": array, "defn": defn, "name": defn_name, "rows": []}
        self.sections.append(section)
        required = set(defn.get("required", []))
        children = []
        for name, node in defn.get("properties", {}).items():
            key = f"{path}.{name}" if path else name
            table = self._table_of(node)
            kind = self.type_text(node)
            if table:
                child, child_array = table
                anchor = _anchor(key)
                kind = f"[{kind}](#{anchor})"
                children.append((key, self.defs.get(child, {}), child_array, child,
                                 _min_items(node), name in required))
            if table:
                desc = node.get("description") or self.defs.get(table[0], {}).get("description", "")
            else:
                desc = node.get("description", "")
            section["rows"].append([
                _code(_display_key(key, self._array_paths())),
                kind,
                self.default_text(name, node, required),
                _cell(", ".join(self.constraints(node))),
                _cell(desc or ""),
            ])
        for key, child_defn, child_array, child_name, min_items, is_required in children:
            self.walk(key, child_defn, child_array, child_name)
            self.sections[-1 - self._nested_after(key)]["count"] = (min_items, is_required)

    def _nested_after(self, key: str) -> int:
        """How many sections below ``key``'s own were appended after it (its nested tables)."""
        n = 0
        for section in reversed(self.sections):
            if section["path"] == key:
                return n
            n += 1
        raise KeyError(key)

    def _array_paths(self) -> set[str]:
        return {s["path"] for s in self.sections if s["array"]}


def _min_items(node: dict) -> int:
    for alt in node.get("anyOf", [node]):
        if alt.get("type") == "array":
            return int(alt.get("minItems", 0))
    return 0


def _count_text(section: dict) -> str:
    min_items, required = section.get("count", (0, False))
    tables = f"`[[{section['path']}]]` tables"
    some = "one or more" if min_items == 1 else f"at least {min_items}"
    if required and min_items:
        return f"{some.capitalize()} {tables} (required), each with these keys."
    if min_items:
        return f"None, or {some} {tables}, each with these keys."
    return f"Any number of {tables}, each with these keys."


def _anchor(path: str) -> str:
    return "table-" + (re.sub(r"[^A-Za-z0-9]+", "-", path).strip("-").lower() or "top")


def _display_key(key: str, arrays: set[str]) -> str:
    """``load_cases.loads.force`` -> ``load_cases[].loads[].force`` (arrays of tables marked)."""
    parts = key.split(".")
    out = []
    for i, part in enumerate(parts):
        prefix = ".".join(parts[: i + 1])
        out.append(part + ("[]" if prefix in arrays and i < len(parts) - 1 else ""))
    return ".".join(out)


def _heading(section: dict) -> str:
    path = section["path"]
    if not path:
        return "top level"
    return f"[[{path}]]" if section["array"] else f"[{path}]"


def case_file_reference() -> str:
    """The case-file reference page (Markdown), from ``Case.model_json_schema()``."""
    schema = case_schema()
    walker = _CaseWalker(schema)
    walker.walk("", schema, False, None)
    unreached = [n for n in walker.defs if n not in walker.seen_defs]
    for name in unreached:  # a definition no key leads to: listed all the same, under its name
        walker.walk(name, walker.defs[name], False, name)
    lines = [
        GENERATED_NOTE,
        "",
        "# Case-file reference",
        "",
        "A case is a TOML file. This page is generated at every build of the site from the case file's "
        "JSON Schema, `deto_lammps.Case.model_json_schema()`, which is also what "
        "[`deto schema`](schema.md) prints; `deto check CASE` prints every resolved value of one case. "
        "Units are the paper's: mm, mg, us, kN (energy J, stress GPa).",
        "",
        "Columns: the key as written in the file (`supports[].fix` is `fix` in a `[[supports]]` table), "
        "its type, its default (**required**: no default; none: left out unless given), the values allowed (bounds, choices, pattern; "
        "*or* separates the alternatives a key accepts) and "
        "its description from the code. The guide [Cases and selectors](../guides/cases-and-selectors.md) "
        "explains the keys with examples.",
        "",
        "Tables: " + ", ".join(f"[{_code(_heading(s))}](#{_anchor(s['path'])})" for s in walker.sections) + ".",
        "",
    ]
    for section in walker.sections:
        title = "Top level" if not section["path"] else _code(_heading(section))
        lines.append(f"## {title} {{#{_anchor(section['path'])}}}")
        lines.append("")
        description = section["defn"].get("description") if section["path"] else None
        if description:
            lines += [" ".join(description.split()), ""]
        if section["array"]:
            lines += [_count_text(section), ""]
        if not section["rows"]:
            lines += ["(no keys)", ""]
            continue
        lines += _table(["key", "type", "default", "allowed", "description"], section["rows"])
        lines.append("")
    return "\n".join(lines)


def case_file_keys(schema: dict | None = None) -> dict[str, set[str]]:
    """{definition name or '<top>': its property names}: what the reference must list."""
    schema = schema or case_schema()
    out = {"<top>": set(schema.get("properties", {}))}
    for name, defn in schema.get("$defs", {}).items():
        out[name] = set(defn.get("properties", {}))
    return out


# ---------------------------------------------------------------------------------------------
# Command line, from argparse

def build_parser() -> argparse.ArgumentParser:
    from deto_lammps.cli import build_parser as build

    return build()


def _subcommands(parser: argparse.ArgumentParser) -> list[tuple[str, argparse.ArgumentParser, str]]:
    """(name, parser, help) of each subcommand, in the order they were added."""
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            seen = set()
            for name, sub in action.choices.items():
                if id(sub) in seen:  # an alias
                    continue
                seen.add(id(sub))
                out.append((name, sub, helps.get(name) or ""))
    return out


def _expand_help(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    if not action.help or action.help == argparse.SUPPRESS:
        return ""
    try:
        return parser._get_formatter()._expand_help(action)
    except (KeyError, TypeError, ValueError):
        return action.help


def _usage(parser: argparse.ArgumentParser) -> str:
    formatter = argparse.HelpFormatter(parser.prog, width=96)
    formatter.add_usage(parser.usage, parser._actions, parser._mutually_exclusive_groups)
    return formatter.format_help().strip()


def _argument(action: argparse.Action) -> str:
    if action.option_strings:
        names = ", ".join(action.option_strings)
        if action.nargs == 0:
            return names
        metavar = action.metavar or action.dest.upper()
        if isinstance(metavar, tuple):
            metavar = " ".join(metavar)
        return f"{names} {metavar}"
    return action.metavar or action.dest


def _default(action: argparse.Action) -> str:
    if isinstance(action, (argparse._HelpAction, argparse._VersionAction)):
        return ""
    if action.required:
        return "required"
    if not action.option_strings and action.nargs not in ("?", "*"):
        return "required"
    if isinstance(action, argparse._StoreTrueAction):
        return "off"
    if isinstance(action, argparse._StoreFalseAction):
        return "on"
    d = action.default
    if d is None or d == argparse.SUPPRESS:
        return "none"
    if isinstance(d, list) and not d:
        return "none"
    return _code(str(d))


def _notes(action: argparse.Action) -> str:
    notes = []
    if action.choices is not None and not isinstance(action, argparse._SubParsersAction):
        notes.append("one of " + ", ".join(_code(str(c)) for c in action.choices))
    if isinstance(action, argparse._AppendAction):
        notes.append("repeatable")
    if isinstance(action, argparse._CountAction):
        notes.append("repeatable (counted)")
    if action.nargs in ("*", "+") or isinstance(action.nargs, int) and action.nargs > 1:
        notes.append(f"takes {action.nargs} values" if isinstance(action.nargs, int) else "takes several values")
    if not action.option_strings and action.nargs == "?":
        notes.append("optional")
    return ", ".join(notes)


def _arguments_table(parser: argparse.ArgumentParser) -> list[str]:
    rows = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction) or action.help == argparse.SUPPRESS:
            continue
        rows.append([_code(_argument(action)), _default(action), _cell(_notes(action)),
                     _cell(_expand_help(parser, action))])
    return _table(["argument", "default", "notes", "help"], rows) if rows else ["(no arguments)"]


def cli_commands(parser: argparse.ArgumentParser | None = None) -> dict[str, list[str]]:
    """{command path ('deto', 'deto run', ...): its option strings and positional names}."""
    parser = parser or build_parser()
    out: dict[str, list[str]] = {}

    def visit(prefix: str, p: argparse.ArgumentParser) -> None:
        names = []
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction) or action.help == argparse.SUPPRESS:
                continue
            names += list(action.option_strings) or [action.metavar or action.dest]
        out[prefix] = names
        for name, sub, _ in _subcommands(p):
            visit(f"{prefix} {name}", sub)

    visit(parser.prog, parser)
    return out


def _command_anchor(path: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "-", path).strip("-").lower()


def cli_reference() -> str:
    """The command-line reference page (Markdown), from ``deto_lammps.cli.build_parser()``."""
    parser = build_parser()
    lines = [
        GENERATED_NOTE,
        "",
        "# Command-line reference",
        "",
        f"Generated at every build of the site from the argument parser of `{parser.prog}` "
        "(`deto_lammps.cli.build_parser()`); `deto COMMAND --help` prints the same. The guides show "
        "the commands at work: [Getting started](../guides/getting-started.md).",
        "",
    ]
    if parser.description:
        lines += [_cell(parser.description), ""]
    if parser.epilog:
        lines += [_cell(parser.epilog), ""]

    commands = []

    def visit(prefix: str, p: argparse.ArgumentParser, help_text: str, depth: int) -> None:
        commands.append((prefix, p, help_text, depth))
        for name, sub, sub_help in _subcommands(p):
            visit(f"{prefix} {name}", sub, sub_help, depth + 1)

    visit(parser.prog, parser, "", 0)
    lines.append("Commands: " + ", ".join(f"[`{path}`](#{_command_anchor(path)})"
                                          for path, _, _, depth in commands if depth > 0) + ".")
    lines.append("")
    for path, p, help_text, depth in commands:
        level = "#" * min(2 + max(depth - 1, 0), 6)
        lines.append(f"{level} `{path}` {{#{_command_anchor(path)}}}")
        lines.append("")
        if depth > 0:
            if help_text:
                lines += [f"*{_cell(help_text)}*", ""]
            if p.description and p.description != help_text:
                lines += [_cell(p.description), ""]
        lines += ["```text", _usage(p), "```", ""]
        lines += _arguments_table(p)
        lines.append("")
        if depth > 0 and p.epilog:
            lines += [_cell(p.epilog), ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------
# mkdocs hook

def on_files(files, config):
    """Add the generated pages to the site (mkdocs >= 1.6: ``File.generated``)."""
    from mkdocs.structure.files import File

    for path, function in PAGES.items():
        existing = files.get_file_from_path(path)
        if existing is not None:
            files.remove(existing)
        files.append(File.generated(config, path, content=globals()[function]()))
    return files


if __name__ == "__main__":  # python docs/gen_reference.py case-file|cli: print a page
    import sys

    which = sys.argv[1] if len(sys.argv) > 1 else "case-file"
    print(case_file_reference() if which == "case-file" else cli_reference())
