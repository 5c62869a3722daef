"""Close packings of equal particles and their nearest-neighbour bonds: disks on a hexagonal
lattice in 2D (``hex``), spheres on a face-centred cubic lattice in 3D (``fcc``).

Lengths are in mm (any consistent length unit works: nothing here depends on it). A lattice
carries its dimension (``Lattice.dim``, the width of ``positions``); the rest of the code asks it
instead of branching on 2D or 3D.

``hex``: row ``j`` (from the bottom, ``j = 0 .. nely-1``) sits at ``y = (j + 1/2) sqrt(3)/2 D``.
Even rows hold ``nelx`` disks centred at ``x = (i + 1/2) D``; odd rows hold ``nelx - 1`` disks
at ``x = (i + 1) D``. The rows are symmetric about ``x = nelx D / 2`` and the lattice fills the
domain ``(nelx D) x (sqrt(3)/2 D nely)`` of the paper (Sect. 3.2, footnote 2).

``fcc``: ``nelz`` close-packed layers of that hexagonal lattice stacked ABC along z, layer ``k``
at ``z = (k + 1/2) sqrt(2/3) D``. Layer B (``k mod 3 = 1``) sits over the hollows of A, shifted
by ``(D/2, sqrt(3)/6 D)``, so its even rows are the short ones; layer C (``k mod 3 = 2``) is
shifted by ``(0, sqrt(3)/3 D)``. Every sphere touches 12 others in the interior (6 in its layer,
3 above, 3 below). The domain is ``(nelx D) x (sqrt(3)/2 D nely) x (sqrt(2/3) D nelz)``, the
volume per sphere of an FCC packing ``D^3 / sqrt(2)`` times (1 + O(1/nelx)). A single layer
(``nelz = 1``) is the 2D lattice at ``z = sqrt(1/6) D``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from deto_lammps.mechanics.network import Mirrors, bond_vectors

ROW_PITCH = np.sqrt(3.0) / 2.0
"""Distance between rows of a hexagonal layer, in D."""
LAYER_PITCH = np.sqrt(2.0 / 3.0)
"""Distance between close-packed layers of the FCC packing, in D."""
LATTICES = ("hex", "fcc")


def _layer_count(nelx: int, nely: int, short_first: bool) -> int:
    """Disks of one hexagonal layer whose row 0 is long (``nelx``) or short (``nelx - 1``)."""
    long_rows = (nely + 1) // 2 if not short_first else nely // 2
    return long_rows * nelx + (nely - long_rows) * (nelx - 1)


def particle_count(nelx: int, nely: int, nelz: int | None = None) -> int:
    """Number of particles. ``hex`` (``nelz`` None): the paper's formula (footnote 2),
    (nelx - 1/2) nely for even nely and (nelx - 1/2)(nely - 1) + nelx for odd nely. ``fcc``: the
    sum over the layers; A and C layers are that 2D lattice, B layers (k mod 3 = 1) start with a
    short row: (nelx - 1/2) nely for even nely, (nelx - 1/2)(nely + 1) - nelx for odd nely.
    About nelx nely nelz."""
    if nelz is None:
        return _layer_count(nelx, nely, False)
    b_layers = (nelz + 1) // 3
    return (nelz - b_layers) * _layer_count(nelx, nely, False) + b_layers * _layer_count(nelx, nely, True)


@dataclass(frozen=True)
class Lattice:
    """Particle positions ``(N, dim)`` in mm and bonds ``(M, 2)`` as particle indices (i < j)."""

    nelx: int
    nely: int
    diameter: float
    positions: np.ndarray
    bonds: np.ndarray
    nelz: int = 1
    kind: str = "hex"
    particle_measure: float | None = None
    """Area (2D, mm^2) or volume (3D, mm^3) each particle stands for; None: the domain's
    measure over N (the paper's V_tot / N). A lattice cut to a domain keeps its uncut box's."""
    mirrors: Mirrors | None = None
    """Bonds between a particle and its own mirror image across a symmetry plane (a half model)."""
    bond_weights: np.ndarray | None = None
    """``(M,)`` the share of each bond a half model holds (1/2 for a bond lying in a plane or
    crossing it); None: all 1."""
    particle_weights: np.ndarray | None = None
    """``(N,)`` the share of each particle a half model holds (1/2 on a plane, 1/4 on two); None: all 1."""

    @property
    def dim(self) -> int:
        """2 (disks in the plane) or 3 (spheres)."""
        return int(self.positions.shape[1])

    @property
    def axes(self) -> str:
        """The names of the coordinate axes: 'xy' or 'xyz'."""
        return "xyz"[: self.dim]

    @property
    def n_particles(self) -> int:
        return len(self.positions)

    @property
    def n_bonds(self) -> int:
        return len(self.bonds)

    @property
    def folded(self) -> bool:
        """Whether it stands for a larger structure: particles or bonds with weights, or mirror bonds."""
        return self.mirrors is not None or self.bond_weights is not None or self.particle_weights is not None

    @property
    def n_regular_bonds(self) -> int:
        """Bonds between two particles: all but the mirror bonds, which come last."""
        return self.n_bonds - (0 if self.mirrors is None else len(self.mirrors.rows))

    @property
    def width(self) -> float:
        """Domain width nelx D, mm."""
        return self.nelx * self.diameter

    @property
    def height(self) -> float:
        """Domain height sqrt(3)/2 D nely, mm."""
        return ROW_PITCH * self.diameter * self.nely

    @property
    def depth(self) -> float:
        """Domain depth sqrt(2/3) D nelz (fcc), mm; 0 in 2D."""
        return LAYER_PITCH * self.diameter * self.nelz if self.dim == 3 else 0.0

    @property
    def extent(self) -> np.ndarray:
        """Domain lengths along each axis, ``(dim,)`` mm."""
        return np.array([self.width, self.height, self.depth][: self.dim])

    @property
    def area(self) -> float:
        """Domain area V_tot / tz (2D), mm^2."""
        return self.width * self.height

    @property
    def measure(self) -> float:
        """Domain area (2D, mm^2) or volume (3D, mm^3)."""
        return float(np.prod(self.extent))

    @property
    def face_depth(self) -> np.ndarray:
        """``(dim,)`` mm: how far from the extreme coordinate a particle still belongs to a face
        of the domain (the rows of a layer start at D/2 or D; fcc layers shift rows by D/sqrt(12))."""
        d = self.diameter
        if self.dim == 2:
            return np.array([0.5 * d, 0.0])
        return np.array([0.5 * d, (min(self.nelz, 3) - 1) * ROW_PITCH * d / 3, 0.0])

    @property
    def volume_per_particle(self) -> float:
        """V_tot / N, mm^2 (2D, per unit thickness) or mm^3 (3D)."""
        return self.particle_measure if self.particle_measure is not None else self.measure / self.n_particles

    @cached_property
    def tree(self) -> cKDTree:
        return cKDTree(self.positions)

    @cached_property
    def bond_vectors(self) -> np.ndarray:
        """Undeformed bond vectors x_j - x_i, ``(M, dim)`` mm; each has length D."""
        return bond_vectors(self.positions, self.bonds, self.mirrors)

    @cached_property
    def triangles(self) -> np.ndarray:
        """``(T, 3)`` particle indices of the elementary triangles of a 2D lattice (all three sides
        bonds), counter-clockwise in the undeformed lattice."""
        if self.dim != 2:
            raise ValueError("triangles: a 2D lattice's; a 3D lattice has simplices (tetrahedra)")
        # every side a bond: the 3-cliques of the bond graph, the triangles of a Delaunay
        # triangulation without its slivers, far faster and without qhull's memory
        # (docs/performance.md)
        tri = _cliques(self.bonds[: self.n_regular_bonds], self.n_particles, 3)
        area = signed_measures(self.positions, tri)
        tri[area < 0] = tri[area < 0][:, [0, 2, 1]]
        return tri

    @cached_property
    def simplices(self) -> np.ndarray:
        """``(S, dim + 1)`` the elementary simplices, every edge a bond, positively oriented in the
        undeformed lattice: triangles in 2D, the regular tetrahedra of the FCC packing in 3D.
        A simplex whose signed measure turns negative has been turned inside out."""
        if self.dim == 2:
            return self.triangles
        tet = _cliques(self.bonds[: self.n_regular_bonds], self.n_particles, 4)  # no mirror bond (i, i)
        vol = signed_measures(self.positions, tet)
        tet[vol < 0] = tet[vol < 0][:, [0, 2, 1, 3]]
        return tet

    def pairs_within(self, radius: float) -> np.ndarray:
        """All pairs ``(i, j)``, i < j, closer than ``radius`` (mm), as an ``(K, 2)`` array."""
        pairs = self.tree.query_pairs(radius, output_type="ndarray")
        if len(pairs) == 0:
            return np.zeros((0, 2), dtype=np.int64)
        pairs = np.sort(pairs, axis=1)
        return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]


def _neighbour_table(bonds: np.ndarray, n: int) -> np.ndarray:
    """``(N, max degree)`` bonded neighbours of each particle, ascending, padded with -1."""
    both = np.concatenate([bonds, bonds[:, ::-1]])
    both = both[np.lexsort((both[:, 1], both[:, 0]))]
    degree = np.bincount(both[:, 0], minlength=n)
    table = np.full((n, max(int(degree.max(initial=0)), 1)), -1, dtype=np.int64)
    start = np.concatenate(([0], np.cumsum(degree)[:-1]))
    slot = np.arange(len(both)) - np.repeat(start, degree)
    table[both[:, 0], slot] = both[:, 1]
    return table


def _cliques(bonds: np.ndarray, n: int, size: int, chunk: int = 200_000) -> np.ndarray:
    """All sets of ``size`` particles bonded pairwise, ``(K, size)`` ascending (built from the
    bonds by adding a common neighbour of larger index, ``chunk`` sets at a time)."""
    table = _neighbour_table(bonds, n)
    sets = bonds.astype(np.int64)
    while sets.shape[1] < size:
        grown = []
        for lo in range(0, len(sets), chunk):
            part = sets[lo:lo + chunk]
            candidates = table[part[:, -1]]  # neighbours of the largest member, (K, deg)
            ok = candidates > part[:, -1:]
            for c in range(part.shape[1] - 1):
                ok &= (table[part[:, c]][:, :, None] == candidates[:, None, :]).any(axis=1)
            k, slot = np.nonzero(ok)
            grown.append(np.column_stack([part[k], candidates[k, slot]]))
        sets = np.concatenate(grown) if grown else np.zeros((0, sets.shape[1] + 1), dtype=np.int64)
    return sets


def signed_measures(positions: np.ndarray, simplices: np.ndarray) -> np.ndarray:
    """Signed areas (2D, mm^2) of triangles ``(T, 3)`` or signed volumes (3D, mm^3) of tetrahedra
    ``(T, 4)``; negative once a simplex has turned inside out."""
    corner = [np.take(positions, simplices[:, v], axis=0) for v in range(simplices.shape[1])]  # see bond_vectors
    a = corner[0]
    b, c = corner[1] - a, corner[2] - a
    if simplices.shape[1] == 3:
        return 0.5 * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0])
    d = corner[3] - a
    return np.einsum("ij,ij->i", b, np.cross(c, d)) / 6.0


def _bonds_of(positions: np.ndarray, diameter: float) -> np.ndarray:
    # Nearest neighbours sit at exactly D; the next ones at sqrt(2) D (fcc) or sqrt(3) D (hex).
    bonds = cKDTree(positions).query_pairs(1.01 * diameter, output_type="ndarray")
    bonds = np.sort(bonds, axis=1) if len(bonds) else np.zeros((0, 2), dtype=np.int64)
    return bonds[np.lexsort((bonds[:, 1], bonds[:, 0]))].astype(np.int64)


def _layer(nelx: int, nely: int, diameter: float, shift: int) -> np.ndarray:
    """``(n, 2)`` disk centres of one hexagonal layer; ``shift`` 0, 1, 2 for stacking A, B, C."""
    rows = np.arange(nely)
    long_row = (rows + shift) % 2 == 0
    per_row = np.where(long_row, nelx, nelx - 1)
    row_of = np.repeat(rows, per_row)
    start = np.concatenate(([0], np.cumsum(per_row)[:-1]))
    column = np.arange(per_row.sum()) - np.repeat(start, per_row)
    x = (column + np.where(long_row[row_of], 0.5, 1.0)) * diameter
    y = (row_of + 0.5 + shift / 3.0) * ROW_PITCH * diameter
    return np.column_stack([x, y])


def hexagonal_lattice(nelx: int, nely: int, diameter: float = 1.0) -> Lattice:
    """Build the paper's lattice: ``nelx`` disks in even rows, ``nelx - 1`` in odd rows."""
    if nelx < 2 or nely < 1:
        raise ValueError(f"need nelx >= 2 and nely >= 1, got nelx={nelx}, nely={nely}")
    positions = _layer(nelx, nely, diameter, 0)
    return Lattice(nelx, nely, float(diameter), positions, _bonds_of(positions, diameter))


def fcc_lattice(nelx: int, nely: int, nelz: int, diameter: float = 1.0) -> Lattice:
    """``nelz`` close-packed layers (ABC) of ``nelx`` x ``nely`` hexagonal layers: an FCC packing."""
    if nelx < 2 or nely < 1 or nelz < 1:
        raise ValueError(f"need nelx >= 2, nely >= 1 and nelz >= 1, got nelx={nelx}, nely={nely}, nelz={nelz}")
    layers = []
    for k in range(nelz):
        xy = _layer(nelx, nely, diameter, k % 3)
        layers.append(np.column_stack([xy, np.full(len(xy), (k + 0.5) * LAYER_PITCH * diameter)]))
    positions = np.concatenate(layers)
    return Lattice(nelx, nely, float(diameter), positions, _bonds_of(positions, diameter), nelz=nelz, kind="fcc")


def cut_to(lattice: Lattice, keep: np.ndarray) -> Lattice:
    """The lattice of the particles ``keep`` (``(N,)`` bool) and the bonds between them; each
    particle keeps the volume it stood for in ``lattice``."""
    index = np.full(lattice.n_particles, -1)
    index[keep] = np.arange(int(keep.sum()))
    bonds = index[lattice.bonds]
    bonds = bonds[(bonds >= 0).all(axis=1)]
    return Lattice(lattice.nelx, lattice.nely, lattice.diameter, lattice.positions[keep], bonds, nelz=lattice.nelz,
                   kind=lattice.kind, particle_measure=lattice.volume_per_particle)


def make_lattice(geometry) -> Lattice:
    """The lattice a case's ``[geometry]`` asks for (``lattice``, ``nelx``, ``nely``, ``nelz``, ``D``),
    cut to its ``domain`` (the whole structure: a symmetry plane's half is ``setup.symmetry``'s)."""
    if getattr(geometry, "lattice", "hex") == "fcc":
        lattice = fcc_lattice(geometry.nelx, geometry.nely, geometry.nelz, geometry.D)
    else:
        lattice = hexagonal_lattice(geometry.nelx, geometry.nely, geometry.D)
    shapes = getattr(geometry, "domain", [])
    if not shapes:
        return lattice
    from deto_lammps.errors import CaseError
    from deto_lammps.mechanics.domain import domain_mask

    keep = domain_mask(lattice.positions, shapes, lattice.diameter)
    if not keep.any():
        spans = ", ".join(f"{c} in [{lattice.positions[:, a].min():g}, {lattice.positions[:, a].max():g}]"
                          for a, c in enumerate(lattice.axes))
        raise CaseError(f"geometry.domain leaves no particle: the shapes miss the lattice, whose particles span "
                        f"{spans} mm")
    return cut_to(lattice, keep)
