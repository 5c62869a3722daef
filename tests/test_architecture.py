"""The layers of docs/developer/architecture.md hold in the code: import-linter's contracts
(pyproject.toml, ``[tool.importlinter]``) are kept, no module imports itself through others
(imports inside functions included), and the doc's tree names exactly the modules there are."""

from __future__ import annotations

import ast
import re
import tomllib
from pathlib import Path

import grimp
from importlinter import configuration
from importlinter.application.use_cases import lint_imports

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "deto_lammps"
ARCHITECTURE = REPO / "docs" / "developer" / "architecture.md"


def test_the_import_contracts_are_kept():
    """Every contract of pyproject.toml; on failure the captured output names the imports that
    break it, with their lines."""
    configuration.configure()  # what the lint-imports command does first: the readers of the config
    kept = lint_imports(config_filename=str(REPO / "pyproject.toml"), cache_dir=None, no_logo=True)
    assert kept, "an import breaks a contract of pyproject.toml [tool.importlinter] (the report is above)"


def import_circles(graph) -> list[list[str]]:
    """One circle per import that starts one, shortest first: ``[a, b, ..., a]``."""
    circles, seen = [], set()
    for importer in sorted(graph.modules):
        for imported in sorted(graph.find_modules_directly_imported_by(importer)):
            back = graph.find_shortest_chain(importer=imported, imported=importer)
            if back is not None and frozenset(back) not in seen:
                seen.add(frozenset(back))
                circles.append([importer, *back])
    return sorted(circles, key=len)


def test_no_module_imports_itself_through_others():
    """The contracts see circles between layers and between a package's children; this sees any,
    e.g. between two modules of one layer or through a package's ``__init__``."""
    graph = grimp.build_graph("deto_lammps", cache_dir=None)
    circles = import_circles(graph)
    lines = []
    for circle in circles:
        steps = []
        for importer, imported in zip(circle, circle[1:]):
            where = graph.get_import_details(importer=importer, imported=imported)
            steps.append(f"{importer} (l.{', l.'.join(str(d['line_number']) for d in where)})")
        lines.append(" -> ".join(steps + [circle[-1]]))
    assert not circles, "import circles:\n" + "\n".join(lines)


def test_the_circle_finder_finds_a_circle():
    graph = grimp.ImportGraph()
    for name in ("p", "p.a", "p.b", "p.c"):
        graph.add_module(name)
    graph.add_import(importer="p.a", imported="p.b")
    graph.add_import(importer="p.b", imported="p")
    graph.add_import(importer="p", imported="p.a")
    graph.add_import(importer="p.a", imported="p.c")
    assert import_circles(graph) == [["p", "p.a", "p.b", "p"]]


ENTRY = re.compile(r"^( *)(\S+)(?: {2,}\S.*)?$")


def tree_entries(text: str) -> list[str]:
    """The dotted names the architecture tree lists under ``deto_lammps/``, in its order:
    ``name/`` a package, ``(package)`` its ``__init__``, any other name a module. An entry is
    indented two more than the package it is in; description lines run on deeper."""
    block = re.search(r"^```\n(deto_lammps/.*?)^```", text, flags=re.S | re.M)
    assert block, f"{ARCHITECTURE}: no tree block starting with deto_lammps/"
    lines = block.group(1).splitlines()
    stack = [(0, "deto_lammps")]  # (indent of the package's line, dotted name)
    names = []
    for line in lines[1:]:
        match = ENTRY.match(line)
        if not match:
            continue
        indent, name = len(match.group(1)), match.group(2)
        if indent == 0:  # a sibling of the package (templates/): the package's tree has ended
            break
        while stack and indent != stack[-1][0] + 2 and indent <= stack[-1][0]:
            stack.pop()
        if not stack or indent != stack[-1][0] + 2:
            continue  # a description's next line
        parent = stack[-1][1]
        if name == "(package)":
            names.append(parent)
        elif name.endswith("/"):
            names.append(f"{parent}.{name[:-1]}/")
            stack.append((indent, f"{parent}.{name[:-1]}"))
        else:
            names.append(f"{parent}.{name}")
    return names


def _defines_something(init: Path) -> bool:
    body = ast.parse(init.read_text()).body
    return any(not (isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant))
               and not (isinstance(node, ast.ImportFrom) and node.module == "__future__") for node in body)


def code_modules() -> set[str]:
    """Every module under deto_lammps/ as the tree names it; a package's ``__init__`` only where
    it holds more than a docstring."""
    names = set()
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            package = ".".join(parts[:-1])
            if package != "deto_lammps":
                names.add(package + "/")
            if _defines_something(path):
                names.add(package)
        else:
            names.add(".".join(parts))
    return names


def test_the_architecture_tree_names_every_module_and_no_other():
    documented, real = set(tree_entries(ARCHITECTURE.read_text())), code_modules()
    assert not real - documented, f"modules missing from {ARCHITECTURE.name}'s tree: {sorted(real - documented)}"
    assert not documented - real, f"{ARCHITECTURE.name}'s tree names modules that are not there: " \
                                  f"{sorted(documented - real)}"


def test_the_tree_parser_reads_packages_modules_and_descriptions():
    tree = ("```\ndeto_lammps/   layers\n  errors      one error\n  solvers/    equilibrium\n"
            "    (package)   make_engine\n                make_engine\n    lammps/     the engine\n"
            "      engine      one bond type,\n                  warm\n    path        load_path\n"
            "  cli/        the command\ntemplates/     model.in\n```\n")
    assert tree_entries(tree) == [
        "deto_lammps.errors", "deto_lammps.solvers/", "deto_lammps.solvers", "deto_lammps.solvers.lammps/",
        "deto_lammps.solvers.lammps.engine", "deto_lammps.solvers.path", "deto_lammps.cli/"]


def test_the_tree_lists_the_layers_bottom_up_as_the_layers_contract_top_down():
    contracts = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    layers = next(c for c in contracts if c["id"] == "layers")["layers"]
    top = [name.split(".")[1].rstrip("/") for name in tree_entries(ARCHITECTURE.read_text()) if name.count(".") == 1]
    # a layer "a | b" holds independent siblings, listed in the tree in that order
    assert list(dict.fromkeys(top)) == [m.strip() for layer in layers[::-1] for m in layer.split("|")]
