"""Bond strains of an equilibrium, their relaxed p-norm aggregate and its derivatives, vectorised
over bonds (pure numpy).

A bond's strain is eps_b = (r_b - r0) / r0 (dimensionless; r, r0 in mm). The aggregate of a
design chi is the p-norm of the relaxed strains s_b = w_b |eps_b|,

    G = (sum_b s_b^P)^(1/P),    w_b = (chi_i chi_j)^q,

an upper bound of the largest relaxed strain that approaches it as P grows (by at most a factor
M^(1/P) over M bonds, much less where few bonds are near the largest). The weight w_b is 1 on a
solid bond and vanishes as either end turns void (the qp-relaxation of stress constraints): a
void bond's strain, which the design does not carry, does not constrain it. With q below the
penalisation p of Eq. 12 a grey bond in a load path (eps ~ (chi_i chi_j)^-p) cannot escape the
constraint by turning grey: its relaxed strain grows as it does.
"""

from __future__ import annotations

import numpy as np

from deto_lammps.mechanics.network import bond_vectors, gradient, lengths, to_both_ends


def bond_strains(elongation: np.ndarray, r0: float) -> np.ndarray:
    """``(M,)`` (r - r0) / r0 per bond from the elongations r - r0 (mm) and the rest length r0 (mm)."""
    return elongation / r0


def relaxed_weights(chi: np.ndarray, bonds: np.ndarray, q: float) -> np.ndarray:
    """``(M,)`` w_b = (chi_i chi_j)^q per bond (1 between solid particles, -> 0 as either end turns void)."""
    return (chi[bonds[:, 0]] * chi[bonds[:, 1]]) ** q


def p_norm(strain: np.ndarray, weights: np.ndarray, p: float) -> tuple[float, np.ndarray]:
    """G = (sum_b (w_b |eps_b|)^p)^(1/p) and ``(M,)`` dG/ds_b = (s_b / G)^(p-1), s_b = w_b |eps_b|;
    scaled by the largest s_b so that s^p neither under- nor overflows."""
    s = weights * np.abs(strain)
    largest = float(s.max()) if len(s) else 0.0
    if largest == 0.0:
        return 0.0, np.zeros_like(s)
    ratio = s / largest
    value = largest * float(np.sum(ratio**p)) ** (1.0 / p)
    return value, (s / value) ** (p - 1.0)


def largest_strain(strain: np.ndarray, chi: np.ndarray, bonds: np.ndarray, threshold: float) -> float | None:
    """max |eps_b| over the bonds whose two particles are solid (chi >= ``threshold``); None
    when there are none."""
    solid = (chi[bonds] >= threshold).all(axis=1)
    return float(np.abs(strain[solid]).max()) if solid.any() else None


def strain_load(lattice, positions: np.ndarray, small_displacement: bool, d_strain: np.ndarray) -> np.ndarray:
    """``(N, dim)`` dG/dx from ``d_strain`` = dG/deps_b (``(M,)``): deps_b/dx_j = e_b / r0 at the
    bond's second particle, -e_b / r0 at its first, e_b its unit vector on the deformed
    ``positions`` (on the lattice's for a small-displacement equilibrium, whose elongation is
    e0 . (u_j - u_i)). Dimensionless per mm, the adjoint load of G."""
    x = lattice.positions if small_displacement else positions
    d = bond_vectors(x, lattice.bonds, lattice.mirrors)
    e = d / lengths(d)[:, None]
    return gradient(lattice.bonds, (d_strain / lattice.diameter)[:, None] * e, lattice.n_particles, lattice.mirrors)


def aggregate(chi: np.ndarray, bonds: np.ndarray, elongation: np.ndarray, r0: float, p: float, q: float):
    """The relaxed p-norm G of a design's bond strains and its partial derivatives:
    ``(G, dG/deps (M,), dG/dchi at fixed strains (N,))``. The last is the weight's part of the
    sensitivity, dw_b/dchi_i = q w_b / chi_i."""
    strain = bond_strains(elongation, r0)
    w = relaxed_weights(chi, bonds, q)
    value, d_s = p_norm(strain, w, p)
    d_strain = d_s * w * np.sign(strain)
    explicit = q * to_both_ends(bonds, d_s * w * np.abs(strain), len(chi)) / chi
    return value, d_strain, explicit
