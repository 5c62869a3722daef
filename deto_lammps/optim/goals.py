"""What an optimisation minimises and what it limits: the case's ``[objective]`` and
``[[constraints]]`` resolved into responses (``optim.responses``, one module per kind) on the
problem's lattice and load cases, with the constraints' limits.

Units: each response's own (``Response.unit``): compliance in J, displacement in mm, volume as a
fraction of the whole structure.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from deto_lammps.optim.responses import HOLDS_TOLERANCE, RESPONSES, Response, load_all, response_of
from deto_lammps.setup.case import Case
from deto_lammps.setup.problem import Problem

load_all()  # every response module, each registering its kind in RESPONSES

__all__ = ["HOLDS_TOLERANCE", "RESPONSES", "UNITS", "Goals", "Response", "goals_of", "history_columns", "is_posed",
           "response_of"]

class _Units(Mapping):
    """kind -> the unit of its value (``Response.unit``), of the kinds registered now."""

    def __getitem__(self, kind: str) -> str:
        return RESPONSES[kind].unit

    def __iter__(self):
        return iter(RESPONSES)

    def __len__(self) -> int:
        return len(RESPONSES)


UNITS = _Units()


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
        value_01: its 0-1 design's, and the response's own keys) and ``constraints`` (kind,
        load_case, value, limit, unit, holds and the response's own figures, ``Response.report``
        of the last evaluated design: ``problem``, ``evaluation``)."""
        def number(v):
            return None if v is None or not np.isfinite(v) else float(v)

        obj = case.objective
        out_objective = {"kind": obj.kind, "goal": obj.goal, "unit": self.objective.unit, "value": number(objective),
                         "value_01": number(objective_01), "label": self.objective.figure_label,
                         "log_axis": self.objective.log_axis} | self.objective.objective_report(case)
        names = [lc.name for lc in case.load_case_list]
        out_constraints = []
        for c, limit, value in zip(self.constraints, self.limits, constraints or [None] * len(self.constraints)):
            v = number(value)
            entry = {"kind": c.kind, "load_case": None if c.load_case is None else names[c.load_case], "value": v,
                     "limit": limit, "unit": c.unit, "label": c.figure_label, "holds": None}
            if v is not None:
                entry |= c.report(problem, evaluation, v, limit)
            out_constraints.append(entry)
        return out_objective, out_constraints


def goals_of(case: Case, problem: Problem) -> Goals:
    """The case's objective and constraints resolved on the problem's lattice and load cases."""
    names = list(problem.names)
    objective = response_of(case.objective, problem, names, "objective")
    specs = case.constraint_list
    constraints = tuple(response_of(c, problem, names, f"constraints[{i}]") for i, c in enumerate(specs))
    limits = tuple(r.limit_of(case, spec) for r, spec in zip(constraints, specs))
    return Goals(objective, case.objective.sense, constraints, limits)


def is_posed(case: Case) -> bool:
    """Whether the case poses a problem other than the paper's (``Case.papers_problem``): its
    history then has the objective's and constraints' columns."""
    return not case.papers_problem


def history_columns(case: Case) -> list[str]:
    """The history.csv columns of a posed problem: objective, constraint_I (0-based, in the order
    of [[constraints]]), and with projection beta and grey_fraction."""
    if not is_posed(case):
        return []
    columns = ["objective"] + [f"constraint_{i}" for i in range(len(case.constraint_list))]
    return columns + (["beta", "grey_fraction"] if case.optimizer.projection else [])
