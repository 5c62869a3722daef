"""The mean displacement of selected particles along one axis (mm; a compliant mechanism's
output), of one load case, and its sensitivity by the adjoint (``optim.adjoint``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deto_lammps.optim.adjoint import adjoint_sensitivity, output_load
from deto_lammps.optim.responses import Response, load_case_of, register
from deto_lammps.setup.selectors import select_particles

# OC's least drive for a response whose sensitivities change sign (the classic mechanism OC's
# max(1e-10, -dc)); compliance keeps max(0, -dc), the paper's.
MECHANISM_FLOOR = 1e-10


@register("displacement")
@dataclass(frozen=True)
class Displacement(Response):
    """``particles``: the output particles; ``axis``: the component (0 x, 1 y, 2 z)."""

    unit = "mm"
    solves_adjoint = True
    oc_floor = MECHANISM_FLOOR

    particles: np.ndarray
    axis: int

    @classmethod
    def from_spec(cls, spec, problem, names, key: str) -> Displacement:
        l = load_case_of(spec, names)
        return cls(0 if l is None else l, select_particles(problem.lattice, spec.selector, key), spec.axis)

    def value(self, problem, evaluation) -> float:
        eq = evaluation.equilibria[self.load_case]
        u = eq.positions - problem.lattice.positions
        return float(u[self.particles, self.axis].mean())

    def gradient(self, problem, engines, evaluation) -> np.ndarray:
        chi, l = evaluation.chi, self.load_case
        model, eq = problem.models[l], evaluation.equilibria[l]
        k = model.bond_stiffness(chi)
        adjoint = engines[l].adjoint(k, eq, output_load(model, self.particles, self.axis))
        return adjoint_sensitivity(model, chi, k, eq, adjoint)

    @property
    def figure_label(self) -> str:
        return f"output displacement u_{'xyz'[self.axis]}"

    def objective_report(self, case) -> dict:
        return {"direction": case.objective.direction, "load_case": case.load_case_list[self.load_case].name}

    def first_order_error(self, problem, evaluation, steps, dc: float, dc_cases) -> float:
        return float(steps[self.load_case][1][self.particles, self.axis].mean())

    @property
    def output(self) -> tuple[np.ndarray, int]:
        return self.particles, self.axis
