"""The total potential of a model and its derivatives: the one place where the energy, the
out-of-balance force and the tangent stiffness of a bond network are computed.

Pi(x) = sum_b k_b g(r_b - r0) + 1/2 sum s u^2 - load F . u over positions x (u = x - X the
displacements from the lattice's positions X): the bonds under the model's law (mirror bonds of
a half model included, through ``network``), the springs to ground, the dead loads. Its
gradient dPi/dx is the out-of-balance force (the residual of equilibrium); its Hessian per bond
is k g'' e e^T + (k g' / r)(I - e e^T). Every engine and the predictor evaluate these here.
Lengths mm, forces kN, stiffness kN/mm, energies J.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deto_lammps.mechanics.model import Model
from deto_lammps.mechanics.network import bond_vectors, displacement_differences, gradient, lengths

COINCIDENT = 1e-9
"""Bond length, in diameters, below which two bonded particles count as coincident (a bond
turned inside out: its direction is undefined)."""
AXIAL_FLOOR = 1e-12
"""The least axial stiffness of a bond in the tangent's positive semi-definite part, per unit k:
a bond past a softening law's peak (g'' < 0) keeps this much, so that the part stays definite."""


class OutOfRange(ArithmeticError):
    """A state where the potential is undefined: two bonded particles coincide, or a bond energy
    overflows (a stiffening law strained beyond range)."""


@dataclass
class BondGeometry:
    """Per bond at one state: unit vectors ``e`` (M, dim), lengths ``r`` (M,) mm, elongations
    ``elongation`` (M,) mm, and the stiffness ``k`` (M,) kN/mm."""

    e: np.ndarray
    r: np.ndarray
    elongation: np.ndarray
    k: np.ndarray | None

    def of(self, rows: np.ndarray | None) -> BondGeometry:
        """The same for the bonds ``rows`` alone (None: all)."""
        if rows is None:
            return self
        return BondGeometry(self.e[rows], self.r[rows], self.elongation[rows], None if self.k is None else self.k[rows])


@dataclass
class State:
    """The potential at one set of positions: ``energy`` Pi (J), ``gradient`` dPi/dx (N, dim) kN,
    and the bond ``geometry`` the tangent is built from (None once dropped)."""

    positions: np.ndarray
    energy: float
    gradient: np.ndarray
    geometry: BondGeometry | None


class Potential:
    """The total potential of ``model`` at given positions and bond stiffnesses.

    ``free`` (flat indices into the ``(N * dim)`` components) and ``assembler`` (a sparse
    assembler of bond blocks on those components, ``solvers.assembly.StiffnessAssembler``) are
    needed for ``tangent`` and ``residual`` alone.
    """

    def __init__(self, model: Model, free: np.ndarray | None = None, assembler=None):
        self.model = model
        self.free = free
        self.assembler = assembler

    def geometry(self, x: np.ndarray, k: np.ndarray | None = None, check: bool = True) -> BondGeometry:
        """Bond geometry at positions ``x`` (N, dim) mm. Elongations come from displacement
        differences, r - r0 = (2 d0.du + |du|^2 + (|d0|^2 - r0^2)) / (r + r0), so they keep full
        relative precision at tiny loads, where |x_j - x_i| - r0 would not. Raises
        ``OutOfRange`` where two bonded particles coincide (unless not ``check``: a minimiser's
        state, whose directions are then undefined)."""
        lattice = self.model.lattice
        bonds, mirrors, r0 = lattice.bonds, lattice.mirrors, lattice.diameter
        d0 = bond_vectors(lattice.positions, bonds, mirrors)  # not held: (M, dim) per model
        du = displacement_differences(x - lattice.positions, bonds, mirrors)
        d = d0 + du
        r = lengths(d)
        if check and np.any(r < COINCIDENT * r0):
            raise OutOfRange("two bonded particles coincide: the load inverts a bond")
        elongation = (2 * np.einsum("mi,mi->m", d0, du) + np.einsum("mi,mi->m", du, du)
                      + (np.einsum("mi,mi->m", d0, d0) - r0 * r0)) / (r + r0)
        with np.errstate(divide="ignore", invalid="ignore"):
            return BondGeometry(d / r[:, None], r, elongation, k)

    def state(self, x: np.ndarray, k: np.ndarray, load: float = 1.0) -> State:
        """Energy, gradient and bond geometry at positions ``x`` (N, dim) mm with bond stiffness
        ``k`` (M,) kN/mm under ``load`` x the dead loads. Raises ``OutOfRange``."""
        model = self.model
        bonds, mirrors = model.lattice.bonds, model.lattice.mirrors
        geometry = self.geometry(x, k)
        u = x - model.lattice.positions
        with np.errstate(over="ignore", invalid="ignore"):  # a trial state beyond range: raised below
            tension = model.bond_tension(k, geometry.elongation)[:, None] * geometry.e
            bond_force = gradient(bonds, tension, len(x), mirrors)
            energy = (float(np.sum(model.bond_energy(k, geometry.elongation))) + model.spring_energy(u)
                      - load * float(np.sum(model.force * u)))
        if not (np.isfinite(energy) and np.all(np.isfinite(bond_force))):
            raise OutOfRange("a bond energy overflowed: the trial state strains a stiffening bond beyond range")
        return State(x, energy, bond_force + model.spring_gradient(u) - load * model.force, geometry)

    def energy(self, x: np.ndarray, k: np.ndarray, load: float = 1.0) -> float:
        """Pi at positions ``x``, J."""
        return self.state(x, k, load).energy

    def gradient(self, x: np.ndarray, k: np.ndarray, load: float = 1.0) -> np.ndarray:
        """dPi/dx at positions ``x``, (N, dim) kN: the out-of-balance force, springs included."""
        return self.state(x, k, load).gradient

    def residual(self, state_or_gradient) -> float:
        """|dPi/dx| over the free components, kN."""
        g = state_or_gradient.gradient if isinstance(state_or_gradient, State) else state_or_gradient
        return float(np.linalg.norm(g.ravel()[self.free]))

    def local(self, geometry: BondGeometry) -> BondGeometry:
        """``geometry`` of the bonds the assembler takes (under a restricted pattern, those with an
        entry in its block), so that callers can drop the whole arrays before a factorisation."""
        return geometry.of(self.assembler.active)

    def blocks(self, local: BondGeometry, geometric: bool = True) -> np.ndarray:
        """``(M, dim, dim)`` per-bond tangent stiffness, kN/mm: k g'' e e^T + (k g' / r)(I - e e^T);
        without ``geometric`` its positive semi-definite part max(k g'', AXIAL_FLOOR k) e e^T, for
        states under compression (or past a softening law's peak) where the whole is indefinite."""
        law, e, k = self.model.law, local.e, local.k
        ee = np.einsum("mi,mj->mij", e, e)
        axial = k if law.is_linear else k * law.d2g(local.elongation)
        if not geometric:
            ee *= (axial if law.is_linear else np.maximum(axial, AXIAL_FLOOR * k))[:, None, None]
            return ee
        transverse = (k * local.elongation if law.is_linear else law.tension(k, local.elongation)) / local.r
        blocks = axial[:, None, None] * ee
        ee *= -1.0
        ee += np.eye(e.shape[1])  # I - e e^T
        ee *= transverse[:, None, None]
        blocks += ee
        return blocks

    def tangent_of(self, local: BondGeometry, geometric: bool = True):
        """The sparse tangent on the free components (the assembler's block), kN/mm, from the
        ``local`` geometry; springs to ground on its diagonal."""
        return self.assembler.matrix(self.blocks(local, geometric))

    def tangent(self, x: np.ndarray, k: np.ndarray, geometric: bool = True):
        """The sparse tangent stiffness on the free components at positions ``x``, kN/mm."""
        return self.tangent_of(self.local(self.geometry(x, k)), geometric)
