"""What a run leaves behind, in one folder: history.csv, summary.json, dumps, the data file,
and the resolved case. Only MPI rank 0 writes. Files are written whole (temporary file then
rename), so a reader never sees half a file; history.csv grows a complete row per iteration.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from deto_lammps.io.checkpoints import CHECKPOINT, HistoryJson, save_checkpoint
from deto_lammps.io.dumps import atom_types as types_of
from deto_lammps.io.dumps import write_dump
from deto_lammps.io.files import atomic_write
from deto_lammps.io.history import HISTORY_COLUMNS, HistoryWriter
from deto_lammps.io.lammps_data import write_data
from deto_lammps.io.locks import LOCK, RunLock
from deto_lammps.mechanics.model import Model


class OutputExistsError(FileExistsError):
    pass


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
        self.lock = RunLock(self.dir).acquire()  # RunLocked when another live process writes here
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
        if any(p.name != LOCK for p in self.dir.iterdir()) and not overwrite:
            hint = " or --resume to continue it" if (self.dir / CHECKPOINT).exists() else ""
            raise OutputExistsError(
                f"output folder {self.dir} exists and is not empty; pass --overwrite to replace it{hint}, "
                "or choose another --out"
            )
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
