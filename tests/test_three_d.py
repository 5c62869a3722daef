"""Three dimensions: the FCC packing, its selectors, elastic constants, engines, sensitivities,
filter, stress and the loop, each against an independent reference."""

import dataclasses
import json
import re

import numpy as np
import pytest
from conftest import beam_dict, cantilever3d_case, cantilever3d_dict

from deto_lammps.mechanics.lattice import LAYER_PITCH, fcc_lattice, hexagonal_lattice, particle_count, signed_measures
from deto_lammps.mechanics.rigid_modes import rigid_modes_free
from deto_lammps.mechanics.stress import equilibrium_stress_volume, tributary_volume
from deto_lammps.optim.filters import SensitivityFilter
from deto_lammps.optim.objective import complementary_energy, sensitivity
from deto_lammps.optim.run import optimize
from deto_lammps.setup.case import CaseError, case_from_dict
from deto_lammps.setup.problem import build_problem, resolve_model
from deto_lammps.setup.selectors import select_particles
from deto_lammps.solvers.exact import LinearEngine, NewtonEngine
from deto_lammps.solvers.lammps.engine import LammpsEngine

# --- the lattice -------------------------------------------------------------------------------

@pytest.mark.parametrize("n", [(2, 1, 1), (6, 5, 1), (6, 5, 2), (7, 4, 3), (9, 6, 4), (10, 7, 7)])
def test_fcc_counts_bond_lengths_and_coordination(n):
    lat = fcc_lattice(*n)
    assert lat.dim == 3 and lat.positions.shape == (lat.n_particles, 3)
    assert lat.n_particles == particle_count(*n)
    r = np.linalg.norm(lat.bond_vectors, axis=1)
    np.testing.assert_allclose(r, 1.0, rtol=0, atol=1e-12)
    # no two particles closer than D: a packing of touching spheres, not an overlap
    d, _ = lat.tree.query(lat.positions, k=2)
    assert d[:, 1].min() > 1 - 1e-12
    assert np.bincount(lat.bonds.ravel(), minlength=lat.n_particles).max() <= 12


def test_fcc_interior_is_twelve_coordinated_and_fills_the_box():
    lat = fcc_lattice(10, 10, 9, diameter=1.5)
    x = lat.positions
    degree = np.bincount(lat.bonds.ravel(), minlength=lat.n_particles)
    lo, hi = x.min(axis=0), x.max(axis=0)
    interior = np.all((x > lo + 1.6 * 1.5) & (x < hi - 1.6 * 1.5), axis=1)
    assert interior.sum() > 50 and np.all(degree[interior] == 12)
    # the second neighbours of FCC are at sqrt(2) D, not bonded
    assert np.isclose(np.sort(lat.tree.query(x[interior][:1], k=14)[0][0])[13], np.sqrt(2) * 1.5)
    # volume per sphere tends to D^3 / sqrt(2), the packing fraction pi / sqrt(18)
    assert lat.measure / lat.n_particles == pytest.approx(1.5**3 / np.sqrt(2), rel=0.06)
    np.testing.assert_allclose(lat.extent, [15.0, 10 * np.sqrt(3) / 2 * 1.5, 9 * LAYER_PITCH * 1.5])


def test_a_single_fcc_layer_is_the_2d_lattice():
    hex_ = hexagonal_lattice(9, 6, diameter=1.2)
    layer = fcc_lattice(9, 6, 1, diameter=1.2)
    np.testing.assert_array_equal(layer.positions[:, :2], hex_.positions)
    np.testing.assert_array_equal(layer.bonds, hex_.bonds)
    assert np.allclose(layer.positions[:, 2], 0.5 * LAYER_PITCH * 1.2)


def test_fcc_tetrahedra_are_regular_and_positive():
    lat = fcc_lattice(7, 6, 5)
    tet = lat.simplices
    assert tet.shape[1] == 4 and len(tet) > 0
    vol = signed_measures(lat.positions, tet)
    np.testing.assert_allclose(vol, 1 / (6 * np.sqrt(2)), rtol=1e-12)  # regular tetrahedron of edge D
    # every edge of every tetrahedron is a bond
    bonds = {tuple(b) for b in lat.bonds.tolist()}
    for t in tet[:50]:
        assert all((min(a, b), max(a, b)) in bonds for i, a in enumerate(t) for b in t[i + 1:])
    # inverting one tetrahedron flips its sign
    flipped = lat.positions.copy()
    a, b, c, d = tet[0]
    flipped[d] = flipped[d] - 2 * (flipped[d] - flipped[[a, b, c]].mean(axis=0))
    assert signed_measures(flipped, tet[:1])[0] < 0


# --- case files and selectors in 3D ------------------------------------------------------------

def test_faces_edges_and_corners():
    case = cantilever3d_case(9, 6, 4)
    lat = resolve_model(case).lattice
    x = lat.positions

    def pick(name):
        return select_particles(lat, case_from_dict(cantilever3d_dict(9, 6, 4, supports=[
            {"select": name, "fix": "xyz"}])).supports[0], "s")

    xmin = pick("xmin")
    # the first particle of every row of every layer: x = D/2 or D
    assert len(xmin) == 6 * 4 and set(np.round(x[xmin, 0], 9)) == {0.5, 1.0}
    assert len(pick("xmax")) == 6 * 4
    zmin = pick("zmin")
    assert np.allclose(x[zmin, 2], x[:, 2].min()) and len(zmin) == particle_count(9, 6)
    edge = pick("xmax-ymin")
    # the bottom row of each of the 4 layers (A, B, C: rows shifted by D/sqrt(12)) at the x-max end
    assert len(edge) == 4 and np.all(x[edge, 0] >= x[:, 0].max() - 0.5 - 1e-9)
    corner = pick("xmax-ymin-zmid")
    assert 1 <= len(corner) <= 2 and set(corner) <= set(edge)
    mid = pick("xmid-ymid-zmid")
    centre = 0.5 * (x.min(axis=0) + x.max(axis=0))
    assert np.linalg.norm(x[mid] - centre, axis=1).max() == pytest.approx(np.linalg.norm(x - centre, axis=1).min())


def test_at_box_and_sphere_in_3d():
    case = case_from_dict(cantilever3d_dict(8, 5, 4, loads=[{"at": [4.0, 2.0, 1.5], "force": [0, 0, 1.0]}],
                                            passive=[{"box": [0, 3, 0, 10, 0, 10], "value": "solid"},
                                                     {"sphere": [6.0, 2.0, 1.5, 1.2], "value": "void"}]))
    lat = resolve_model(case).lattice
    x = lat.positions
    at = select_particles(lat, case.loads[0], "loads[0]")
    d = np.linalg.norm(x - [4.0, 2.0, 1.5], axis=1)
    np.testing.assert_array_equal(at, np.flatnonzero(np.isclose(d, d.min())))
    np.testing.assert_array_equal(select_particles(lat, case.passive[0], "p"), np.flatnonzero(x[:, 0] <= 3 + 1e-9))
    np.testing.assert_array_equal(select_particles(lat, case.passive[1], "p"),
                                  np.flatnonzero(np.linalg.norm(x - [6.0, 2.0, 1.5], axis=1) <= 1.2 + 1e-9))


@pytest.mark.parametrize("edit,words", [
    ({"loads": [{"at": [1.0, 2.0], "force": [0, -1.0, 0]}]}, ["loads[0].at", "2 coordinates", "[x, y, z]"]),
    ({"loads": [{"select": "xmax", "force": [0, -1.0]}]}, ["loads[0].force", "2 components", "[Fx, Fy, Fz]"]),
    ({"loads": [{"box": [0, 1, 0, 1], "force": [0, -1.0, 0]}]}, ["loads[0].box", "4 numbers", "zmin, zmax"]),
    ({"loads": [{"circle": [1, 1, 1], "force": [0, -1.0, 0]}]}, ["loads[0].circle", "sphere"]),
    ({"loads": [{"select": "top-middle", "force": [0, -1.0, 0]}]}, ["loads[0].select", "2D lattice", "xmax-ymin"]),
    ({"loads": [{"select": "xmax-xmin", "force": [0, -1.0, 0]}]}, ["select", "each axis at most once"]),
    ({"supports": [{"select": "xmin", "fix": "zx"}]}, ["supports[0].fix", "xyz"]),
    ({"supports": [{"select": "xmin", "fix": "y", "displacement": [0, 0, 1.0]}]}, ["displacement", "z component"]),
    ({"material": {"tz": 2.0}}, ["material.tz", "nelz"]),
])
def test_3d_case_refusals_name_the_key(edit, words):
    with pytest.raises(CaseError) as err:
        case_from_dict(cantilever3d_dict(**edit))
    for word in words:
        assert word in str(err.value), str(err.value)


@pytest.mark.parametrize("edit,words", [
    ({"geometry": {"nelz": 3}}, ["geometry: nelz = 3", "fcc"]),
    ({"supports": [{"select": "bottom-left", "fix": "xyz"}, {"select": "bottom-right", "fix": "y"}]},
     ["supports[0].fix", "no z component"]),
    ({"loads": [{"select": "top-middle", "force": [0, -1.0, 0]}]}, ["loads[0].force", "[Fx, Fy]"]),
    ({"loads": [{"sphere": [1, 1, 1, 1], "force": [0, -1.0]}]}, ["loads[0].sphere", "circle"]),
    ({"loads": [{"select": "xmid-zmax", "force": [0, -1.0]}]}, ["loads[0].select", "names z"]),
])
def test_2d_cases_refuse_3d_keys(edit, words):
    with pytest.raises(CaseError) as err:
        case_from_dict(beam_dict(**edit))
    for word in words:
        assert word in str(err.value), str(err.value)


def test_faces_work_in_2d_too():
    case = case_from_dict(beam_dict(9, 5, supports=[{"select": "xmin", "fix": "xy"}],
                                    loads=[{"select": "xmax-ymid", "force": [0, -1.0]}]))
    m = resolve_model(case)
    x = m.lattice.positions
    held = np.flatnonzero(m.fixed.all(axis=1))
    np.testing.assert_array_equal(held, np.flatnonzero(x[:, 0] <= 1.0 + 1e-9))
    loaded = np.flatnonzero(m.force[:, 1] != 0)
    assert len(loaded) == 1 and x[loaded[0], 0] >= x[:, 0].max() - 0.5 - 1e-9


def test_rigid_body_modes_in_3d():
    lat = fcc_lattice(5, 4, 3)
    fixed = np.zeros((lat.n_particles, 3), dtype=bool)
    assert len(rigid_modes_free(lat, fixed)) == 6
    fixed[0] = True  # one particle held in x, y, z: the three rotations remain
    assert rigid_modes_free(lat, fixed) == ["rotation about x", "rotation about y", "rotation about z"]
    fixed[lat.positions[:, 0] < 0.6] = True  # a clamped face: nothing remains
    assert rigid_modes_free(lat, fixed) == []
    with pytest.raises(CaseError, match="rotation about"):
        resolve_model(case_from_dict(cantilever3d_dict(supports=[{"select": "xmin-ymin-zmin", "fix": "xyz"}])))


# --- material: the FCC network's elastic constants ------------------------------------------------

E_IN_PLANE = np.sqrt(2.0)           # E_x = E_y, in k0 / D
E_NORMAL = 6 * np.sqrt(2.0) / 5     # E_z (the [111] stacking direction)
POISSON = {("x", "y"): 1 / 3, ("x", "z"): 1 / 6, ("y", "x"): 1 / 3, ("y", "z"): 1 / 6, ("z", "x"): 1 / 5,
           ("z", "y"): 1 / 5}


def fcc_stiffness(k0: float, D: float) -> np.ndarray:
    """The FCC network's stiffness in the lattice frame (docs/guides/three-dimensions.md, *Material*), Voigt order
    [xx, yy, zz, yz, xz, xy] with engineering shears, GPa for k0 in kN/mm and D in mm: trigonal,
    c = k0 / (sqrt(2) D) times C11 = C22 = 5/2, C33 = 8/3, C12 = 5/6, C13 = C23 = 2/3, C44 = C55 = 2/3,
    C66 = 5/6, and C14 = -C24 = C56 = sqrt(2)/6."""
    c = k0 / (np.sqrt(2) * D)
    C = np.zeros((6, 6))
    C[0, 0] = C[1, 1] = 5 / 2
    C[2, 2] = 8 / 3
    C[0, 1] = 5 / 6
    C[0, 2] = C[1, 2] = 2 / 3
    C[3, 3] = C[4, 4] = 2 / 3
    C[5, 5] = 5 / 6
    C[0, 3], C[1, 3], C[4, 5] = np.sqrt(2) / 6, -np.sqrt(2) / 6, np.sqrt(2) / 6
    return c * (C + np.triu(C, 1).T)


def test_fcc_compliance_gives_the_documented_moduli_and_poisson_ratios():
    S = np.linalg.inv(fcc_stiffness(1.0, 1.0))
    for a, axis in enumerate("xyz"):
        assert 1 / S[a, a] == pytest.approx(E_NORMAL if axis == "z" else E_IN_PLANE, rel=1e-12)
        for b, other in enumerate("xyz"):
            if b != a:
                assert -S[a, b] / S[a, a] == pytest.approx(POISSON[(axis, other)], rel=1e-12)


@pytest.mark.parametrize("axis", ["x", "y", "z"])
@pytest.mark.parametrize("engine", ["linear", "lammps"])
def test_uniaxial_patch_test_gives_the_derived_modulus_and_poisson_ratios(axis, engine):
    """A block whose boundary particles follow the affine field of uniaxial stress along
    ``axis`` predicted by E and nu (docs/guides/three-dimensions.md, *Material*): the interior follows the same
    field and its virial stress is uniaxial, sigma = E eps, every other component zero. A wrong
    E or nu leaves a lateral stress of order (nu error) E eps, far above the tolerance."""
    k0, D = 3.0, 1.3
    case = case_from_dict(cantilever3d_dict(7, 7, 7, material={"k0": k0}, geometry={"D": D}))
    model = resolve_model(case)
    lat = model.lattice
    a = "xyz".index(axis)
    E = (E_NORMAL if axis == "z" else E_IN_PLANE) * k0 / D
    strain = 1e-6
    sigma = np.zeros(6)
    sigma[a] = E * strain
    e = np.linalg.solve(fcc_stiffness(k0, D), sigma)  # [xx, yy, zz, 2yz, 2xz, 2xy]
    assert e[a] == pytest.approx(strain, rel=1e-12)
    for b, c in enumerate("xyz"):
        if c != axis:
            assert e[b] == pytest.approx(-POISSON[(axis, c)] * strain, rel=1e-12)
    eps = np.array([[e[0], e[5] / 2, e[4] / 2], [e[5] / 2, e[1], e[3] / 2], [e[4] / 2, e[3] / 2, e[2]]])
    x0 = lat.positions
    centre = x0.mean(axis=0)
    affine = (x0 - centre) @ eps.T
    degree = np.bincount(lat.bonds.ravel(), minlength=lat.n_particles)
    boundary = degree < 12
    fixed = np.repeat(boundary[:, None], 3, axis=1)
    model = dataclasses.replace(model, fixed=fixed, force=np.zeros_like(x0), prescribed=np.where(fixed, affine, 0.0),
                                support_index=np.where(fixed, 0, -1), reaction_scale=k0 * strain * D)
    k = np.full(lat.n_bonds, k0)
    if engine == "linear":
        solver = LinearEngine(model)
    else:
        solver = LammpsEngine(model, min_style="cg", ftol=1e-7)  # |f| <= 4e-13 kN: near round-off of x ~ 5 mm
    try:
        eq = solver.solve(k)
        u = eq.positions - x0
        np.testing.assert_allclose(u[~boundary], affine[~boundary], rtol=0, atol=1e-5 * strain * D)
        s = equilibrium_stress_volume(model, k, eq)[~boundary] / (D**3 / np.sqrt(2))  # [xx, yy, zz, xy, xz, yz], GPa
        expected = np.zeros(6)
        expected[a] = E * strain
        np.testing.assert_allclose(s, np.broadcast_to(expected, s.shape), rtol=0, atol=1e-5 * E * strain)
    finally:
        if engine == "lammps":
            solver.close()


def test_2d_network_modulus_is_two_over_root_three_k0_over_tz():
    """The hex network's exact plane-stress modulus and Poisson ratio (E = 2 k0 / (sqrt(3) tz),
    nu = 1/3), beside Eq. 21's estimate k0 / tz, by the same affine patch test."""
    lat = hexagonal_lattice(9, 9)
    x0 = lat.positions
    eps = np.array([1e-6, -1e-6 / 3])
    case = case_from_dict(beam_dict(9, 9))
    model = resolve_model(case, lat)
    boundary = np.bincount(lat.bonds.ravel(), minlength=lat.n_particles) < 6
    fixed = np.repeat(boundary[:, None], 2, axis=1)
    affine = (x0 - x0.mean(axis=0)) * eps
    model = dataclasses.replace(model, fixed=fixed, force=np.zeros_like(x0), prescribed=np.where(fixed, affine, 0.0),
                                support_index=np.where(fixed, 0, -1), reaction_scale=1e-4)
    k = np.full(lat.n_bonds, 100.0)
    eq = LinearEngine(model).solve(k)
    s = equilibrium_stress_volume(model, k, eq)[~boundary] / (np.sqrt(3) / 2)  # area per disk, tz = 1
    np.testing.assert_allclose(s[:, 0], 2 / np.sqrt(3) * 100.0 * 1e-6, rtol=1e-6)
    np.testing.assert_allclose(s[:, 1:], 0.0, atol=1e-6 * 100.0 * 1e-6)


# --- engines, laws and sensitivities in 3D --------------------------------------------------------

def _c(model, engine, chi):
    k = model.bond_stiffness(chi)
    eq = engine.solve(k)
    energy = model.bond_energy(k, eq.elongation)
    return complementary_energy(model.force, eq.positions - model.lattice.positions, energy), energy, eq


def test_3d_engines_agree_and_linear_is_the_small_load_limit(rng):
    small = resolve_model(cantilever3d_case(8, 4, 3, force=-1e-4))
    chi = rng.uniform(0.3, 1.0, small.lattice.n_particles)
    c_lin, _, _ = _c(small, LinearEngine(small), chi)
    c_small, _, _ = _c(small, NewtonEngine(small), chi)
    assert c_small == pytest.approx(c_lin, rel=1e-3)  # small load: geometric nonlinearity ~ 1e-4
    model = resolve_model(cantilever3d_case(8, 4, 3, force=-1.0))
    c_newton, _, eq_n = _c(model, NewtonEngine(model), chi)
    assert c_newton / c_small == pytest.approx(1e8, rel=0.05)  # c ~ F^2 ...
    assert abs(c_newton / c_small / 1e8 - 1) > 1e-4  # ... but no longer exactly: geometric nonlinearity
    with LammpsEngine(model, ftol=1e-9) as engine:
        c_lmp, _, eq_l = _c(model, engine, chi)
    assert c_lmp == pytest.approx(c_newton, rel=1e-8)
    np.testing.assert_allclose(eq_l.positions, eq_n.positions, atol=1e-8)
    assert np.ptp(eq_n.positions[:, 2] - model.lattice.positions[:, 2]) > 0  # z moves: a real 3D solve


@pytest.mark.parametrize("law,a", [("harmonic", None), ("tanh", 20.0), ("sinh", 20.0), ("morse", 5.0),
                                   ("exp-tension-soft", 20.0), ("exp-compression-soft", 20.0)])
@pytest.mark.versions
def test_every_law_in_3d_lammps_equals_newton(law, a, rng):
    material = {"law": law} if a is None else {"law": law, "a": a}
    model = resolve_model(cantilever3d_case(7, 4, 3, force=-1.0, material=material))
    chi = rng.uniform(0.4, 1.0, model.lattice.n_particles)
    c_newton, _, eq_n = _c(model, NewtonEngine(model, load_steps=5), chi)
    with LammpsEngine(model, ftol=1e-9, load_steps=5) as engine:
        c_lmp, _, eq_l = _c(model, engine, chi)
    assert c_lmp == pytest.approx(c_newton, rel=1e-7)
    np.testing.assert_allclose(eq_l.positions, eq_n.positions, atol=1e-8)


@pytest.mark.parametrize("law,a,force", [("harmonic", None, -3.0), ("tanh", 20.0, -1.0)])
def test_3d_sensitivity_matches_finite_difference(law, a, force, rng):
    material = {"law": law} if a is None else {"law": law, "a": a}
    model = resolve_model(cantilever3d_case(5, 3, 3, force=force, material=material))
    engine = NewtonEngine(model, warm_start=False, load_steps=1 if a is None else 5)
    chi = rng.uniform(0.3, 1.0, model.lattice.n_particles)
    c, energy, eq = _c(model, engine, chi)
    u = eq.positions - model.lattice.positions
    assert np.abs(u).max() > 0.01  # geometrically nonlinear: displacements of 1 % of D or more
    dc = sensitivity(chi, model.lattice.bonds, energy, model.p)
    h = 1e-4
    for i in rng.choice(len(chi), 10, replace=False):
        e = np.zeros_like(chi)
        e[i] = h
        fd = (_c(model, engine, chi + e)[0] - _c(model, engine, chi - e)[0]) / (2 * h)
        assert dc[i] == pytest.approx(fd, rel=1e-6, abs=1e-9 * np.abs(dc).max())


def test_3d_filter_matches_the_definition(rng):
    lat = fcc_lattice(6, 5, 4)
    rmin = 2.1
    filt = SensitivityFilter(lat, rmin)
    chi = rng.uniform(0.1, 1.0, lat.n_particles)
    dc = rng.normal(size=lat.n_particles)
    out = filt(chi, dc)
    x = lat.positions
    for i in rng.choice(lat.n_particles, 12, replace=False):
        w = np.maximum(0.0, 1 - np.linalg.norm(x - x[i], axis=1) / rmin)
        assert out[i] == pytest.approx(np.sum(w * chi * dc) / (chi[i] * w.sum()), rel=1e-12)
    assert filt.weights.getnnz(axis=1).max() > 19  # neighbours in three dimensions, not two


def test_3d_stress_lammps_equals_eq17_and_tributary_volume():
    model = resolve_model(cantilever3d_case(7, 4, 3, force=-1.0))
    k = model.bond_stiffness(np.full(model.lattice.n_particles, 0.7))
    with LammpsEngine(model, ftol=1e-10, min_style="cg") as engine:
        eq = engine.solve(k)
        s_lmp = engine.lammps_stress_volume()
    s_ours = equilibrium_stress_volume(model, k, eq)
    assert s_lmp.shape == (model.lattice.n_particles, 6)
    np.testing.assert_allclose(s_lmp, s_ours, atol=1e-9 * np.abs(s_ours).max())
    assert tributary_volume(model.lattice) == pytest.approx(model.lattice.measure / model.lattice.n_particles)


# --- the loop in 3D ---------------------------------------------------------------------------------

def test_slab_one_layer_thick_reproduces_the_2d_beam(tmp_path):
    """A single FCC layer with z held everywhere is the 2D lattice in 3D: the same design
    sequence, c and final design as the 2D run, through the whole 3D path (lattice, selectors,
    LAMMPS without enforce2d, 3D dumps)."""
    from deto_lammps.optim.run import optimize

    common = {"optimizer": {"max_iterations": 40}, "output": {"pictures": False, "dump_every": 0}}
    two = case_from_dict(beam_dict(12, 5, **common, solver={"ftol": 1e-7}))
    three = case_from_dict({
        **beam_dict(12, 5, **common, solver={"ftol": 1e-7}),
        "geometry": {"lattice": "fcc", "nelx": 12, "nely": 5, "nelz": 1},
        "supports": [{"select": "xmin-ymin", "fix": "xyz"}, {"select": "xmax-ymin", "fix": "yz"},
                     {"box": [-1, 100, -1, 100, -1, 100], "fix": "z"}],
        "loads": [{"select": "xmid-ymax", "force": [0.0, -1.0, 0.0]}],
    })
    r2 = optimize(two, out=tmp_path / "two")
    r3 = optimize(three, out=tmp_path / "three")
    assert r3.model.lattice.dim == 3 and r3.model.force.shape[1] == 3
    np.testing.assert_array_equal(r3.model.fixed[:, :2], r2.model.fixed)
    np.testing.assert_array_equal(r3.model.force[:, :2], r2.model.force)
    assert r3.iterations == r2.iterations
    assert r3.c == pytest.approx(r2.c, rel=1e-9)
    np.testing.assert_allclose(r3.chi, r2.chi, atol=1e-9)
    assert r3.c_01 == pytest.approx(r2.c_01, rel=1e-9)


@pytest.mark.slow
def test_3d_run_writes_3d_dumps_pictures_and_resumes_bit_for_bit(tmp_path):
    from deto_lammps.io.dumps import read_dump
    from deto_lammps.optim.run import optimize

    data = cantilever3d_dict(10, 4, 3, optimizer={"max_iterations": 12, "damping": 0.3},
                             output={"dump_every": 5, "checkpoint_every": 4, "stress": True})
    full = optimize(case_from_dict(data), out=tmp_path / "full")
    step, cols = read_dump(tmp_path / "full" / "final.dump")
    for name in ("x", "y", "z", "chi", "ux", "uy", "uz", "s_zz", "s_yz", "s_vm"):
        assert name in cols
    np.testing.assert_allclose(np.column_stack([cols["x"], cols["y"], cols["z"]]), full.positions, atol=1e-8)
    assert np.abs(cols["uz"]).max() > 0
    for png in ("design.png", "convergence.png", "design_01.png", "stress.png"):
        assert (tmp_path / "full" / png).stat().st_size > 10_000
    summary = json.loads((tmp_path / "full" / "summary.json").read_text())
    assert set(summary["reactions"][0]) == {"support", "load_case", "fx", "fy", "fz"}
    # the reaction of the clamped face balances the load
    assert summary["reactions"][0]["fy"] == pytest.approx(1.0, rel=1e-3)
    data["optimizer"]["max_iterations"] = 8
    part = optimize(case_from_dict(data), out=tmp_path / "part")
    assert part.iterations == 8
    data["optimizer"]["max_iterations"] = 12
    resumed = optimize(case_from_dict(data), out=tmp_path / "part", resume=True)
    np.testing.assert_array_equal(resumed.chi, full.chi)
    assert resumed.c == full.c


def test_3d_data_file_reads_in_ase_and_mdanalysis(tmp_path):
    import MDAnalysis as mda
    from ase.io import read

    from deto_lammps.io.lammps_data import write_data

    model = resolve_model(cantilever3d_case(6, 4, 3))
    write_data(tmp_path / "m.data", model)
    u = mda.Universe(str(tmp_path / "m.data"), format="DATA", atom_style="id resid type x y z")
    np.testing.assert_allclose(u.atoms.positions, model.lattice.positions, atol=1e-4)
    assert len(u.bonds) == model.lattice.n_bonds
    atoms = read(tmp_path / "m.data", format="lammps-data", atom_style="bond", units="metal")
    np.testing.assert_allclose(atoms.positions, model.lattice.positions, atol=1e-9)


def test_3d_displacement_control_reactions_and_curve(rng):
    """The tip line of a 3D cantilever pushed down: LAMMPS and Newton give the same support
    reactions, which balance (sum over supports = 0 with no dead load), and the curve's initial
    slope is the linear engine's stiffness."""
    from deto_lammps.apps.curves import initial_stiffness, trace
    from deto_lammps.mechanics.reactions import support_reactions

    data = cantilever3d_dict(9, 4, 3, supports=[{"select": "xmin", "fix": "xyz"},
                                                {"select": "xmax-ymin", "fix": "y", "displacement": [0, -0.02, 0]}])
    data.pop("loads")
    model = resolve_model(case_from_dict(data))
    assert model.displacement_controlled and model.force.shape == (model.lattice.n_particles, 3)
    chi = rng.uniform(0.4, 1.0, model.lattice.n_particles)
    k = model.bond_stiffness(chi)
    eq_n = NewtonEngine(model).solve(k)
    with LammpsEngine(model, ftol=1e-8) as engine:
        eq_l = engine.solve(k)
    r_n, r_l = support_reactions(model, k, eq_n), support_reactions(model, k, eq_l)
    np.testing.assert_allclose(r_l, r_n, atol=1e-6 * np.abs(r_n).max())
    np.testing.assert_allclose(r_n.sum(axis=0), 0.0, atol=1e-8 * np.abs(r_n).max())
    assert r_n[1, 1] < 0  # the support pushes the tip line down against the structure's resistance
    curve = trace(NewtonEngine(model), model, chi, to=1.0, steps=4)
    first, second = curve.rows[0], curve.rows[1]
    slope = (second["reaction"] - first["reaction"]) / (second["displacement"] - first["displacement"])
    assert slope == pytest.approx(initial_stiffness(model, k), rel=2e-2)
    assert curve.initial_stiffness == pytest.approx(initial_stiffness(model, k), rel=1e-12)


def test_a_large_strain_is_reported_as_measured_not_as_off_the_path():
    """The 12 x 4 x 4 cantilever at f = 0.3 under 1 kN strains a solid bond past 50 %. Following
    the load from rest in 20 steps (Newton, an independent route) ends in the same state, so the
    state is on the loading path: the message says what was measured and what limit it passed,
    and claims nothing about the path, which one solve does not follow."""
    case = cantilever3d_case(12, 4, 4, force=-1.0, optimizer={"f": 0.3, "max_iterations": 1},
                             output={"pictures": False})
    result = optimize(case)
    assert result.status == "failed"
    strain = re.search(r"a solid bond \(atoms (\d+)-(\d+)\) is strained (\d+) %, past the 50 %", result.error)
    assert strain and "its loading path was not followed" in result.error, result.error
    assert "not on the loading path" not in result.error
    problem = build_problem(case)
    model = problem.model
    k = model.bond_stiffness(problem.initial_chi())
    with NewtonEngine(model) as newton:
        x = model.lattice.positions
        for s in np.linspace(0.05, 1.0, 20):
            eq = newton.equilibrium_from(x, k, float(s))
            x = eq.positions
    worst = int(np.argmax(np.abs(eq.elongation)))
    assert tuple(model.lattice.bonds[worst] + 1) == (int(strain[1]), int(strain[2]))
    assert 100 * abs(eq.elongation[worst]) / model.lattice.diameter == pytest.approx(int(strain[3]), abs=0.5)


@pytest.mark.parametrize("case", [cantilever3d_case(6, 4, 3), case_from_dict(beam_dict(12, 6))], ids=["fcc", "hex"])
def test_lammps_keeps_only_the_bonds_own_neighbours(case, tmp_path):
    """No pair style, so no 1-3 and 1-4 neighbour lists (special_bonds weights 1.0 there): LAMMPS
    reports at most the 12 (FCC) or 6 (hex) bonded neighbours per atom, where it had built 137 and
    36. The equilibrium is the Newton engine's all the same."""
    model = resolve_model(case)
    k = model.bond_stiffness(np.full(model.lattice.n_particles, 0.8))
    with LammpsEngine(model, log=tmp_path / "lammps.log") as engine:
        eq = engine.solve(k)
    special = [float(v) for v in re.findall(r"Ave special neighs/atom = (\S+)", (tmp_path / "lammps.log").read_text())]
    assert special and max(special) <= (12 if model.lattice.dim == 3 else 6)
    exact = NewtonEngine(model).solve(k)
    assert np.abs(eq.positions - exact.positions).max() < 1e-3 * np.abs(exact.positions - model.lattice.positions).max()
