"""Sensitivity filter of Eq. 20, built once as a sparse matrix: whole on one rank, each rank's
rows alone on several (``RowWeights``)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from deto_lammps.mechanics.lattice import Lattice


def filter_weights(lattice: Lattice, rmin: float | None) -> sp.csr_matrix:
    """H_ik = W_k = max(0, 1 - r_ik / rmin), the particle itself included (W_ii = 1).

    ``rmin`` in mm; None (filter off) or rmin <= D leave only the diagonal: no filtering.
    """
    n = lattice.n_particles
    if rmin is None:
        return sp.identity(n, format="csr")
    pairs = lattice.pairs_within(rmin)
    distance = np.linalg.norm(lattice.positions[pairs[:, 1]] - lattice.positions[pairs[:, 0]], axis=1)
    w = 1.0 - distance / rmin
    keep = w > 0
    i, k, w = pairs[keep, 0], pairs[keep, 1], w[keep]
    rows = np.concatenate([i, k, np.arange(n)])
    cols = np.concatenate([k, i, np.arange(n)])
    vals = np.concatenate([w, w, np.ones(n)])
    return sp.csr_matrix((vals, (rows, cols)), shape=(n, n))


class SensitivityFilter:
    """Eq. 20: filtered dc_i = sum_k W_ik chi_k dc_k / (chi_i sum_k W_ik)."""

    def __init__(self, lattice: Lattice, rmin: float | None, fold=None):
        """``fold``: the weights on ``lattice`` onto the model's particles (``Problem.fold_operator``)."""
        weights = filter_weights(lattice, rmin)
        self.weights = weights if fold is None else fold(weights)
        self.row_sum = np.asarray(self.weights.sum(axis=1)).ravel()

    def __call__(self, chi: np.ndarray, dc: np.ndarray) -> np.ndarray:
        return (self.weights @ (chi * dc)) / (chi * self.row_sum)


class DensityFilter:
    """Eq. 20's weights applied to the design variables: chi~_i = sum_k W_ik x_k / sum_k W_ik
    (Bruns and Tortorelli 2001; top88's ft = 2), so the sensitivities follow exactly by the chain
    rule (``backward``) instead of Eq. 20's heuristic."""

    def __init__(self, lattice: Lattice, rmin: float | None):
        self.weights = filter_weights(lattice, rmin)
        self.row_sum = np.asarray(self.weights.sum(axis=1)).ravel()

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return (self.weights @ x) / self.row_sum

    def backward(self, d_filtered: np.ndarray) -> np.ndarray:
        """d/dx from d/dchi~ (W is symmetric)."""
        return self.weights @ (d_filtered / self.row_sum)


def row_bounds(n: int, parts: int) -> np.ndarray:
    """``(parts + 1,)`` the first row of each of ``parts`` contiguous blocks of ``n`` rows, equal
    within one (rank r holds rows ``bounds[r]:bounds[r + 1]``)."""
    return np.arange(parts + 1, dtype=np.int64) * n // parts


def weight_rows(lattice: Lattice, rmin: float | None, first: int, stop: int) -> sp.csr_matrix:
    """Rows ``first:stop`` of ``filter_weights(lattice, rmin)``, bit for bit, built from those
    particles' neighbours alone: ``(stop - first, N)``, columns sorted as the whole's."""
    n, local = lattice.n_particles, stop - first
    if rmin is None:
        return sp.csr_matrix((np.ones(local), (np.arange(local), np.arange(first, stop))), shape=(local, n))
    near = cKDTree(lattice.positions[first:stop]).sparse_distance_matrix(lattice.tree, rmin, output_type="ndarray")
    row, col = near["i"].astype(np.int64) + first, near["j"].astype(np.int64)
    other = row != col
    row, col = row[other], col[other]
    low, high = np.minimum(row, col), np.maximum(row, col)  # as filter_weights' pairs (i < k): the same bits
    w = 1.0 - np.linalg.norm(lattice.positions[high] - lattice.positions[low], axis=1) / rmin
    keep = w > 0
    rows = np.concatenate([row[keep], np.arange(first, stop)]) - first
    cols = np.concatenate([col[keep], np.arange(first, stop)])
    vals = np.concatenate([w[keep], np.ones(local)])
    return sp.csr_matrix((vals, (rows, cols)), shape=(local, n))


class RowWeights:
    """Eq. 20's weights W (``filter_weights``) shared out among the ranks of ``comm``: each holds
    the rows of its own block of particles (``row_bounds``), built from those particles'
    neighbours, and a product ``W v`` gives every rank the whole vector, each row the whole
    matrix's product's bits (the same entries summed in the same order), through one Allgatherv.
    ``row_sum``: sum_k W_ik of every particle (whole). On one rank the rows are the whole W."""

    def __init__(self, lattice: Lattice, rmin: float | None, comm):
        self.comm = comm
        size, rank = comm.Get_size(), comm.Get_rank()
        self.bounds = row_bounds(lattice.n_particles, size)
        self.first, self.stop = int(self.bounds[rank]), int(self.bounds[rank + 1])
        self.rows = weight_rows(lattice, rmin, self.first, self.stop)
        """This rank's rows of W, ``(stop - first, N)``."""
        self.row_sum = self.gather(np.asarray(self.rows.sum(axis=1)).ravel())

    def gather(self, mine: np.ndarray) -> np.ndarray:
        """The whole vector from every rank's block (this rank's ``first:stop``), on every rank."""
        if self.comm.Get_size() == 1:
            return mine
        whole = np.empty(self.bounds[-1])
        self.comm.Allgatherv(np.ascontiguousarray(mine, dtype=np.float64), [whole, np.diff(self.bounds)])
        return whole

    def mine(self, v: np.ndarray) -> np.ndarray:
        """This rank's block of a whole vector."""
        return v[self.first:self.stop]

    def normalised(self, v: np.ndarray, scale: np.ndarray | None = None) -> np.ndarray:
        """(W v)_i / (row_sum_i scale_i) on every rank (``scale``: whole, default 1)."""
        below = self.mine(self.row_sum) if scale is None else self.mine(scale) * self.mine(self.row_sum)
        return self.gather((self.rows @ v) / below)

    def product(self, v: np.ndarray) -> np.ndarray:
        """W v on every rank."""
        return self.gather(self.rows @ v)


class RowSensitivityFilter:
    """``SensitivityFilter`` on several ranks, each holding its rows of W (``RowWeights``): the
    same filtered sensitivities, bit for bit, on every rank."""

    def __init__(self, lattice: Lattice, rmin: float | None, comm):
        self.weights = RowWeights(lattice, rmin, comm)

    def __call__(self, chi: np.ndarray, dc: np.ndarray) -> np.ndarray:
        return self.weights.normalised(chi * dc, chi)


class RowDensityFilter:
    """``DensityFilter`` on several ranks, each holding its rows of W (``RowWeights``): the same
    chi~ and d/dx, bit for bit, on every rank."""

    def __init__(self, lattice: Lattice, rmin: float | None, comm):
        self.weights = RowWeights(lattice, rmin, comm)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.weights.normalised(x)

    def backward(self, d_filtered: np.ndarray) -> np.ndarray:
        """d/dx from d/dchi~ (W is symmetric)."""
        return self.weights.product(d_filtered / self.weights.row_sum)
