"""Penalised stiffness (Eq. 12), complementary energy (Eq. 9) and its sensitivity (Eq. 13, 16).

Inputs per bond are elongations r_ij - r0 (mm); energies are kN mm = J.
"""

from __future__ import annotations

import numpy as np

from deto_lammps.mechanics.laws import BondLaw
from deto_lammps.mechanics.network import to_both_ends

HARMONIC = BondLaw()


def bond_stiffness(chi: np.ndarray, bonds: np.ndarray, k0: float, p: float) -> np.ndarray:
    """Eq. 12: k_ij = chi_i^p chi_j^p k0, kN/mm, one value per bond."""
    chi_p = chi**p
    return k0 * chi_p[bonds[:, 0]] * chi_p[bonds[:, 1]]


def bond_energy(stiffness: np.ndarray, elongation: np.ndarray, law: BondLaw = HARMONIC) -> np.ndarray:
    """Eq. 14: U_ij = k_ij g(r_ij - r0) per bond, J; the harmonic law is Eq. 7, 1/2 k_ij (r_ij - r0)^2."""
    return law.energy(stiffness, elongation)


def external_work(force: np.ndarray, displacement: np.ndarray) -> float:
    """sum_i F_i . u_i for dead loads, J; both arrays (N, dim)."""
    return float(np.einsum("ij,ij->", force, displacement))


def complementary_energy(force: np.ndarray, displacement: np.ndarray, energy: np.ndarray) -> float:
    """Eq. 9: c = U* = sum_i F_i . u_i - U_tot, J."""
    return external_work(force, displacement) - float(energy.sum())


def sensitivity(chi: np.ndarray, bonds: np.ndarray, energy: np.ndarray, p: float) -> np.ndarray:
    """Eq. 13 and 16: dc/dchi_i = -(p / chi_i) sum_j U_ij (for the harmonic law
    -1/2 sum_j p chi_i^(p-1) chi_j^p k0 (r_ij - r0)^2).

    Exact for dead loads at exact equilibrium (envelope theorem), geometric nonlinearity and
    any bond law included: every U_ij is linear in k_ij = chi_i^p chi_j^p k0.
    """
    return -p * to_both_ends(bonds, energy, len(chi)) / chi
