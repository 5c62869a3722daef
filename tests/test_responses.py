"""The response registry (optim.responses): the case schema's kinds are the registered ones, an
unknown kind is refused by name, and a response registered here, in the test alone, has its
gradient checked by central differences and drives two MMA design iterations as a constraint:
adding a response is its module (here, this file's class), its kind in the schema and its test
(docs/developer/adding-a-response.md)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import beam_dict

from deto_lammps.optim.adjoint import adjoint_sensitivity
from deto_lammps.optim.goals import RESPONSES, goals_of, response_of
from deto_lammps.optim.loop import design_iteration, evaluate_all, optimisation_of
from deto_lammps.optim.responses import Response, register
from deto_lammps.setup.case import case_from_dict
from deto_lammps.setup.goals import CONSTRAINT_KINDS, OBJECTIVE_KINDS, RESPONSE_KINDS
from deto_lammps.setup.problem import build_problem
from deto_lammps.solvers import make_engine

H = 1e-5  # central differences: u^2 has a larger third derivative than tests/test_objectives.py's responses (1e-4: 2.4e-7)
FD_TOL = 2e-7  # the linear engine's (tests/test_objectives.py)


def test_the_schema_names_the_registered_kinds():
    assert set(OBJECTIVE_KINDS) | set(CONSTRAINT_KINDS) <= set(RESPONSES)
    for kind, cls in RESPONSES.items():
        assert cls.kind == kind and cls.unit


def test_the_schema_and_the_registry_agree_on_each_kind():
    """setup.goals.RESPONSE_KINDS (what case validation reads) against the modules' classes."""
    for kind, traits in RESPONSE_KINDS.items():
        cls = RESPONSES[kind]
        assert cls.is_volume == traits.is_volume, kind
        assert (cls.output is not Response.output) == traits.reads_output, kind
        if traits.constraint:  # its sensitivity filtered exactly where the MMA rule asks for the density filter
            assert cls.filtered == (traits.filtered_sensitivity_of is not None), kind


def test_an_unknown_kind_is_refused_by_name():
    case = case_from_dict(beam_dict())
    problem = build_problem(case)
    with pytest.raises(ValueError, match=r"constraints\[0\]\.kind = 'stress' .*registered: compliance, "):
        response_of(SimpleNamespace(kind="stress", limit=1.0), problem, problem.names, "constraints[0]")


@dataclass(frozen=True)
class SquaredDisplacement(Response):
    """sum_i |u_i|^2 over a load case's particles, mm^2; by the adjoint with the load dJ/du = 2u."""

    unit = "mm^2"

    def value(self, problem, evaluation) -> float:
        u = evaluation.equilibria[self.load_case].positions - problem.lattice.positions
        return float(np.sum(u * u))

    def gradient(self, problem, engines, evaluation) -> np.ndarray:
        l, chi = self.load_case, evaluation.chi
        model, eq = problem.models[l], evaluation.equilibria[l]
        k = model.bond_stiffness(chi)
        adjoint = engines[l].adjoint(k, eq, 2.0 * (eq.positions - problem.lattice.positions))
        return adjoint_sensitivity(model, chi, k, eq, adjoint)

    @classmethod
    def from_spec(cls, spec, problem, names, key):
        return cls(0)


@pytest.fixture
def squared_displacement():
    """The test's response, registered for the test only."""
    yield register("squared_displacement")(SquaredDisplacement)
    del RESPONSES["squared_displacement"]


def beam(**optimizer):
    data = beam_dict(12, 5, force=-0.05, solver={"engine": "linear"},
                     optimizer={"method": "mma", "filter": "density", "rmin": 1.5, **optimizer})
    case = case_from_dict(data)
    problem = build_problem(case)
    return case, problem, [make_engine(case, m) for m in problem.models]


def test_a_registered_response_has_the_gradient_of_its_value(squared_displacement):
    case, problem, engines = beam()
    try:
        response = response_of(SimpleNamespace(kind="squared_displacement", limit=1.0), problem, problem.names,
                               "constraints[1]")
        rng = np.random.default_rng(3)
        chi = rng.uniform(0.3, 0.9, problem.lattice.n_particles)
        g = response.gradient(problem, engines, evaluate_all(problem, engines, chi))
        idx = np.r_[rng.choice(len(chi), 6, replace=False), np.argmax(np.abs(g))]
        fd = []
        for i in idx:
            plus, minus = chi.copy(), chi.copy()
            plus[i] += H
            minus[i] -= H
            fd.append((response.value(problem, evaluate_all(problem, engines, plus))
                       - response.value(problem, evaluate_all(problem, engines, minus))) / (2 * H))
        assert np.max(np.abs(g)) > 0
        assert np.max(np.abs(np.array(fd) - g[idx])) / np.max(np.abs(g)) <= FD_TOL
    finally:
        for e in engines:
            e.close()


def test_a_registered_response_constrains_mma(squared_displacement):
    """Two design iterations with the squared displacement limited to half the uniform design's:
    MMA reads its value and gradient through the registry and stiffens the beam towards it."""
    case, problem, engines = beam()
    try:
        optimisation = optimisation_of(case, problem)
        x = problem.initial_chi()
        start = squared_displacement(0).value(problem, evaluate_all(problem, engines, x))
        spec = SimpleNamespace(kind="squared_displacement", limit=0.5 * start)
        extra = response_of(spec, problem, problem.names, "constraints[1]")
        goals = optimisation.goals
        goals = dataclasses.replace(goals, constraints=goals.constraints + (extra,),
                                    limits=goals.limits + (extra.limit_of(case, spec),))
        assert goals == dataclasses.replace(goals_of(case, problem), constraints=goals.constraints,
                                            limits=goals.limits)
        optimisation = dataclasses.replace(optimisation, goals=goals)
        steps = []
        for _ in range(2):
            steps.append(design_iteration(problem, engines, optimisation, x))
            x = steps[-1].chi_next
        assert [len(s.constraints) for s in steps] == [2, 2]
        assert steps[0].constraints[1] == pytest.approx(start, rel=1e-12)
        assert steps[1].constraints[1] < steps[0].constraints[1]  # the violated constraint pulls the design stiffer
        assert np.all(np.isfinite(x)) and steps[1].change > 0
        _, (volume, squared) = goals.summary(case, steps[1].objective, steps[1].constraints, problem=problem,
                                            evaluation=steps[1].evaluation)
        assert squared["kind"] == "squared_displacement" and squared["unit"] == "mm^2"
        assert squared["holds"] == (squared["value"] <= squared["limit"] * (1 + 1e-4))
        assert volume["kind"] == "volume" and volume["limit"] == case.volume_fraction
    finally:
        for e in engines:
            e.close()
