"""Sparse stiffness matrices of the bond network on its free components, and their factorisation:
what the Newton and linear engines and the predictor share. Stiffness in kN/mm.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from deto_lammps.mechanics.model import Model
from deto_lammps.mechanics.rigid_modes import harmless_translations, rigid_body_modes, rigid_modes_free

AMG_TOLERANCE = 1e-8  # relative residual of the conjugate gradients (the Newton step's, not the equilibrium's)
AMG_MAX_ITERATIONS = 300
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
    """Sparse pattern of the reduced (free-dof) bond stiffness, built once; values per call."""

    def __init__(self, model: Model, free: np.ndarray):
        from deto_lammps.runtime.progress import phase

        with phase(f"the sparse pattern of the stiffness on {len(free):,} unknowns"):  # ~8 s at 1e6 particles
            self._build(model, free)

    def _build(self, model: Model, free: np.ndarray) -> None:
        bonds = model.lattice.bonds
        dim = model.lattice.dim
        dof = (dim * bonds[:, :, None] + np.arange(dim)).reshape(len(bonds), 2 * dim)  # [i_x, i_y, .., j_x, ..]
        reduced = np.full(dim * model.lattice.n_particles, -1)
        reduced[free] = np.arange(len(free))
        rows = reduced[np.repeat(dof, 2 * dim, axis=1).ravel()]
        cols = reduced[np.tile(dof, (1, 2 * dim)).ravel()]
        self.keep = (rows >= 0) & (cols >= 0)
        rows, cols = rows[self.keep], cols[self.keep]
        self.n = len(free)
        mirrors = model.lattice.mirrors
        self.signs = None
        if mirrors is not None and len(mirrors.rows):
            s = mirrors.sign_matrix(len(bonds), dim)
            self.signs = (s[:, :, None] * s[:, None, :]).reshape(len(bonds), -1).ravel()[self.keep]
        # the CSC pattern once: where each entry lands in its (sorted, duplicate-summed) data array
        # (only the slots are kept: at 2e5 particles the entries' rows and columns held 150 MB)
        keys = cols.astype(np.int64) * self.n + rows
        del rows, cols
        unique, slot = np.unique(keys, return_inverse=True)
        self.slot = slot.astype(np.int32 if len(unique) < 2**31 else np.int64)
        del keys, slot
        self.indices = (unique % self.n).astype(np.int32)
        self.indptr = np.searchsorted(unique // self.n, np.arange(self.n + 1)).astype(np.int32)
        # springs to ground add to the diagonal of the components they act on
        self.spring_slots = self.spring_values = None
        if model.springs is not None:
            on = np.flatnonzero(model.springs.ravel()[free] > 0)
            diagonal = on.astype(np.int64) * self.n + on
            self.spring_slots = np.searchsorted(unique, diagonal)
            if not np.array_equal(unique[np.minimum(self.spring_slots, len(unique) - 1)], diagonal):
                raise ValueError("a spring acts on a particle without bonds")
            self.spring_values = model.springs.ravel()[free][on]

    def matrix(self, blocks: np.ndarray) -> sp.csc_matrix:
        """``blocks`` (M, dim, dim) per-bond stiffness; assembles [[B, -B], [-B, B]] on free dofs,
        and the model's springs to ground on the diagonal."""
        sign = np.array([[1, -1], [-1, 1]])
        keep = self.keep.reshape(len(blocks), -1)
        data = np.zeros(len(self.indices))
        # ASSEMBLY_CHUNK bonds at a time, so that no array of all the entries is ever built (two
        # of them were most of a 2-rank run's transient peak); np.add.at adds every entry into its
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
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.n, self.n))


# Seconds of one ``factorize`` of a lattice's stiffness with n unknowns, t0 (n / n0)^b. Measured
# here (2 cores shared with another job, scipy 1.17, 2026-12-17) on the uniform start's tangent:
# hex 2D 0.21 s at 19,917 unknowns, 2.3 s at 100,617, 16.0 s at 402,837 (201,420 particles); FCC
# 3D 1.46 s at 13,680, 7.8 s at 30,030, 19.1 s at 48,060. The pattern, not the values, sets the
# cost (no pivoting), so every design's tangent costs the same. 10 s is passed at ~2.9e5 unknowns
# in 2D (~1.4e5 particles), ~3.5e4 in 3D (~1.2e4 spheres); 2e6 unknowns (1e6 particles) ~150 s.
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
    from deto_lammps.runtime.progress import phase

    n = matrix.shape[0]
    dim = 2 if matrix.nnz < 25 * n else 3
    with phase(f"factorising the tangent of {n:,} unknowns", estimate=factorisation_seconds(n, dim)):
        return spla.splu(matrix, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})


class AmgSolve:
    """A solve with ``matrix`` by conjugate gradients preconditioned with smoothed-aggregation
    algebraic multigrid (pyamg), whose near null space is the rigid-body modes of the lattice on
    the free components (about its reference positions: near enough for the hierarchy): the
    stand-in for ``factorize`` where an LU's fill would not fit in memory (the hierarchy holds
    about 1.5 x the matrix). ``solve(rhs)`` has ``factorize(...).solve``'s meaning, to a relative
    residual of AMG_TOLERANCE; a solve that does not get there returns its last iterate (the
    predictor's tests refuse a step that does not lower the potential). Setup and solves are
    ``runtime.progress`` phases."""

    def __init__(self, matrix: sp.spmatrix, lattice, free: np.ndarray, hierarchy=None):
        from deto_lammps.runtime.progress import phase

        self.matrix = sp.csr_matrix(matrix)
        if hierarchy is None:
            import pyamg

            modes = rigid_body_modes(lattice)
            near_null = np.column_stack([m.ravel()[free] for m in modes.values()])
            with phase(f"multigrid setup on {matrix.shape[0]:,} unknowns"):
                hierarchy = pyamg.smoothed_aggregation_solver(
                    self.matrix, B=near_null, symmetry="symmetric", strength=("symmetric", {"theta": 0.0}),
                    max_coarse=500)
        self.hierarchy = hierarchy
        """The V-cycle that preconditions CG: this matrix's own, or ``hierarchy`` (another
        ``AmgSolve``'s, of a nearby tangent: the Newton steps of one equilibrium share the first's)."""
        self.iterations: list[int] = []

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        from pyamg.krylov import cg

        from deto_lammps.runtime.progress import phase

        residuals: list[float] = []
        # what hierarchy.solve(rhs, accel="cg") does, with this matrix whichever hierarchy it has
        with phase(f"conjugate gradients on {self.matrix.shape[0]:,} unknowns"):
            x, _ = cg(self.matrix, rhs, tol=AMG_TOLERANCE, maxiter=AMG_MAX_ITERATIONS,
                      M=self.hierarchy.aspreconditioner(cycle="V"), residuals=residuals)
        self.iterations.append(len(residuals) - 1)
        return x


def solve_spd(matrix: sp.csc_matrix, rhs: np.ndarray) -> np.ndarray:
    return factorize(matrix).solve(rhs)
