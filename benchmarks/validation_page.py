"""Where the validation benchmarks write their pages: docs/validation/NAME.md, headed by the
command that regenerates the page and the commit it came from, figures in docs/figures/."""

from __future__ import annotations

import subprocess
from datetime import date
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = ROOT / "docs" / "validation"
FIGURES = ROOT / "docs" / "figures"


def _commit() -> str:
    """HEAD when the page is written (the benchmark's own outputs make the tree dirty: not shown)."""
    done = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return done.stdout.strip() or "unknown"


def write_page(name: str, text: str, command: str) -> Path:
    """docs/validation/NAME.md from a benchmark's Markdown ``text`` (its figure links relative to
    docs/, as ``figures/x.png``), headed by how it was made."""
    from deto_lammps import __version__

    body = text.replace("](figures/", "](../figures/")
    title, _, rest = body.partition("\n")
    header = (f'\n!!! info "How this page is made"\n    Regenerate it with `{command}`. Produced on {date.today()} by '
              f"deto_lammps {__version__} at commit `{_commit()}`.\n")
    path = PAGES / f"{name}.md"
    PAGES.mkdir(parents=True, exist_ok=True)
    path.write_text(f"{title}\n{header}{rest}")
    return path
