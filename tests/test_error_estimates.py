"""The estimated errors of the reported figures (``optim.accuracy``) against the exact errors:
the Newton engine's equilibrium of the same design with the same bond stiffness, on states
where the error is large (a void-dominated 0-1 design under a loose LAMMPS tolerance) and small;
and the refinement that brings a run's 0-1 objective to its exact value."""

from __future__ import annotations

import json

import numpy as np
import pytest

from deto_lammps.io.history import HISTORY_COLUMNS, read_history
from deto_lammps.optim import accuracy
from deto_lammps.optim.goals import goals_of
from deto_lammps.optim.loop import evaluate_all, evaluation_from
from deto_lammps.optim.run import optimize
from deto_lammps.optim.zero_one import zero_one_of
from deto_lammps.setup.case import case_from_dict
from deto_lammps.setup.problem import build_problem
from deto_lammps.solvers import make_engine
from deto_lammps.solvers.exact import NewtonEngine

QUIET = {"pictures": False, "progress": False}
FACTOR = 10.0  # an estimate within this factor of the true error either way
NEGLIGIBLE = 1e-8  # or both below this, relative


def inverter(nelx=16, nely=8, **sections):
    d = {"name": "inv", "geometry": {"nelx": nelx, "nely": nely},
         "supports": [{"select": "bottom-left", "fix": "xy"}, {"select": "top-left", "fix": "xy"}],
         "loads": [{"select": "left-mid", "force": [0.01, 0.0]}],
         "springs": [{"select": "left-mid", "direction": "x", "stiffness": 1.0},
                     {"select": "right-mid", "direction": "x", "stiffness": 0.1}],
         "objective": {"kind": "displacement", "select": "right-mid", "direction": "x"},
         "optimizer": {"f": 0.3, "method": "mma", "move": 0.1}, "output": QUIET}
    for k, v in sections.items():
        d.setdefault(k, {}).update(v)
    return d


@pytest.fixture(scope="module")
def optimised_chi():
    """A 20 x 10 inverter's design after 80 MMA iterations on the Newton engine: its 0-1 design
    is 70 % void and keeps little of the output (a mechanism's hinges are grey)."""
    return optimize(case_from_dict(SMALL | {"optimizer": SMALL["optimizer"] | {"max_iterations": 80},
                                            "solver": {"engine": "newton"}})).chi


SMALL = inverter(nelx=20, nely=10)


def estimated_and_true(data, chi_of):
    """(estimated, true) relative errors of c and of the objective of one LAMMPS equilibrium."""
    case = case_from_dict(data)
    problem = build_problem(case)
    goals = goals_of(case, problem)
    chi = chi_of(problem, goals)
    with make_engine(case, problem.models[0]) as engine:
        ev = evaluate_all(problem, [engine], chi)
        objective = goals.objective.value(problem, ev)
        errors = accuracy.estimate(problem, goals, [engine], ev, objective, [], len(case.supports))
    exact_engine = NewtonEngine(problem.models[0], ftol=1e-14, max_iterations=200)
    exact = evaluate_all(problem, [exact_engine], chi)
    exact_objective = goals.objective.value(problem, exact)
    rel = errors.relative()
    true = {"c": abs(ev.c - exact.c) / abs(exact.c),
            "objective": abs(objective - exact_objective) / abs(exact_objective)}
    return {"c": rel["c"], "objective": rel["objective"]}, true


def agree(estimated, true):
    return (estimated <= NEGLIGIBLE and true <= NEGLIGIBLE) or true / FACTOR <= estimated <= FACTOR * true


def test_a_void_dominated_design_under_a_loose_tolerance_estimates_its_large_error(optimised_chi):
    estimated, true = estimated_and_true(inverter(nelx=20, nely=10, solver={"ftol": 1e-3}),
                                         lambda problem, goals: zero_one_of(problem, optimised_chi))
    assert true["objective"] > 1e-3  # the case that matters: a force tolerance met, the output off
    for figure in ("c", "objective"):
        assert agree(estimated[figure], true[figure]), (figure, estimated, true)


def test_a_grey_design_at_the_default_tolerance_estimates_its_small_error():
    estimated, true = estimated_and_true(inverter(), lambda p, g: np.full(p.lattice.n_particles, 0.3))
    assert true["objective"] < 1e-3
    for figure in ("c", "objective"):
        assert agree(estimated[figure], true[figure]), (figure, estimated, true)


def test_the_compliance_error_is_second_order_and_the_output_error_first_order():
    """At an exact equilibrium x* moved by a known d: c(x* + d) - c(x*) against -1/2 r . e (c is
    minus the total potential, stationary there), the output's change against its l . e."""
    case = case_from_dict(inverter(solver={"engine": "newton", "ftol": 1e-14}))
    problem = build_problem(case)
    goals = goals_of(case, problem)
    model = problem.models[0]
    chi = np.random.default_rng(3).uniform(0.2, 1.0, problem.lattice.n_particles)
    engine = NewtonEngine(model, ftol=1e-14, max_iterations=200)
    exact = evaluate_all(problem, [engine], chi)
    d = np.random.default_rng(4).normal(0.0, 1e-6, model.lattice.positions.shape)
    d[model.fixed] = 0.0
    moved = exact.equilibria[0]
    moved = accuracy.corrected(model, model.bond_stiffness(chi), moved, -d)  # x* + d
    ev = evaluation_from(problem, chi, [moved])
    objective = goals.objective.value(problem, ev)
    errors = accuracy.estimate(problem, goals, [engine], ev, objective, [], len(case.supports))
    assert errors.c == pytest.approx(ev.c - exact.c, rel=1e-2)
    assert errors.c < 0  # a state off equilibrium has a higher potential, so a lower c
    assert errors.objective == pytest.approx(objective - goals.objective.value(problem, exact), rel=1e-2)


def test_a_run_reports_its_estimates_and_refines_its_0_1_objective_to_the_exact_one(tmp_path):
    data = inverter(optimizer={"max_iterations": 25}, solver={"ftol": 1e-4})
    out = tmp_path / "run"
    result = optimize(case_from_dict(data), out=out)
    summary = json.loads((out / "summary.json").read_text())
    estimates = summary["error_estimates"]
    assert set(estimates) >= {"c", "objective", "c_01", "objective_01", "constraints"}
    assert len(estimates["constraints"]) == len(summary["constraints"])
    assert set(estimates["refined_01"]) == {"rounds", "reached", "target"}
    history = read_history(out / "history.csv")
    columns = list(history)
    assert columns[:len(HISTORY_COLUMNS)] == list(HISTORY_COLUMNS)
    assert columns[-5:] == ["error_c", "error_objective", "error_constraint_0", "error_reaction_0",
                            "error_reaction_1"]
    assert np.all(np.isfinite(history["error_objective"]))
    # the 0-1 design's reported objective against its exact one
    case = case_from_dict(data)
    problem = build_problem(case)
    exact = evaluate_all(problem, [NewtonEngine(problem.models[0], ftol=1e-14, max_iterations=200)], result.chi_01)
    exact_01 = goals_of(case, problem).objective.value(problem, exact)
    # this short run's 0-1 design barely moves its output (4e-11 mm): its estimate bounds the error
    # within a factor 10, or the error is below 1e-6 mm
    reported = summary["objective"]["value_01"]
    assert abs(reported - exact_01) <= max(FACTOR * estimates["objective_01"] * abs(reported), 1e-6)
    assert summary["c_01"] == pytest.approx(exact.c, rel=1e-5)


def test_a_step_against_the_residual_marks_the_estimates_unbounded():
    """r . e < 0 (the tangent indefinite along the step: FIRE stopped near a saddle) leaves the
    first-order estimates meaningless: every figure's becomes UNBOUNDED, so that a refinement
    goes on; the same state's step along the residual keeps its finite estimates."""
    case = case_from_dict(inverter(solver={"engine": "newton", "ftol": 1e-14}))
    problem = build_problem(case)
    goals = goals_of(case, problem)
    model = problem.models[0]
    chi = np.full(problem.lattice.n_particles, 0.5)
    engine = NewtonEngine(model, ftol=1e-14, max_iterations=200)
    exact = evaluate_all(problem, [engine], chi)
    d = np.random.default_rng(5).normal(0.0, 1e-6, model.lattice.positions.shape)
    d[model.fixed] = 0.0
    ev = evaluation_from(problem, chi, [accuracy.corrected(model, model.bond_stiffness(chi), exact.equilibria[0], -d)])
    objective = goals.objective.value(problem, ev)
    steps = accuracy.steps_of(problem, [engine], ev, fresh=True)
    values = {"c": ev.c, "c_cases": list(ev.c_cases), "objective": objective, "constraints": []}
    stable = accuracy.errors_of(problem, goals, ev, steps, len(case.supports), values)
    flipped = accuracy.errors_of(problem, goals, ev, [(r, -e) for r, e in steps], len(case.supports), values)
    assert not stable.indefinite and stable.relative()["c"] < 1e-2
    assert flipped.indefinite
    assert flipped.relative()["c"] == flipped.relative()["objective"] == accuracy.UNBOUNDED
    assert accuracy.objective_error(flipped) == accuracy.UNBOUNDED


def test_without_a_predictor_the_lammps_engine_solves_its_error_step_as_the_predictor_would():
    """solver.predictor = false: the error step's tangent solver is the one
    solver.predictor_solver gives the predictor, built on first use: under lu the whole tangent's
    LU (the adjoint's, the same objects: bit for bit today's), under amg multigrid CG, whose step
    is the LU's to its tolerance."""
    from deto_lammps.solvers.engine import Equilibrium

    steps = {}
    for solver in ("lu", "amg"):
        case = case_from_dict(inverter(solver={"predictor": False, "predictor_solver": solver}))
        model = build_problem(case).models[0]
        k = model.bond_stiffness(np.full(model.lattice.n_particles, 0.5))
        with make_engine(case, model) as engine:
            assert engine.predictor is None and getattr(engine, "_exact_tools", "eager") is None
            tools = engine.exact_tangent()
            assert engine.exact_tangent() is tools  # built once
            assert (tools is engine._whole_tangent()) == (solver == "lu")
            at = model.lattice.positions + 0.01 * np.random.default_rng(5).standard_normal(model.lattice.positions.shape)
            steps[solver] = engine.error_step(k, Equilibrium(at, np.zeros(model.lattice.n_bonds), 0, 0.0))[1]
    assert np.abs(steps["amg"] - steps["lu"]).max() <= 1e-6 * np.abs(steps["lu"]).max()
