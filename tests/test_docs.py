"""The documentation: the generated reference pages cover the case schema and the command line,
the README stays a landing page that starts with the two commands, and the site builds strictly.

The reference pages are built by docs/gen_reference.py, the module mkdocs loads as a hook; it is
imported here by path, so that these checks need no mkdocs. Each check is a function returning what
is missing, and each is also run on a page spoiled on purpose, so that it is seen to fail.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import docs_script

ROOT = Path(__file__).resolve().parent.parent
README_LIMIT = 10_240
QUICK_COMMAND = "python3 -m venv .venv && . .venv/bin/activate && pip install -e . && deto run cases/quick.toml"
TEST_COMMAND = 'python3 -m venv .venv && . .venv/bin/activate && pip install -e ".[test]" && pytest'


def _generator():
    return docs_script("gen_reference")


@pytest.fixture(scope="module")
def gen():
    return _generator()


@pytest.fixture(scope="module")
def schema():
    from deto_lammps import Case

    return Case.model_json_schema()


@pytest.fixture(scope="module")
def parser():
    from deto_lammps.cli import build_parser

    return build_parser()


# --- reading the generated Markdown ------------------------------------------------------------

def _cells(line: str) -> list[str]:
    """The cells of one Markdown table row (pipes escaped with a backslash, or inside code, kept)."""
    cells, current, code, i = [], "", False, 0
    body = line.strip()[1:-1] if line.strip().endswith("|") else line.strip()[1:]
    while i < len(body):
        c = body[i]
        if c == "\\" and i + 1 < len(body):
            current += body[i: i + 2]
            i += 2
            continue
        if c == "`":
            code = not code
        if c == "|" and not code:
            cells.append(current.strip())
            current = ""
        else:
            current += c
        i += 1
    cells.append(current.strip())
    return cells


def _rows(page: str) -> list[list[str]]:
    """Every table body row of the page (header and separator rows left out)."""
    rows, lines = [], page.splitlines()
    for n, line in enumerate(lines):
        if not line.startswith("|") or re.fullmatch(r"\|(\s*:?-+:?\s*\|)+", line.strip()):
            continue
        if n + 1 < len(lines) and re.fullmatch(r"\|(\s*:?-+:?\s*\|)+", lines[n + 1].strip()):
            continue  # a header row
        rows.append(_cells(line))
    return rows


def _plain(cell: str) -> str:
    """A cell's text as written: code backticks and Markdown escapes removed."""
    text = cell.replace("`", "")
    text = text.replace("&lt;", "<").replace("&gt;", ">").replace("&amp;", "&")
    return re.sub(r"\\(.)", r"\1", text)


def _norm(text: str) -> str:
    return " ".join(text.split())


# --- (a) the case-file reference against the schema ----------------------------------------------

def missing_case_keys(page: str, schema: dict) -> list[str]:
    """What the case-file page lacks: every property of the top-level object and of every object in
    $defs must be a key of the page's key column (first column), each definition's properties all
    under one table prefix, with the property's description in its row."""
    keys: dict[str, list[str]] = {}  # key as written (supports[].fix) -> row
    for row in _rows(page):
        keys[_plain(row[0]).strip()] = row
    by_prefix: dict[str, dict[str, list[str]]] = {}
    for key, row in keys.items():
        prefix, _, name = key.rpartition(".")
        by_prefix.setdefault(prefix, {})[name] = row
    missing = []

    def check(where: str, props: dict, rows: dict[str, list[str]] | None):
        for name, prop in props.items():
            row = (rows or {}).get(name)
            if row is None:
                missing.append(f"{where}: {name}")
                continue
            description = prop.get("description")
            if description and _norm(description) not in _norm(_plain(" | ".join(row[1:]))):
                missing.append(f"{where}: {name} (description)")

    check("top level", schema.get("properties", {}), by_prefix.get(""))
    for def_name, defn in schema.get("$defs", {}).items():
        props = defn.get("properties", {})
        if not props:
            continue
        # the table (key prefix) that holds every property of this definition
        candidates = [p for p, rows in by_prefix.items() if p and set(props) <= set(rows)]
        if not candidates:
            best = max((p for p in by_prefix if p), key=lambda p: len(set(props) & set(by_prefix[p])), default=None)
            check(f"$defs.{def_name}", props, by_prefix.get(best) if best else None)
        else:
            check(f"$defs.{def_name}", props, by_prefix[candidates[0]])
    return missing


def _all_object_properties(schema: dict) -> set[str]:
    """Every property name of every object in the schema, found by walking it recursively."""
    names: set[str] = set()

    def walk(node):
        if isinstance(node, dict):
            if isinstance(node.get("properties"), dict):
                names.update(node["properties"])
            for value in node.values():
                walk(value)
        elif isinstance(node, list):
            for value in node:
                walk(value)

    walk(schema)
    return names


def test_case_file_reference_lists_every_schema_key(gen, schema):
    page = gen.case_file_reference()
    assert missing_case_keys(page, schema) == []
    # every property name found anywhere in the schema is a key of the page (nested ones included)
    key_names = {_plain(row[0]).rpartition(".")[2] for row in _rows(page)}
    assert _all_object_properties(schema) <= key_names
    # the nested tables are there by their full path
    keys = {_plain(row[0]) for row in _rows(page)}
    assert {"supports[].fix", "load_cases[].loads[].force", "load_cases[].displacements[].support",
            "passive[].value", "optimizer.rmin", "solver.load_steps"} <= keys


def test_case_file_reference_shows_defaults_and_bounds(gen):
    rows = {_plain(row[0]): row for row in _rows(gen.case_file_reference())}
    assert rows["optimizer.f"][2] == "`0.6`" and "> 0" in rows["optimizer.f"][3] and "&lt; 1" in rows["optimizer.f"][3]
    assert "required" in rows["supports[].fix"][2] and "^(x|y|z|xy|xz|yz|xyz)$" in rows["supports[].fix"][3]
    assert '"off"' in rows["optimizer.rmin"][3] and "float > 0" in rows["optimizer.rmin"][3]
    assert '"harmonic"' in rows["material.law"][3] and '"morse"' in rows["material.law"][3]


def test_case_key_check_can_fail(gen, schema):
    page = gen.case_file_reference()
    # a row dropped
    spoiled = "\n".join(line for line in page.splitlines() if not line.startswith("| `geometry.nelz`"))
    assert missing_case_keys(spoiled, schema) == ["$defs.Geometry: nelz"]
    # a key named in the prose but not in the key column
    prose = "\n".join(line for line in page.splitlines() if not line.startswith("| `load_cases[].weight`"))
    prose += "\n\nThe weight of a load case: `load_cases[].weight`.\n"
    assert "$defs.LoadCase: weight" in missing_case_keys(prose, schema)
    # a description lost
    lost = page.replace("OC move limit on chi per iteration", "")
    assert missing_case_keys(lost, schema) == ["$defs.Optimizer: move (description)"]
    # a key whose name appears but in the wrong table
    moved = page.replace("| `supports[].displacement` |", "| `supports[].displacements` |")
    assert "$defs.Support: displacement" in missing_case_keys(moved, schema)


# --- (b) the CLI reference against the parser ----------------------------------------------------

def _commands(parser: argparse.ArgumentParser, prefix: str | None = None) -> dict[str, argparse.ArgumentParser]:
    """{'deto': parser, 'deto run': its parser, ...}, walked from the parser itself."""
    prefix = prefix or parser.prog
    out = {prefix: parser}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out.update(_commands(sub, f"{prefix} {name}"))
    return out


def _sections(page: str) -> dict[str, str]:
    """{'deto run': the Markdown of its section} from headings such as ## `deto run`."""
    out, current, lines = {}, None, []
    for line in page.splitlines():
        m = re.match(r"#{2,6} `([^`]+)`", line)
        if m:
            if current:
                out[current] = "\n".join(lines)
            current, lines = m.group(1), []
        elif current:
            lines.append(line)
    if current:
        out[current] = "\n".join(lines)
    return out


def missing_cli_entries(page: str, parser: argparse.ArgumentParser) -> list[str]:
    """What the CLI page lacks: a section per command, and in its table a row per argument that
    names every option string (or the positional's name)."""
    sections = _sections(page)
    missing = []
    for path, p in _commands(parser).items():
        if path not in sections:
            missing.append(path)
            continue
        written = set()
        for row in _rows(sections[path]):
            for part in _plain(row[0]).split(", "):
                written.add(part.split(" ")[0])
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction) or action.help == argparse.SUPPRESS:
                continue
            for name in action.option_strings or [action.metavar or action.dest]:
                if name not in written:
                    missing.append(f"{path} {name}")
    return missing


def test_cli_reference_lists_every_command_and_option(gen, parser):
    page = gen.cli_reference()
    assert missing_cli_entries(page, parser) == []
    commands = _commands(parser)
    assert {"deto run", "deto check", "deto sweep", "deto plot", "deto export", "deto curve"} <= set(commands)
    assert len(commands) >= 7


def test_cli_check_can_fail(gen, parser):
    page = gen.cli_reference()
    no_resume = "\n".join(line for line in page.splitlines() if not line.startswith("| `--resume"))
    assert missing_cli_entries(no_resume, parser) == ["deto run --resume"]
    no_plot = page.replace("## `deto plot`", "## deto plot")
    assert "deto plot" in missing_cli_entries(no_plot, parser)


# --- (c) the README ------------------------------------------------------------------------------

def _fenced_blocks(text: str) -> list[tuple[int, str, str]]:
    """(offset, info string, body) of each fenced code block."""
    return [(m.start(), m.group(1), m.group(2)) for m in re.finditer(r"^```(\w*)\n(.*?)^```$", text, re.M | re.S)]


def test_readme_is_a_landing_page():
    data = (ROOT / "README.md").read_bytes()
    assert len(data) <= README_LIMIT, f"README.md is {len(data)} bytes, at most {README_LIMIT}"


def test_readme_starts_with_the_two_commands():
    text = (ROOT / "README.md").read_text()
    blocks = _fenced_blocks(text)
    assert [b[2].strip() for b in blocks[:2]] == [QUICK_COMMAND, TEST_COMMAND]
    before = text[: blocks[1][0]]
    assert "\n## " not in before, "the two commands come before any section"
    assert len(before.splitlines()) <= 12, "the two commands are at the very top"
    assert TEST_COMMAND in (ROOT / ".ci" / "run").read_text(), "CI runs the README's test command"


def test_readme_case_is_the_shipped_quick_case():
    text = (ROOT / "README.md").read_text()
    toml = [body for _, info, body in _fenced_blocks(text) if info == "toml"]
    assert toml and toml[0] == (ROOT / "cases" / "quick.toml").read_text()


def test_readme_links_exist():
    text = (ROOT / "README.md").read_text()
    targets = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text)
    local = [t for t in targets if not re.match(r"[a-z]+://", t)]
    assert local, "the README links into docs/"
    assert [t for t in local if not (ROOT / t).exists()] == []


# --- (d) the site ----------------------------------------------------------------------------------

def test_site_builds_strictly(tmp_path):
    missing = [m for m in ("mkdocs", "material") if importlib.util.find_spec(m) is None]
    if missing:
        pytest.skip(f"{', '.join(missing)} not installed (pip install -e \".[docs]\")")
    env = dict(os.environ, NO_MKDOCS_2_WARNING="1")
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True, env=env, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    site = tmp_path / "site"
    # page.html, not page/index.html: the site's links work from disk (use_directory_urls: false)
    for page in ("reference/case-file.html", "reference/cli.html", "reference/schema.html",
                 "developer/design-notes.html", "validation/paper.html", "search/search_index.js"):
        assert (site / page).exists(), page
    anchors = (site / "developer/design-notes.html").read_text()
    assert 'id="oc-damping-and-period-2-cycles"' in anchors and 'id="fire-settings"' in anchors
    assert "fonts.googleapis.com" not in (site / "index.html").read_text()


def test_readme_python_example_runs(tmp_path, monkeypatch):
    """The README's Python example, as printed, on the shipped quick case."""
    import contextlib
    import io
    import shutil

    text = (ROOT / "README.md").read_text()
    example = text.split("```python\n", 1)[1].split("```", 1)[0]
    shutil.copytree(ROOT / "cases", tmp_path / "cases")
    monkeypatch.chdir(tmp_path)
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(example, "README.md", "exec"), {})
    status, iterations, c = printed.getvalue().split()[-3:]
    assert status == "converged" and int(iterations) > 10 and float(c) > 0
    assert (tmp_path / "runs" / "quick_f05" / "summary.json").exists()


# --- (e) the Markdown as Python-Markdown reads it, and the reference tables' key column ------------

def _markdown_lint():
    return docs_script("check_markdown")


def test_docs_markdown_lint_is_clean():
    lint = _markdown_lint()
    found = {str(path.relative_to(ROOT)): lint.lint(path.read_text()) for path in lint.default_files()}
    assert {path: problems for path, problems in found.items() if problems} == {}


def test_markdown_lint_can_fail():
    lint = _markdown_lint().lint
    # the objectives page as it was: a 2-space second paragraph, and the next item glued to it
    two_spaces = "* one\n  more\n\n  a second paragraph\n* two\n"
    assert [n for n, _ in lint(two_spaces)] == [4]
    glued = "* one\n\n    a second paragraph\n* two\n"
    assert [n for n, _ in lint(glued)] == [4]
    nested = "* one\n  * nested at 2\n* two\n"
    assert [n for n, _ in lint(nested)] == [2]
    fine = "* one\n  more\n\n    a second paragraph\n\n* two\n    * nested at 4\n\n```\n  * in code\n```\n"
    assert lint(fine) == []


def test_reference_key_columns_are_kept_whole(gen):
    """Every generated table sits in the block whose first column the site's CSS keeps unbroken."""
    for page in (gen.case_file_reference(), gen.cli_reference()):
        lines = page.splitlines()
        inside, tables = False, 0
        for n, line in enumerate(lines):
            if line == f'<div class="{gen.KEY_TABLE_CLASS}" markdown>':
                inside = True
            elif line == "</div>":
                inside = False
            elif line.startswith("|") and n + 1 < len(lines) and lines[n + 1].startswith("|---"):
                tables += 1
                assert inside, f"a table outside .{gen.KEY_TABLE_CLASS}: {line}"
        assert tables >= 5
    css = (ROOT / "docs" / "stylesheets" / "reference.css").read_text()
    rule = re.search(r"\.%s td:first-child code\s*\{([^}]*)\}" % gen.KEY_TABLE_CLASS, css)
    assert rule and "white-space: nowrap" in rule.group(1) and "word-break: normal" in rule.group(1)
    assert "stylesheets/reference.css" in (ROOT / "mkdocs.yml").read_text()


# --- (f) what the shipped cases' comments point to -------------------------------------------------

def _slug(heading: str) -> str:
    """The anchor mkdocs' toc gives a heading (Python-Markdown's default slugify)."""
    text = re.sub(r"[`*_]", "", heading).strip().lower()
    return re.sub(r"[-\s]+", "-", re.sub(r"[^\w\s-]", "", text))


def _headings(path: Path) -> tuple[set[str], set[str]]:
    """(heading texts, their anchors) of a Markdown file, fenced code left out."""
    text = re.sub(r"^```.*?^```", "", path.read_text(), flags=re.M | re.S)
    titles = {m.group(1).strip() for m in re.finditer(r"^#{1,6} (.+?)(?: \{#[^}]*\})?$", text, re.M)}
    anchors = {_slug(t) for t in titles} | set(re.findall(r"\{#([\w-]+)\}", text))
    return titles, anchors


def dangling_pointers(text: str) -> list[str]:
    """The README sections and docs pages (with anchors) a comment names that do not exist."""
    readme_titles, readme_anchors = _headings(ROOT / "README.md")
    missing = []
    for title in re.findall(r"README(?:\.md)?(?:'s)?,? \"([^\"]+)\"", text):
        if title not in readme_titles:
            missing.append(f'README, "{title}"')
    for anchor in re.findall(r"README\.md#([\w-]+)", text):
        if anchor not in readme_anchors:
            missing.append(f"README.md#{anchor}")
    for path, anchor in re.findall(r"\b(docs/[\w./-]+\.md)(?:#([\w-]+))?", text):
        if not (ROOT / path).exists():
            missing.append(path)
        elif anchor and anchor not in _headings(ROOT / path)[1]:
            missing.append(f"{path}#{anchor}")
    return missing


def test_case_comments_point_to_what_exists():
    found = {p.name: dangling_pointers(p.read_text()) for p in sorted((ROOT / "cases").glob("*.toml"))}
    assert {name: missing for name, missing in found.items() if missing} == {}


def test_dangling_pointer_check_can_fail():
    assert dangling_pointers('# (README, "Three dimensions")') == ['README, "Three dimensions"']
    assert dangling_pointers('# (README, "Scale")') == []
    assert dangling_pointers("# docs/part2.md") == ["docs/part2.md"]
    assert dangling_pointers("# docs/developer/design-notes.md#no-such-heading") == [
        "docs/developer/design-notes.md#no-such-heading"]
    assert dangling_pointers("# docs/developer/design-notes.md#oc-damping-and-period-2-cycles") == []
