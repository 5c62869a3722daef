"""LAMMPS text dumps (``dump custom`` layout): what OVITO opens, one file per design iteration.

Lengths in mm; columns ``id type x y z`` then per-atom values (chi, displacements ux uy (uz) in
mm, stress in GPa when asked). The atom types mark what the case does to a particle, so OVITO
can colour supports and loads: ``FREE``, ``SUPPORTED``, ``LOADED`` (loaded in any load case).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from deto_lammps.io.files import replacing, write_rows

FREE, SUPPORTED, LOADED = 1, 2, 3


def atom_types(fixed: np.ndarray, *forces: np.ndarray) -> np.ndarray:
    """``(N,)`` atom types from the held components ``(N, dim)`` and the loads ``(N, dim)`` of
    each load case: LOADED where any load case loads a particle, else SUPPORTED where a
    component is held, else FREE."""
    types = np.full(len(fixed), FREE, dtype=np.int64)
    types[fixed.any(axis=1)] = SUPPORTED
    for force in forces:
        types[(force != 0).any(axis=1)] = LOADED
    return types


def xyz(positions: np.ndarray) -> np.ndarray:
    """``(N, 3)`` positions for LAMMPS and OVITO: z = 0 for a 2D lattice."""
    return positions if positions.shape[1] == 3 else np.column_stack([positions, np.zeros(len(positions))])


def write_dump(
    path: str | Path,
    step: int,
    positions: np.ndarray,
    types: np.ndarray,
    columns: dict[str, np.ndarray],
    box: np.ndarray | None = None,
) -> Path:
    """A dump with ``id type x y z`` and extra per-atom ``columns``, written atomically. ``step``
    is the design iteration, so OVITO animates a sequence of dumps over iterations. Positions
    ``(N, 2)`` (z = 0) or ``(N, 3)`` in mm."""
    path = Path(path)
    n = len(positions)
    if box is None:
        lo, hi = positions.min(axis=0), positions.max(axis=0)
        pad = 0.5 * max(float((hi - lo).max()), 1.0) * 1e-3 + 1.0
        box = np.array([[lo[a] - pad, hi[a] + pad] for a in range(positions.shape[1])] + [[-0.5, 0.5]] * (3 - positions.shape[1]))
    coordinates = [positions[:, a] for a in range(positions.shape[1])] + [np.zeros(n)] * (3 - positions.shape[1])
    with replacing(path) as tmp, open(tmp, "w") as out:
        out.write(f"ITEM: TIMESTEP\n{step}\nITEM: NUMBER OF ATOMS\n{n}\nITEM: BOX BOUNDS ss ss pp\n")
        for lo, hi in box:
            out.write(f"{lo:.16g} {hi:.16g}\n")
        out.write(f"ITEM: ATOMS id type x y z {' '.join(columns)}\n")
        write_rows(out, [np.arange(1, n + 1), types, *coordinates, *columns.values()],
                   ["%d", "%d"] + ["%.10g"] * (3 + len(columns)))
    return path


def read_dump(path: str | Path) -> tuple[int, dict[str, np.ndarray]]:
    """A single-frame text dump -> (timestep, {column: values}), rows sorted by atom id, in the
    file's units (mm for positions and displacements). Positions are as written (MDAnalysis'
    dump reader, by contrast, shifts them to a zero box origin)."""
    lines = Path(path).read_text().splitlines()
    step = int(lines[lines.index("ITEM: TIMESTEP") + 1])
    header = next(i for i, s in enumerate(lines) if s.startswith("ITEM: ATOMS"))
    names = lines[header].split()[2:]
    table = np.loadtxt(lines[header + 1 :], ndmin=2)
    table = table[np.argsort(table[:, names.index("id")])]
    return step, {name: table[:, j] for j, name in enumerate(names)}
