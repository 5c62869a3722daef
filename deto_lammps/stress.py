"""Per-particle stress (Eq. 17-19) and bond strain.

Sign convention: **tension positive**. Eq. 17 as printed sums r_i F_ij,i + r_j F_ij,j, which
is negative for a stretched bond (the virial); we report its negative, which is also the
sign of LAMMPS' ``compute stress/atom``. The averaging volume is the tributary volume
V_i = V_tot / N = (domain area) tz / N. Stress in kN/mm^2 = GPa.
"""

from __future__ import annotations

import numpy as np


def stress_volume(positions: np.ndarray, bonds: np.ndarray, tension: np.ndarray) -> np.ndarray:
    """sum over bonds of particle i of 1/2 T_ij r_ij e_ij (x) e_ij, as ``(N, 3)`` [xx, yy, xy] in kN mm.

    ``tension`` T_ij = k_ij (r_ij - r0), kN, positive when stretched. Half of each bond's
    virial goes to each of its two particles, as in Eq. 17 and LAMMPS.
    """
    d = positions[bonds[:, 1]] - positions[bonds[:, 0]]
    r = np.hypot(*d.T)
    scale = 0.5 * tension / r
    per_bond = np.column_stack([scale * d[:, 0] ** 2, scale * d[:, 1] ** 2, scale * d[:, 0] * d[:, 1]])
    n = len(positions)
    return np.column_stack(
        [np.bincount(bonds[:, 0], per_bond[:, c], n) + np.bincount(bonds[:, 1], per_bond[:, c], n) for c in range(3)]
    )


def tributary_volume(area: float, tz: float, n_particles: int) -> float:
    """V_i = V_tot / N, mm^3."""
    return area * tz / n_particles


def hydrostatic(s: np.ndarray) -> np.ndarray:
    """Eq. 18: (s_xx + s_yy) / 3, from ``(N, 3)`` [xx, yy, xy]."""
    return (s[:, 0] + s[:, 1]) / 3.0


def von_mises(s: np.ndarray) -> np.ndarray:
    """Eq. 19: sqrt(s_xx^2 - s_xx s_yy + s_yy^2 + 3 s_xy^2)."""
    return np.sqrt(s[:, 0] ** 2 - s[:, 0] * s[:, 1] + s[:, 1] ** 2 + 3 * s[:, 2] ** 2)


def stress_columns(s_volume: np.ndarray, volume: float) -> dict[str, np.ndarray]:
    """Dump columns ``s_xx s_yy s_xy s_hyd s_vm`` in GPa from stress x volume (kN mm)."""
    s = s_volume / volume
    return {"s_xx": s[:, 0], "s_yy": s[:, 1], "s_xy": s[:, 2], "s_hyd": hydrostatic(s), "s_vm": von_mises(s)}


def bond_strain(elongation: np.ndarray, r0: float) -> np.ndarray:
    """(r - r0) / r0 per bond."""
    return elongation / r0
