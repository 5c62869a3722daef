"""House rules the source keeps, checked on its syntax tree (no import of the package)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "deto_lammps"
MAX_FUNCTION_LINES = 80
"""The longest a function or method may be: from its ``def`` line to its last, docstring included."""


def long_functions(root: Path = PACKAGE, limit: int = MAX_FUNCTION_LINES) -> dict[str, int]:
    """``{"path:Class.method": lines}`` of every function or method under ``root`` longer than ``limit``."""
    found = {}

    def visit(node: ast.AST, where: str, prefix: str) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = child.end_lineno - child.lineno + 1
                if lines > limit:
                    found[f"{where}:{prefix}{child.name}"] = lines
                visit(child, where, f"{prefix}{child.name}.")
            elif isinstance(child, ast.ClassDef):
                visit(child, where, f"{prefix}{child.name}.")
            else:
                visit(child, where, prefix)

    for path in sorted(root.rglob("*.py")):
        visit(ast.parse(path.read_text(), filename=str(path)), path.relative_to(root.parent).as_posix(), "")
    return found


def test_no_function_is_longer_than_the_limit():
    too_long = long_functions()
    assert not too_long, (f"functions longer than {MAX_FUNCTION_LINES} lines (split them into named helpers): "
                          + ", ".join(f"{name} ({n})" for name, n in too_long.items()))


def test_the_count_sees_methods_and_nested_functions(tmp_path):
    body = "\n".join(f"    x{i} = {i}" for i in range(MAX_FUNCTION_LINES))
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "m.py").write_text(f"class C:\n    def f(self):\n    {body.replace(chr(10), chr(10) + '    ')}\n"
                                   f"def g():\n    def inner():\n    {body.replace(chr(10), chr(10) + '    ')}\n")
    assert long_functions(tmp_path / "pkg") == {"pkg/m.py:C.f": MAX_FUNCTION_LINES + 1,
                                                "pkg/m.py:g": MAX_FUNCTION_LINES + 2,
                                                "pkg/m.py:g.inner": MAX_FUNCTION_LINES + 1}
