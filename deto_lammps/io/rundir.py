"""What a run leaves behind, in one folder: history.csv, summary.json, dumps, the data file,
and the resolved case. Only MPI rank 0 writes. Files are written whole (temporary file then
rename), so a reader never sees half a file; history.csv grows a complete row per iteration.
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from deto_lammps.io.checkpoints import CHECKPOINT, HistoryJson, checkpoint_iteration, save_checkpoint
from deto_lammps.io.dumps import atom_types as types_of
from deto_lammps.io.dumps import write_dump
from deto_lammps.io.files import atomic_write
from deto_lammps.io.history import HISTORY_COLUMNS, HistoryWriter
from deto_lammps.io.lammps_data import write_data
from deto_lammps.io.locks import LOCK, RunLock, RunLocked, holder, in_use
from deto_lammps.mechanics.model import Model


class OutputExistsError(FileExistsError):
    """The output folder cannot take a new run: it exists and is not empty (no ``overwrite``)."""


class OutputFolderError(OutputExistsError):
    """The output folder cannot be created or written into (a file, under a file, no permission):
    refused as an existing folder is, before anything is written."""


def _not_empty(directory: Path) -> str | None:
    """The refusal of a folder that holds files (the lock file aside), else None."""
    if not any(p.name != LOCK for p in directory.iterdir()):
        return None
    hint = " or --resume to continue it" if (directory / CHECKPOINT).exists() else ""
    return (f"output folder {directory} exists and is not empty; pass --overwrite to replace it{hint}, "
            "or choose another --out")


def check_output_folder(directory: str | Path, overwrite: bool = False, probe: bool = True) -> None:
    """Whether a new run may write into ``directory``, asked before anything is built or written:
    ``OutputExistsError`` when it holds files and ``overwrite`` is not given, ``RunLocked`` when
    another process runs in it, ``OutputFolderError`` when it cannot be created or written into.
    Writes nothing, except with ``probe``: a missing folder is then created and removed again
    (only the folders it creates), to know that it can be (a serial run; MPI ranks that probed
    together would see each other's folders)."""
    directory = Path(directory)
    if directory.is_dir():
        if not os.access(directory, os.W_OK | os.X_OK):
            raise OutputFolderError(f"cannot write into the output folder {directory}: permission denied")
        if (current := holder(directory)) is not None:
            raise RunLocked(in_use(directory, current))
        if not overwrite and (refusal := _not_empty(directory)):
            raise OutputExistsError(refusal)
        return
    missing = [directory, *(p for p in directory.parents if not p.is_dir())]
    existing = missing[-1].parent  # the folder that the missing ones would be created in
    if blocking := next((p for p in missing if p.exists() or p.is_symlink()), None):
        raise OutputFolderError(f"cannot create the output folder {directory}: {blocking} is a file")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputFolderError(f"cannot create the output folder {directory}: {existing} is not writable "
                                "(permission denied or a read-only file system)")
    if not probe:
        return
    created = []
    try:
        for folder in reversed(missing):
            folder.mkdir()
            created.append(folder)
    except OSError as err:
        raise OutputFolderError(f"cannot create the output folder {directory}: {_reason(err, directory)}") from None
    finally:
        for folder in reversed(created):
            try:
                folder.rmdir()
            except OSError:
                pass


def _reason(err: OSError, directory: Path) -> str:
    """Why ``directory`` cannot be created, in words: which path is a file, or the system's reason."""
    if isinstance(err, (FileExistsError, NotADirectoryError)):
        blocking = next((p for p in (directory, *directory.parents) if p.exists() and not p.is_dir()), None)
        if blocking is not None:
            return f"{blocking} is a file"
    return err.strerror or str(err)


def folder_state(out_dir: Path, max_iterations: int | None = None) -> tuple[str, dict[str, Any] | None]:
    """What the run folder ``out_dir`` holds: 'finished' (with its summary), 'running' (another
    live process holds the folder), 'resumable' (interrupted, or cut off with a checkpoint) or
    'new'. A summary is the run's end only while the checkpoint is not past it (a resume that was
    cut off leaves the summary of the end it continued from), and an end at the iteration cap is
    no end for a case whose ``max_iterations`` raises it."""
    summary_file = out_dir / "summary.json"
    try:
        summary = json.loads(summary_file.read_text()) if summary_file.exists() else None
    except (OSError, ValueError):
        summary = None
    summary = summary if isinstance(summary, dict) else None
    if out_dir.exists() and holder(out_dir) is not None:
        return "running", summary
    resumable = (out_dir / "checkpoint.npz").exists() and (out_dir / "case.toml").exists()
    ended = summary is not None and summary.get("status") != "interrupted"
    if ended and resumable:
        done = summary.get("iterations")
        past = checkpoint_iteration(out_dir)
        raised = (summary.get("status") == "max_iterations" and max_iterations is not None
                  and isinstance(done, int) and max_iterations > done)
        ended = not raised and not (past is not None and isinstance(done, int) and past > done)
    if ended:
        return "finished", summary
    return ("resumable" if resumable else "new"), summary


class RunOutput:
    """The output folder of one run. ``enabled=False`` (MPI ranks > 0) makes every call a no-op.

    ``resume=True`` keeps the folder and rewrites history.csv with the checkpointed rows, so rows
    a killed run wrote after its last checkpoint do not appear twice. ``columns``: history
    columns after the standard ones (c_NAME per load case); ``atom_types``: instead of the model's.
    ``case``: the resolved case (``setup.case.Case``), whose ``to_dict()`` becomes case.toml."""

    def __init__(self, directory: str | Path, case, model: Model, overwrite: bool = False, enabled: bool = True,
                 resume_history: list[dict] | None = None, columns: list[str] | None = None,
                 atom_types: np.ndarray | None = None):
        self.dir = Path(directory)
        self.atom_types = types_of(model.fixed, model.force) if atom_types is None else atom_types
        self.columns = HISTORY_COLUMNS + tuple(columns or ())
        self.case = case
        self.model = model
        self.enabled = enabled
        self._history = None
        self._history_json = HistoryJson()
        self.lock = None
        if not enabled:
            return
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OutputFolderError(f"cannot create the output folder {self.dir}: {_reason(err, self.dir)}") from None
        try:
            self.lock = RunLock(self.dir).acquire()  # RunLocked when another live process writes here
        except OSError as err:
            raise OutputFolderError(f"cannot write into the output folder {self.dir}: {err.strerror or err}") from None
        if self.lock.note:
            print(f"deto: note: {self.dir}: {self.lock.note}", file=sys.stderr, flush=True)
        try:
            self._prepare(case, model, overwrite, resume_history)
        except BaseException:
            self.lock.release()
            raise

    def _prepare(self, case, model: Model, overwrite: bool, resume_history: list[dict] | None) -> None:
        if resume_history is not None:
            self.dumps = self.dir / "dumps"
            self._open_history(resume_history)
            return
        if not overwrite and (refusal := _not_empty(self.dir)):
            raise OutputExistsError(refusal)
        self.dumps = self.dir / "dumps"
        self.dumps.mkdir(parents=True, exist_ok=True)
        for stale in ("summary.json", "history.csv", "design.png", "convergence.png", "stress.png",
                      "design_01.png", "deformed.png", CHECKPOINT):
            (self.dir / stale).unlink(missing_ok=True)
        for stale in [*self.dir.glob("final*.dump"), *self.dir.glob("lammps.*.log")]:
            stale.unlink()
        for stale in self.dumps.glob("*.dump"):
            stale.unlink()
        atomic_write(self.dir / "case.toml", tomli_w.dumps(case.to_dict()))
        write_data(self.dir / "model.data", model, title=f"deto_lammps case {case.name}", atom_types=self.atom_types)
        self._open_history([])

    def _open_history(self, rows: list[dict]) -> None:
        self._history = HistoryWriter(self.dir / "history.csv", self.columns, rows)

    def checkpoint(self, iteration: int, next_chi: np.ndarray, positions: np.ndarray, history: list[dict],
                   elapsed: float, solver_states: list[dict | None] | None = None,
                   law_elongation: np.ndarray | None = None, optimizer_state: dict | None = None,
                   final: dict | None = None) -> None:
        if self.enabled:
            save_checkpoint(self.dir, iteration, next_chi, positions, self._history_json(history), elapsed,
                            solver_states, law_elongation, optimizer_state, final)

    def history_row(self, row: dict[str, Any]) -> None:
        if self._history is None:
            return
        self._history.write(row)

    def dump(
        self, name: str, iteration: int, chi: np.ndarray, positions: np.ndarray, extra: dict | None = None
    ) -> None:
        """``DIR/name``: per-atom ``id type x y z chi ux uy`` (3D: ``... ux uy uz``, + ``extra``
        columns) on the deformed positions (mm)."""
        if not self.enabled:
            return
        u = positions - self.model.lattice.positions
        columns = {"chi": chi, **{f"u{c}": u[:, a] for a, c in enumerate(self.model.lattice.axes)}, **(extra or {})}
        write_dump(self.dir / name, iteration, positions, self.atom_types, columns)

    def summary(self, summary: dict[str, Any]) -> None:
        if not self.enabled:
            return
        atomic_write(self.dir / "summary.json", json.dumps(summary, indent=2) + "\n")

    def close(self) -> None:
        if self._history is not None:
            self._history.close()
            self._history = None
        if self.lock is not None:
            self.lock.release()
