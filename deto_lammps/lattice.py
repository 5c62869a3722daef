"""Hexagonal close packing of disks in a rectangle, and its nearest-neighbour bonds.

Lengths are in mm (any consistent length unit works: nothing here depends on it).

Row ``j`` (from the bottom, ``j = 0 .. nely-1``) sits at ``y = (j + 1/2) sqrt(3)/2 D``.
Even rows hold ``nelx`` disks centred at ``x = (i + 1/2) D``; odd rows hold ``nelx - 1`` disks
at ``x = (i + 1) D``. The rows are symmetric about ``x = nelx D / 2`` and the lattice fills the
domain ``(nelx D) x (sqrt(3)/2 D nely)`` of the paper (Sect. 3.2, footnote 2).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import Delaunay, cKDTree

ROW_PITCH = np.sqrt(3.0) / 2.0


def particle_count(nelx: int, nely: int) -> int:
    """Number of disks, the paper's formula (footnote 2)."""
    if nely % 2 == 0:
        return int(round((nelx - 0.5) * nely))
    return int(round((nelx - 0.5) * (nely - 1) + nelx))


@dataclass(frozen=True)
class Lattice:
    """Particle positions ``(N, 2)`` in mm and bonds ``(M, 2)`` as particle indices (i < j)."""

    nelx: int
    nely: int
    diameter: float
    positions: np.ndarray
    bonds: np.ndarray

    @property
    def n_particles(self) -> int:
        return len(self.positions)

    @property
    def n_bonds(self) -> int:
        return len(self.bonds)

    @property
    def width(self) -> float:
        """Domain width nelx D, mm."""
        return self.nelx * self.diameter

    @property
    def height(self) -> float:
        """Domain height sqrt(3)/2 D nely, mm."""
        return ROW_PITCH * self.diameter * self.nely

    @property
    def area(self) -> float:
        """Domain area V_tot / tz, mm^2."""
        return self.width * self.height

    @cached_property
    def tree(self) -> cKDTree:
        return cKDTree(self.positions)

    @cached_property
    def bond_vectors(self) -> np.ndarray:
        """Undeformed bond vectors x_j - x_i, ``(M, 2)`` mm; each has length D."""
        return self.positions[self.bonds[:, 1]] - self.positions[self.bonds[:, 0]]

    @cached_property
    def triangles(self) -> np.ndarray:
        """``(T, 3)`` particle indices of the elementary triangles (all three sides bonds),
        counter-clockwise in the undeformed lattice."""
        if self.n_particles < 3 or self.nely < 2:
            return np.zeros((0, 3), dtype=np.int64)
        tri = Delaunay(self.positions).simplices
        x = self.positions
        sides = np.stack([np.hypot(*(x[tri[:, a]] - x[tri[:, b]]).T) for a, b in ((0, 1), (1, 2), (2, 0))], axis=1)
        tri = tri[np.all(sides < 1.01 * self.diameter, axis=1)]  # drop hull slivers at indented rows
        area = signed_areas(x, tri)
        tri[area < 0] = tri[area < 0][:, [0, 2, 1]]
        return tri.astype(np.int64)

    def pairs_within(self, radius: float) -> np.ndarray:
        """All pairs ``(i, j)``, i < j, closer than ``radius`` (mm), as an ``(K, 2)`` array."""
        pairs = self.tree.query_pairs(radius, output_type="ndarray")
        if len(pairs) == 0:
            return np.zeros((0, 2), dtype=np.int64)
        pairs = np.sort(pairs, axis=1)
        return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def signed_areas(positions: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Signed areas (mm^2) of triangles ``(T, 3)``; negative once a triangle has turned inside out."""
    a, b, c = (positions[triangles[:, i]] for i in range(3))
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


def hexagonal_lattice(nelx: int, nely: int, diameter: float = 1.0) -> Lattice:
    """Build the paper's lattice: ``nelx`` disks in even rows, ``nelx - 1`` in odd rows."""
    if nelx < 2 or nely < 1:
        raise ValueError(f"need nelx >= 2 and nely >= 1, got nelx={nelx}, nely={nely}")
    rows = np.arange(nely)
    per_row = np.where(rows % 2 == 0, nelx, nelx - 1)
    row_of = np.repeat(rows, per_row)
    start = np.concatenate(([0], np.cumsum(per_row)[:-1]))
    column = np.arange(per_row.sum()) - np.repeat(start, per_row)
    x = (column + np.where(row_of % 2 == 0, 0.5, 1.0)) * diameter
    y = (row_of + 0.5) * ROW_PITCH * diameter
    positions = np.column_stack([x, y])
    # Nearest neighbours sit at exactly D; second neighbours at sqrt(3) D.
    bonds = cKDTree(positions).query_pairs(1.01 * diameter, output_type="ndarray")
    bonds = np.sort(bonds, axis=1) if len(bonds) else np.zeros((0, 2), dtype=np.int64)
    bonds = bonds[np.lexsort((bonds[:, 1], bonds[:, 0]))].astype(np.int64)
    return Lattice(nelx, nely, float(diameter), positions, bonds)
