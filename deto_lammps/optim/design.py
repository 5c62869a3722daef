"""Design variables and the particles' chi: the filter that maps one to the other, the
projection, and the update rule that moves the variables (OC or MMA).

With the sensitivity filter (the paper's Eq. 20) the variables are chi itself and the filter
acts on the sensitivities. With the density filter chi is the filtered variables (and, with
projection, their Heaviside projection), and sensitivities follow by the chain rule. Passive
particles keep their chi whatever the map. Dimensionless.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from deto_lammps.numerics import TINY
from deto_lammps.optim.filters import DensityFilter, RowDensityFilter, RowSensitivityFilter, SensitivityFilter
from deto_lammps.optim.mma import MMAState, mma_step
from deto_lammps.optim.oc import oc_step
from deto_lammps.optim.projection import BetaContinuation, project, project_derivative
from deto_lammps.setup.case import Case
from deto_lammps.setup.problem import Problem

class DesignMap:
    """x (the design variables) -> chi (the particles'), and sensitivities back. On several
    ranks of ``comm`` each holds only its rows of the filter (``filters.RowWeights``; a half
    model's folded weights stay whole), which give every rank the same bits as the whole's."""

    def __init__(self, case: Case, problem: Problem, comm=None):
        opt = case.optimizer
        self.kind = opt.filter
        self.projection = opt.projection
        self.eta, self.chi_min = opt.eta, opt.chi_min
        self.passive = ~problem.design
        self.passive_chi = problem.passive_chi
        shared = comm is not None and comm.Get_size() > 1
        if self.kind == "density":
            self.density = (RowDensityFilter(problem.lattice, case.filter_radius, comm) if shared
                            else DensityFilter(problem.lattice, case.filter_radius))
        elif shared and problem.whole_lattice is problem.lattice:  # a half model's folded weights stay whole
            self.sensitivity_filter = RowSensitivityFilter(problem.lattice, case.filter_radius, comm)
        else:
            self.sensitivity_filter = SensitivityFilter(problem.whole_lattice, case.filter_radius,
                                                        problem.fold_operator)

    @property
    def identity(self) -> bool:
        return self.kind == "sensitivity"

    def chi(self, x: np.ndarray, beta: float) -> np.ndarray:
        if self.identity:
            return x
        chi = self.density(x)
        if self.projection:
            chi = project(chi, beta, self.eta, self.chi_min)
        chi[self.passive] = self.passive_chi
        return chi

    def backward(self, x: np.ndarray, beta: float, d_chi: np.ndarray, filtered: bool = True) -> np.ndarray:
        """d/dx of a response from its d/dchi. The sensitivity filter applies Eq. 20 where
        ``filtered`` (compliance and displacement, not the volume)."""
        if self.identity:
            return self.sensitivity_filter(x, d_chi) if filtered else d_chi
        d = np.where(self.passive, 0.0, d_chi)
        if self.projection:
            d = d * project_derivative(self.density(x), beta, self.eta, self.chi_min)
        return self.density.backward(d)


@dataclass
class Updater:
    """The update rule (``optimizer.method``) and the state it carries between iterations (what a
    checkpoint keeps): MMA's asymptotes and previous iterates, the objective's scale, beta."""

    method: str
    move: float
    damping: float
    floor: float
    continuation: BetaContinuation | None
    beta: float = 1.0
    beta_since: int = 0
    scale: float | None = None
    """|objective| of the first design, what MMA's objective is divided by."""
    mma: MMAState = field(default_factory=MMAState)

    def step(self, problem: Problem, design_map: DesignMap, x: np.ndarray, objective: float, d_objective: np.ndarray,
             constraints: np.ndarray, d_constraints: np.ndarray, limits=()) -> np.ndarray:
        """The next design variables. ``objective`` and ``d_objective`` (d/dx) are of the quantity
        minimised; ``constraints`` are g_i = value_i / limit_i - 1 <= 0 with ``d_constraints`` (m, N).
        ``limits``: the constraints' limits (OC's one volume constraint meets its own; none given:
        the problem's volume fraction)."""
        if self.method == "oc":
            physical = None if design_map.identity else (lambda v: design_map.chi(v, self.beta))
            return oc_step(problem, x, d_objective, self.move, self.damping, self.floor, physical,
                           limits[0] if len(limits) else None)
        design = problem.design
        if self.scale is None:
            self.scale = max(abs(objective), TINY)
        out = x.copy()
        out[design], self.mma = mma_step(x[design], objective / self.scale, d_objective[design] / self.scale,
                                         constraints, d_constraints[:, design], np.full(int(design.sum()), problem.chi_min),
                                         np.ones(int(design.sum())), self.mma, move=self.move)
        return out

    def advance_beta(self, converged: bool) -> bool:
        """After an iteration: the next beta (``BetaContinuation``); whether it changed."""
        if self.continuation is None:
            return False
        beta = self.continuation.next_beta(self.beta, self.beta_since + 1, converged)
        changed = beta != self.beta
        self.beta, self.beta_since = beta, 0 if changed else self.beta_since + 1
        return changed

    def state(self) -> dict[str, np.ndarray]:
        out = {"updater_beta": np.array([self.beta, self.beta_since], dtype=float)}
        if self.scale is not None:
            out["updater_scale"] = np.array(self.scale)
        return out | self.mma.arrays()

    def restore(self, data) -> None:
        if "updater_beta" in data:
            self.beta, since = (float(v) for v in np.asarray(data["updater_beta"]))
            self.beta_since = int(since)
        self.scale = float(data["updater_scale"]) if "updater_scale" in data else None
        self.mma = MMAState.from_arrays(data)


def updater_of(case: Case, objective) -> Updater:
    """The case's update rule for its objective (a ``Response``: its ``oc_floor``)."""
    opt = case.optimizer
    continuation = BetaContinuation(opt.beta, opt.beta_max, opt.beta_every) if opt.projection else None
    return Updater(opt.method, opt.move, opt.damping, objective.oc_floor,
                   continuation, beta=opt.beta)
