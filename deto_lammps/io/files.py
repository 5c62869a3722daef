"""Files written whole or not at all: a temporary file beside the target, then a rename.

A reader (a plot script, OVITO, a resumed run) never sees half a file, and a write that fails
(disk full, read-only folder) leaves the old file as it was and names the file it could not write.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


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
