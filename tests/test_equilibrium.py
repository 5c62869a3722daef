"""Engines against closed forms and against each other, with error bounds from the residual."""

import numpy as np
import pytest
import scipy.sparse.linalg as spla
from conftest import beam_case

from deto_lammps.mechanics.potential import Potential
from deto_lammps.optim.objective import bond_energy, complementary_energy
from deto_lammps.setup.case import case_from_dict
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers.assembly import StiffnessAssembler, free_dofs
from deto_lammps.solvers.exact import LinearEngine, NewtonEngine
from deto_lammps.solvers.lammps.engine import LammpsEngine


def c_of(model, k, eq):
    return complementary_energy(model.force, eq.positions - model.lattice.positions, bond_energy(k, eq.elongation))


def chain_case(n, force):
    """One row of n disks: left end hinged, all held in y (a collinear chain has no lateral
    stiffness), pulled along x at the right end."""
    return case_from_dict(
        {
            "geometry": {"nelx": n, "nely": 1},
            "supports": [{"select": "bottom-left", "fix": "xy"}, {"box": [0, n, 0, 1], "fix": "y"}],
            "loads": [{"select": "bottom-right", "force": [force, 0.0]}],
        }
    )


@pytest.mark.parametrize("engine", [LinearEngine, NewtonEngine])
@pytest.mark.parametrize("n", [2, 6])
def test_chain_in_series(rng, engine, n):
    model = resolve_model(chain_case(n, 0.7))
    k = rng.uniform(5, 100, n - 1)
    eq = engine(model).solve(k)
    # springs in series: every bond carries F, elongations F / k, the end moves F sum(1/k)
    np.testing.assert_allclose(eq.elongation, 0.7 / k, rtol=1e-12)
    u = eq.positions - model.lattice.positions
    np.testing.assert_allclose(u[-1], [0.7 * np.sum(1 / k), 0.0], rtol=1e-12, atol=1e-15)
    # c = F u - 1/2 sum k e^2 = F^2/2 sum(1/k) for the chain
    assert c_of(model, k, eq) == pytest.approx(0.5 * 0.7**2 * np.sum(1 / k), rel=1e-12)


def _stiffness_bound(model, k, eq, geometric):
    """Smallest eigenvalue of the reduced (tangent) stiffness at ``eq``, kN/mm."""
    free = free_dofs(model)
    kt = Potential(model, free, StiffnessAssembler(model, free)).tangent(eq.positions, k, geometric).toarray()
    return np.linalg.eigvalsh(kt)[0]


@pytest.mark.parametrize("min_style", ["fire", "cg"])
def test_lammps_matches_newton_at_large_load(rng, min_style):
    """12 x 5 beam at 1 kN: geometric nonlinearity changes c by ~7 %; LAMMPS must match the
    exact nonlinear equilibrium within the error its own force residual allows."""
    model = resolve_model(beam_case(12, 5, force=-1.0))
    chi = rng.uniform(0.3, 1.0, model.lattice.n_particles)
    k = model.bond_stiffness(chi)
    exact = NewtonEngine(model).solve(k)
    linear = LinearEngine(model).solve(k)
    assert abs(c_of(model, k, linear) / c_of(model, k, exact) - 1) > 0.03  # the load is nonlinear
    with LammpsEngine(model, min_style=min_style, ftol=1e-8) as lmp:
        eq = lmp.solve(k)
    assert eq.residual <= 1e-8
    lam = _stiffness_bound(model, k, exact, geometric=True)
    du = np.linalg.norm(eq.positions - exact.positions)
    assert du <= 1.5 * eq.residual / lam
    c_exact = c_of(model, k, exact)
    assert abs(c_of(model, k, eq) - c_exact) <= eq.residual * du + 1e-12 * c_exact


def test_lammps_matches_linear_at_tiny_load(rng):
    force = -1e-5
    model = resolve_model(beam_case(12, 5, force=force))
    chi = rng.uniform(0.2, 1.0, model.lattice.n_particles)
    k = model.bond_stiffness(chi)
    linear = LinearEngine(model).solve(k)
    with LammpsEngine(model, ftol=1e-7) as lmp:
        eq = lmp.solve(k)
    u_lin = linear.positions - model.lattice.positions
    u = eq.positions - model.lattice.positions
    lam = _stiffness_bound(model, k, linear, geometric=False)
    # error from the residual, plus the nonlinear correction, relative O(|F|) ~ 1e-6 here
    assert np.linalg.norm(u - u_lin) <= 1.5 * eq.residual / lam + 1e-5 * np.linalg.norm(u_lin)
    assert c_of(model, k, eq) == pytest.approx(c_of(model, k, linear), rel=1e-5)


def test_bond_coefficient_is_half_the_stiffness():
    """A single bond pulled by F stretches F / k: catches a missing 1/2 in K = k/2."""
    model = resolve_model(chain_case(2, 0.5))
    with LammpsEngine(model, ftol=1e-10) as lmp:
        eq = lmp.solve(np.array([40.0]))
    assert eq.elongation[0] == pytest.approx(0.5 / 40.0, rel=1e-8)


def test_warm_start_reaches_the_same_equilibrium(rng):
    model = resolve_model(beam_case(10, 4, force=-0.5))
    chi1 = rng.uniform(0.3, 1.0, model.lattice.n_particles)
    chi2 = np.clip(chi1 + rng.normal(0, 0.1, chi1.shape), 0.2, 1)
    warm, cold = LammpsEngine(model, ftol=1e-9), LammpsEngine(model, ftol=1e-9, warm_start=False)
    try:
        warm.solve(model.bond_stiffness(chi1))
        cold.solve(model.bond_stiffness(chi1))
        a, b = warm.solve(model.bond_stiffness(chi2)), cold.solve(model.bond_stiffness(chi2))
    finally:
        warm.close()
        cold.close()
    assert a.iterations < b.iterations
    np.testing.assert_allclose(a.positions, b.positions, atol=1e-8)


def test_newton_solution_is_an_equilibrium(rng):
    model = resolve_model(beam_case(9, 4, force=-2.0))
    k = model.bond_stiffness(rng.uniform(0.5, 1, model.lattice.n_particles))
    eq = NewtonEngine(model).solve(k)
    # independent force balance: bond forces plus loads vanish at every free component
    bonds = model.lattice.bonds
    d = eq.positions[bonds[:, 1]] - eq.positions[bonds[:, 0]]
    t = (k * (np.hypot(*d.T) - 1.0))[:, None] * d / np.hypot(*d.T)[:, None]
    net = model.force.copy()
    np.add.at(net, bonds[:, 0], t)
    np.add.at(net, bonds[:, 1], -t)
    assert np.abs(net[~model.fixed]).max() < 1e-9
    assert spla.norm is not None


def test_only_changed_bond_coefficients_are_resent(rng):
    model = resolve_model(beam_case(10, 5, force=-1.0))
    k1 = model.bond_stiffness(rng.uniform(0.3, 1.0, model.lattice.n_particles))
    k2 = k1.copy()
    changed = rng.choice(model.lattice.n_bonds, 20, replace=False)
    k2[changed] *= 3.0
    with LammpsEngine(model, ftol=1e-9) as lmp:
        lmp.solve(k1)
        sent = lmp.session.bonds_sent
        eq = lmp.solve(k2)
        assert lmp.session.bonds_sent - sent == 20
        lmp.solve(k2)
        assert lmp.session.bonds_sent - sent == 20  # nothing changed, nothing sent
    exact = NewtonEngine(model).solve(k2)
    np.testing.assert_allclose(eq.positions, exact.positions, atol=1e-8)


@pytest.mark.parametrize("engine", ["linear", "newton"])
def test_uniformly_stretched_patch(engine):
    """Closed form: load the boundary of a patch with exactly the forces a uniform strain
    needs (interior particles need none); every engine must return that affine state."""
    from deto_lammps.mechanics.lattice import hexagonal_lattice
    from deto_lammps.mechanics.model import Model

    lat = hexagonal_lattice(11, 9)
    x0 = lat.positions
    centre = int(np.argmin(np.hypot(*(x0 - x0.mean(axis=0)).T)))
    # displacement gradient with a zero yx entry (shear plus a rotation), so u_y = 0 along the
    # centre row, where a roller holds the rotation
    strain = np.array([[2e-4, 1e-4], [0.0, -1e-4]]) if engine == "linear" else np.array([[2e-2, 1e-2], [0.0, -1e-2]])
    x = x0 + (x0 - x0[centre]) @ strain.T
    k = np.full(lat.n_bonds, 80.0)
    d = x[lat.bonds[:, 1]] - x[lat.bonds[:, 0]]
    r = np.hypot(*d.T)
    pull = (k * (r - lat.diameter) / r)[:, None] * d  # force of each bond on its first particle
    force = np.zeros_like(x0)
    np.add.at(force, lat.bonds[:, 0], -pull)
    np.add.at(force, lat.bonds[:, 1], pull)
    if engine == "linear":  # small strain: the linear engine sees the same tractions on the undeformed lattice
        e0 = lat.bond_vectors / lat.diameter
        t = k * np.einsum("mi,mi->m", e0, (x - x0)[lat.bonds[:, 1]] - (x - x0)[lat.bonds[:, 0]])
        force = np.zeros_like(x0)
        np.add.at(force, lat.bonds[:, 0], -t[:, None] * e0)
        np.add.at(force, lat.bonds[:, 1], t[:, None] * e0)
    interior = np.bincount(lat.bonds.ravel(), minlength=lat.n_particles) == 6
    # uniform strain: no interior load, up to round-off of r - r0 on positions of ~10 mm
    assert np.abs(force[interior]).max() < 100 * np.finfo(float).eps * np.abs(x).max() * 80.0
    fixed = np.zeros_like(x0, dtype=bool)
    fixed[centre] = True
    same_row = np.flatnonzero(np.isclose(x0[:, 1], x0[centre, 1]) & (np.arange(lat.n_particles) != centre))
    fixed[same_row[-1], 1] = True
    force[fixed] = 0.0
    force[same_row[-1], 1] = 0.0
    model = Model(lat, fixed, force, 80.0, 2.0, 1.0)
    eq = {"linear": LinearEngine, "newton": NewtonEngine}[engine](model).solve(k)
    u_exact = x - x0
    np.testing.assert_allclose(eq.positions - x0, u_exact, rtol=0, atol=1e-9 * np.abs(u_exact).max())


def test_a_load_spread_over_many_particles(rng):
    """A distributed load (one vector on a whole edge) is one LAMMPS group, and matches Newton."""
    case = beam_case(14, 5)
    data = case.to_dict()
    data["loads"] = [{"box": [0.0, 14.0, 3.5, 4.0], "force": [0.0, -1.0]}]  # the top row
    from deto_lammps.setup.case import case_from_dict

    model = resolve_model(case_from_dict(data))
    assert (model.force != 0).any(axis=1).sum() == 14
    k = model.bond_stiffness(rng.uniform(0.4, 1, model.lattice.n_particles))
    with LammpsEngine(model, ftol=1e-9) as lmp:
        eq = lmp.solve(k)
    np.testing.assert_allclose(eq.positions, NewtonEngine(model).solve(k).positions, atol=1e-7)


def test_newton_chord_steps_reach_the_same_equilibrium_with_fewer_factorisations():
    """Warm-started design iterations reuse the last factorised tangent while it contracts the
    residual 10x a step: the equilibria are those of full Newton (both to 1e-10 of the load)."""
    from conftest import beam_case

    import deto_lammps.solvers.exact as exact
    from deto_lammps.setup.problem import resolve_model

    model = resolve_model(beam_case(20, 7, force=-1.0))
    rng = np.random.default_rng(3)
    designs = [np.clip(0.6 + 0.02 * np.cumsum(rng.normal(size=(5, model.lattice.n_particles)), axis=0)[i], 0.05, 1)
               for i in range(5)]

    def run(contraction):
        engine = exact.NewtonEngine(model, chord_contraction=contraction)
        out = [engine.solve(model.bond_stiffness(chi)).positions for chi in designs]
        return out, engine.factorizations

    chord, n_chord = run(exact.CHORD_CONTRACTION)
    full, n_full = run(None)  # no chord steps: full Newton
    assert n_chord < n_full
    for a, b in zip(chord, full):
        np.testing.assert_allclose(a, b, atol=1e-9)
