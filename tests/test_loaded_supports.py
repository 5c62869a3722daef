"""Loads on supported particles: a held component keeps its place whatever load acts on it, and
that load goes into the support's reaction, on every engine (issue 26).

The reference is the Newton engine, which solves for the free components only; the check that
needs no engine is global equilibrium: the reactions balance every load, held ones included.
"""

import copy
import json

import numpy as np
import pytest
from conftest import beam_dict, cantilever3d_dict

from deto_lammps.cli import main
from deto_lammps.mechanics.reactions import support_reactions
from deto_lammps.optim.loop import evaluate
from deto_lammps.optim.run import optimize
from deto_lammps.setup.case import CaseError, case_from_dict
from deto_lammps.setup.problem import build_problem
from deto_lammps.solvers.exact import NewtonEngine
from deto_lammps.solvers.lammps.engine import LammpsEngine

TOP = {"select": "top-middle", "force": [0.0, -1.0]}
FTOL = 1e-9  # of the load: LAMMPS' equilibrium close enough to compare positions to 1e-6 mm


def _beam(*extra_loads, supports=None):
    data = beam_dict(16, 6)
    data["loads"] = [TOP, *extra_loads]
    if supports is not None:
        data["supports"] = supports
    return data


def _fcc_block():
    """The issue's 3D block: x-min face clamped, 0.01 kN down on the y-max face, which shares an
    edge with the clamped face."""
    data = cantilever3d_dict(10, 4, 3)
    data["loads"] = [{"select": "ymax", "force": [0.0, -0.01, 0.0]}]
    return data


def _displaced():
    """The roller's y held at an imposed -0.05 mm and loaded there too, with a dead load elsewhere."""
    data = _beam({"select": "bottom-right", "force": [0.3, -1.0]})
    data["supports"][1]["displacement"] = [0.0, -0.05]
    return data


SCENES = {
    "hinge": lambda: _beam({"select": "bottom-left", "force": [0.4, -1.0]}),
    "roller_held": lambda: _beam({"select": "bottom-right", "force": [0.0, -1.0]}),
    "roller_free": lambda: _beam({"select": "bottom-right", "force": [0.2, 0.0]}),
    "roller_both": lambda: _beam({"select": "bottom-right", "force": [0.2, -1.0]}),
    "fcc_clamped_face": _fcc_block,
    "displaced_and_loaded": _displaced,
}


def _solve(model, engine_cls, chi, **options):
    with engine_cls(model, **options) as engine:
        eq, _, c = evaluate(model, engine, chi)
    return eq, c, support_reactions(model, model.bond_stiffness(chi), eq)


@pytest.mark.parametrize("scene", SCENES)
def test_lammps_holds_loaded_supports_as_newton_does(scene):
    problem = build_problem(case_from_dict(SCENES[scene]()))
    model = problem.model
    chi = problem.initial_chi()
    eq_n, c_n, r_n = _solve(model, NewtonEngine, chi, ftol=1e-12)
    eq_l, c_l, r_l = _solve(model, LammpsEngine, chi, ftol=FTOL, predictor=None)
    assert eq_l.residual <= FTOL * model.load_scale
    np.testing.assert_allclose(eq_l.positions, eq_n.positions, rtol=0, atol=1e-6)
    assert c_l == pytest.approx(c_n, rel=1e-6)
    scale = float(np.abs(model.force).max())
    np.testing.assert_allclose(r_l, r_n, rtol=0, atol=1e-6 * scale)
    # the held components are where the supports put them
    held = model.fixed
    np.testing.assert_array_equal(eq_l.positions[held], (model.lattice.positions + model.imposed)[held])
    # global equilibrium: the supports balance every load, those on held components included
    np.testing.assert_allclose(r_l.sum(axis=0), -model.force.sum(axis=0), rtol=0, atol=1e-6 * scale)


def test_a_load_on_held_components_only_changes_the_reaction():
    """The roller's extra 1 kN on its held y leaves the design problem the plain beam's: the same
    c (to the equilibrium tolerance), with the roller's reaction 1 kN larger (1.5 kN at iteration 1)."""
    settings = {"optimizer": {"max_iterations": 15}, "output": {"pictures": False, "dump_every": 0},
                "solver": {"ftol": 1e-7}}
    plain = optimize(case_from_dict(_beam() | settings))
    loaded = optimize(case_from_dict(_beam({"select": "bottom-right", "force": [0.0, -1.0]}) | settings))
    assert len(loaded.history) == len(plain.history) == 15
    for a, b in zip(plain.history, loaded.history):
        assert b["c"] == pytest.approx(a["c"], rel=1e-5)
        assert b["reaction_1_y"] == pytest.approx(a["reaction_1_y"] + 1.0, abs=1e-5)
        assert b["reaction_0_y"] == pytest.approx(a["reaction_0_y"], abs=1e-5)
    assert loaded.history[0]["reaction_1_y"] == pytest.approx(1.5, abs=1e-3)  # symmetric uniform start


def test_a_load_case_that_loads_a_support():
    """Two load cases, the second with a load on the hinge: both engines agree per load case."""
    data = _beam()
    del data["loads"]
    data["load_cases"] = [{"name": "top", "loads": [TOP]},
                          {"name": "support", "loads": [copy.deepcopy(TOP),
                                                        {"select": "bottom-left", "force": [0.5, -0.5]}]}]
    problem = build_problem(case_from_dict(data))
    chi = problem.initial_chi()
    for model in problem.models:
        eq_n, c_n, r_n = _solve(model, NewtonEngine, chi, ftol=1e-12)
        eq_l, c_l, r_l = _solve(model, LammpsEngine, chi, ftol=FTOL, predictor=None)
        np.testing.assert_allclose(eq_l.positions, eq_n.positions, rtol=0, atol=1e-6)
        assert c_l == pytest.approx(c_n, rel=1e-6)
        np.testing.assert_allclose(r_l, r_n, rtol=0, atol=1e-6)
    c_top = _solve(problem.models[0], NewtonEngine, chi)[1]
    c_support = _solve(problem.models[1], NewtonEngine, chi)[1]
    assert c_support == pytest.approx(c_top, rel=1e-9)  # the hinge's load does no work


def test_loads_on_held_components_only_are_refused():
    data = _beam()
    data["loads"] = [{"select": "bottom-right", "force": [0.0, -1.0]}]
    with pytest.raises(CaseError, match=r"loads: every load acts on components that supports hold"):
        build_problem(case_from_dict(data))


def test_export_of_a_run_with_a_loaded_displaced_support_reproduces_c(tmp_path):
    """The exported input applies only the free components' loads and adds the held load's work on
    the imposed displacement (a constant), so plain LAMMPS prints the run's c."""
    import tomli_w
    from test_export import LMP, lmp_c

    if not LMP.exists():
        pytest.skip(f"no lmp executable at {LMP} (the lammps wheel's, or $DETO_TEST_LMP)")
    data = _displaced() | {"name": "held", "optimizer": {"max_iterations": 6}, "solver": {"ftol": 1e-8},
                           "output": {"pictures": False}}
    case = tmp_path / "held.toml"
    case.write_text(tomli_w.dumps(data))
    run = tmp_path / "held"
    main(["run", str(case), "--out", str(run), "--quiet"])
    summary = json.loads((run / "summary.json").read_text())
    assert main(["export", str(run)]) == 0
    text = (run / "lammps" / "in.design").read_text()
    assert "addforce 0.3 " in text and "addforce 0.3 -1.0" not in text  # the held y load is not applied
    c, u = lmp_c(run / "lammps")
    assert c == pytest.approx(summary["c"], rel=1e-6) and u == pytest.approx(summary["strain_energy"], rel=1e-6)
