"""What a run leaves behind, in one folder: history.csv, summary.json, dumps, the data file,
and the resolved case. Only MPI rank 0 writes. Files are written whole (temporary file then
rename), so a reader never sees half a file; history.csv grows a complete row per iteration.
"""

from __future__ import annotations

import csv
import json
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from deto_lammps.io.locks import LOCK, RunLock
from deto_lammps.setup.case import Case
from deto_lammps.setup.model import Model
from deto_lammps.solvers.lammps.inputs import atomic_write, write_data, write_dump

HISTORY_COLUMNS = (
    "iteration",
    "c",
    "strain_energy",
    "external_work",
    "volume_fraction",
    "max_change",
    "minimizer_iterations",
    "residual",
    "minimizer_seconds",
    "seconds",
)


class OutputExistsError(FileExistsError):
    pass


CHECKPOINT = "checkpoint.npz"


def save_checkpoint(directory: Path, iteration: int, next_chi: np.ndarray, positions: np.ndarray,
                    history: list[dict], elapsed: float) -> None:
    """State after design iteration ``iteration``: the next design to evaluate, the equilibria
    to warm-start from (``positions``: ``(L, N, dim)`` mm, one per load case), the history so far.
    Written whole (temporary file, then rename)."""
    tmp = directory / f".{CHECKPOINT}.tmp.npz"
    try:
        np.savez(tmp, iteration=iteration, next_chi=next_chi, positions=positions, elapsed=elapsed,
                 history=json.dumps(history))
        os.replace(tmp, directory / CHECKPOINT)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise OSError(err.errno, err.strerror, str(directory / CHECKPOINT)) from err


def load_checkpoint(directory: Path) -> dict[str, Any]:
    with np.load(directory / CHECKPOINT) as data:
        return {
            "iteration": int(data["iteration"]),
            "next_chi": data["next_chi"].copy(),
            # (L, N, dim); checkpoints of single-load runs before load cases existed hold (N, 2)
            "positions": data["positions"].copy() if data["positions"].ndim == 3 else data["positions"][None].copy(),
            "elapsed": float(data["elapsed"]),
            "history": json.loads(str(data["history"])),
        }


class RunOutput:
    """The output folder of one run. ``enabled=False`` (MPI ranks > 0) makes every call a no-op.

    ``resume=True`` keeps the folder and rewrites history.csv with the checkpointed rows, so rows
    a killed run wrote after its last checkpoint do not appear twice. ``columns``: history
    columns after the standard ones (c_NAME per load case); ``atom_types``: instead of the model's."""

    def __init__(self, directory: str | Path, case: Case, model: Model, overwrite: bool = False, enabled: bool = True,
                 resume_history: list[dict] | None = None, columns: list[str] | None = None,
                 atom_types: np.ndarray | None = None):
        self.dir = Path(directory)
        self.atom_types = model.atom_types if atom_types is None else atom_types
        self.columns = HISTORY_COLUMNS + tuple(columns or ())
        self.case = case
        self.model = model
        self.enabled = enabled
        self._history = None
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

    def _prepare(self, case: Case, model: Model, overwrite: bool, resume_history: list[dict] | None) -> None:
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
        self._history_file = open(self.dir / "history.csv", "w", newline="")
        self._history = csv.DictWriter(self._history_file, fieldnames=self.columns)
        self._history.writeheader()
        for row in rows:
            self._history.writerow({k: _fmt(row[k]) for k in self.columns})
        self._history_file.flush()

    def checkpoint(self, iteration: int, next_chi: np.ndarray, positions: np.ndarray, history: list[dict],
                   elapsed: float) -> None:
        if self.enabled:
            save_checkpoint(self.dir, iteration, next_chi, positions, history, elapsed)

    def history_row(self, row: dict[str, Any]) -> None:
        if self._history is None:
            return
        self._history.writerow({k: _fmt(row[k]) for k in self.columns})
        self._history_file.flush()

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
            self._history_file.close()
            self._history = None
        if self.lock is not None:
            self.lock.release()


def _fmt(value):
    if isinstance(value, float):
        return f"{value:.10g}"
    return value



