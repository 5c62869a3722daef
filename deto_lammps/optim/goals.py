"""The responses an optimisation minimises or limits: compliance, an output displacement and
the volume, each with its value and its sensitivity per particle (d/dchi of the particles'
stiffness variables). Built from the case's ``[objective]`` and ``[[constraints]]``.

Units: compliance in J, displacement in mm, volume as a fraction of the whole structure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deto_lammps.optim.adjoint import adjoint_sensitivity, output_load
from deto_lammps.optim.objective import sensitivity
from deto_lammps.optim.responses import HOLDS_TOLERANCE, response_of
from deto_lammps.setup.case import Case
from deto_lammps.setup.problem import Problem
from deto_lammps.setup.selectors import select_particles

UNITS = {"compliance": "J", "displacement": "mm", "volume": "1", "strain": "1"}


@dataclass(frozen=True)
class Response:
    """One response: ``kind``, the load case it reads (None: all, weighted) and, for a
    displacement, its output particles and axis."""

    kind: str
    load_case: int | None = None
    particles: np.ndarray | None = None
    axis: int = 0

    def value(self, problem: Problem, evaluation) -> float:
        if self.kind == "volume":
            m = problem.multiplicity
            return float(np.dot(m, evaluation.chi) / m.sum())
        if self.kind == "compliance":
            return evaluation.c if self.load_case is None else evaluation.c_cases[self.load_case]
        eq = evaluation.equilibria[self.load_case]
        u = eq.positions - problem.lattice.positions
        return float(u[self.particles, self.axis].mean())

    def gradient(self, problem: Problem, engines, evaluation) -> np.ndarray:
        """``(N,)`` d value / d chi per particle (per particle of the whole in a half model)."""
        chi = evaluation.chi
        if self.kind == "volume":
            m = problem.multiplicity
            return m / m.sum() if problem.symmetry is not None else np.full(len(chi), 1.0 / len(chi))
        if self.kind == "compliance":
            bonds, p = problem.lattice.bonds, problem.model.p
            cases = range(len(problem.names)) if self.load_case is None else [self.load_case]
            weights = problem.weights if self.load_case is None else np.ones(len(problem.names))
            dc = sum(weights[l] * sensitivity(chi, bonds, evaluation.energies[l], p) for l in cases)
            if problem.lattice.particle_weights is not None:
                dc = dc / problem.lattice.particle_weights  # a half model's: per particle of the whole
            return dc
        l = self.load_case
        model, eq = problem.models[l], evaluation.equilibria[l]
        k = model.bond_stiffness(chi)
        adjoint = engines[l].adjoint(k, eq, output_load(model, self.particles, self.axis))
        return adjoint_sensitivity(model, chi, k, eq, adjoint)


@dataclass(frozen=True)
class Goals:
    """The objective (minimised: ``sense`` -1 maximises) and the constraints value <= limit."""

    objective: Response
    sense: float
    constraints: tuple[Response, ...]
    limits: tuple[float, ...]

    def summary(self, case: Case, objective: float | None, constraints, objective_01: float | None = None,
                problem: Problem | None = None, evaluation=None):
        """summary.json's ``objective`` (kind, goal, unit, value: the last evaluated design's, and
        value_01: its 0-1 design's) and ``constraints`` (kind, load_case, value, limit, unit,
        holds: value <= limit (1 + HOLDS_TOLERANCE); a registered response's own figures from its
        ``report`` on ``evaluation``, the design evaluated last)."""
        def number(v):
            return None if v is None or not np.isfinite(v) else float(v)

        obj = case.objective
        out_objective = {"kind": obj.kind, "goal": obj.goal, "unit": UNITS[obj.kind], "value": number(objective),
                         "value_01": number(objective_01)}
        if obj.kind == "displacement":
            out_objective |= {"direction": obj.direction, "load_case": self.objective_load_case_name(case)}
        out_constraints = []
        for c, spec, limit, value in zip(self.constraints, case.constraint_list, self.limits,
                                         constraints or [None] * len(self.constraints)):
            v = number(value)
            out_constraints.append({"kind": c.kind, "load_case": spec.load_case, "value": v, "limit": limit,
                                    "unit": UNITS[c.kind],
                                    "holds": None if v is None else bool(v <= limit * (1 + HOLDS_TOLERANCE))})
            if hasattr(c, "report"):
                out_constraints[-1] |= c.report(problem, evaluation, v, limit)
        return out_objective, out_constraints

    def objective_load_case_name(self, case: Case) -> str:
        return case.load_case_list[self.objective.load_case or 0].name


def goals_of(case: Case, problem: Problem) -> Goals:
    """The case's objective and constraints resolved on the problem's lattice and load cases."""
    names = list(problem.names)

    def response(kind, load_case_name, selector=None, axis=0, key=""):
        l = None if load_case_name is None else names.index(load_case_name)
        if kind == "displacement":
            l = 0 if l is None else l
            particles = select_particles(problem.lattice, selector, key)
            return Response(kind, l, particles, axis)
        return Response(kind, l)

    obj = case.objective
    objective = response(obj.kind, obj.load_case, obj.selector if obj.kind == "displacement" else None, obj.axis,
                         "objective")
    constraints = tuple(response_of(c, problem, names, f"constraints[{i}]") if c.kind == "strain"
                        else response(c.kind, c.load_case) for i, c in enumerate(case.constraint_list))
    limits = tuple(case.volume_fraction if c.kind == "volume" else float(c.limit) for c in case.constraint_list)
    return Goals(objective, obj.sense, constraints, limits)


def is_posed(case: Case) -> bool:
    """Whether the case poses a problem other than the paper's (compliance under the volume
    constraint by OC with the sensitivity filter): its history then has the objective's and
    constraints' columns."""
    opt = case.optimizer
    return (case.objective.kind != "compliance" or case.constraints is not None or opt.method != "oc"
            or opt.filter != "sensitivity")


def history_columns(case: Case) -> list[str]:
    """The history.csv columns of a posed problem: objective, constraint_I (0-based, in the order
    of [[constraints]]), and with projection beta and grey_fraction."""
    if not is_posed(case):
        return []
    columns = ["objective"] + [f"constraint_{i}" for i in range(len(case.constraint_list))]
    return columns + (["beta", "grey_fraction"] if case.optimizer.projection else [])
