"""The design problem of a case: its load cases and its passive regions, on one lattice.

Load cases share the lattice, the supports and the design chi; each has its own dead loads
(one ``Model`` each) and its own equilibrium, and the objective is c = sum_l w_l c_l.

Passive particles are not design variables: chi = 1 (solid) or chi_min (void) throughout.
The volume constraint counts them, as top88 does: sum_i chi_i = f N over all N particles, so
the design particles share f N minus what the passive ones hold.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from deto_lammps.io.dumps import atom_types
from deto_lammps.mechanics.lattice import Lattice, make_lattice
from deto_lammps.mechanics.laws import BondLaw
from deto_lammps.mechanics.model import Model
from deto_lammps.mechanics.reactions import nodal_forces
from deto_lammps.runtime.progress import phase
from deto_lammps.setup.case import Case, CaseError
from deto_lammps.setup.model import build_model, check_rigid_modes, load_key
from deto_lammps.setup.selectors import select_particles
from deto_lammps.setup.symmetry import Symmetry, half_model, halve, unfold_equilibrium
from deto_lammps.solvers.engine import EquilibriumError
from deto_lammps.solvers.exact import LinearEngine


def volume_fraction_of(chi: np.ndarray, multiplicity: np.ndarray | None = None) -> float:
    """The volume fraction of a design: sum_i m_i chi_i / sum_i m_i, m_i the particles of the
    whole each particle stands for (None: all 1, the mean chi). Every reported and constrained
    volume fraction is this one."""
    if multiplicity is None:
        return float(np.mean(chi))
    return float(np.dot(multiplicity, chi) / multiplicity.sum())


@dataclass(frozen=True)
class Problem:
    models: tuple[Model, ...]
    """One model per load case (same lattice and supports, own dead loads)."""
    names: tuple[str, ...]
    weights: np.ndarray
    """w_l of c = sum_l w_l c_l."""
    passive_solid: np.ndarray
    """``(N,)`` bool: chi = 1 throughout."""
    passive_void: np.ndarray
    """``(N,)`` bool: chi = chi_min throughout."""
    volume_fraction: float
    chi_min: float
    symmetry: Symmetry | None = None
    """A half (quarter, eighth) model's map to the whole structure (``geometry.symmetry``)."""
    whole: Problem | None = None
    """The whole structure's problem, for what a run reports (None: this is the whole)."""

    @property
    def factor(self) -> int:
        """The whole's c over this model's: 2^P for P symmetry planes, else 1."""
        return 1 if self.symmetry is None else self.symmetry.factor

    @property
    def volume_weights(self) -> np.ndarray:
        """``(N,)`` the particles of the whole each particle stands for, the weights of every
        volume (constraint, 0-1 design): a half model's multiplicities, all 1 for a whole model."""
        if self.symmetry is None:
            return np.ones(self.lattice.n_particles, dtype=np.int64)
        return self.symmetry.multiplicity

    @property
    def reported(self) -> Problem:
        """The problem whose structure a run reports: the whole."""
        return self if self.whole is None else self.whole

    @property
    def whole_lattice(self) -> Lattice:
        """The whole structure's lattice (this model's own for a whole model)."""
        return self.lattice if self.symmetry is None else self.symmetry.whole

    def fold_operator(self, matrix):
        """A ``(N_whole, N_whole)`` operator on the whole's per-particle values as this model's
        ``(N, N)`` (``Symmetry.fold_operator``); the matrix itself for a whole model."""
        return matrix if self.symmetry is None else self.symmetry.fold_operator(matrix)

    def reported_figure(self, value: float) -> float:
        """An extensive figure of this model (c, an energy, a work: J) as the whole structure's:
        a half model's is the whole's over 2^P (``factor``)."""
        return self.factor * value

    def reported_chi(self, chi: np.ndarray) -> np.ndarray:
        """Per-particle values (chi, ...) as the whole structure's: a half model's unfolded onto
        the whole, a whole model's as they are."""
        return chi if self.symmetry is None else self.symmetry.unfold(chi)

    def reported_equilibria(self, eqs) -> list:
        """Equilibria as the whole structure's (``setup.symmetry.unfold_equilibrium``)."""
        if self.symmetry is None:
            return list(eqs)
        return [unfold_equilibrium(self.symmetry, eq) for eq in eqs]

    @property
    def lattice(self) -> Lattice:
        return self.models[0].lattice

    @property
    def model(self) -> Model:
        """The first load case's model."""
        return self.models[0]

    @property
    def design(self) -> np.ndarray:
        """``(N,)`` bool: the particles whose chi the optimiser sets."""
        return ~(self.passive_solid | self.passive_void)

    @property
    def passive_chi(self) -> np.ndarray:
        """chi of the passive particles (1 or chi_min), in the order of ``~design``."""
        return np.where(self.passive_solid, 1.0, self.chi_min)[~self.design]

    @property
    def atom_types(self) -> np.ndarray:
        """Atom types for the data file and dumps (io.dumps.FREE, SUPPORTED, LOADED), loaded in any load case."""
        return atom_types(self.models[0].fixed, *(m.force for m in self.models))

    def volume_of(self, chi: np.ndarray) -> float:
        """The volume fraction of design ``chi`` over the whole structure (``volume_fraction_of``)."""
        return volume_fraction_of(chi, None if self.symmetry is None else self.volume_weights)

    def design_volume_fraction(self, volume_fraction: float | None = None) -> float:
        """The mean chi the design particles must hold so that sum chi = f N (over the whole
        structure: a half model's particles count with their multiplicity); f: ``volume_fraction``
        (the volume constraint's limit), by default the problem's."""
        f = self.volume_fraction if volume_fraction is None else volume_fraction
        m = self.volume_weights
        return float((f * m.sum() - np.dot(m[~self.design], self.passive_chi)) / m[self.design].sum())

    def initial_chi(self) -> np.ndarray:
        """The uniform start: passive particles at their value, the design ones at the mean that
        meets the volume constraint."""
        chi = np.where(self.passive_solid, 1.0, self.chi_min)
        chi[self.design] = self.design_volume_fraction()
        return chi


def reaction_scale(model: Model, chi: float) -> float:
    """The largest per-particle support reaction of the uniform design ``chi`` under the model's
    imposed displacements, small-displacement harmonic estimate, kN: the force scale of the
    tolerances of a displacement-controlled case. Raises ``CaseError`` when the imposed
    displacements load no bond or the stiffness is singular (an internal mechanism)."""
    k = model.bond_stiffness(np.full(model.lattice.n_particles, chi))
    linear = dataclasses.replace(model, law=BondLaw())
    try:
        eq = LinearEngine(linear).solve(k)
    except EquilibriumError:
        raise CaseError("supports: the structure has an internal mechanism (a part free to turn about a single "
                        "particle, as on a lattice two particles wide), so the support reactions of the imposed "
                        "displacements, the force scale of the tolerances, have no linear estimate; enlarge the "
                        "lattice (geometry.nelx, nely) or hold the loose part with a support") from None
    scale = float(np.abs(nodal_forces(linear, k, eq)[model.fixed]).max())
    if not scale > 0:
        raise CaseError("supports: the imposed displacements load no bond (a rigid-body motion?): impose a "
                        "displacement that deforms the structure")
    return scale


def with_force_scale(model: Model, f: float) -> Model:
    """The model with the force scale of its tolerances: under displacement control the largest
    support reaction of the uniform design chi = f (a linear solve), else as it is."""
    if not model.displacement_controlled:
        return model
    return dataclasses.replace(model, reaction_scale=reaction_scale(model, f))


# LAMMPS stops FIRE on |f| <= ftol * max|F|, and a residual cannot fall below what positions in
# double precision resolve: 2^-52 max|x| of position error on a bond of k0 is a force of
# 2^-52 max|x| k0. Measured on quick.toml (max|x| 29.5 mm, k0 = 100 kN/mm, that floor 6.5e-13 kN):
# at 1e-9 kN and ftol 3e-4 (tolerance 3e-13 kN) FIRE ends at 600,000 steps with |f| = 5.2e-13 kN;
# at 1e-6 kN (3e-10 kN) it converges, and a 16 x 6 beam at 1e-6 kN and ftol 1e-6 (1e-12 kN, floor
# 3.4e-13 kN: 2.9 x) too. A tolerance under RESOLUTION_MARGIN times the floor (between the 0.46 x
# that failed and the 2.9 x that converged) is refused.
RESOLUTION_MARGIN = 2.0


def check_force_resolution(case: Case, model: Model) -> None:
    """Raise ``CaseError`` where ``solver.engine = 'lammps'`` is asked for a force tolerance
    ftol * max|F| (kN) below ``RESOLUTION_MARGIN`` x what double-precision positions resolve,
    2^-52 max|x| k0: FIRE would run to its step cap instead of converging."""
    if case.solver.engine != "lammps":
        return
    floor = np.finfo(float).eps * float(np.abs(model.lattice.positions).max()) * model.k0
    tol = case.solver.ftol * model.load_scale
    if tol >= RESOLUTION_MARGIN * floor:
        return
    least = RESOLUTION_MARGIN * floor / case.solver.ftol
    what = ("the largest support reaction" if model.displacement_controlled and not float(np.abs(model.applied_force).max())
            else "the largest load on a particle")
    raise CaseError(
        f"loads: {what} is {model.load_scale:.3g} kN, so solver.ftol = {case.solver.ftol:g} asks LAMMPS for |f| <= "
        f"{tol:.3g} kN, below what double-precision positions resolve on this model ({floor:.3g} kN: 2^-52 x "
        f"{float(np.abs(model.lattice.positions).max()):.4g} mm x material.k0 = {model.k0:g} kN/mm; FIRE would run to "
        f"its step cap); on LAMMPS a load of at least {least:.3g} kN per particle is allowed at this ftol: scale the "
        f"loads up (c scales as the load squared while the response is linear), or set solver.engine = 'newton' "
        f"(or 'linear'), which solve any load")


def resolve_model(case: Case, lattice: Lattice | None = None, load_case: int = 0) -> Model:
    """The model of one load case ready for an engine: ``build_model`` and the force scale of
    its tolerances (``with_force_scale``); ``check_force_resolution`` refuses a tolerance LAMMPS
    cannot reach."""
    model = with_force_scale(build_model(case, lattice, load_case), case.volume_fraction)
    check_force_resolution(case, model)
    return model


def build_problem(case: Case, lattice: Lattice | None = None) -> Problem:
    """Resolve the case's load cases and passive regions, and with ``geometry.symmetry`` its
    half model (``setup.symmetry``). Raises ``CaseError`` on a problem that cannot be posed:
    overlapping solid and void, supports or loads on void, a volume fraction the passive
    particles alone make unreachable, or a symmetry plane the structure does not have."""
    if lattice is None:
        with phase("building the lattice"):
            lattice = make_lattice(case.geometry)
    planes = case.geometry.planes
    with phase(f"supports, loads and passive regions on {lattice.n_particles:,} particles"):
        whole = _whole_problem(case, lattice, check_rigid=not planes)
    if not planes:
        return whole
    half, symmetry = halve(lattice, planes, list(whole.models), {"solid": whole.passive_solid, "void": whole.passive_void})
    models = tuple(half_model(m, half, symmetry) for m in whole.models)
    check_rigid_modes(half, models[0].fixed, models[0].force)
    j = symmetry.in_whole
    return dataclasses.replace(whole, models=models, passive_solid=whole.passive_solid[j],
                               passive_void=whole.passive_void[j], symmetry=symmetry, whole=whole)


def _whole_problem(case: Case, lattice: Lattice, check_rigid: bool) -> Problem:
    load_cases = case.load_case_list
    models = tuple(with_force_scale(build_model(case, lattice, load_case=i, check_rigid=check_rigid), case.volume_fraction)
                   for i in range(len(load_cases)))
    for model in models:
        check_force_resolution(case, model)
    n = lattice.n_particles
    solid = np.zeros(n, dtype=bool)
    void = np.zeros(n, dtype=bool)
    first_solid: dict[int, int] = {}
    for i, region in enumerate(case.passive):
        picked = select_particles(lattice, region, f"passive[{i}]")
        (solid if region.value == "solid" else void)[picked] = True
        if region.value == "solid":
            for j in picked:
                first_solid.setdefault(int(j), i)
    both = np.flatnonzero(solid & void)
    if len(both):
        j = int(both[0])
        voids = [i for i, r in enumerate(case.passive) if r.value == "void" and j in select_particles(lattice, r, "")]
        raise CaseError(
            f"passive[{first_solid[j]}] (solid) and passive[{voids[0]}] (void) overlap on {len(both)} particle(s), "
            f"e.g. atom ID {j + 1}: a particle cannot be both; shrink one of the regions")
    for i, support in enumerate(case.supports):
        on_void = np.intersect1d(select_particles(lattice, support, f"supports[{i}]"), np.flatnonzero(void))
        if len(on_void):
            raise CaseError(f"supports[{i}] holds {len(on_void)} particle(s) of a passive void (e.g. atom ID "
                            f"{on_void[0] + 1}): a support on void holds nothing; move it or shrink the void")
    for l, lc in enumerate(load_cases):
        for i, load in enumerate(lc.loads):
            key = f"{load_key(case, l)}[{i}]"
            on_void = np.intersect1d(select_particles(lattice, load, key), np.flatnonzero(void))
            if len(on_void):
                raise CaseError(f"{key} acts on {len(on_void)} particle(s) of a passive void (e.g. atom ID "
                                f"{on_void[0] + 1}): a void carries no load; move it or shrink the void")
    _check_objective(case, lattice, models[0].fixed, void)
    opt = case.optimizer
    f = case.volume_fraction
    n_design = n - int(solid.sum()) - int(void.sum())
    if n_design == 0:
        raise CaseError("passive: every particle is passive, nothing is left to design")
    target = f * n
    least = solid.sum() + opt.chi_min * (n - solid.sum())
    most = solid.sum() + opt.chi_min * void.sum() + n_design
    if least > target:
        raise CaseError(
            f"passive: the passive solid alone holds {int(solid.sum())} of {n} particles (with the rest at chi_min, "
            f"a volume fraction of {least / n:.4g}) > the volume fraction {f:g}: raise optimizer.f or shrink the solid "
            "regions (the volume constraint counts passive particles)")
    if most < target:
        raise CaseError(
            f"passive: with the passive void at chi_min, even every design particle at chi = 1 gives a volume fraction "
            f"of {most / n:.4g} < the volume fraction {f:g}: lower optimizer.f or shrink the void regions "
            "(the volume constraint counts passive particles)")
    return Problem(models, tuple(lc.name for lc in load_cases), np.array([lc.weight for lc in load_cases]),
                   solid, void, f, float(opt.chi_min))


def _check_objective(case: Case, lattice: Lattice, fixed: np.ndarray, void: np.ndarray) -> None:
    """Refuse a displacement objective that picks no particle, or reads a component a support
    holds or a particle of a passive void: the design cannot move either (the first would
    'converge' at once with u_out = 0, the second follows no bond that carries load)."""
    obj = case.objective
    if not obj.traits.reads_output:
        return
    picked = select_particles(lattice, obj.selector, "objective")
    held = picked[fixed[picked, obj.axis]]
    if len(held):
        raise CaseError(f"objective reads the {obj.direction} component of atom ID {held[0] + 1} "
                        f"({len(held)} of its {len(picked)} particle(s) held), which a support holds: its displacement "
                        "is the support's and no design changes it; move the objective or the support")
    on_void = picked[void[picked]]
    if len(on_void):
        raise CaseError(f"objective reads {len(on_void)} particle(s) of a passive void (e.g. atom ID {on_void[0] + 1}): "
                        "a void particle follows no bond that carries load; move the objective or shrink the void")
