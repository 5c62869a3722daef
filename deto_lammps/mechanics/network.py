"""Kernels of a bond network, vectorised over bonds: the one place where bond vectors are taken
and where per-bond values are gathered onto particles.

``bonds`` is ``(M, 2)`` particle indices; a bond's vector runs from its first particle to its
second. Lengths in mm, forces in kN, energies in J.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Mirrors:
    """The bonds of a half model that cross a symmetry plane: each joins a particle i to its own
    mirror image R x_i (stored as the bond (i, i)), so its vector R x_i - x_i = 2 (a - x_i,n) n
    lies along the plane's normal n and depends on x_i,n alone."""

    rows: np.ndarray
    """``(K,)`` bond indices."""
    axes: np.ndarray
    """``(K,)`` the normal axis of each one's plane (0 x, 1 y, 2 z)."""
    planes: np.ndarray
    """``(K,)`` the plane's coordinate a, mm."""

    def sign_matrix(self, n_bonds: int, dim: int) -> np.ndarray:
        """``(M, 2 dim)``: +1, and -1 on a mirror bond's second-end normal component (the
        reflection R that maps its second end's coordinates to the particle's)."""
        s = np.ones((n_bonds, 2 * dim))
        s[self.rows, dim + self.axes] = -1.0
        return s


def bond_vectors(positions: np.ndarray, bonds: np.ndarray, mirrors: Mirrors | None = None) -> np.ndarray:
    """``(M, dim)`` x_j - x_i of each bond (i, j), mm (a mirror bond's: R x_i - x_i)."""
    # np.take on rows is ~10x faster than fancy indexing positions[bonds[:, 1]] for (N, 2) arrays
    d = np.take(positions, bonds[:, 1], axis=0) - np.take(positions, bonds[:, 0], axis=0)
    if mirrors is not None and len(mirrors.rows):
        d[mirrors.rows, mirrors.axes] = 2.0 * (mirrors.planes - positions[bonds[mirrors.rows, 0], mirrors.axes])
    return d


def displacement_differences(u: np.ndarray, bonds: np.ndarray, mirrors: Mirrors | None = None) -> np.ndarray:
    """``(M, dim)`` u_j - u_i of each bond, mm (a mirror bond's: R u_i - u_i, along the normal)."""
    du = np.take(u, bonds[:, 1], axis=0) - np.take(u, bonds[:, 0], axis=0)
    if mirrors is not None and len(mirrors.rows):
        du[mirrors.rows] = 0.0
        du[mirrors.rows, mirrors.axes] = -2.0 * u[bonds[mirrors.rows, 0], mirrors.axes]
    return du


def second_end_sign(n_bonds: int, mirrors: Mirrors | None) -> np.ndarray | None:
    """``(M,)`` +1, -1 for mirror bonds (R on a vector along the normal), or None without mirrors."""
    if mirrors is None or not len(mirrors.rows):
        return None
    sign = np.ones(n_bonds)
    sign[mirrors.rows] = -1.0
    return sign


def lengths(vectors: np.ndarray) -> np.ndarray:
    """Euclidean length of each row of ``(M, dim)`` (about 4x faster than np.linalg.norm here)."""
    return np.sqrt(np.einsum("ij,ij->i", vectors, vectors))


def gradient(bonds: np.ndarray, tension_vectors: np.ndarray, n: int, mirrors: Mirrors | None = None) -> np.ndarray:
    """``(N, dim)`` dU/dx of the bond energy, kN, from T_ij e_ij per bond (tension T, positive when
    stretched, along the bond's unit vector e from its first particle to its second): + at the
    second particle, - at the first (a mirror bond: -2 T e at its particle)."""
    sign = second_end_sign(len(bonds), mirrors)
    if sign is not None:
        second = tension_vectors * sign[:, None]
        return np.column_stack([np.bincount(bonds[:, 1], second[:, c], n) - np.bincount(bonds[:, 0], tension_vectors[:, c], n)
                                for c in range(tension_vectors.shape[1])])
    return np.column_stack([np.bincount(bonds[:, 1], tension_vectors[:, c], n)
                            - np.bincount(bonds[:, 0], tension_vectors[:, c], n)
                            for c in range(tension_vectors.shape[1])])


def to_both_ends(bonds: np.ndarray, per_bond: np.ndarray, n: int) -> np.ndarray:
    """``(N,)`` or ``(N, k)``: each particle's sum of ``per_bond`` (``(M,)`` or ``(M, k)``) over its
    bonds, the whole value going to both ends (sum_j U_ij; a virial split in halves beforehand)."""
    if per_bond.ndim == 1:
        return np.bincount(bonds[:, 0], per_bond, n) + np.bincount(bonds[:, 1], per_bond, n)
    return np.column_stack([np.bincount(bonds[:, 0], per_bond[:, c], n) + np.bincount(bonds[:, 1], per_bond[:, c], n)
                            for c in range(per_bond.shape[1])])
