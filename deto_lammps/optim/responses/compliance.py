"""The compliance c = F.u - U_tot of Eq. 9 (J), of one load case or sum_l w_l c_l, and its
sensitivity by Eq. 13."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deto_lammps.optim.objective import sensitivity
from deto_lammps.optim.responses import Response, register


@register("compliance")
@dataclass(frozen=True)
class Compliance(Response):
    unit = "J"
    label = "c"
    is_c = True
    log_axis = True
    thresholding_keeps = True

    def value(self, problem, evaluation) -> float:
        return evaluation.c if self.load_case is None else evaluation.c_cases[self.load_case]

    def gradient(self, problem, engines, evaluation) -> np.ndarray:
        chi = evaluation.chi
        bonds, p = problem.lattice.bonds, problem.model.p
        cases = range(len(problem.names)) if self.load_case is None else [self.load_case]
        weights = problem.weights if self.load_case is None else np.ones(len(problem.names))
        dc = sum(weights[l] * sensitivity(chi, bonds, evaluation.energies[l], p) for l in cases)
        if problem.lattice.particle_weights is not None:
            dc = dc / problem.lattice.particle_weights  # a half model's: per particle of the whole
        return dc

    def first_order_error(self, problem, evaluation, steps, dc: float, dc_cases) -> float:
        return dc if self.load_case is None else dc_cases[self.load_case]
