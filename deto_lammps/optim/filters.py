"""Sensitivity filter of Eq. 20, built once as a sparse matrix."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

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
