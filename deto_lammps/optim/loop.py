"""One design iteration of DETO (the paper's Fig. 3; the body of top88's loop).

    evaluation = evaluate_all(problem, engines, chi)      equilibrium of each load case, c (Eq. 9)
    dc = filter_(chi, sum_l w_l dc_l/dchi)                 sensitivity (Eq. 13), filter (Eq. 20)
    chi_next = oc_step(problem, chi, dc, move, damping)    optimality criteria (Eq. 5)
    change = max |chi_next - chi|                          converged when <= optimizer.tol

Everything around it (the run folder, checkpoints, signals, MPI agreement, pictures) is
``optim.run``'s. Units: c and bond energies in J, chi dimensionless.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from deto_lammps.mechanics.lattice import signed_measures
from deto_lammps.mechanics.model import Model
from deto_lammps.optim.objective import complementary_energy, sensitivity
from deto_lammps.optim.oc import oc_step
from deto_lammps.setup.problem import Problem
from deto_lammps.solvers import Engine, Equilibrium, EquilibriumError


@dataclass(frozen=True)
class Evaluation:
    """A design's equilibria and objective, one entry per load case (``Problem.names``)."""

    chi: np.ndarray
    equilibria: tuple[Equilibrium, ...]
    energies: tuple[np.ndarray, ...]
    """U_ij per bond, J."""
    c_cases: tuple[float, ...]
    """c_l = F.u - U_tot of each load case, J."""
    c: float
    """sum_l w_l c_l, J."""
    seconds: float
    """Spent finding the equilibria."""


@dataclass(frozen=True)
class DesignStep:
    """One design iteration: the design evaluated, its filtered sensitivity and the next design."""

    evaluation: Evaluation
    dc: np.ndarray
    """Filtered dc/dchi per particle, J."""
    chi_next: np.ndarray
    change: float
    """max |chi_next - chi|."""


class LoadCaseError(EquilibriumError):
    """An equilibrium of one load case that could not be found; the message names the load case."""


class DesignError(ValueError):
    """An evaluated design that cannot drive the next OC step; the message says why."""


def evaluate(model: Model, engine: Engine, chi: np.ndarray) -> tuple[Equilibrium, np.ndarray, float]:
    """Equilibrium of design ``chi`` (Eq. 12 stiffness), its bond energies (J) and c (J, Eq. 9)."""
    k = model.bond_stiffness(chi)
    eq = engine.solve(k)
    energy = model.bond_energy(k, eq.elongation)
    return eq, energy, complementary_energy(model.force, eq.positions - model.lattice.positions, energy)


def evaluate_all(problem: Problem, engines: list[Engine], chi: np.ndarray) -> Evaluation:
    """``evaluate`` for every load case, each on its own engine (warm-started from its own last
    equilibrium)."""
    start = time.perf_counter()
    cases = []
    for name, model, engine in zip(problem.names, problem.models, engines):
        try:
            cases.append(evaluate(model, engine, chi))
        except EquilibriumError as err:
            if len(engines) == 1:
                raise
            raise LoadCaseError(f"load case {name!r}: {err}") from None
    eqs, energies, c_cases = (tuple(part) for part in zip(*cases))
    c_cases = tuple(problem.factor * c for c in c_cases)  # a half model's c is the whole's over 2^P
    return Evaluation(chi, eqs, energies, c_cases, float(np.dot(problem.weights, c_cases)),
                      time.perf_counter() - start)


def design_iteration(problem: Problem, engines: list[Engine], filter_, chi: np.ndarray, move: float,
                     damping: float) -> DesignStep:
    """Evaluate design ``chi``, filter its sensitivity, update it by OC. Raises
    ``EquilibriumError`` (no equilibrium), ``DesignError`` (an equilibrium OC cannot use) and
    ``RunInterrupted`` (a stop at once) from the engines."""
    evaluation = evaluate_all(problem, engines, chi)
    bonds, p = problem.lattice.bonds, problem.model.p
    # Eq. 13 per load case, summed with the weights: the filter of Eq. 20 is linear in dc
    dc = sum(w * sensitivity(chi, bonds, energy, p) for w, energy in zip(problem.weights, evaluation.energies))
    if problem.lattice.particle_weights is not None:
        dc = dc / problem.lattice.particle_weights  # a half model's: per particle of the whole
    dc = filter_(chi, dc)
    several = len(problem.names) > 1
    for name, model, eq, c in zip(problem.names, problem.models, evaluation.equilibria, evaluation.c_cases):
        why = design_problem(problem.lattice, chi, eq, c, dc, model.displacement_controlled)
        if why:
            raise DesignError(f"load case {name!r}: {why}" if several else why)
    chi_next = oc_step(problem, chi, dc, move, damping)
    return DesignStep(evaluation, dc, chi_next, float(np.abs(chi_next - chi).max()))


def inverted_solid_triangles(lattice, chi: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Indices of the lattice's simplices (triangles in 2D, tetrahedra in 3D) with every particle
    solid (chi >= 0.5) that have turned inside out."""
    tri = lattice.simplices
    solid = np.flatnonzero((chi >= 0.5)[tri].all(axis=1))
    return solid[signed_measures(positions, tri[solid]) <= 0]


def design_problem(lattice, chi: np.ndarray, eq: Equilibrium, c: float, dc: np.ndarray,
                   displacement_controlled: bool = False) -> str | None:
    """Why an evaluated design cannot drive the next OC step, or None when it can. Under
    displacement control c = F.u - U_tot may be negative (-U_tot without dead loads)."""
    if not (np.isfinite(c) and np.all(np.isfinite(dc))):
        return "non-finite objective or sensitivity"
    inverted = inverted_solid_triangles(lattice, chi, eq.positions)
    if len(inverted):
        ids = ", ".join(str(int(i) + 1) for i in lattice.simplices[inverted[0]])
        shape = "triangle" if lattice.dim == 2 else "tetrahedr"
        return (f"the load turns {len(inverted)} solid {shape}{'(s)' if lattice.dim == 2 else 'a'} inside out (e.g. "
                f"particles {ids}, atom IDs): bonds would pass through each other, which a network of central "
                "springs cannot represent; reduce the load")
    if c < 0 and not displacement_controlled:
        # Along a stable loading path c = integral of F.u >= 0: a negative c is a folded,
        # metastable state (collapse or snap-through), where Eq. 13 no longer drives the design.
        return (f"c = {c:.4g} J < 0, the equilibrium found lies above the unloaded state (the design collapsed "
                "or snapped through under this load); reduce the load, or raise optimizer.f or optimizer.chi_min")
    return None
