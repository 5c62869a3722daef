"""A focused lint of the documentation's Markdown for what Python-Markdown (mkdocs) reads
differently from CommonMark, so that a page that looks right on a code host breaks on the site.

    python docs/check_markdown.py [FILE ...]      # default: README.md and docs/**/*.md

Python-Markdown takes a list item's content at 4 spaces past its marker, whatever the marker's
width. A paragraph, code block or nested list meant to belong to an item but indented 1-3 spaces
past the marker ends the list instead, and the next item is then glued to that paragraph as
literal text ("... are included. * **The 0-1 design** ..."). Flagged:

* after a blank line inside a list, a line indented more than the item's marker but less than
  the marker + 4 (a continuation or a fence under-indented);
* a nested list marker indented more than its parent's marker but less than the parent + 4;
* a list item straight after (no blank line) a second paragraph of the item before: glued to it.

Fenced code blocks are skipped. Exit 1 with ``FILE:LINE: message`` lines when anything is found.
tests/test_docs.py runs it on every page.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LIST_MARKER = re.compile(r"^( *)(?:[*+-]|\d+[.)])( +|$)")
FENCE = re.compile(r"^ *(```|~~~)")
TAB = 4


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip(" "))


def lint(text: str) -> list[tuple[int, str]]:
    """(line number, message) of each under-indented list continuation or nested list."""
    problems: list[tuple[int, str]] = []
    items: list[int] = []  # marker indents of the open list items, outermost first
    fence: str | None = None
    blank_before = False
    later_block = False  # the current item has had a block after a blank line
    for number, line in enumerate(text.splitlines(), 1):
        if fence:
            if line.strip().startswith(fence):
                fence = None
            continue
        if not line.strip():
            blank_before = True
            continue
        indent = _indent(line)
        marker = LIST_MARKER.match(line)
        if not marker and not blank_before:
            pass  # a paragraph's next line (lazy continuation): Python-Markdown reads it as written
        elif marker:
            if items and later_block and not blank_before:
                problems.append((number, "list item right after a paragraph that followed a blank line "
                                         "inside the item before: Python-Markdown glues it to that "
                                         "paragraph as text; put a blank line before it"))
            later_block = False
            if items and indent > items[-1] and indent < items[-1] + TAB:
                problems.append((number, f"nested list indented {indent - items[-1]} spaces past its "
                                         f"parent's marker; Python-Markdown needs {TAB}"))
            while items and indent <= items[-1]:
                items.pop()
            items.append(indent)
        elif items and indent <= items[-1]:
            items.clear()  # a paragraph at the list's own indent or less: the list has ended
            later_block = False
        elif items and blank_before and indent >= items[-1] + TAB:
            later_block = True  # a second paragraph (or code) of the item
        elif items and indent < items[-1] + TAB:
            problems.append((number, f"list continuation indented {indent - items[-1]} spaces past its "
                                     f"item's marker; Python-Markdown needs {TAB} (or the list ends here)"))
            items.clear()
        m = FENCE.match(line)
        if m:
            fence = m.group(1)
        blank_before = False
    return problems


def default_files() -> list[Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").rglob("*.md"))]


def main(argv: list[str] | None = None) -> int:
    files = [Path(a) for a in (argv if argv is not None else sys.argv[1:])] or default_files()
    found = 0
    for path in files:
        for number, message in lint(path.read_text()):
            print(f"{path}:{number}: {message}")
            found += 1
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
