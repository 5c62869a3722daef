"""Sparse stiffness matrices of the bond network on its free components, and their factorisation:
what the Newton and linear engines and the predictor share. Stiffness in kN/mm.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from deto_lammps.mechanics.model import Model
from deto_lammps.mechanics.rigid_modes import harmless_translations, rigid_modes_free

ASSEMBLY_CHUNK = 1 << 16  # bonds whose entries are assembled at a time (8 MB of temporaries in 2D)


def free_dofs(model: Model) -> np.ndarray:
    """Indices of the free components in the flat ``(N * dim)`` displacement vector, with one
    particle near the centre pinned along each translation no load pushes along (two rollers:
    LAMMPS copes with that free motion, a direct solver does not)."""
    lattice = model.lattice
    fixed = model.fixed.copy()
    x = lattice.positions
    centre = np.argmin(np.linalg.norm(x - x.mean(axis=0), axis=1))
    for mode in harmless_translations(rigid_modes_free(lattice, fixed), model.force, lattice):
        fixed[centre, lattice.axes.index(mode[0])] = True
    return np.flatnonzero(~fixed.ravel())


class StiffnessAssembler:
    """Sparse pattern of the reduced (free-dof) bond stiffness, built once; values per call.
    With ``rows``, the pattern of those rows alone: what one MPI rank holds of the distributed
    tangent, built from the bonds that reach them, never the whole."""

    def __init__(self, model: Model, free: np.ndarray, rows: np.ndarray | None = None):
        from deto_lammps.runtime.progress import phase

        if rows is not None:
            rows = np.asarray(rows, dtype=np.int64)
            if len(rows) and (rows[0] < 0 or rows[-1] >= len(free) or np.any(np.diff(rows) <= 0)):
                raise ValueError(f"rows: expected sorted distinct indices of the {len(free):,} free components")
            if len(rows) == len(free):  # sorted, distinct, in range: every row
                rows = None
        self.rows: np.ndarray | None = rows
        """The free components whose rows ``matrix`` assembles (sorted); None: all."""
        self.active: np.ndarray | None = None
        """The bonds with an entry in those rows (sorted); None: every bond."""
        held = "" if rows is None else f"{len(rows):,} rows of "
        with phase(f"the sparse pattern of the stiffness on {held}{len(free):,} unknowns"):
            self._build(model, free)

    def _build(self, model: Model, free: np.ndarray) -> None:
        """The pattern from the particle pairs (bonded pairs and each bonded particle with itself:
        ~7 N in 2D), then each entry's slot, ASSEMBLY_CHUNK bonds at a time. The whole's is CSC;
        the tangent is symmetric, so the rows ``rows`` are its columns ``rows``, built as they
        are (read as CSR) from the pairs whose column particle holds one of them and the bonds
        ``active`` that reach those particles alone: every entry in the place and with the bits
        the whole's column would give it. The slots are those a sort of every entry's (column,
        row) key would give (sorted rows in each column), at a fraction of its memory
        (docs/performance.md)."""
        lattice = model.lattice
        bonds = lattice.bonds.astype(np.int64)
        dim, n_particles = lattice.dim, lattice.n_particles
        self.n = len(free)
        is_free = np.zeros(dim * n_particles, dtype=bool)
        is_free[free] = True
        is_free = is_free.reshape(n_particles, dim)
        n_free = is_free.sum(axis=1)
        before = np.cumsum(is_free, axis=1) - is_free  # the free components of p before c
        reduced = np.full(dim * n_particles, -1, dtype=np.int64)
        reduced[free] = np.arange(len(free))
        # the pattern's columns (the rows of the block): each held component's place among them
        columns = free if self.rows is None else free[self.rows]
        if self.rows is None:
            column_of, is_held = reduced, is_free
        else:
            column_of = np.full(dim * n_particles, -1, dtype=np.int64)
            column_of[columns] = np.arange(len(columns))
            is_held = (column_of >= 0).reshape(n_particles, dim)
            holds = is_held.any(axis=1)
            self.active = np.flatnonzero(holds[bonds].any(axis=1))
            bonds = bonds[self.active]
        # the pairs (row particle p, column particle q) whose q holds a column, sorted by q then p
        bonded = np.flatnonzero(np.bincount(bonds.ravel(), minlength=n_particles))
        keys = [bonds[:, 1] * n_particles + bonds[:, 0], bonds[:, 0] * n_particles + bonds[:, 1],
                bonded * n_particles + bonded]
        if self.rows is not None:
            keys = [key[holds[key // n_particles]] for key in keys]
        keys = np.sort(np.concatenate(keys))
        keys = keys[np.concatenate(([True], keys[1:] != keys[:-1]))]  # sorted: faster than np.unique
        pair_q, pair_p = keys // n_particles, keys % n_particles
        weight = n_free[pair_p]  # the rows that p holds in each of q's columns
        before_pair = np.cumsum(weight) - weight
        first = np.searchsorted(pair_q, pair_q)  # each pair's column's first pair
        offset = before_pair - before_pair[first]  # where p's rows start in q's columns
        column_length = np.bincount(pair_q, weight, n_particles).astype(np.int64)
        column_start = np.zeros(n_particles, dtype=np.int64)  # where q's rows start in row_of_pairs
        column_start[pair_q[::-1]] = before_pair[first][::-1]
        lengths = column_length[columns // dim]
        indptr = np.zeros(len(columns) + 1, dtype=np.int64)
        np.cumsum(lengths, out=indptr[1:])
        row_of_pairs = reduced.reshape(n_particles, dim)[pair_p][is_free[pair_p]]
        del before_pair, first, weight, pair_q, pair_p
        nnz = int(indptr[-1])
        index = np.repeat(column_start[columns // dim] - indptr[:-1], lengths) + np.arange(nnz)
        self.indices = row_of_pairs[index].astype(np.int32)
        del index, row_of_pairs
        if nnz >= 2**31:
            raise ValueError(f"the tangent has {nnz:,} entries: more than 32-bit indices hold")
        self.indptr = indptr.astype(np.int32)
        self._slots(lattice, bonds, keys, indptr, offset, column_of, is_free, is_held, before)
        self._springs(model, free, keys, indptr, offset, column_of, before)

    def _slots(self, lattice, bonds: np.ndarray, keys: np.ndarray, indptr: np.ndarray, offset: np.ndarray,
               column_of: np.ndarray, is_free: np.ndarray, is_held: np.ndarray, before: np.ndarray) -> None:
        """Every entry's slot in the pattern (``keep``, ``slot``; ``signs`` of a half model's
        mirror bonds), ASSEMBLY_CHUNK of ``bonds`` at a time."""
        dim, n_particles = lattice.dim, lattice.n_particles
        n_free, n_held = is_free.sum(axis=1), is_held.sum(axis=1)
        # every entry's slot, entry order (bond, end a, component c, end b, component d), kept
        # where the row (p, c) is free and the column (q, d) held
        kept = (n_free[bonds[:, 0]] + n_free[bonds[:, 1]]) * (n_held[bonds[:, 0]] + n_held[bonds[:, 1]])
        self.keep = np.empty((len(bonds), (2 * dim) ** 2), dtype=bool)
        self.slot = np.empty(int(kept.sum()), dtype=np.int32)
        mirrors = lattice.mirrors
        signs = mirrors.sign_matrix(lattice.n_bonds, dim) if mirrors is not None and len(mirrors.rows) else None
        if signs is not None and self.active is not None:
            signs = signs[self.active]
        self.signs = None if signs is None else np.empty(len(self.slot))
        c = np.arange(dim)
        last = max(len(keys) - 1, 0)
        at = 0
        for lo in range(0, len(bonds), ASSEMBLY_CHUNK):
            ends = bonds[lo:lo + ASSEMBLY_CHUNK]
            p = ends[:, :, None, None, None]  # the row's particle, by end a
            q = ends[:, None, None, :, None]  # the column's particle, by end b
            # [a, b]; a pair whose q holds no column is not among the keys, nor kept
            pair = np.minimum(np.searchsorted(keys, ends[:, None, :] * n_particles + ends[:, :, None]), last)
            keep = is_free[p, c[:, None, None]] & is_held[q, c]
            slot = (indptr[column_of[dim * q + c]] + offset[pair][:, :, None, :, None]
                    + before[p, c[:, None, None]])[keep]
            self.keep[lo:lo + len(ends)] = keep.reshape(len(ends), -1)
            self.slot[at:at + len(slot)] = slot
            if signs is not None:  # a mirror bond's second end is R x_i: [[B, -B R], [-R B, R B R]]
                part = signs[lo:lo + len(ends)]
                self.signs[at:at + len(slot)] = (part[:, :, None] * part[:, None, :]).reshape(len(ends), -1)[
                    self.keep[lo:lo + len(ends)]]
            at += len(slot)

    def _springs(self, model: Model, free: np.ndarray, keys: np.ndarray, indptr: np.ndarray, offset: np.ndarray,
                 column_of: np.ndarray, before: np.ndarray) -> None:
        """The slots and values of the model's springs to ground (on the diagonal)."""
        dim, n_particles = model.lattice.dim, model.lattice.n_particles
        last = max(len(keys) - 1, 0)
        self.spring_slots = self.spring_values = None
        if model.springs is not None:
            on = np.flatnonzero(model.springs.ravel()[free] > 0)
            if self.rows is not None:
                on = on[column_of[free[on]] >= 0]
            particle, component = free[on] // dim, free[on] % dim
            pair = np.searchsorted(keys, particle * n_particles + particle)
            if np.any(pair >= len(keys)) or not np.array_equal(keys[np.minimum(pair, last)],
                                                               particle * n_particles + particle):
                raise ValueError("a spring acts on a particle without bonds")
            self.spring_slots = indptr[column_of[free[on]]] + offset[pair] + before[particle, component]
            self.spring_values = model.springs.ravel()[free][on]

    def pattern(self) -> sp.csc_matrix:
        """The sparsity of ``matrix`` (ones where it has entries)."""
        if self.rows is not None:
            return sp.csr_matrix((np.ones(len(self.indices)), self.indices, self.indptr), shape=self._shape())
        return sp.csc_matrix((np.ones(len(self.indices)), self.indices, self.indptr), shape=self._shape())

    def _shape(self) -> tuple[int, int]:
        return (self.n, self.n) if self.rows is None else (len(self.rows), self.n)

    def bonds(self, values: np.ndarray) -> np.ndarray:
        """The entries of a per-bond array ``values`` (M, ...) that ``matrix`` takes: those of the
        ``active`` bonds where the pattern is restricted."""
        return values if self.active is None else values[self.active]

    def matrix(self, blocks: np.ndarray) -> sp.csc_matrix:
        """``blocks`` (M, dim, dim) per-bond stiffness; assembles [[B, -B], [-B, B]] on free dofs,
        and the model's springs to ground on the diagonal. Where the pattern is restricted,
        ``blocks`` holds the ``active`` bonds' alone (``bonds(blocks)``) and the matrix is the
        ``rows`` of the whole, as CSR."""
        sign = np.array([[1, -1], [-1, 1]])
        if len(blocks) != len(self.keep):
            raise ValueError(f"{len(blocks)} bond blocks for a pattern of {len(self.keep)} bonds")
        keep = self.keep.reshape(len(blocks), -1)
        data = np.zeros(len(self.indices))
        # ASSEMBLY_CHUNK bonds at a time, so that no array of all the entries is ever built (two
        # of them would be most of a run's transient peak); np.add.at adds every entry into its
        # slot in the same order as one bincount over them all would, so the bits are the same
        start = 0
        for lo in range(0, len(blocks), ASSEMBLY_CHUNK):
            full = np.einsum("ab,mcd->macbd", sign, blocks[lo:lo + ASSEMBLY_CHUNK]).reshape(-1, keep.shape[1])
            entries = full[keep[lo:lo + ASSEMBLY_CHUNK]]
            stop = start + len(entries)
            if self.signs is not None:  # a mirror bond's second end is R x_i: [[B, -B R], [-R B, R B R]]
                entries *= self.signs[start:stop]
            np.add.at(data, self.slot[start:stop], entries)
            start = stop
        if self.spring_slots is not None:
            data[self.spring_slots] += self.spring_values
        if self.rows is not None:  # the columns ``rows`` of the symmetric whole, read as its rows
            return sp.csr_matrix((data, self.indices, self.indptr), shape=self._shape())
        return sp.csc_matrix((data, self.indices, self.indptr), shape=self._shape())


# Seconds of one ``factorize`` of a lattice's stiffness with n unknowns, t0 (n / n0)^b, fitted to
# factorisations of the uniform start's tangent (docs/performance.md, *Progress at scale*). The
# pattern, not the values, sets the cost (no pivoting), so every design's tangent costs the same.
FACTORISATION_COST = {2: (16.0, 402837, 1.4), 3: (19.1, 48060, 2.0)}  # dim: (t0 s, n0, b)


def factorisation_seconds(n: int, dim: int) -> float:
    """The estimated seconds of one ``factorize`` with ``n`` unknowns (``FACTORISATION_COST``)."""
    t0, n0, b = FACTORISATION_COST[dim]
    return t0 * (n / n0) ** b


def factorize(matrix: sp.csc_matrix):
    """Sparse LU in symmetric mode with a symmetric fill-reducing ordering (~1.7x SuperLU's default here).

    A ``runtime.progress.phase``: one that passes the progress threshold reports while it runs
    (SuperLU releases the GIL), and one whose estimate passes it says so first. The lattice's
    dimension is read from the pattern: a hex 2D row holds ~14 entries (6 neighbours and itself,
    2 components), an FCC 3D row ~39."""
    from deto_lammps.runtime.heap import release_free_heap
    from deto_lammps.runtime.progress import phase

    n = matrix.shape[0]
    dim = 2 if matrix.nnz < 25 * n else 3
    release_free_heap()  # so that the factors do not land above the freed arrays glibc still holds
    with phase(f"factorising the tangent of {n:,} unknowns", estimate=factorisation_seconds(n, dim)):
        return spla.splu(matrix, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})


def solve_spd(matrix: sp.csc_matrix, rhs: np.ndarray) -> np.ndarray:
    return factorize(matrix).solve(rhs)
