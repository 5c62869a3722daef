"""Rigid-body modes of a lattice and which of them the supports leave free."""

from __future__ import annotations

import numpy as np

from deto_lammps.mechanics.lattice import Lattice


def rigid_body_modes(lattice: Lattice) -> dict[str, np.ndarray]:
    """The rigid-body modes of the lattice's dimension as ``(N, dim)`` displacement fields:
    translations along each axis, then rotations (about z in 2D; about x, y, z in 3D) about the
    centroid."""
    x = lattice.positions - lattice.positions.mean(axis=0)
    dim = lattice.dim
    modes = {}
    for a, c in enumerate(lattice.axes):
        u = np.zeros_like(x)
        u[:, a] = 1.0
        modes[f"{c} translation"] = u
    for axis, (a, b) in (("x", (1, 2)), ("y", (2, 0)), ("z", (0, 1))):
        if dim == 2 and axis != "z":
            continue
        u = np.zeros_like(x)
        u[:, a], u[:, b] = -x[:, b], x[:, a]
        modes["rotation" if dim == 2 else f"rotation about {axis}"] = u
    return modes


def rigid_modes_free(lattice: Lattice, fixed: np.ndarray) -> list[str]:
    """Rigid-body modes (translations, rotations: 3 in 2D, 6 in 3D) that the fixed components leave free."""
    i, c = np.nonzero(fixed)
    free = []
    held = np.zeros((len(i), 0))
    for name, mode in rigid_body_modes(lattice).items():
        trial = np.column_stack([held, mode[i, c]])
        if len(i) and np.linalg.matrix_rank(trial, tol=1e-9 * float(lattice.extent.max())) > held.shape[1]:
            held = trial
        else:
            free.append(name)
    return free


def harmless_translations(free: list[str], force: np.ndarray, lattice: Lattice) -> list[str]:
    """Free translations along an axis that no load pushes along: they do no work (two rollers,
    Fig. 13a); LAMMPS copes and the exact engines pin them."""
    return [m for m in free if m.endswith(" translation") and not force[:, lattice.axes.index(m[0])].any()]
