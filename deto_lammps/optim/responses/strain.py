"""The bond-strain constraint (``[[constraints]] kind = "strain"``): the largest strain
|r - r0| / r0 of the bonds between solid particles stays below ``limit`` (dimensionless), in one
load case's equilibrium.

Aggregation: the p-norm of the relaxed strains w_b |eps_b|, w_b = (chi_i chi_j)^q
(``mechanics.strain``; P = ``p_norm``, default 24; q = ``relaxation``, default 1). The p-norm,
not Kreisselmeier-Steinhauser, because it is homogeneous of degree one: its value is a strain
whatever the load, and its overestimate of the largest strain is a factor (at most M^(1/P)),
where KS's, ln(M) / rho, is a strain whose rho would have to follow the strains' magnitude
(1e-5 to 1e-1 across loads and laws). The relaxation makes void bonds' strains vanish from it.
The aggregate is what MMA limits. It over-reads the largest strain of a 0-1 design, but may
under-read a grey one, whose solid bonds (chi >= 0.5 at both ends) weigh down to 0.25^q: so
summary.json reports it with the true largest solid-bond strain (``largest``) and judges
``holds`` on the latter.

Sensitivity: dG/dchi = (the weight's part) - lambda . dR/dchi with K_T lambda = dG/du, the
strains' load on the particles' free components (``optim.adjoint.adjoint_sensitivity``, any
engine's ``adjoint`` and any bond law: the strain is geometric, the law enters through the
tangent and the tension alone).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from deto_lammps.mechanics.model import SOLID_THRESHOLD
from deto_lammps.mechanics.strain import aggregate, bond_strains, largest_strain, strain_load
from deto_lammps.optim.adjoint import adjoint_sensitivity
from deto_lammps.optim.responses import HOLDS_TOLERANCE, Response, load_case_of, register
from deto_lammps.setup.goals import STRAIN_P_NORM, STRAIN_RELAXATION

# The defaults (setup.goals): P = 24 over-reads the largest strain by n^(1/24) where n bonds
# share it (1.2 for 100, 1.33 for 1000), as a strength design has them; P = 8 read such an
# L-bracket's 1.7 x too high and MMA stalled there (docs/guides/objectives.md). q = 1 weighs a
# bond between two particles at chi_min = 1e-3 by 1e-6, and stays below the default p = 2.


@register("strain")
@dataclass(frozen=True)
class StrainResponse(Response):
    """The relaxed p-norm of one load case's bond strains (dimensionless)."""

    unit = "1"
    filtered = True

    p_norm: float = STRAIN_P_NORM
    relaxation: float = STRAIN_RELAXATION

    @classmethod
    def from_spec(cls, spec, problem, names, key: str) -> StrainResponse:
        l = load_case_of(spec, names)
        l = 0 if l is None else l
        return cls(load_case=l, p_norm=float(spec.p_norm or STRAIN_P_NORM),
                   relaxation=float(spec.relaxation or STRAIN_RELAXATION))

    def _aggregate(self, problem, evaluation):
        lattice = problem.lattice
        eq = evaluation.equilibria[self.load_case]
        return aggregate(evaluation.chi, lattice.bonds, eq.elongation, lattice.diameter, self.p_norm, self.relaxation)

    def value(self, problem, evaluation) -> float:
        return self._aggregate(problem, evaluation)[0]

    def _load(self, problem, evaluation, d_strain: np.ndarray) -> np.ndarray:
        eq = evaluation.equilibria[self.load_case]
        return strain_load(problem.lattice, eq.positions, eq.small_displacement, d_strain)

    def gradient(self, problem, engines, evaluation) -> np.ndarray:
        l, chi = self.load_case, evaluation.chi
        model, eq = problem.models[l], evaluation.equilibria[l]
        _, d_strain, explicit = self._aggregate(problem, evaluation)
        k = model.bond_stiffness(chi)
        adjoint = engines[l].adjoint(k, eq, self._load(problem, evaluation, d_strain))
        return explicit + adjoint_sensitivity(model, chi, k, eq, adjoint)

    def first_order_error(self, problem, evaluation, steps, dc: float, dc_cases) -> float:
        """The value's error from its load case's Newton step e (``Engine.error_step``): dG/du . e,
        as a displacement's e . l."""
        _, d_strain, _ = self._aggregate(problem, evaluation)
        return float(np.sum(self._load(problem, evaluation, d_strain) * steps[self.load_case][1]))

    def largest(self, problem, evaluation) -> float | None:
        """The true largest |strain| over the bonds between solid particles (chi >= SOLID_THRESHOLD)."""
        eq = evaluation.equilibria[self.load_case]
        strain = bond_strains(eq.elongation, problem.lattice.diameter)
        return largest_strain(strain, evaluation.chi, problem.lattice.bonds, SOLID_THRESHOLD)

    def report(self, problem, evaluation, value, limit: float) -> dict:
        """The aggregate (``value``), the true largest solid-bond strain (``largest``, None without
        an evaluation or a solid bond) and ``holds``, judged on ``largest``."""
        largest = None if evaluation is None else self.largest(problem, evaluation)
        return {"value": value, "largest": largest, "p_norm": self.p_norm, "relaxation": self.relaxation,
                "holds": None if largest is None else bool(largest <= limit * (1 + HOLDS_TOLERANCE))}
