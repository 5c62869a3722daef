"""The discrete model of a case: lattice, supports and loads resolved to particles.

Positions in mm, forces in kN, stiffness in kN/mm.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from deto_lammps.mechanics.lattice import ROW_PITCH, Lattice, make_lattice
from deto_lammps.mechanics.laws import BondLaw
from deto_lammps.optim.objective import bond_stiffness
from deto_lammps.setup.case import Case, CaseError, Selector, _face_tokens

# Atom types in the LAMMPS data file and dumps, so OVITO can colour the boundary conditions.


def max_load_vectors(dim: int) -> int:
    """Distinct load vectors LAMMPS' 32 groups leave room for: the others are 'all' and one group
    per combination of held components (3 in 2D, 7 in 3D), so 28 in 2D and 24 in 3D."""
    return 32 - 2**dim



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
    force scale of tolerances under pure displacement control."""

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
        largest = float(np.abs(self.applied_force).max())
        if largest == 0 and self.reaction_scale:
            return self.reaction_scale
        return largest

    def bond_stiffness(self, chi: np.ndarray) -> np.ndarray:
        """Eq. 12 on this model's bonds, kN/mm."""
        return bond_stiffness(chi, self.lattice.bonds, self.k0, self.p)

    def bond_energy(self, stiffness: np.ndarray, elongation: np.ndarray) -> np.ndarray:
        """U_ij = k_ij g(r_ij - r0) under this model's law, J."""
        return self.law.energy(stiffness, elongation)

    def bond_tension(self, stiffness: np.ndarray, elongation: np.ndarray) -> np.ndarray:
        """T_ij = k_ij g'(r_ij - r0), kN, tension positive."""
        return self.law.tension(stiffness, elongation)


def _named_points(lattice: Lattice) -> dict[str, tuple[float, float]]:
    w = lattice.width
    y0 = 0.5 * ROW_PITCH * lattice.diameter
    y1 = (lattice.nely - 0.5) * ROW_PITCH * lattice.diameter
    ym = 0.5 * (y0 + y1)
    return {
        "bottom-left": (0.0, y0),
        "bottom-middle": (w / 2, y0),
        "bottom-right": (w, y0),
        "top-left": (0.0, y1),
        "top-middle": (w / 2, y1),
        "top-right": (w, y1),
        "left-mid": (0.0, ym),
        "right-mid": (w, ym),
        "center": (w / 2, ym),
    }


def _outside_message(lattice: Lattice, key: str, what: str) -> str:
    x = lattice.positions
    spans = ", ".join(f"{c} in [{x[:, a].min():g}, {x[:, a].max():g}]" for a, c in enumerate(lattice.axes))
    return f"{key}.{what} selects no particle; the lattice spans {spans} mm"


def _face_particles(lattice: Lattice, name: str) -> np.ndarray:
    """The particles of a face, edge or corner name ('xmin', 'xmax-ymin', 'xmax-ymin-zmid')."""
    x = lattice.positions
    tol = 1e-9 * lattice.diameter
    keep = np.ones(len(x), dtype=bool)
    mids = []
    for token in _face_tokens(name):
        a, side = "xyz".index(token[0]), token[1:]
        if side == "min":
            keep &= x[:, a] <= x[:, a].min() + lattice.face_depth[a] + tol
        elif side == "max":
            keep &= x[:, a] >= x[:, a].max() - lattice.face_depth[a] - tol
        else:
            mids.append(a)
    picked = np.flatnonzero(keep)
    if mids and len(picked):
        centre = 0.5 * (x[:, mids].min(axis=0) + x[:, mids].max(axis=0))
        distance = np.linalg.norm(x[picked][:, mids] - centre, axis=1)
        picked = picked[distance <= distance.min() + tol]
    return picked


def select_particles(lattice: Lattice, selector: Selector, key: str) -> np.ndarray:
    """Indices of the particles a selector picks. A point picks the nearest particle, or all
    particles tied for nearest (e.g. the two middle disks of an even row), so that symmetric
    cases stay symmetric. Raises ``CaseError`` for a selector that does not fit the lattice's
    dimension or picks nothing."""
    x = lattice.positions
    dim = lattice.dim
    problems = selector.dimension_problems(dim)
    if problems:
        raise CaseError("; ".join(f"{key}.{k}: {msg}" for k, msg in problems))
    if selector.circle is not None or selector.sphere is not None:
        *centre, radius = selector.circle if selector.circle is not None else selector.sphere
        picked = np.flatnonzero(np.linalg.norm(x - np.array(centre), axis=1) <= radius * (1 + 1e-9))
        if len(picked) == 0:
            what = "circle" if selector.circle is not None else "sphere"
            raise CaseError(_outside_message(lattice, key, f"{what} = {getattr(selector, what)}"))
        return picked
    if selector.box is not None:
        tol = 1e-9 * lattice.diameter
        lo, hi = np.array(selector.box[0::2]), np.array(selector.box[1::2])
        picked = np.flatnonzero(np.all((x >= lo - tol) & (x <= hi + tol), axis=1))
        if len(picked) == 0:
            raise CaseError(_outside_message(lattice, key, f"box = {selector.box}"))
        return picked
    if selector.select is not None and _face_tokens(selector.select) is not None:
        return _face_particles(lattice, selector.select)
    if selector.select is not None:
        point = np.array(_named_points(lattice)[selector.select])
    else:
        point = np.array(selector.at, dtype=float)
    # Named points on a corner or an edge: choose among the particles of that row or column.
    distance = np.linalg.norm(x - point, axis=1)
    if selector.select is not None and selector.select.startswith(("bottom", "top")):
        row_y = point[1]
        distance = np.where(np.isclose(x[:, 1], row_y), distance, np.inf)
    elif selector.select in ("left-mid", "right-mid", "center"):
        ym = point[1]
        nearest_row = x[np.argmin(np.abs(x[:, 1] - ym)), 1]
        distance = np.where(np.isclose(x[:, 1], nearest_row), np.abs(x[:, 0] - point[0]), np.inf)
    best = distance.min()
    return np.flatnonzero(distance <= best + 1e-9 * lattice.diameter)


def rigid_body_modes(lattice: Lattice) -> dict[str, np.ndarray]:
    """The rigid-body modes of the lattice's dimension as ``(N, dim)`` displacement fields:
    translations along each axis, then rotations (about z in 2D; about x, y, z in 3D) about the
    centroid."""
    x = lattice.positions - lattice.positions.mean(axis=0)
    dim = lattice.dim
    modes = {}
    for a, c in enumerate(lattice.axes):
        u = np.zeros_like(x)
        u[:, a] = 1.0
        modes[f"{c} translation"] = u
    for axis, (a, b) in (("x", (1, 2)), ("y", (2, 0)), ("z", (0, 1))):
        if dim == 2 and axis != "z":
            continue
        u = np.zeros_like(x)
        u[:, a], u[:, b] = -x[:, b], x[:, a]
        modes["rotation" if dim == 2 else f"rotation about {axis}"] = u
    return modes


def rigid_modes_free(lattice: Lattice, fixed: np.ndarray) -> list[str]:
    """Rigid-body modes (translations, rotations: 3 in 2D, 6 in 3D) that the fixed components leave free."""
    i, c = np.nonzero(fixed)
    free = []
    held = np.zeros((len(i), 0))
    for name, mode in rigid_body_modes(lattice).items():
        trial = np.column_stack([held, mode[i, c]])
        if len(i) and np.linalg.matrix_rank(trial, tol=1e-9 * float(lattice.extent.max())) > held.shape[1]:
            held = trial
        else:
            free.append(name)
    return free


def harmless_translations(free: list[str], force: np.ndarray, lattice: Lattice) -> list[str]:
    """Free translations along an axis that no load pushes along: they do no work (two rollers,
    Fig. 13a); LAMMPS copes and the exact engines pin them."""
    return [m for m in free if m.endswith(" translation") and not force[:, lattice.axes.index(m[0])].any()]


def _check_rigid_modes(lattice: Lattice, fixed: np.ndarray, force: np.ndarray) -> None:
    free = rigid_modes_free(lattice, fixed)
    free = [m for m in free if m not in harmless_translations(free, force, lattice)]
    if free:
        options = "'x', 'y' or 'xy'" if lattice.dim == 2 else "any of 'x', 'y', 'z', e.g. 'xyz'"
        raise CaseError(
            f"supports: the structure is free to move as a rigid body ({', '.join(free)}); "
            f"add supports (fix = {options}) that hold it"
        )


def supports_fixed(case: Case, lattice: Lattice, load_case: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The components the case's supports hold (``(N, dim)`` bool), the displacement imposed on
    them (``(N, dim)`` mm) and which support holds each (``(N, dim)`` int, -1 free; the first entry
    that holds a component owns it). Raises ``CaseError`` where two supports impose different
    displacements on one component. ``load_case``: whose support displacements (a load case may
    impose its own)."""
    n, dim = lattice.n_particles, lattice.dim
    imposed = case.support_displacements(load_case)
    index = np.full((n, dim), -1)
    prescribed = np.zeros((n, dim))
    for i, support in enumerate(case.supports):
        picked = select_particles(lattice, support, f"supports[{i}]")
        d = imposed[i] or [0.0] * dim
        for c, name in enumerate(lattice.axes):
            if name not in support.fix:
                continue
            held = picked[index[picked, c] >= 0]
            clash = held[prescribed[held, c] != d[c]]
            if len(clash):
                j = int(clash[0])
                raise CaseError(
                    f"supports[{i}] and supports[{index[j, c]}] both hold the {name} component of atom ID {j + 1} "
                    f"and impose different displacements ({d[c]:g} and {prescribed[j, c]:g} mm); make them agree")
            free = picked[index[picked, c] < 0]
            index[free, c] = i
            prescribed[free, c] = d[c]
    return index >= 0, prescribed, index


def _reaction_scale(model: Model, f: float) -> float:
    """The largest per-particle support reaction of the uniform design chi = f under the imposed
    displacements, small-displacement estimate, kN."""
    from deto_lammps.mechanics.reactions import nodal_forces
    from deto_lammps.solvers.exact import LinearEngine

    k = model.bond_stiffness(np.full(model.lattice.n_particles, f))
    linear = dataclasses.replace(model, law=BondLaw())
    eq = LinearEngine(linear).solve(k)
    scale = float(np.abs(nodal_forces(linear, k, eq)[model.fixed]).max())
    if not scale > 0:
        raise CaseError("supports: the imposed displacements load no bond (a rigid-body motion?): impose a "
                        "displacement that deforms the structure")
    return scale


def load_key(case: Case, load_case: int) -> str:
    """The case-file key of one load case's loads: 'loads' or 'load_cases[l].loads'."""
    return "loads" if case.load_cases is None else f"load_cases[{load_case}].loads"


def build_model(case: Case, lattice: Lattice | None = None, load_case: int = 0) -> Model:
    """Resolve the case's supports and the loads of one load case (``Case.load_case_list``, by
    index) on its lattice. Raises ``CaseError``."""
    lattice = lattice or make_lattice(case.geometry)
    n = lattice.n_particles
    fixed, prescribed, support_index = supports_fixed(case, lattice, load_case)
    force = np.zeros((n, lattice.dim))
    key = load_key(case, load_case)
    for i, load in enumerate(case.load_case_list[load_case].loads):
        picked = select_particles(lattice, load, f"{key}[{i}]")
        force[picked] += np.asarray(load.force) / len(picked)
    _check_rigid_modes(lattice, fixed, force)
    applied = np.where(fixed, 0.0, force)  # what LAMMPS applies: Model.applied_force
    if np.any(force) and not np.any(applied) and not np.any(prescribed):
        raise CaseError(
            f"{key}: every load acts on components that supports hold, where it does no work (it goes into the "
            "reactions): nothing loads the structure; move a load off the supports or impose a support displacement")
    loaded = (applied != 0).any(axis=1)
    distinct = len(np.unique(applied[loaded], axis=0))
    if distinct > max_load_vectors(lattice.dim):
        raise CaseError(
            f"{key}: {distinct} different force vectors on particles; LAMMPS groups allow at most "
            f"{max_load_vectors(lattice.dim)}: merge loads that act on the same particles or spread one load over a box"
        )
    diagonal = float(np.linalg.norm(lattice.extent))
    if case.filter_radius is not None and case.filter_radius >= diagonal:
        raise CaseError(
            f"optimizer.rmin = {case.filter_radius:g} mm reaches across the whole domain (diagonal {diagonal:.4g} mm): "
            "Eq. 20 would average every sensitivity and the design could not leave its uniform start; "
            f"use rmin < {diagonal:.4g} mm (a few D is usual) or 'off'"
        )
    model = Model(lattice, fixed, force, case.material.k0, case.material.p, case.material.m, case.material.bond_law,
                  prescribed=prescribed if np.any(prescribed) else None, support_index=support_index)
    if model.displacement_controlled:
        model = dataclasses.replace(model, reaction_scale=_reaction_scale(model, case.optimizer.f))
    return model
