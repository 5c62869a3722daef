"""Where the validation benchmarks write their pages: docs/validation/NAME.md, headed by the
command that regenerates the page and the commit it came from, figures in docs/figures/.

Each page starts with its title, then one machine-readable line that
tests/test_validation_pages.py reads::

    <!-- generated: commit=<40-hex sha> command="python benchmarks/x.py" paths="deto_lammps/solvers deto_lammps/optim" stale_after=0 -->

and a visible box saying the same. ``commit`` is HEAD when the page was written (the code its
figures come from: commit the code first, then generate, then commit the page); ``paths`` are the
folders whose later changes make the figures stale; ``stale_after`` is how many such later
commits the page tolerates without naming them (0: every one must be named). A developer who
changes those paths and judges that a page's figures do not move names the commit under the
header, with the reason::

    <!-- accepted: commit=<sha> reason="renames a private helper; no solver path changes" -->

Regenerating the page drops the accepted lines (they name commits the new figures include).
"""

from __future__ import annotations

import subprocess
from datetime import date
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAGES = ROOT / "docs" / "validation"
FIGURES = ROOT / "docs" / "figures"
STALE_PATHS = ("deto_lammps/solvers", "deto_lammps/optim")


def _git(*args: str) -> str:
    done = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True)
    return done.stdout.strip() if done.returncode == 0 else ""


def _commit() -> str:
    """HEAD when the page is written, ``+dirty`` when deto_lammps/ has uncommitted changes (the
    figures then come from no commit; the staleness test refuses such a page). The benchmark's
    own outputs (docs/, benchmarks/results/) make the tree dirty too and do not count."""
    head = _git("rev-parse", "HEAD") or "unknown"
    return head + ("+dirty" if _git("status", "--porcelain", "--", "deto_lammps") else "")


def header(command: str, paths: tuple[str, ...] = STALE_PATHS, stale_after: int = 0) -> str:
    """The machine-readable header line and the visible box, for a page made by ``command`` now."""
    from deto_lammps import __version__

    commit = _commit()
    line = (f'<!-- generated: commit={commit} command="{command}" paths="{" ".join(paths)}" '
            f"stale_after={stale_after} -->")
    watched = " or ".join(f"`{p}/`" for p in paths)
    box = (f'!!! info "How this page is made"\n    Regenerate it with `{command}`. Produced on {date.today()} by '
           f"deto_lammps {__version__} at commit `{commit[:10]}`. Its figures are stale after any later "
           f"change to {watched} that is not listed as accepted in the page's source "
           "(`tests/test_validation_pages.py` checks it).\n")
    return f"{line}\n\n{box}"


def write_page(name: str, text: str, command: str, paths: tuple[str, ...] = STALE_PATHS) -> Path:
    """docs/validation/NAME.md from a benchmark's Markdown ``text`` (its figure links relative to
    docs/, as ``figures/x.png``), headed by how it was made."""
    body = text.replace("](figures/", "](../figures/")
    title, _, rest = body.partition("\n")
    path = PAGES / f"{name}.md"
    PAGES.mkdir(parents=True, exist_ok=True)
    path.write_text(f"{title}\n{header(command, paths)}{rest}")
    return path
