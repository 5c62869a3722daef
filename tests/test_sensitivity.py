"""Eq. 13 against central finite differences of c(chi), geometric nonlinearity included."""

import numpy as np
import pytest
from conftest import beam_case

from deto_lammps.optim.objective import bond_energy, complementary_energy, sensitivity
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers.exact import NewtonEngine
from deto_lammps.solvers.lammps.engine import LammpsEngine


def objective(model, engine, chi):
    k = model.bond_stiffness(chi)
    eq = engine.solve(k)
    energy = bond_energy(k, eq.elongation)
    return complementary_energy(model.force, eq.positions - model.lattice.positions, energy), energy


@pytest.mark.parametrize("force,p", [(-0.01, 2.0), (-1.0, 2.0), (-1.0, 3.0)])
def test_sensitivity_matches_finite_difference_newton(rng, force, p):
    case = beam_case(7, 4, force=force, material={"p": p})
    model = resolve_model(case)
    engine = NewtonEngine(model, warm_start=False)
    chi = rng.uniform(0.3, 1.0, model.lattice.n_particles)
    _, energy = objective(model, engine, chi)
    dc = sensitivity(chi, model.lattice.bonds, energy, p)
    h = 1e-4  # truncation O(h^2) ~ 1e-8 relative; roundoff in c amplified by 1/h stays below atol
    fd = np.empty_like(chi)
    for i in range(len(chi)):
        e = np.zeros_like(chi)
        e[i] = h
        fd[i] = (objective(model, engine, chi + e)[0] - objective(model, engine, chi - e)[0]) / (2 * h)
    np.testing.assert_allclose(dc, fd, rtol=1e-6, atol=1e-9 * np.abs(fd).max())


def test_sensitivity_matches_finite_difference_lammps(rng):
    """Same check through LAMMPS at a tight tolerance, at a load where c is 11 % nonlinear."""
    model = resolve_model(beam_case(7, 4, force=-1.0))
    with LammpsEngine(model, min_style="cg", ftol=1e-10) as engine:
        chi = rng.uniform(0.3, 1.0, model.lattice.n_particles)
        _, energy = objective(model, engine, chi)
        dc = sensitivity(chi, model.lattice.bonds, energy, 2.0)
        h = 1e-4
        picked = rng.choice(len(chi), 8, replace=False)
        for i in picked:
            e = np.zeros_like(chi)
            e[i] = h
            fd = (objective(model, engine, chi + e)[0] - objective(model, engine, chi - e)[0]) / (2 * h)
            assert dc[i] == pytest.approx(fd, rel=1e-5, abs=1e-7 * np.abs(dc).max())
