"""Symmetry planes: the half (quarter, eighth) model of a mirror-symmetric structure, and the
map back to the whole. Coordinates in mm.

The half keeps the particles on the low side of each plane ``x_a = c`` (those on it included).
Its equilibria are exactly the whole structure's symmetric ones (symmetric loads, supports and
design keep a symmetric equilibrium symmetric) when its energy is half the whole's:

* a particle on a plane is shared with its mirror image: it holds half its volume (weight 1/2,
  1/4 on two planes) and half its load, and its normal component is held (symmetry: u_n = 0);
* a bond lying in a plane is shared likewise (weight 1/2);
* a bond crossing a plane joins a particle i to its own mirror image R x_i (on the hex and fcc
  lattices every crossing bond does: it is normal to the plane). Its length 2 (c - x_i,n) depends
  on x_i alone; the half holds half of it, as a *mirror bond* (``network.Mirrors``), the bond
  (i, i) whose second end is R x_i.

Then c and every per-particle sensitivity of the half are the whole's over 2^P (P planes) and
w_i times the whole's per particle respectively, so the loop divides sensitivities by the weights,
weighs the volume constraint with the multiplicities (how many particles of the whole each
particle stands for) and reports c times 2^P. Everything a user opens (dumps, pictures,
reactions, summary) is of the whole, unfolded by ``Symmetry``. ``setup.problem.Problem`` is the
one face of all this to the rest of the package (``volume_weights``, ``reported_figure``,
``fold_operator``, ``reported_chi``, ``reported_equilibria``; each the identity for a whole model).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from deto_lammps.errors import CaseError
from deto_lammps.mechanics.lattice import Lattice
from deto_lammps.mechanics.model import Model
from deto_lammps.mechanics.network import Mirrors


@dataclass(frozen=True)
class Symmetry:
    """The half model's particles in the whole structure and back."""

    planes: tuple[tuple[int, float], ...]
    """(axis, coordinate mm) of each plane."""
    whole: Lattice
    representative: np.ndarray
    """``(N_whole,)`` the half-model particle each particle of the whole is an image of."""
    flips: np.ndarray
    """``(N_whole, dim)`` -1 where the image is reflected along that axis, else +1."""
    in_whole: np.ndarray
    """``(N_half,)`` each half-model particle's index in the whole."""
    multiplicity: np.ndarray
    """``(N_half,)`` particles of the whole each half-model particle stands for (1, 2, 4, 8)."""

    @property
    def factor(self) -> int:
        """2^P: the whole's c over the half's."""
        return 2 ** len(self.planes)

    def unfold(self, values: np.ndarray) -> np.ndarray:
        """Per-particle scalars (chi, ...) of the half onto the whole."""
        return values[self.representative]

    def fold_operator(self, matrix):
        """A ``(N_whole, N_whole)`` sparse operator on the whole's per-particle values (Eq. 20's
        weights) as the half's ``(N_half, N_half)``: its rows of the half's particles, each column
        counted at the half-model particle it is an image of."""
        n_whole = len(self.representative)
        fold = sp.csr_matrix((np.ones(n_whole), (np.arange(n_whole), self.representative)),
                             shape=(n_whole, len(self.in_whole)))
        return (matrix[self.in_whole] @ fold).tocsr()

    def unfold_positions(self, positions: np.ndarray) -> np.ndarray:
        """Positions of the half (``(N_half, dim)`` mm) onto the whole: its images in the planes."""
        x = positions[self.representative].copy()
        for axis, c in self.planes:
            flip = self.flips[:, axis] < 0
            x[flip, axis] = 2 * c - x[flip, axis]
        return x


def unfold_equilibrium(symmetry: Symmetry, eq):
    """A half model's equilibrium as the whole's: every position mirrored, the whole's bonds'
    elongations (along the undeformed bonds for a small-displacement one)."""
    from deto_lammps.mechanics.network import bond_vectors, displacement_differences, lengths

    whole = symmetry.whole
    positions = symmetry.unfold_positions(eq.positions)
    if eq.small_displacement:
        e = whole.bond_vectors / whole.diameter
        elongation = np.einsum("mi,mi->m", e, displacement_differences(positions - whole.positions, whole.bonds))
    else:
        elongation = lengths(bond_vectors(positions, whole.bonds)) - whole.diameter
    return dataclasses.replace(eq, positions=positions, elongation=elongation)


def _mirror_index(lattice: Lattice, axis: int, c: float) -> np.ndarray | None:
    """Each particle's mirror image about ``x_axis = c``, or None where one has none."""
    x = lattice.positions.copy()
    x[:, axis] = 2 * c - x[:, axis]
    distance, index = lattice.tree.query(x)
    return index if float(distance.max(initial=0.0)) <= 1e-6 * lattice.diameter else None


def _refuse_plane(lattice: Lattice, axis: int, c: float) -> CaseError:
    name = "xyz"[axis]
    x = lattice.positions[:, axis]
    mid = 0.5 * (float(x.min()) + float(x.max()))
    if abs(mid - c) > 1e-9 * lattice.diameter and _mirror_index(lattice, axis, mid) is not None:
        hint = f"the nearest plane it is symmetric about is {name} = {mid:.10g}"
    elif lattice.kind == "fcc" and axis > 0:
        what = "maps B layers onto C" if axis == 1 else "turns the stacking ABC into CBA"
        hint = (f"its ABC stacking of close-packed layers has no mirror plane normal to {name} (the mid-plane "
                f"{name} = {mid:.6g} {what}); only x = c planes exist")
    else:
        hint = f"it has no mirror plane normal to {name} (a mirror must map its extent onto itself: {name} = {mid:.6g})"
    return CaseError(f"geometry.symmetry: the lattice (its domain included) is not symmetric about {name} = {c:g}; {hint}")


def _check_symmetric(lattice: Lattice, mirror: np.ndarray, axis: int, c: float, models: list[Model],
                     passive: dict[str, np.ndarray]) -> None:
    """Refuse supports, loads or passive regions that the plane does not map onto themselves."""
    plane = f"{'xyz'[axis]} = {c:g}"
    flip = np.ones(lattice.dim)
    flip[axis] = -1.0

    def first_bad(a: np.ndarray, b: np.ndarray) -> int | None:
        bad = np.flatnonzero(np.any(np.abs(a - b) > 1e-12 * max(1.0, float(np.abs(a).max(initial=0.0))), axis=-1)
                             if a.ndim > 1 else a != b)
        return int(bad[0]) if len(bad) else None

    def where(j: int) -> str:
        return f"atom ID {j + 1} at ({', '.join(f'{v:.4g}' for v in lattice.positions[j])})"

    model = models[0]
    j = first_bad(model.fixed.astype(float), model.fixed[mirror].astype(float))
    if j is not None:
        k = int(mirror[j])
        holder = [f"supports[{s}]" for s in np.unique(model.support_index[[j, k]]) if s >= 0]
        raise CaseError(
            f"geometry.symmetry {plane}: the supports are not symmetric: {', '.join(holder)} hold(s) components "
            f"{''.join(lattice.axes[a] for a in np.flatnonzero(model.fixed[j])) or 'none'} of {where(j)} but "
            f"{''.join(lattice.axes[a] for a in np.flatnonzero(model.fixed[k])) or 'none'} of its mirror image "
            f"{where(k)}; give every support its mirror image (e.g. a roller at each end), or drop the plane")
    for name, m in ((f"load case {i}", m) for i, m in enumerate(models)):
        if m.prescribed is not None:
            j = first_bad(m.prescribed, m.prescribed[mirror] * flip)
            if j is not None:
                raise CaseError(f"geometry.symmetry {plane}: the imposed displacements of {name} are not symmetric "
                                f"({where(j)} and its mirror image {where(int(mirror[j]))})")
        j = first_bad(m.force, m.force[mirror] * flip)
        if j is not None:
            k = int(mirror[j])
            raise CaseError(
                f"geometry.symmetry {plane}: the loads{'' if len(models) == 1 else ' of ' + name} are not symmetric: "
                f"{where(j)} carries {np.round(m.force[j], 6).tolist()} kN, its mirror image {where(k)} "
                f"{np.round(m.force[k], 6).tolist()} kN (the mirror of the first would be "
                f"{np.round(m.force[j] * flip, 6).tolist()}); a load on the plane must lie in it")
    for value, mask in passive.items():
        j = first_bad(mask, mask[mirror])
        if j is not None:
            raise CaseError(f"geometry.symmetry {plane}: the passive {value} regions are not symmetric ({where(j)} is "
                            f"{'' if mask[j] else 'not '}{value}, its mirror image {where(int(mirror[j]))} is "
                            f"{'' if mask[int(mirror[j])] else 'not '}{value})")


def halve(whole: Lattice, planes: list[tuple[int, float]], models: list[Model],
          passive: dict[str, np.ndarray]) -> tuple[Lattice, Symmetry]:
    """The half model's lattice of a whole lattice symmetric about ``planes``, and the map back.
    Raises ``CaseError`` for a plane the lattice, the supports, the loads or the passive regions
    are not symmetric about (``models``: the whole's load cases; ``passive``: 'solid'/'void' masks)."""
    tol = 1e-9 * whole.diameter
    x = whole.positions
    planes = [(axis, 0.5 * (float(x[:, axis].min()) + float(x[:, axis].max())) if c is None else float(c))
              for axis, c in planes]
    mirrors_of = []
    for axis, c in planes:
        mirror = _mirror_index(whole, axis, c)
        if mirror is None:
            raise _refuse_plane(whole, axis, c)
        _check_symmetric(whole, mirror, axis, c, models, passive)
        mirrors_of.append(mirror)
    keep = np.ones(whole.n_particles, dtype=bool)
    for axis, c in planes:
        keep &= x[:, axis] <= c + tol
    in_whole = np.flatnonzero(keep)
    index = np.full(whole.n_particles, -1)
    index[in_whole] = np.arange(len(in_whole))
    # each particle of the whole: reflect it into the half, plane by plane
    representative = np.arange(whole.n_particles)
    flips = np.ones((whole.n_particles, whole.dim))
    for (axis, c), mirror in zip(planes, mirrors_of):
        beyond = x[representative, axis] > c + tol
        representative = np.where(beyond, mirror[representative], representative)
        flips[beyond, axis] = -1.0
    representative = index[representative]
    on_plane = np.stack([np.abs(x[in_whole, axis] - c) <= tol for axis, c in planes], axis=1)
    particle_weights = 0.5 ** on_plane.sum(axis=1)
    # bonds: both ends kept (weight 1/2 per plane both lie on), or crossing to a mirror image
    b = whole.bonds
    ends_kept = keep[b]
    inner = b[ends_kept.all(axis=1)]
    inner_half = index[inner]
    inner_weight = np.ones(len(inner))
    for p in range(len(planes)):
        inner_weight *= np.where(on_plane[inner_half[:, 0], p] & on_plane[inner_half[:, 1], p], 0.5, 1.0)
    crossing = b[ends_kept.sum(axis=1) == 1]
    near = np.where(keep[crossing[:, 0]], crossing[:, 0], crossing[:, 1])
    far = np.where(keep[crossing[:, 0]], crossing[:, 1], crossing[:, 0])
    # a bond from a particle on a plane to one beyond it is the image of a bond the half keeps
    image = np.zeros(len(crossing), dtype=bool)
    for axis, c in planes:
        image |= (np.abs(x[near, axis] - c) <= tol) & (x[far, axis] > c + tol)
    crossing, near, far = crossing[~image], near[~image], far[~image]
    mirror_axis = np.full(len(crossing), -1)
    mirror_plane = np.zeros(len(crossing))
    for p, ((axis, c), mirror) in enumerate(zip(planes, mirrors_of)):
        hit = (mirror[near] == far) & (x[far, axis] > c + tol)
        mirror_axis[hit], mirror_plane[hit] = axis, c
    if np.any(mirror_axis < 0):
        j = int(np.flatnonzero(mirror_axis < 0)[0])
        raise CaseError(f"geometry.symmetry: the bond between atom IDs {near[j] + 1} and {far[j] + 1} crosses a plane "
                        "to a particle other than its own mirror image, which the half model does not represent "
                        "(not seen on the hex and fcc lattices about their mid-planes); model the whole")
    near_half = index[near]
    mirror_weight = np.full(len(crossing), 0.5)
    for p in range(len(planes)):  # the particle and its image both lie on any other plane it lies on
        mirror_weight *= np.where(on_plane[near_half, p] & (mirror_axis != planes[p][0]), 0.5, 1.0)
    bonds = np.concatenate([np.sort(inner_half, axis=1), np.column_stack([near_half, near_half])]).astype(np.int64)
    m = len(inner_half)
    mirrors = Mirrors(np.arange(m, m + len(crossing)), mirror_axis, mirror_plane)
    half = Lattice(whole.nelx, whole.nely, whole.diameter, x[in_whole], bonds, nelz=whole.nelz, kind=whole.kind,
                   particle_measure=whole.volume_per_particle, mirrors=mirrors,
                   bond_weights=np.concatenate([inner_weight, mirror_weight]), particle_weights=particle_weights)
    symmetry = Symmetry(tuple(planes), whole, representative, flips, in_whole,
                        np.rint(particle_weights * 2 ** len(planes)).astype(np.int64))
    return half, symmetry


def half_model(model: Model, half: Lattice, symmetry: Symmetry) -> Model:
    """One load case of the whole on the half lattice: its supports plus the planes' normal
    components held, its loads times the particle weights, its force scale the whole's."""
    j = symmetry.in_whole
    fixed = model.fixed[j].copy()
    support_index = None if model.support_index is None else model.support_index[j].copy()
    x = half.positions
    for axis, c in symmetry.planes:
        on = np.abs(x[:, axis] - c) <= 1e-9 * half.diameter
        fixed[on, axis] = True
    prescribed = None if model.prescribed is None else model.prescribed[j]
    return dataclasses.replace(model, lattice=half, fixed=fixed, force=model.force[j] * half.particle_weights[:, None],
                               prescribed=prescribed, support_index=support_index, force_scale=model.load_scale)
