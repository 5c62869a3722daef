"""The statics kernel: ``mechanics.potential`` (energy, gradient, tangent) against finite
differences, and ``solvers.newton`` to a residual of 1e-12 of the load."""

import numpy as np
import pytest
from conftest import beam_dict, cantilever3d_dict

from deto_lammps.mechanics.potential import OutOfRange, Potential
from deto_lammps.setup.case import case_from_dict
from deto_lammps.setup.problem import build_problem
from deto_lammps.solvers.assembly import StiffnessAssembler, free_dofs
from deto_lammps.solvers.newton import NewtonRules, newton

SPRINGS = [{"select": "top-middle", "direction": "y", "stiffness": 0.5},
           {"select": "xmax", "direction": "x", "stiffness": 0.3}]
CASES = {
    "hex-tanh-springs": beam_dict(10, 5, material={"law": "tanh", "a": 10.0}, springs=SPRINGS),
    "hex-harmonic-mirror": beam_dict(11, 5, geometry={"symmetry": ["x = 5.5"]}, fixes=("y", "y")),
    "hex-morse-mirror": beam_dict(11, 5, geometry={"symmetry": ["x = 5.5"]}, fixes=("y", "y"),
                                  material={"law": "morse", "a": 8.0}),
    "fcc-sinh-mirror": {"geometry": {"lattice": "fcc", "nelx": 6, "nely": 3, "nelz": 3, "symmetry": ["x = mid"]},
                        "supports": [{"select": "xmin-ymin", "fix": "yz"}, {"select": "xmax-ymin", "fix": "yz"}],
                        "loads": [{"select": "xmid-ymax", "force": [0.0, -1.0, 0.0]}],
                        "material": {"law": "sinh", "a": 10.0}},
    "fcc-exp": cantilever3d_dict(5, 3, 3, material={"law": "exp-tension-soft", "a": 10.0}),
}


def kernel(name):
    model = build_problem(case_from_dict(CASES[name])).models[0]
    free = free_dofs(model)
    return model, Potential(model, free, StiffnessAssembler(model, free))


def strained(model, rng, size=0.03):
    """Positions a few % of a diameter off the lattice (every bond strained, some in compression)
    and a random design's stiffness, kN/mm."""
    x = model.lattice.positions + rng.normal(0, size * model.lattice.diameter, model.lattice.positions.shape)
    x[model.fixed] = model.lattice.positions[model.fixed]
    return x, model.bond_stiffness(rng.uniform(0.3, 1.0, model.lattice.n_particles))


@pytest.mark.parametrize("name", list(CASES))
def test_the_gradient_is_the_energy_s_derivative(name, rng):
    model, potential = kernel(name)
    if "mirror" in name:
        assert model.lattice.mirrors is not None and len(model.lattice.mirrors.rows)
    if "springs" in name:
        assert model.springs is not None
    x, k = strained(model, rng)
    v = rng.normal(size=x.shape) * ~model.fixed
    h = 1e-6
    slope = (potential.energy(x + h * v, k, 0.7) - potential.energy(x - h * v, k, 0.7)) / (2 * h)
    g = potential.gradient(x, k, 0.7)
    assert slope == pytest.approx(float(np.sum(g * v)), rel=1e-7)


@pytest.mark.parametrize("name", list(CASES))
def test_the_tangent_is_the_gradient_s_derivative(name, rng):
    model, potential = kernel(name)
    x, k = strained(model, rng)
    free = potential.free
    v = np.zeros(x.size)
    v[free] = rng.normal(size=len(free))
    v = v.reshape(x.shape)
    h = 1e-6
    difference = (potential.gradient(x + h * v, k) - potential.gradient(x - h * v, k)).ravel()[free] / (2 * h)
    product = potential.tangent(x, k) @ v.ravel()[free]
    np.testing.assert_allclose(product, difference, rtol=0, atol=1e-6 * np.abs(product).max())
    # the axial part alone misses the geometric stiffness, which a strained state has
    axial = potential.tangent(x, k, geometric=False) @ v.ravel()[free]
    assert np.abs(axial - difference).max() > 1e-3 * np.abs(product).max()


def test_coincident_particles_are_out_of_range():
    model, potential = kernel("hex-tanh-springs")
    x = model.lattice.positions.copy()
    i, j = model.lattice.bonds[0]
    x[j] = x[i]
    with pytest.raises(OutOfRange, match="coincide"):
        potential.state(x, np.ones(model.lattice.n_bonds))


@pytest.mark.parametrize("name", ["hex-tanh-springs", "hex-morse-mirror", "fcc-sinh-mirror"])
def test_newton_reaches_a_residual_of_1e_12_of_the_load(name, rng):
    """From rest, under a load that moves the structure well outside small displacements."""
    model, potential = kernel(name)
    k = model.bond_stiffness(rng.uniform(0.5, 1.0, model.lattice.n_particles))
    load = 1.0
    rules = NewtonRules(tolerance=1e-12 * model.load_scale * load, max_iterations=40)
    done = newton(potential, model.lattice.positions, k, load, rules)
    assert done.converged, done.why
    assert done.residual <= 1e-12 * model.load_scale * load
    # the full load's linear step is not the equilibrium: the case is nonlinear
    first = newton(potential, model.lattice.positions, k, load, NewtonRules(tolerance=0.0, max_iterations=1))
    miss = np.abs(first.state.positions - done.state.positions).max()
    assert miss > 1e-4 * np.abs(done.state.positions - model.lattice.positions).max()
