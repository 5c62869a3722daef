"""The predictor's multigrid solve (solver.predictor_solver = 'amg'): the LU's step where the LU
would not fit in memory, against the linear engine's exact solution and the LU itself."""

import numpy as np
import pytest
from conftest import beam_case, cantilever3d_case

from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers.tangent import AMG_TOLERANCE, AmgSolve
from deto_lammps.solvers.exact import LinearEngine
from deto_lammps.solvers.lammps.engine import LammpsEngine
from deto_lammps.solvers.predictor import NewtonPredictor


@pytest.mark.parametrize("case", [beam_case(40, 14, force=-0.5), cantilever3d_case(14, 6, 5, force=-0.05)], ids=["2d", "3d"])
def test_a_multigrid_step_from_rest_is_the_linear_solution(case, rng):
    model = resolve_model(case)
    k = model.bond_stiffness(rng.uniform(0.2, 1.0, model.lattice.n_particles))
    predictor = NewtonPredictor(model, "amg")
    predicted = predictor.predict(model.lattice.positions, k, 1.0, max_steps=1)
    linear = LinearEngine(model).solve(k)
    scale = np.abs(linear.positions - model.lattice.positions).max()
    # CG stops at a relative residual of 1e-8; the condition of these small models is ~1e2-1e3
    np.testing.assert_allclose(predicted, linear.positions, rtol=0, atol=1e3 * AMG_TOLERANCE * scale)
    assert predictor.factorizations == 0 and predictor.solves == 1
    blocks = k[:, None, None] * np.einsum("mi,mj->mij", *(2 * [model.lattice.bond_vectors / model.lattice.diameter]))
    assert len(AmgSolve(predictor.assembler.matrix(blocks), model.lattice, predictor.free).hierarchy.levels) > 1


def test_multigrid_and_lu_take_the_same_newton_steps(rng):
    model = resolve_model(beam_case(30, 10, force=-2.0))  # a load whose geometric nonlinearity shows
    k = model.bond_stiffness(rng.uniform(0.3, 1.0, model.lattice.n_particles))
    x0 = model.lattice.positions
    by = {s: NewtonPredictor(model, s).predict(x0, k, 1.0, max_steps=3) for s in ("lu", "amg")}
    u = by["lu"] - x0
    assert np.abs(by["amg"] - by["lu"]).max() < 1e-6 * np.abs(u).max()


def test_an_unknown_predictor_solver_is_refused():
    model = resolve_model(beam_case(12, 5))
    with pytest.raises(ValueError, match="expected one of lu, amg"):
        NewtonPredictor(model, "cholmod")


def test_lammps_with_the_multigrid_predictor_reaches_the_lu_s_equilibrium(rng):
    model = resolve_model(beam_case(30, 10, force=-0.5))
    k = model.bond_stiffness(rng.uniform(0.3, 1.0, model.lattice.n_particles))
    positions, steps = {}, {}
    for solver in ("lu", "amg"):
        engine = LammpsEngine(model, predictor=solver, ftol=1e-8)
        eq = engine.solve(k)
        positions[solver], steps[solver] = eq.positions, eq.iterations
        assert engine.predictions == 1
        engine.close()
    u = positions["lu"] - model.lattice.positions
    assert np.abs(positions["amg"] - positions["lu"]).max() < 1e-5 * np.abs(u).max()
    assert steps["amg"] <= steps["lu"] + 5  # FIRE only settles what either start left
