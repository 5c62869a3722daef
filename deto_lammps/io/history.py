"""history.csv: one row per design iteration, written and flushed as the run goes.

Columns (units): iteration, c (J), strain_energy (J), external_work (J), volume_fraction,
max_change, minimizer_iterations, residual (kN), minimizer_seconds, seconds; then c_NAME (J) per
load case when there are several, and reaction_S_x, reaction_S_y (, reaction_S_z) (kN) per
[[supports]] entry, the objective's and constraints' columns of a posed problem, and last the
estimated relative errors error_c, error_c_NAME, error_objective, error_constraint_I and
error_reaction_S (``optim.accuracy``). Floats with 10 significant digits.
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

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


class HistoryWriter:
    """history.csv in a folder, opened anew with ``rows`` (a resumed run's checkpointed ones)."""

    def __init__(self, path: Path, columns: tuple[str, ...], rows: list[dict] = ()):
        self.columns = columns
        self._file = open(path, "w", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=columns)
        self._writer.writeheader()
        for row in rows:
            self._writer.writerow(self._formatted(row))
        self._file.flush()

    def _formatted(self, row: dict[str, Any]) -> dict[str, Any]:
        # a row checkpointed by an earlier version lacks the later columns (the error estimates)
        return {k: f"{row[k]:.10g}" if isinstance(row.get(k), float) else row.get(k, "") for k in self.columns}

    def write(self, row: dict[str, Any]) -> None:
        self._writer.writerow(self._formatted(row))
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def read_history(path: str | Path) -> dict[str, np.ndarray]:
    """history.csv -> {column: values per iteration} (units as above)."""
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in (rows[0] if rows else {})}
