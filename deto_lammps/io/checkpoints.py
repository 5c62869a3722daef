"""checkpoint.npz: the state a run resumes from, written whole after a design iteration."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from deto_lammps.io.files import replacing

CHECKPOINT = "checkpoint.npz"


def save_checkpoint(directory: Path, iteration: int, next_chi: np.ndarray, positions: np.ndarray,
                    history: list[dict], elapsed: float) -> None:
    """State after design iteration ``iteration``: the next design to evaluate, the equilibria
    to warm-start from (``positions``: ``(L, N, dim)`` mm, one per load case), the history so
    far, and the seconds the run has taken."""
    with replacing(Path(directory) / CHECKPOINT, suffix=".npz") as tmp:
        np.savez(tmp, iteration=iteration, next_chi=next_chi, positions=positions, elapsed=elapsed,
                 history=json.dumps(history))


def load_checkpoint(directory: Path) -> dict[str, Any]:
    with np.load(Path(directory) / CHECKPOINT) as data:
        return {
            "iteration": int(data["iteration"]),
            "next_chi": data["next_chi"].copy(),
            # (L, N, dim); checkpoints of single-load runs before load cases existed hold (N, 2)
            "positions": data["positions"].copy() if data["positions"].ndim == 3 else data["positions"][None].copy(),
            "elapsed": float(data["elapsed"]),
            "history": json.loads(str(data["history"])),
        }
