"""The accuracy a run reports is the accuracy it has, during the loop and on the curves: each
preset's target on the estimated relative error of a design iteration's objective
(``optim.accuracy.settle``), the cost of checking it where it is met (one held solve per load
case), ``deto curve``'s per-point estimates against the exact errors, and what ``deto check``
says of each figure's accuracy."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_error_estimates import FACTOR, inverter

from deto_lammps.apps.curves import trace
from deto_lammps.cli import main
from deto_lammps.io.history import read_history
from deto_lammps.optim import accuracy
from deto_lammps.optim.goals import goals_of
from deto_lammps.optim.loop import evaluate_all, evaluation_from
from deto_lammps.optim.run import optimize
from deto_lammps.setup.case import case_from_dict
from deto_lammps.setup.problem import build_problem, resolve_model
from deto_lammps.setup.sections import ACCURACY_FTOL, ACCURACY_TARGET
from deto_lammps.solvers import make_engine
from deto_lammps.solvers.exact import NewtonEngine
from deto_lammps.solvers.lammps.engine import LammpsEngine

QUIET = {"pictures": False, "progress": False, "zero_one": False}


def beam(**sections):
    """A 16 x 6 simply supported beam (compliance), 1 kN at the top middle."""
    d = {"name": "beam", "geometry": {"nelx": 16, "nely": 6},
         "supports": [{"select": "bottom-left", "fix": "xy"}, {"select": "bottom-right", "fix": "y"}],
         "loads": [{"select": "top-middle", "force": [0.0, -1.0]}],
         "optimizer": {"f": 0.5, "max_iterations": 8}, "output": QUIET}
    for k, v in sections.items():
        d.setdefault(k, {}).update(v)
    return d


def exact_objective(case, chi):
    problem = build_problem(case)
    exact = evaluate_all(problem, [NewtonEngine(problem.models[0], ftol=1e-14, max_iterations=200)], chi)
    return goals_of(case, problem).objective.value(problem, exact)


def test_every_preset_has_a_target_tighter_the_tighter_its_force_tolerance():
    assert set(ACCURACY_TARGET) == set(ACCURACY_FTOL)
    assert ACCURACY_TARGET["fast"] > ACCURACY_TARGET["balanced"] > ACCURACY_TARGET["accurate"] >= accuracy.ACCURATE


def test_a_loop_equilibrium_above_its_target_is_refined_to_it(tmp_path):
    """A mechanism at ftol 1e-3 under the accurate preset's target (1e-4): FIRE's equilibria miss
    it, the loop refines them, every row meets it, and the rows' objectives are as close to the
    exact ones of their designs as the target says."""
    data = inverter(optimizer={"max_iterations": 12}, solver={"accuracy": "accurate", "ftol": 1e-3},
                    output={"zero_one": False})
    case = case_from_dict(data)
    target = ACCURACY_TARGET["accurate"]
    designs = []
    result = optimize(case, out=tmp_path / "run", callback=lambda row, chi, eq: designs.append(chi.copy()))
    history = read_history(tmp_path / "run" / "history.csv")
    assert np.count_nonzero(history["refined"]) >= 2
    assert np.all(history["error_objective"] <= target)
    loop = json.loads((tmp_path / "run" / "summary.json").read_text())["error_estimates"]["loop"]
    assert loop["target"] == target and loop["above_target"] == 0
    assert loop["refined"] == np.count_nonzero(history["refined"])
    assert loop["refinement_steps"] == int(np.sum(history["refined"]))
    for i in np.flatnonzero(history["refined"])[:3]:
        exact = exact_objective(case, designs[i])
        assert abs(history["objective"][i] - exact) <= FACTOR * target * abs(exact), (i, history["objective"][i], exact)
    assert len(result.history) == 12


def test_an_equilibrium_within_its_target_costs_one_held_solve_and_is_kept_as_found(monkeypatch):
    """The base case's rule: an iteration whose estimate meets the target spends one solve per load
    case on the factorisation the engine holds (two triangular solves) and no other, and its
    equilibria are the engine's own."""
    solves = []

    class Counting:
        def __init__(self, factors):
            self.factors = factors

        def solve(self, b, chord=False):
            solves.append(chord)
            return self.factors.solve(b, chord=chord)

    held = LammpsEngine.held_factors
    monkeypatch.setattr(LammpsEngine, "held_factors",
                        lambda self: None if held(self) is None else Counting(held(self)))
    per_iteration = []
    result = optimize(case_from_dict(beam()), callback=lambda row, chi, eq: per_iteration.append(len(solves)))
    counts = np.diff([0] + per_iteration)
    assert all(row["refined"] == 0 for row in result.history)
    assert set(counts[1:]) == {1}  # the first iteration may hold no factorisation yet (then a fresh one)
    assert all(solves)


def test_settle_returns_a_met_evaluation_itself():
    case = case_from_dict(beam(solver={"engine": "newton"}))
    problem = build_problem(case)
    goals = goals_of(case, problem)
    engine = NewtonEngine(problem.models[0])
    ev = evaluate_all(problem, [engine], np.full(problem.lattice.n_particles, 0.5))
    settled, errors, what = accuracy.settle(problem, goals, [engine], ev, 2, 1e-3, fresh=True)
    assert settled is ev and what.steps == 0 and what.met
    assert what.found == accuracy.objective_error(errors) < 1e-8


def test_without_newton_rounds_chord_steps_alone_refine(monkeypatch):
    """A model too large for Newton rounds (``REFINE_SECONDS``) is refined by chord steps on the
    held factorisation alone, and keeps the best they reach."""
    data = inverter(solver={"ftol": 1e-3})
    case = case_from_dict(data)
    problem = build_problem(case)
    goals = goals_of(case, problem)
    chi = np.random.default_rng(5).uniform(0.28, 0.32, problem.lattice.n_particles)  # near the held design
    with make_engine(case, problem.models[0]) as engine:
        evaluate_all(problem, [engine], np.full(problem.lattice.n_particles, 0.3))  # a factorisation to hold
        ev = evaluate_all(problem, [engine], chi)
        monkeypatch.setattr(accuracy, "refine", lambda *a, **k: pytest.fail("no Newton rounds without newton_rounds"))
        settled, errors, what = accuracy.settle(problem, goals, [engine], ev, 2, 1e-9, fresh=False,
                                                newton_rounds=False)
    assert what.found > 1e-9 and what.rounds == 0
    assert what.chord_steps >= 1 and what.reached < what.found
    assert what.reached == accuracy.objective_error(errors)
    objective = goals.objective.value(problem, settled)
    assert abs(objective - exact_objective(case, chi)) < abs(goals.objective.value(problem, ev) - exact_objective(case, chi))


@pytest.mark.parametrize("control", ["force", "displacement"])
def test_a_curve_estimates_the_error_of_each_figure_of_each_point(control):
    """LAMMPS at ftol 1e-2 along a cantilever's curve, against the Newton engine's equilibria at the
    same load scales: each point's estimates within a factor 10 of the true relative errors."""
    from test_displacement_control import cantilever

    case = cantilever(control, 10, 5, d=-0.3, force=-0.3, solver={"ftol": 1e-2, "predictor": False})
    model = resolve_model(case)
    chi = np.random.default_rng(7).uniform(0.4, 1.0, model.lattice.n_particles)
    to = 0.3
    with make_engine(case, model) as engine:
        curve = trace(engine, model, chi, to, 3)
    exact = trace(NewtonEngine(model, ftol=1e-13, max_iterations=100), model, chi, to, 3)
    assert [r["scale"] for r in curve.rows] == pytest.approx([r["scale"] for r in exact.rows])
    figure = "displacement" if control == "force" else "reaction"
    checked = 0
    for row, truth in zip(curve.rows[1:], exact.rows[1:]):
        for name in (figure, "strain_energy", "c"):
            true = abs(row[name] - truth[name]) / abs(truth[name])
            estimated = row[f"error_{name}"]
            if true > 1e-9:
                assert true / FACTOR <= estimated <= FACTOR * true, (name, row["step"], estimated, true)
                checked += 1
    assert checked >= 6
    estimates = curve.summary()["error_estimates"]
    last = curve.rows[-1]
    assert estimates["last_" + figure] == last[f"error_{figure}"]
    assert estimates["largest"][figure] == max(r[f"error_{figure}"] for r in curve.rows)
    assert estimates["initial_stiffness"] < 1e-10  # an exact linear solve


def test_deto_curve_writes_an_error_column_per_figure(tmp_path, capsys):
    import tomli_w

    path = tmp_path / "beam.toml"
    path.write_text(tomli_w.dumps(beam()))
    assert main(["curve", str(path), "--steps", "2", "--out", str(tmp_path / "c"), "--quiet"]) == 0
    header = (tmp_path / "c" / "curve.csv").read_text().splitlines()[0].split(",")
    assert header[-4:] == ["error_displacement", "error_reaction", "error_strain_energy", "error_c"]
    estimates = json.loads((tmp_path / "c" / "curve.json").read_text())["error_estimates"]
    assert set(estimates) == {"initial_stiffness", "peak_reaction", "displacement_at_peak", "last_reaction",
                              "last_displacement", "largest"}
    assert set(estimates["largest"]) == {"displacement", "reaction", "strain_energy", "c"}


def check_lines(tmp_path, capsys, data, *extra):
    import tomli_w

    path = tmp_path / "case.toml"
    path.write_text(tomli_w.dumps(data))
    assert main(["check", str(path), "--no-picture", *extra]) == 0
    return [line for line in capsys.readouterr().err.splitlines() if line.startswith("# accuracy: ")]


def test_deto_check_says_what_accuracy_each_figure_will_have(tmp_path, capsys, monkeypatch):
    lines = check_lines(tmp_path, capsys, inverter(output={"zero_one": True}), "--set", "solver.accuracy=fast")
    assert "solver.accuracy = 'fast'" in lines[0] and "|f| <= 0.001 x the largest load" in lines[0]
    assert "estimated relative error of the objective (and c) of at most 0.01" in lines[0]
    assert "refined to 1e-05 relative" in lines[1] and "0-1 design" in lines[1]
    assert "0-1 design's against the same design's at small displacements" in lines[-1]
    assert "a warning above 1.1 x" in lines[-1]
    # a model too large to factorise once: its final figures carry the estimate only
    monkeypatch.setattr(accuracy, "ONE_OFF_SECONDS", 0.0)
    monkeypatch.setattr(accuracy, "REFINE_SECONDS", 0.0)
    lines = check_lines(tmp_path, capsys, beam(), "--set", "solver.ftol=1e-2")
    assert "at most 0.001" in lines[0] and "of c of" in lines[0] and "(solver.ftol, over the preset's 0.0003)" in lines[0]
    assert "no Newton rounds" in lines[0]
    assert "estimated only, not refined" in lines[1] and "0-1" not in lines[1]
    from deto_lammps.optim.observers import nonlinearity

    monkeypatch.setattr(nonlinearity, "BUDGET_SECONDS", 0.0)
    lines = check_lines(tmp_path, capsys, beam())
    assert "not compared with the small-displacement c" in lines[-1] and "nonlinearity is null" in lines[-1]
    nonlinear = check_lines(tmp_path, capsys, beam(material={"law": "tanh", "a": 40.0}))
    assert not any("small displacements" in line or "small-displacement" in line for line in nonlinear)
