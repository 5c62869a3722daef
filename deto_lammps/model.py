"""The discrete model of a case: lattice, supports and loads resolved to particles.

Positions in mm, forces in kN, stiffness in kN/mm.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from .case import Case, CaseError, Selector
from .laws import BondLaw
from .objective import bond_stiffness
from .lattice import ROW_PITCH, Lattice, hexagonal_lattice

# Atom types in the LAMMPS data file and dumps, so OVITO can colour the boundary conditions.
FREE, SUPPORTED, LOADED = 1, 2, 3
# LAMMPS has 32 groups: "all", up to three support groups, one group per distinct load vector.
MAX_LOAD_VECTORS = 28


@dataclass(frozen=True)
class Model:
    lattice: Lattice
    fixed: np.ndarray
    """``(N, 2)`` bool: displacement component held at zero."""
    force: np.ndarray
    """``(N, 2)`` external dead load per particle, kN."""
    k0: float
    p: float
    mass: float
    law: BondLaw = BondLaw()
    """The bond law U_ij = k_ij g(r_ij - r0) (material.law, material.a)."""
    prescribed: np.ndarray | None = None
    """``(N, 2)`` displacement imposed on the held components, mm (None: all zero)."""
    support_index: np.ndarray | None = None
    """``(N, 2)`` int: which ``[[supports]]`` entry holds each component (the first that does), -1 free."""
    reaction_scale: float | None = None
    """Largest support reaction on one particle of the uniform design (linear estimate), kN: the
    force scale of tolerances under pure displacement control."""

    @property
    def displacement_controlled(self) -> bool:
        return self.prescribed is not None and bool(np.any(self.prescribed != 0))

    @property
    def imposed(self) -> np.ndarray:
        """``(N, 2)`` imposed displacement, mm (zeros where none)."""
        return np.zeros_like(self.force) if self.prescribed is None else self.prescribed

    @property
    def n_supports(self) -> int:
        return 0 if self.support_index is None else int(self.support_index.max()) + 1

    @property
    def atom_types(self) -> np.ndarray:
        types = np.full(self.lattice.n_particles, FREE, dtype=np.int64)
        types[self.fixed.any(axis=1)] = SUPPORTED
        types[(self.force != 0).any(axis=1)] = LOADED
        return types

    @property
    def load_scale(self) -> float:
        """Largest dead load on one particle, kN, or without dead loads the reaction scale: the
        scale of force tolerances."""
        largest = float(np.abs(self.force).max())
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


def select_particles(lattice: Lattice, selector: Selector, key: str) -> np.ndarray:
    """Indices of the particles a selector picks. A point picks the nearest particle, or all
    particles tied for nearest (e.g. the two middle disks of an even row), so that symmetric
    cases stay symmetric."""
    x = lattice.positions
    if selector.circle is not None:
        cx, cy, radius = selector.circle
        picked = np.flatnonzero(np.hypot(x[:, 0] - cx, x[:, 1] - cy) <= radius * (1 + 1e-9))
        if len(picked) == 0:
            raise CaseError(
                f"{key}.circle = {selector.circle} selects no particle; the lattice spans "
                f"x in [{x[:, 0].min():g}, {x[:, 0].max():g}], y in [{x[:, 1].min():g}, {x[:, 1].max():g}] mm"
            )
        return picked
    if selector.box is not None:
        xmin, xmax, ymin, ymax = selector.box
        tol = 1e-9 * lattice.diameter
        inside = (
            (x[:, 0] >= xmin - tol) & (x[:, 0] <= xmax + tol) & (x[:, 1] >= ymin - tol) & (x[:, 1] <= ymax + tol)
        )
        picked = np.flatnonzero(inside)
        if len(picked) == 0:
            raise CaseError(
                f"{key}.box = {selector.box} selects no particle; the lattice spans "
                f"x in [{x[:, 0].min():g}, {x[:, 0].max():g}], y in [{x[:, 1].min():g}, {x[:, 1].max():g}] mm"
            )
        return picked
    if selector.select is not None:
        point = np.array(_named_points(lattice)[selector.select])
    else:
        point = np.array(selector.at, dtype=float)
    # Named points on a corner or an edge: choose among the particles of that row or column.
    distance = np.hypot(*(x - point).T)
    if selector.select is not None and selector.select.startswith(("bottom", "top")):
        row_y = point[1]
        distance = np.where(np.isclose(x[:, 1], row_y), distance, np.inf)
    elif selector.select in ("left-mid", "right-mid", "center"):
        ym = point[1]
        nearest_row = x[np.argmin(np.abs(x[:, 1] - ym)), 1]
        distance = np.where(np.isclose(x[:, 1], nearest_row), np.abs(x[:, 0] - point[0]), np.inf)
    best = distance.min()
    return np.flatnonzero(distance <= best + 1e-9 * lattice.diameter)


def rigid_modes_free(lattice: Lattice, fixed: np.ndarray) -> list[str]:
    """Rigid-body modes (x, y translation, rotation) that the fixed components leave free."""
    x = lattice.positions - lattice.positions.mean(axis=0)
    i, c = np.nonzero(fixed)
    modes = {
        "x translation": np.where(c == 0, 1.0, 0.0),
        "y translation": np.where(c == 1, 1.0, 0.0),
        "rotation": np.where(c == 0, -x[i, 1], x[i, 0]),
    }
    free = []
    held = np.zeros((len(i), 0))
    for name, column in modes.items():
        trial = np.column_stack([held, column])
        if len(i) and np.linalg.matrix_rank(trial, tol=1e-9 * lattice.width) > held.shape[1]:
            held = trial
        else:
            free.append(name)
    return free


def _check_rigid_modes(lattice: Lattice, fixed: np.ndarray, force: np.ndarray) -> None:
    free = rigid_modes_free(lattice, fixed)
    # A free x translation under loads with no x component does no work; LAMMPS copes and
    # the exact engines pin it (two rollers, Fig. 13a).
    if free == ["x translation"] and not force[:, 0].any():
        return
    if free:
        raise CaseError(
            f"supports: the structure is free to move as a rigid body ({', '.join(free)}); "
            "add supports (fix = 'x', 'y' or 'xy') that hold it"
        )


def supports_fixed(case: Case, lattice: Lattice, load_case: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The components the case's supports hold (``(N, 2)`` bool), the displacement imposed on
    them (``(N, 2)`` mm) and which support holds each (``(N, 2)`` int, -1 free; the first entry
    that holds a component owns it). Raises ``CaseError`` where two supports impose different
    displacements on one component. ``load_case``: whose support displacements (a load case may
    impose its own)."""
    n = lattice.n_particles
    imposed = case.support_displacements(load_case)
    index = np.full((n, 2), -1)
    prescribed = np.zeros((n, 2))
    for i, support in enumerate(case.supports):
        picked = select_particles(lattice, support, f"supports[{i}]")
        d = imposed[i] or [0.0, 0.0]
        for c, name in enumerate("xy"):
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
    from .reactions import nodal_forces
    from .solvers.exact import LinearEngine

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
    g = case.geometry
    lattice = lattice or hexagonal_lattice(g.nelx, g.nely, g.D)
    n = lattice.n_particles
    fixed, prescribed, support_index = supports_fixed(case, lattice, load_case)
    force = np.zeros((n, 2))
    key = load_key(case, load_case)
    for i, load in enumerate(case.load_case_list[load_case].loads):
        picked = select_particles(lattice, load, f"{key}[{i}]")
        force[picked] += np.asarray(load.force) / len(picked)
    _check_rigid_modes(lattice, fixed, force)
    loaded = (force != 0).any(axis=1)
    distinct = len(np.unique(force[loaded], axis=0))
    if distinct > MAX_LOAD_VECTORS:
        raise CaseError(
            f"{key}: {distinct} different force vectors on particles; LAMMPS groups allow at most "
            f"{MAX_LOAD_VECTORS}: merge loads that act on the same particles or spread one load over a box"
        )
    diagonal = float(np.hypot(lattice.width, lattice.height))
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
