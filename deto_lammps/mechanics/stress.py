"""Per-particle stress (Eq. 17-19) and bond strain, in 2D and 3D.

Sign convention: **tension positive**. Eq. 17 as printed sums r_i F_ij,i + r_j F_ij,j, which
is negative for a stretched bond (the virial); we report its negative, which is also the
sign of LAMMPS' ``compute stress/atom``. The averaging volume is the tributary volume
V_i = V_tot / N: (domain area) tz / N in 2D, (domain volume) / N in 3D (D^3 / sqrt(2) per sphere
of the FCC packing, up to its boundary rows). Stress in kN/mm^2 = GPa.

Components: 2D ``[xx, yy, xy]``; 3D ``[xx, yy, zz, xy, xz, yz]`` (LAMMPS' order).
"""

from __future__ import annotations

import numpy as np

from deto_lammps.mechanics.network import bond_vectors, lengths, to_both_ends

COMPONENTS = {2: ("xx", "yy", "xy"), 3: ("xx", "yy", "zz", "xy", "xz", "yz")}
_INDEX = {"x": 0, "y": 1, "z": 2}


def stress_volume(positions: np.ndarray, bonds: np.ndarray, tension: np.ndarray) -> np.ndarray:
    """sum over bonds of particle i of 1/2 T_ij r_ij e_ij (x) e_ij, kN mm, as ``(N, 3)`` (2D) or
    ``(N, 6)`` (3D) in the order of ``COMPONENTS``.

    ``tension`` T_ij = k_ij (r_ij - r0), kN, positive when stretched. Half of each bond's
    virial goes to each of its two particles, as in Eq. 17 and LAMMPS.
    """
    d = bond_vectors(positions, bonds)
    r = lengths(d)
    scale = 0.5 * tension / r
    per_bond = np.column_stack([scale * d[:, _INDEX[a]] * d[:, _INDEX[b]] for a, b in COMPONENTS[d.shape[1]]])
    return to_both_ends(bonds, per_bond, len(positions))


def tributary_volume(lattice, tz: float = 1.0) -> float:
    """V_i = V_tot / N, mm^3: the domain area times ``tz`` (2D) or the domain volume (3D), over N."""
    total = lattice.measure * (tz if lattice.dim == 2 else 1.0)
    return total / lattice.n_particles


def hydrostatic(s: np.ndarray) -> np.ndarray:
    """Eq. 18: (s_xx + s_yy + s_zz) / 3 (s_zz = 0 in 2D, plane stress), from stress components."""
    return s[:, :3].sum(axis=1) / 3.0 if s.shape[1] == 6 else (s[:, 0] + s[:, 1]) / 3.0


def von_mises(s: np.ndarray) -> np.ndarray:
    """Eq. 19 in 2D, sqrt(s_xx^2 - s_xx s_yy + s_yy^2 + 3 s_xy^2); in 3D
    sqrt(((s_xx - s_yy)^2 + (s_yy - s_zz)^2 + (s_zz - s_xx)^2) / 2 + 3 (s_xy^2 + s_xz^2 + s_yz^2))."""
    if s.shape[1] == 6:
        xx, yy, zz, xy, xz, yz = s.T
        return np.sqrt(0.5 * ((xx - yy) ** 2 + (yy - zz) ** 2 + (zz - xx) ** 2) + 3 * (xy**2 + xz**2 + yz**2))
    return np.sqrt(s[:, 0] ** 2 - s[:, 0] * s[:, 1] + s[:, 1] ** 2 + 3 * s[:, 2] ** 2)


def stress_columns(s_volume: np.ndarray, volume: float) -> dict[str, np.ndarray]:
    """Dump columns ``s_xx s_yy (s_zz) s_xy (s_xz s_yz) s_hyd s_vm`` in GPa from stress x volume (kN mm)."""
    s = s_volume / volume
    names = COMPONENTS[3 if s.shape[1] == 6 else 2]
    out = {f"s_{name}": s[:, j] for j, name in enumerate(names)}
    out.update({"s_hyd": hydrostatic(s), "s_vm": von_mises(s)})
    return out


def bond_strain(elongation: np.ndarray, r0: float) -> np.ndarray:
    """(r - r0) / r0 per bond."""
    return elongation / r0


def equilibrium_stress_volume(model, bond_stiffness: np.ndarray, eq) -> np.ndarray:
    """Per-particle stress x volume (kN mm) of the equilibrium ``eq`` of any engine: the virial
    of the law's bond tensions on the deformed positions, or for a small-displacement
    equilibrium (the linear engine) of k (r - r0) on the undeformed ones."""
    bonds = model.lattice.bonds
    if eq.small_displacement:
        return stress_volume(model.lattice.positions, bonds, bond_stiffness * eq.elongation)
    return stress_volume(eq.positions, bonds, model.bond_tension(bond_stiffness, eq.elongation))
