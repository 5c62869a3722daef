"""The discrete model of one load case: a lattice, the components its supports hold (and
the displacements they impose), the dead loads, the bond law and the penalisation (Eq. 12).

Positions in mm, forces in kN, stiffness in kN/mm, mass in mg.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from deto_lammps.mechanics.lattice import Lattice
from deto_lammps.mechanics.laws import BondLaw

SOLID_THRESHOLD = 0.5
"""The chi at and above which a particle counts as solid (below it: void), wherever a grey design
is read as solid or void: 0-1 comparisons, solid bonds and triangles, pictures, summaries."""


def bond_stiffness(chi: np.ndarray, bonds: np.ndarray, k0: float, p: float) -> np.ndarray:
    """Eq. 12: k_ij = chi_i^p chi_j^p k0, kN/mm, one value per bond."""
    chi_p = chi**p
    return k0 * chi_p[bonds[:, 0]] * chi_p[bonds[:, 1]]


@dataclass(frozen=True)
class Model:
    lattice: Lattice
    fixed: np.ndarray
    """``(N, dim)`` bool: displacement component held (at zero, or at the imposed displacement)."""
    force: np.ndarray
    """``(N, dim)`` external dead load per particle, kN, as the case gives it (held components included)."""
    k0: float
    p: float
    mass: float
    law: BondLaw = BondLaw()
    """The bond law U_ij = k_ij g(r_ij - r0) (material.law, material.a)."""
    prescribed: np.ndarray | None = None
    """``(N, dim)`` displacement imposed on the held components, mm (None: all zero)."""
    support_index: np.ndarray | None = None
    """``(N, dim)`` int: which ``[[supports]]`` entry holds each component (the first that does), -1 free."""
    reaction_scale: float | None = None
    """Largest support reaction on one particle of the uniform design (linear estimate), kN: the
    force scale of tolerances under pure displacement control (``setup.problem`` sets it, by a
    linear solve: ``setup.problem.reaction_scale``)."""
    force_scale: float | None = None
    """The force scale of tolerances when given (a half model takes its whole's), kN."""
    springs: np.ndarray | None = None
    """``(N, dim)`` stiffness of the springs to ground on each displacement component, kN/mm
    (``[[springs]]``: a mechanism's input and output springs; None: none). Energy 1/2 s u^2,
    independent of the design."""

    def spring_energy(self, u: np.ndarray) -> float:
        """1/2 sum s u^2 of the springs to ground at displacements ``u`` (N, dim) mm, J."""
        return 0.0 if self.springs is None else 0.5 * float(np.sum(self.springs * u * u))

    def spring_gradient(self, u: np.ndarray) -> np.ndarray | float:
        """``(N, dim)`` s u, the springs' dE/du at displacements ``u``, kN (0.0 without springs)."""
        return 0.0 if self.springs is None else self.springs * u

    @property
    def displacement_controlled(self) -> bool:
        return self.prescribed is not None and bool(np.any(self.prescribed != 0))

    @property
    def imposed(self) -> np.ndarray:
        """``(N, dim)`` imposed displacement, mm (zeros where none)."""
        return np.zeros_like(self.force) if self.prescribed is None else self.prescribed

    @cached_property
    def support_bonds(self) -> np.ndarray:
        """Indices of the bonds with at least one supported particle (those that carry reactions)."""
        held = self.fixed.any(axis=1)
        return np.flatnonzero(held[self.lattice.bonds].any(axis=1))

    @cached_property
    def applied_force(self) -> np.ndarray:
        """``(N, dim)`` the dead load on the free components, kN: what moves the structure. A load
        on a held component does no work (the component does not move, or moves as imposed
        whatever the load) and goes into that support's reaction, so engines apply only this."""
        return np.where(self.fixed, 0.0, self.force)

    @property
    def n_supports(self) -> int:
        return 0 if self.support_index is None else int(self.support_index.max()) + 1

    @property
    def load_scale(self) -> float:
        """Largest dead load on a free component, kN, or without such loads the reaction scale: the
        scale of force tolerances."""
        if self.force_scale:
            return self.force_scale
        largest = float(np.abs(self.applied_force).max())
        if largest > 0:
            return largest
        if not self.reaction_scale:
            raise ValueError("this model has no dead load on a free component and no reaction scale, so no force "
                             "tolerance can be set: build it with setup.problem.build_problem, which solves for "
                             "the reaction scale of a displacement-controlled case")
        return self.reaction_scale

    def bond_stiffness(self, chi: np.ndarray) -> np.ndarray:
        """Eq. 12 on this model's bonds, kN/mm (times each bond's share in a half model)."""
        k = bond_stiffness(chi, self.lattice.bonds, self.k0, self.p)
        return k if self.lattice.bond_weights is None else k * self.lattice.bond_weights

    def bond_energy(self, stiffness: np.ndarray, elongation: np.ndarray) -> np.ndarray:
        """U_ij = k_ij g(r_ij - r0) under this model's law, J."""
        return self.law.energy(stiffness, elongation)

    def bond_tension(self, stiffness: np.ndarray, elongation: np.ndarray) -> np.ndarray:
        """T_ij = k_ij g'(r_ij - r0), kN, tension positive."""
        return self.law.tension(stiffness, elongation)
