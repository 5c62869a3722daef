"""The comparison of a run's designs with their small-displacement selves (optim/observers/nonlinearity.py)."""

import numpy as np
import pytest
from conftest import beam_case

from deto_lammps.optim.loop import figures_of
from deto_lammps.optim.observers.nonlinearity import SOFTENING, softening_warning
from deto_lammps.optim.run import optimize
from deto_lammps.setup.case import case_from_dict
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers.exact import LinearEngine, NewtonEngine
from deto_lammps.solvers.lammps.engine import LammpsEngine


def column(axial: float) -> dict:
    """A solid column 3 particles wide and 24 high, clamped at its foot, its head loaded by
    ``axial`` kN along it (negative: compression) and 0.01 kN across."""
    return {"name": "column", "geometry": {"nelx": 3, "nely": 24, "D": 1.0}, "material": {"k0": 100.0},
            "supports": [{"select": "ymin", "fix": "xy"}], "loads": [{"select": "ymax", "force": [0.01, axial]}]}


@pytest.mark.parametrize("engine", ["lammps", "newton"])
def test_the_small_displacement_c_is_the_linear_engine_s(rng, engine):
    """``Engine.linear_compliance`` against an independent solve: the linear engine's c of the same design."""
    model = resolve_model(beam_case(12, 5, force=-0.5))
    k = model.bond_stiffness(rng.uniform(0.2, 1.0, model.lattice.n_particles))
    _, _, exact = figures_of(model, k, LinearEngine(model).solve(k))
    with (LammpsEngine(model) if engine == "lammps" else NewtonEngine(model)) as under_test:
        assert under_test.linear_compliance(k) == pytest.approx(exact, rel=1e-10)


def test_a_column_softens_in_compression_and_stiffens_in_tension():
    """The ratio the observer reports against the exact engine's path equilibrium over the linear
    engine's: a column compressed to 0.1 kN (beside 0.01 kN across) is 1.36 x softer, which warns;
    the same in tension is stiffer, which does not."""
    ratios = {}
    for axial in (-0.1, 0.1):
        model = resolve_model(case_from_dict(column(axial)))
        k = model.bond_stiffness(np.ones(model.lattice.n_particles))
        c = figures_of(model, k, NewtonEngine(model, load_steps=20).solve(k))[2]
        c_linear = figures_of(model, k, LinearEngine(model).solve(k))[2]
        ratios[axial] = c / c_linear
    assert ratios[-0.1] > 1 + SOFTENING > 1 > ratios[0.1]
    assert "0-1 design's c_01 is" in softening_warning({"c": 1.0, "c_01": ratios[-0.1]})
    assert softening_warning({"c": ratios[0.1], "c_01": None}) is None


def test_a_run_reports_its_designs_c_over_their_small_displacement_c():
    """summary.json's ``nonlinearity`` on a run of the compressed column (one design iteration,
    from f = 1): its ratios are the Newton engine's c of the run's own designs over the linear
    engine's, and it warns."""
    case = case_from_dict(column(-0.1) | {"optimizer": {"f": 0.999, "max_iterations": 1},
                                          "output": {"progress": False}})
    result = optimize(case)
    summary = result.summary()["nonlinearity"]
    model = result.problem.model
    for key, chi, c in (("c", result.chi, result.c), ("c_01", result.chi_01, result.c_01)):
        k = model.bond_stiffness(chi)
        linear = figures_of(model, k, LinearEngine(model).solve(k))[2]
        assert summary[key] == pytest.approx(c / linear, rel=1e-9)
    assert summary["c"] > 1 + SOFTENING and "softens" in summary["warning"]
