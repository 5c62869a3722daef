"""The predictor's tangent solved across MPI ranks: conjugate gradients preconditioned by
overlapping additive Schwarz, each rank factorising only its own part of the tangent.

With ``solver.predictor_solver = "lu"`` every rank factorises the whole tangent, the largest share
of a rank's memory and time at scale (docs/performance.md): two ranks needed the memory of one
each and were no faster. Here the free components are cut into one part per rank by recursive
coordinate bisection of their particles (the longest extent first, equal counts), each part is
grown by SCHWARZ_OVERLAP layers of the tangent's graph (about one bond each), and rank r
factorises only its part's block A_r. The preconditioner M^-1 g = sum_r R_r^T A_r^-1 R_r g is
symmetric positive definite, so CG applies.

Each rank assembles only its part's block A_r (``StiffnessAssembler.restrict``), and the product
A p of CG is shared out as well: the rows of a part's core (the part before the overlap) have all
their entries in A_r, so each rank computes A p on its own core and one Allgatherv brings the
cores together. The rest of the loop is still replicated on every rank, so
every rank runs the same CG on whole vectors: the ranks' shares A_r^-1 R_r g are exchanged by one
Allgatherv per iteration and summed in the same order everywhere (``np.bincount``), so that every
rank holds the same bits and takes the same steps. Measured at 201,420 particles on two parts
(overlap 10): 37 iterations to a relative residual of 1e-10; each part's LU holds 43-46 M entries
against the whole tangent's 100 M.
Stiffness kN/mm, lengths mm.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from deto_lammps.solvers.assembly import factorize
from deto_lammps.solvers.tangent import multigrid_hierarchy

SCHWARZ_OVERLAP = 10
"""Layers of the tangent's graph each part grows by. Two parts of the uniform start's tangent took
94 CG iterations without overlap, 39 with 3 layers and 23 with 10 at 25,935 particles; 37 with 10
at 201,420 (docs/performance.md)."""
SCHWARZ_TOLERANCE = 1e-10
"""Relative residual of the conjugate gradients: tight, so that a run on P ranks takes the LU's
Newton steps to within 1e-9 and its c history follows a 1-rank run's."""
SCHWARZ_CHORD_TOLERANCE = 1e-8
"""A chord step's: it solves with a tangent factorised designs ago, so it is an approximation
already (accepted only where it lowers the residual and the potential; FIRE settles the rest).
Measured at 59,850 particles on 2 ranks, 25 design iterations (python benchmarks/ranks.py --nelx 300
--nely 200 --iterations 25): to 1e-10 the run took 61.0 s (one rank with the LU: 49.4 s); to 1e-8
46.2 s with the c history equal to one rank's to 10 digits; to 1e-6 41.8 s, c within 2e-9; to
1e-3 44.3 s, c parted by 1.5e-5."""
SCHWARZ_MAX_ITERATIONS = 300
"""Past this a solve returns its last iterate (~0.07 s an iteration at 201,420 particles on 2 ranks)."""
SCHWARZ_STAGNATION = 50
"""A solve whose residual has not fallen tenfold in this many iterations returns its last iterate
(the predictor's guard refuses a step that does not lower the potential, and FIRE goes on).
Measured at 201,420 particles on 2 parts: the tangents of the design iterations fell tenfold at
least every 25 iterations and reached 1e-10 in 39-43; the 0-1 design of a 3-iteration run, whose
load sits on void particles (stiffness contrast chi_min^2p = 1e-18), wandered between 1e-2 and
1e-4 for 300 iterations (26 s) and now stops after 120."""


def coordinate_bisection(points: np.ndarray, n_parts: int) -> np.ndarray:
    """The part (0 .. n_parts - 1) of every point (``(n, dim)``): recursive bisection across the
    longest extent, the counts in proportion to the parts on either side (equal within one)."""
    labels = np.zeros(len(points), dtype=np.int64)

    def split(index: np.ndarray, first: int, count: int) -> None:
        if count == 1 or len(index) == 0:
            labels[index] = first
            return
        left = count // 2
        sub = points[index]
        axis = int(np.argmax(np.ptp(sub, axis=0)))
        order = index[np.argsort(sub[:, axis], kind="stable")]
        cut = len(index) * left // count
        split(order[:cut], first, left)
        split(order[cut:], first + left, count - left)

    split(np.arange(len(points)), 0, n_parts)
    return labels


def grown(pattern: sp.csr_matrix, members: np.ndarray, layers: int) -> np.ndarray:
    """The sorted indices of ``members`` and of every index within ``layers`` steps of them in
    ``pattern``'s graph (a square, structurally symmetric sparse matrix)."""
    mask = np.zeros(pattern.shape[0], dtype=bool)
    mask[members] = True
    for _ in range(layers):
        mask = (pattern @ mask.astype(np.float64)) > 0
    return np.flatnonzero(mask)


class SchwarzPartition:
    """The parts of the tangent's free components, one per rank of ``comm`` (an mpi4py
    communicator; None: ``n_parts`` parts all held by this process, as a test of the method),
    built once per pattern: ``points`` the reference position of every free component's particle
    (``(n, dim)`` mm), ``pattern`` the tangent's sparsity (any matrix with its nonzeros)."""

    def __init__(self, points: np.ndarray, pattern: sp.spmatrix, comm=None, n_parts: int | None = None,
                 overlap: int = SCHWARZ_OVERLAP):
        self.comm = comm
        self.n = pattern.shape[0]
        self.n_parts = comm.Get_size() if comm is not None else int(n_parts or 1)
        labels = coordinate_bisection(points, self.n_parts)
        graph = sp.csr_matrix((np.ones(pattern.nnz), pattern.indices, pattern.indptr), shape=pattern.shape) \
            if sp.isspmatrix_csc(pattern) else sp.csr_matrix(pattern, dtype=np.float64)
        mine = range(self.n_parts) if comm is None else [comm.Get_rank()]
        self.cores = {r: np.flatnonzero(labels == r) for r in mine}
        """The free components each part this process holds is grown from: where it computes A p."""
        self.parts = {r: grown(graph, self.cores[r], max(overlap, 1)) for r in mine}
        """The indices of the free components of each part this process factorises: its core
        and every component within ``overlap`` layers of it (one at least, so that the part holds
        every neighbour of its core)."""
        self.core_in_part = {r: np.searchsorted(self.parts[r], self.cores[r]) for r in mine}
        self.columns = np.unique(np.concatenate([self.parts[r] for r in mine]))
        """The tangent's columns this process needs: its parts' (sorted)."""
        self.core_counts = np.bincount(labels, minlength=self.n_parts)
        self.core_every = np.argsort(labels, kind="stable")
        """Every part's core in rank order, and each core's length: where the shares of A p land."""
        if comm is None:
            self.every = np.concatenate([self.parts[r] for r in range(self.n_parts)])
            self.counts = np.array([len(self.parts[r]) for r in range(self.n_parts)])
        else:
            own = self.parts[comm.Get_rank()]
            self.counts = np.array(comm.allgather(len(own)))
            self.every = np.empty(int(self.counts.sum()), dtype=np.int64)
            comm.Allgatherv(own.astype(np.int64), [self.every, self.counts])
        """Every part's indices in rank order, and each part's length: where the shares land."""

    def largest_part(self) -> int:
        return int(self.counts.max())


class SchwarzSolve:
    """``solve(rhs)`` with ``matrix`` (the free components' tangent, kN/mm: its block on
    ``partition.columns``, or the whole) by CG preconditioned with overlapping additive Schwarz
    over ``partition``'s parts, to a relative residual of SCHWARZ_TOLERANCE:
    ``factorize(...).solve``'s meaning. Collective under MPI: every rank calls it with its block
    of the same matrix and the same right-hand side and gets the same bits back. A solve that does
    not get there returns its last iterate (the predictor refuses a step that does not lower the
    potential). Raises RuntimeError where a part's block is singular, on every rank alike.
    ``factors`` (another ``SchwarzSolve``'s) precondition instead of this matrix's own parts: the
    Newton steps of one equilibrium share the first one's, so that each costs a CG solve, not a
    factorisation as well."""

    def __init__(self, matrix: sp.spmatrix, partition: SchwarzPartition, factors: dict | None = None,
                 near_null: np.ndarray | None = None):
        p = self.partition = partition
        held = sp.csc_matrix(matrix)
        del matrix  # the caller's temporary: held once
        if held.shape[0] != len(p.columns):  # the whole tangent
            held = held[p.columns][:, p.columns]
        at = np.full(p.n, -1, dtype=np.int64)
        at[p.columns] = np.arange(len(p.columns))
        whole = len(p.parts) == 1  # one part per process: its block is the one held
        self._blocks = {r: held if whole else held[at[index]][:, at[index]].tocsc() for r, index in p.parts.items()}
        """Each part's block A_r: what it factorises, and the rows of its core, whose neighbours
        all lie in the part (SCHWARZ_OVERLAP >= 1), so that (A_r x_r) on the core is (A x) there,
        every row's sum in the whole matrix's order."""
        del held
        self.factors = factors if factors is not None else self._factorize_parts(self._blocks, partition, near_null)
        """Each part's LU (by rank), or with ``near_null`` (the rigid-body modes on every free
        component, ``assembly.near_null_space``) its ``MultigridPart``: ``matrix``'s own, or
        ``factors`` of an earlier, nearby tangent."""
        self.iterations: list[int] = []
        self.converged: list[bool] = []
        """Per solve: whether CG reached its tolerance (not: it stagnated, or hit the cap)."""

    @staticmethod
    def _factorize_parts(blocks: dict, partition: SchwarzPartition, near_null: np.ndarray | None = None) -> dict:
        factors, failed = {}, ""
        for r, block in blocks.items():
            try:
                factors[r] = factorize(block) if near_null is None else MultigridPart(block, near_null[partition.parts[r]])
            except RuntimeError as err:
                failed = str(err) or "singular"
        if partition.comm is not None:  # every rank raises alike, or none does
            failed = next((f for f in partition.comm.allgather(failed) if f), "")
        if failed:
            raise RuntimeError(f"a part of the tangent is singular: {failed}")
        return factors

    def _product(self, x: np.ndarray) -> np.ndarray:
        """A x, each rank computing its cores' entries from its parts' blocks."""
        p = self.partition
        mine = np.concatenate([(self._blocks[r] @ x[p.parts[r]])[p.core_in_part[r]] for r in sorted(p.parts)])
        if p.comm is None:
            shares = mine
        else:
            shares = np.empty(p.n)
            p.comm.Allgatherv(np.ascontiguousarray(mine), [shares, p.core_counts])
        product = np.empty(p.n)
        product[p.core_every] = shares
        return product

    def _precondition(self, g: np.ndarray) -> np.ndarray:
        p = self.partition
        shares = np.concatenate([self.factors[r].solve(g[p.parts[r]]) for r in sorted(p.parts)])
        if p.comm is not None:
            every = np.empty(int(p.counts.sum()))
            p.comm.Allgatherv(np.ascontiguousarray(shares), [every, p.counts])
            shares = every
        return np.bincount(p.every, shares, minlength=p.n)

    def solve(self, rhs: np.ndarray, tolerance: float = SCHWARZ_TOLERANCE) -> np.ndarray:
        """The solution to a relative residual of ``tolerance``, or the last iterate where CG
        stagnates (SCHWARZ_STAGNATION) or reaches SCHWARZ_MAX_ITERATIONS."""
        from deto_lammps.runtime.progress import phase

        b = np.asarray(rhs, dtype=np.float64)
        with phase(f"conjugate gradients on {self.partition.n:,} unknowns ({self.partition.n_parts} parts)"):
            done = preconditioned_cg(self._product, b, self._precondition, tolerance)
        self.iterations.append(done.iterations)
        self.converged.append(done.converged)
        return done.x


class MultigridPart:
    """A part's local solve by one V-cycle of its block's smoothed-aggregation multigrid: additive
    Schwarz for ``solver.predictor_solver = "amg"`` on several ranks, where each rank then holds
    its part's hierarchy instead of the whole's (memory linear in its part). The V-cycle's
    smoothing is symmetric, so the preconditioner stays symmetric positive definite."""

    def __init__(self, block: sp.spmatrix, near_null: np.ndarray):
        self.hierarchy = multigrid_hierarchy(sp.csr_matrix(block), near_null)
        self._cycle = self.hierarchy.aspreconditioner(cycle="V")

    def solve(self, g: np.ndarray) -> np.ndarray:
        return self._cycle.matvec(g)


class CGResult(NamedTuple):
    x: np.ndarray
    iterations: int
    converged: bool
    """Whether the relative residual reached the tolerance."""


def preconditioned_cg(matrix, b: np.ndarray, precondition, tolerance: float) -> CGResult:
    """Conjugate gradients on A x = b (``matrix``: A, or a function x -> A x) preconditioned by ``precondition`` (g -> M^-1 g),
    from x = 0. Stops at a relative residual of ``tolerance``; at SCHWARZ_MAX_ITERATIONS; or once
    the residual has not fallen tenfold in SCHWARZ_STAGNATION iterations (not converged, the last
    iterate returned). Every rank takes the same steps (the same bits in, the same decisions)."""
    product = matrix if callable(matrix) else matrix.__matmul__
    x = np.zeros_like(b)
    r = b.copy()
    goal = tolerance * float(np.linalg.norm(b))
    if goal == 0.0:
        return CGResult(x, 0, True)
    z = precondition(r)
    p = z.copy()
    rz = float(r @ z)
    mark, mark_at = float(np.linalg.norm(r)), 0
    for it in range(1, SCHWARZ_MAX_ITERATIONS + 1):
        q = product(p)
        alpha = rz / float(p @ q)
        x += alpha * p
        r -= alpha * q
        residual = float(np.linalg.norm(r))
        if residual <= goal or not np.isfinite(residual):
            return CGResult(x, it, residual <= goal)
        if residual < 0.1 * mark:
            mark, mark_at = residual, it
        elif it - mark_at >= SCHWARZ_STAGNATION:
            return CGResult(x, it, False)
        z = precondition(r)
        rz, rz_old = float(r @ z), rz
        p = z + (rz / rz_old) * p
    return CGResult(x, SCHWARZ_MAX_ITERATIONS, False)
