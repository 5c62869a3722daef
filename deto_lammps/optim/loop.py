"""One design iteration of DETO (the paper's Fig. 3; the body of top88's loop).

    chi = design.chi(x, beta)                              the particles' chi (x itself, or filtered/projected)
    evaluation = evaluate_all(problem, engines, chi)      equilibrium of each load case, c (Eq. 9)
    evaluation = settle(evaluation)                       refined to the preset's error target (optim.accuracy)
    dc = design.backward(x, beta, d objective / dchi)     Eq. 13 or the adjoint, filter (Eq. 20)
    x_next = updater.step(problem, design, x, ...)         optimality criteria (Eq. 5) or MMA
    change = max |x_next - x|                              converged when <= optimizer.tol

Everything around it is ``optim.run``'s loop (stops, MPI agreement) and its observers'
(``optim.observers``: history, checkpoints, dumps, the 0-1 design, pictures). Units: c and bond energies in J, chi dimensionless.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import numpy as np

from deto_lammps.mechanics.lattice import signed_measures
from deto_lammps.mechanics.model import SOLID_THRESHOLD, Model
from deto_lammps.optim.design import DesignMap, Updater, updater_of
from deto_lammps.optim.goals import Goals, goals_of
from deto_lammps.optim.objective import complementary_energy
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
    """One design iteration: the design evaluated, its responses, the filtered sensitivity of what
    is minimised and the next design variables."""

    evaluation: Evaluation
    dc: np.ndarray
    """d/dx of the quantity minimised per design variable (filtered; J for compliance)."""
    chi_next: np.ndarray
    """The next design variables (chi itself with the sensitivity filter)."""
    change: float
    """max |x_next - x|."""
    objective: float = float("nan")
    """The objective's value (its own units and sign: J, mm or a volume fraction)."""
    constraints: tuple[float, ...] = ()
    """Each constraint's value (<= its limit when it holds)."""


@dataclass(frozen=True)
class Optimisation:
    """What the loop asks besides the problem: the responses (``optim.goals``), the map from
    variables to chi (``optim.design.DesignMap``) and the update rule with its state."""

    goals: Goals
    design: DesignMap
    updater: Updater
    adjoints: list | None = None
    """Per load case what solves a response's adjoint (``Engine.adjoint``'s signature; None: the engines)."""


def optimisation_of(case, problem: Problem, warned: set[str] | None = None, comm=None) -> Optimisation:
    """The case's objective, constraints, filter, projection and update rule on its problem;
    ``warned``: the run's printed warnings, for the engines of the perturbed adjoint (``make_engine``)."""
    goals = goals_of(case, problem)
    adjoints = None
    if case.solver.engine == "lammps" and case.solver.adjoint == "perturbed" and goals.objective.solves_adjoint:
        from deto_lammps.optim.adjoint import PerturbedAdjoint
        from deto_lammps.solvers import make_engine

        engines = functools.partial(make_engine, warned=warned, comm=comm)
        adjoints = [PerturbedAdjoint(case, model, engines) for model in problem.models]
    return Optimisation(goals, DesignMap(case, problem, comm), updater_of(case, goals.objective), adjoints)


class LoadCaseError(EquilibriumError):
    """An equilibrium of one load case that could not be found; the message names the load case."""


class DesignError(ValueError):
    """An evaluated design that cannot drive the next OC step; the message says why."""


def evaluate(model: Model, engine: Engine, chi: np.ndarray) -> tuple[Equilibrium, np.ndarray, float]:
    """Equilibrium of design ``chi`` (Eq. 12 stiffness), its bond energies (J) and c (J, Eq. 9;
    the springs to ground's energy counts in U_tot)."""
    k = model.bond_stiffness(chi)
    engine.offer_weights(chi**model.p)
    return figures_of(model, k, engine.solve(k))


def figures_of(model: Model, bond_stiffness: np.ndarray, eq: Equilibrium) -> tuple[Equilibrium, np.ndarray, float]:
    """``eq``, its bond energies (J) and c (J, Eq. 9, the springs' energy in U_tot)."""
    energy = model.bond_energy(bond_stiffness, eq.elongation)
    u = eq.positions - model.lattice.positions
    c = complementary_energy(model.force, u, energy)
    return eq, energy, c if model.springs is None else c - model.spring_energy(u)


def evaluation_from(problem: Problem, chi: np.ndarray, equilibria, seconds: float = 0.0) -> Evaluation:
    """The Evaluation of design ``chi`` at given equilibria (one per load case), as ``evaluate_all``'s."""
    cases = [figures_of(m, m.bond_stiffness(chi), eq) for m, eq in zip(problem.models, equilibria)]
    eqs, energies, c_cases = (tuple(part) for part in zip(*cases))
    c_cases = tuple(problem.reported_figure(c) for c in c_cases)
    return Evaluation(chi, eqs, energies, c_cases, float(np.dot(problem.weights, c_cases)), seconds)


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
    c_cases = tuple(problem.reported_figure(c) for c in c_cases)
    return Evaluation(chi, eqs, energies, c_cases, float(np.dot(problem.weights, c_cases)),
                      time.perf_counter() - start)


def design_iteration(problem: Problem, engines: list[Engine], optimisation: Optimisation, x: np.ndarray,
                     settle=None) -> DesignStep:
    """Evaluate the design of variables ``x``, its objective and constraints and their filtered
    sensitivities, and update the variables (OC or MMA). ``settle(evaluation) -> evaluation``
    may refine the equilibria before anything is computed from them (``optim.accuracy.settle``).
    Raises ``EquilibriumError`` (no equilibrium), ``DesignError`` (an equilibrium the update
    cannot use) and ``RunInterrupted`` (a stop at once) from the engines."""
    goals, design, updater = optimisation.goals, optimisation.design, optimisation.updater
    chi = design.chi(x, updater.beta)
    evaluation = evaluate_all(problem, engines, chi)
    if settle is not None:
        evaluation = settle(evaluation)
    objective = goals.objective.value(problem, evaluation)
    # Eq. 13 (compliance) or the adjoint (a displacement), filtered by Eq. 20 or by the chain rule
    adjoints = optimisation.adjoints or engines
    dc = design.backward(x, updater.beta, goals.sense * goals.objective.gradient(problem, adjoints, evaluation),
                         filtered=goals.objective.filtered)
    values = [c.value(problem, evaluation) for c in goals.constraints]
    several = len(problem.names) > 1
    for name, model, eq, c in zip(problem.names, problem.models, evaluation.equilibria, evaluation.c_cases):
        why = design_problem(problem.lattice, chi, eq, c, dc, model.displacement_controlled)
        if why:
            raise DesignError(f"load case {name!r}: {why}" if several else why)
    if updater.method == "oc":
        g = dg = np.zeros((0, len(x)))
    else:
        g = np.array([v / limit - 1.0 for v, limit in zip(values, goals.limits)])
        dg = np.array([design.backward(x, updater.beta, c.gradient(problem, adjoints, evaluation),
                                       filtered=c.filtered) / limit
                       for c, limit in zip(goals.constraints, goals.limits)])
    x_next = updater.step(problem, design, x, goals.sense * objective, dc, g, dg, goals.limits)
    return DesignStep(evaluation, dc, x_next, float(np.abs(x_next - x).max()), objective, tuple(values))


def inverted_solid_triangles(lattice, chi: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Indices of the lattice's simplices (triangles in 2D, tetrahedra in 3D) with every particle
    solid (chi >= SOLID_THRESHOLD) that have turned inside out."""
    tri = lattice.simplices
    solid = np.flatnonzero((chi >= SOLID_THRESHOLD)[tri].all(axis=1))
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
