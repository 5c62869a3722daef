"""Files written whole or not at all: a temporary file beside the target, then a rename.

A reader (a plot script, OVITO, a resumed run) never sees half a file, and a write that fails
(disk full, read-only folder) leaves the old file as it was and names the file it could not write.
Their text tables (dumps, data files) are formatted ROWS_PER_WRITE rows at a time.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TextIO

import numpy as np

ROWS_PER_WRITE = 65_536
"""Rows ``write_rows`` formats at a time. The whole table formatted at once (np.savetxt into one
string) would hold every row's string, and glibc keeps some of those pages after each dump, on
rank 0 alone, whose peak is the run's (docs/performance.md). A chunk at a time keeps none."""


@contextmanager
def replacing(path: str | Path, suffix: str = "") -> Iterator[Path]:
    """A temporary path beside ``path`` to write to; on a clean exit it replaces ``path``.

    Hidden (``.NAME.tmp``) and removed on failure; one writer per file (rank 0 of a run, or a
    sweep's controller). ``suffix``: for writers that insist on one (``np.savez`` appends
    ``.npz`` to a name without it). An OSError names ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    except OSError as err:
        raise OSError(err.errno, err.strerror, str(path)) from err
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all."""
    with replacing(path) as tmp:
        tmp.write_text(text)


def write_rows(out: TextIO, columns: Sequence[np.ndarray], fmt: Sequence[str]) -> None:
    """The rows of ``columns`` (1D arrays of one length), one ``fmt`` per column, to ``out``."""
    n = len(columns[0])
    for start in range(0, n, ROWS_PER_WRITE):
        chunk = np.column_stack([c[start:start + ROWS_PER_WRITE] for c in columns])
        np.savetxt(out, chunk, fmt=list(fmt))
