"""The volume fraction sum_i w_i chi_i / sum_i w_i (w_i: the particles of the whole a particle
stands for, ``Problem.volume_weights``; ``Problem.volume_of``) and its gradient, which Eq. 20's filter leaves alone."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deto_lammps.optim.responses import Response, register
from deto_lammps.setup.problem import volume_fraction_of


@register("volume")
@dataclass(frozen=True)
class Volume(Response):
    unit = "1"
    label = "volume fraction"
    filtered = False
    is_volume = True

    def value(self, problem, evaluation) -> float:
        # sum_i m_i chi_i / sum_i m_i as a dot product, as MMA's volume constraint has always been
        # formed: the mean chi of Problem.volume_of may differ in the last bit, and a projected
        # mechanism's MMA run follows such a bit to another design
        return volume_fraction_of(evaluation.chi, problem.volume_weights)

    def gradient(self, problem, engines, evaluation) -> np.ndarray:
        w = problem.volume_weights
        return w / w.sum()

    def limit_of(self, case, spec) -> float:
        return case.volume_fraction  # optimizer.f unless the constraint gives its own limit

    def first_order_error(self, problem, evaluation, steps, dc: float, dc_cases) -> float:
        return 0.0  # the design's, not an equilibrium's
