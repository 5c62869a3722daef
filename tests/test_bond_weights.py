"""Bond stiffness from per-atom weights (solver.bond_coefficients = "weights"): one bond type,
bond_style deto forms k0 w_i w_j from w = chi^p in a fix property/atom, and the equilibria are
those of the per-bond memory route: bit for bit where the loop offers chi^p, to round-off where
the weights are read back from the stiffness (their products then differ from numpy's in the
last place)."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import beam_case

from deto_lammps.optim.loop import evaluate, figures_of
from deto_lammps.setup.case import case_from_dict
from deto_lammps.setup.problem import build_problem, resolve_model
from deto_lammps.solvers.engine import EquilibriumError
from deto_lammps.solvers.lammps.engine import LammpsEngine
from deto_lammps.solvers.lammps.weights import BondWeights

MPIEXEC = Path(sys.executable).parent / "mpiexec"
LAWS = {"harmonic": {}, "sinh": {"law": "sinh", "a": 40.0}}


def designs(model, rng, count=3):
    """Random designs with particles at chi_min and at 1 (void and solid bounds) among them."""
    n, chi_min = model.lattice.n_particles, 1e-3
    # void particles scattered away from the loads and supports, each among solid neighbours
    away = np.flatnonzero(~(model.fixed.any(axis=1) | (model.force != 0).any(axis=1)))
    out = []
    for _ in range(count):
        chi = rng.uniform(0.3, 1.0, n)
        chi[rng.choice(n, n // 5, replace=False)] = 1.0
        chi[rng.choice(away, n // 20, replace=False)] = chi_min
        out.append(chi)
    return out


def solve_all(model, chis, route, ftol=1e-11):
    with LammpsEngine(model, ftol=ftol, coefficients=route) as engine:
        assert engine.coefficients == route
        out = []
        for chi in chis:
            k = model.bond_stiffness(chi)
            eq, energy, c = figures_of(model, k, engine.solve(k))
            out.append((eq.positions, energy.sum(), c, engine.session.thermo("ebond")))
    return out


def assert_same_equilibria(a, b, bonds_in_lammps=True):
    """Positions, bond energy, c and LAMMPS' own ebond agree; ``bonds_in_lammps``: every bond is a
    LAMMPS bond (a half model's mirror bonds are fixes, outside ebond)."""
    for (xa, ea, ca, la), (xb, eb, cb, lb) in zip(a, b):
        assert np.abs(xa - xb).max() <= 1e-10 * np.abs(xb).max()
        assert ca == pytest.approx(cb, rel=1e-10)
        assert ea == pytest.approx(eb, rel=1e-10)
        assert la == pytest.approx(lb, rel=1e-10)  # LAMMPS' own bond energy on both routes
        if bonds_in_lammps:
            assert la == pytest.approx(ea, rel=1e-8)


@pytest.mark.parametrize("law", LAWS)
def test_weights_give_the_memory_routes_equilibria(rng, law):
    model = resolve_model(beam_case(10, 5, force=-0.3, material=LAWS[law]))
    chis = designs(model, rng)
    assert_same_equilibria(solve_all(model, chis, "weights"), solve_all(model, chis, "memory"))


@pytest.mark.parametrize("law", LAWS)
def test_weights_offered_by_the_loop_give_the_memory_routes_equilibria_bit_for_bit(rng, law):
    """The loop offers chi^p (``optim.loop.evaluate``): the plugin's products (k0 w_i) w_j are then
    numpy's own, so FIRE takes the same steps on both routes."""
    model = resolve_model(beam_case(10, 5, force=-0.3, material=LAWS[law]))
    chis = designs(model, rng, 2)
    runs = {}
    for route in ("weights", "memory"):
        with LammpsEngine(model, ftol=1e-11, coefficients=route) as engine:
            runs[route] = [evaluate(model, engine, chi) for chi in chis]
    for (eq_w, energy_w, c_w), (eq_m, energy_m, c_m) in zip(runs["weights"], runs["memory"]):
        np.testing.assert_array_equal(eq_w.positions, eq_m.positions)
        np.testing.assert_array_equal(energy_w, energy_m)
        assert c_w == c_m


def test_offered_weights_that_do_not_give_the_stiffness_are_read_back_from_it(rng):
    model = resolve_model(beam_case(12, 6))
    plan = BondWeights(model)
    chi = designs(model, rng, 1)[0]
    k = model.bond_stiffness(chi)
    offered = chi**model.p
    assert plan.of(k, offered) is offered
    stale = offered.copy()
    stale[5] *= 1.5
    np.testing.assert_allclose(plan.of(k, stale), offered, rtol=1e-15)
    np.testing.assert_allclose(plan.of(k, None), offered, rtol=1e-15)


def test_the_data_file_has_one_bond_type():
    model = resolve_model(beam_case(8, 4))
    with LammpsEngine(model, coefficients="weights") as engine:
        session = engine.session
        text = (session.workdir / "model.data").read_text()
        engine.solve(model.bond_stiffness(np.full(model.lattice.n_particles, 0.5)))
        session.command(f"write_data {session.workdir / 'held.data'}")
        held = (session.workdir / "held.data").read_text()
        assert "bond_style      deto harmonic 1.0 weights d_deto_w" in session.input
        assert "property/atom d_deto_w ghost yes" in session.input
    assert "\n1 bond types\n" in text
    assert "\n1 bond types\n" in held  # what LAMMPS holds
    assert f"Bond Coeffs # deto\n\n1 {model.k0:.17g} 1\n" in held  # K = k0, r0 = D
    rows = text.split("\nBonds\n\n")[1].split()
    assert len(rows) == 4 * model.lattice.n_bonds
    assert set(rows[1::4]) == {"1"}
    with LammpsEngine(model, coefficients="memory") as engine:  # the per-bond route keeps its types
        assert f"\n{model.lattice.n_bonds} bond types\n" in (engine.session.workdir / "model.data").read_text()


def test_the_weights_are_chi_to_the_p_and_their_products_the_stiffness(rng):
    model = resolve_model(beam_case(12, 6))
    plan = BondWeights(model)
    chi = designs(model, rng, 1)[0]
    k = model.bond_stiffness(chi)
    w = plan.weights(k)
    np.testing.assert_allclose(w, chi**model.p, rtol=1e-15)
    i, j = model.lattice.bonds.T
    np.testing.assert_allclose((model.k0 * w[i]) * w[j], k, rtol=4 * np.finfo(float).eps, atol=0)


def test_a_particle_in_no_triangle_gets_its_weight_from_a_neighbour(rng):
    """A domain cut can leave chains, trees and lone particles: a triangle 0-1-2 with a chain
    2-3-4 on it, a tree 5-6, 6-7 with no triangle at all, a particle 8 without bonds."""
    from deto_lammps.mechanics.lattice import Lattice
    from deto_lammps.mechanics.model import Model

    bonds = np.array([[0, 1], [0, 2], [1, 2], [2, 3], [3, 4], [5, 6], [6, 7]])
    lattice = Lattice(4, 2, 1.0, rng.uniform(0, 4, (9, 2)), bonds)
    model = Model(lattice, np.zeros((9, 2), dtype=bool), np.zeros((9, 2)), k0=2.5, p=3.0, mass=1.0)
    plan = BondWeights(model)
    assert [r[0].tolist() for r in plan._rounds] == [[5], [3, 6], [4, 7]]  # the tree's first, then by neighbours
    chi = rng.uniform(1e-3, 1.0, 9)
    k = model.bond_stiffness(chi)
    w = plan.weights(k)
    np.testing.assert_allclose(w[:5], chi[:5] ** 3, rtol=1e-14)
    assert w[8] == 1.0
    i, j = bonds.T
    np.testing.assert_allclose((model.k0 * w[i]) * w[j], k, rtol=1e-14, atol=0)


def test_a_stiffness_that_is_no_product_of_weights_is_refused(rng):
    model = resolve_model(beam_case(8, 4))
    plan = BondWeights(model)
    k = model.bond_stiffness(np.full(model.lattice.n_particles, 0.5))
    bent = k.copy()
    bent[7] *= 1.5
    with pytest.raises(EquilibriumError, match=r"k0 w_i w_j .* bond ID \d+ \(atom IDs \d+ and \d+\) .*use 'memory'"):
        plan.weights(bent)
    with pytest.raises(EquilibriumError, match="stiffness > 0"):
        plan.weights(np.where(np.arange(len(k)) == 3, 0.0, k))
    with LammpsEngine(model, coefficients="weights") as engine, pytest.raises(EquilibriumError, match="k0 w_i w_j"):
        engine.solve(bent)


def test_a_quarter_model_holds_its_in_plane_bonds_as_a_second_type(rng):
    """geometry.symmetry: bonds in a plane hold half of k0 w_i w_j (their own bond type, K = k0/2);
    the bonds across a plane stay per-atom mirror fixes."""
    case = case_from_dict({
        "geometry": {"nelx": 21, "nely": 9, "symmetry": ["x = mid", "y = mid"]},
        "supports": [{"select": "xmin", "fix": "xy"}, {"select": "xmax", "fix": "xy"}],
        "loads": [{"select": "top-middle", "force": [0.0, -1.0]}, {"select": "bottom-middle", "force": [0.0, 1.0]}],
    })
    model = build_problem(case).models[0]
    assert model.lattice.bond_weights is not None and len(model.lattice.mirrors.rows)
    plan = BondWeights(model)
    assert plan.shares.tolist() == [0.5, 1.0]
    chis = designs(model, rng, 2)
    assert_same_equilibria(solve_all(model, chis, "weights"), solve_all(model, chis, "memory"), bonds_in_lammps=False)


MPI_SCRIPT = """
import sys
import numpy as np
sys.path.insert(0, {tests!r})
from conftest import beam_case
from deto_lammps.optim.loop import evaluate, figures_of
from deto_lammps.runtime.comm import world
from deto_lammps.setup.problem import build_problem, resolve_model
from deto_lammps.solvers.lammps.engine import LammpsEngine

model = resolve_model(beam_case(12, 5, force=-0.3, material={material!r}))
chis = np.load({chis!r})
with LammpsEngine(model, ftol=1e-11, coefficients="weights") as engine:
    out = []
    for chi in chis:
        k = model.bond_stiffness(chi)
        eq, energy, c = figures_of(model, k, engine.solve(k))
        out.append((eq.positions, energy.sum(), c, engine.session.thermo("ebond")))
    grid = world().Get_size()
if world().Get_rank() == 0:
    np.savez({result!r}, x=np.array([o[0] for o in out]), e=[o[1] for o in out], c=[o[2] for o in out],
             ebond=[o[3] for o in out], ranks=grid)
"""


@pytest.mark.slow
@pytest.mark.skipif(not MPIEXEC.exists(), reason="the lammps[mpi] wheel's mpiexec is not in this environment")
@pytest.mark.parametrize("law", LAWS)
def test_two_ranks_on_weights_match_one_rank_on_memory(tmp_path, rng, law):
    """Bonds whose other end another rank owns read its weight from the ghost atoms."""
    model = resolve_model(beam_case(12, 5, force=-0.3, material=LAWS[law]))
    chis = np.array(designs(model, rng, 2))
    np.save(tmp_path / "chis.npy", chis)
    script = tmp_path / "weights_mpi.py"
    script.write_text(MPI_SCRIPT.format(tests=str(Path(__file__).parent), material=LAWS[law],
                                        chis=str(tmp_path / "chis.npy"), result=str(tmp_path / "mpi.npz")))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([str(MPIEXEC), "-n", "2", sys.executable, str(script)], capture_output=True, text=True,
                          env=env, timeout=600, cwd=tmp_path)
    # mpiexec reports a rank's bad end on its stdout: both streams, so that a failure says what it was
    assert done.returncode == 0, (done.returncode, done.stdout[-3000:], done.stderr[-3000:])
    mpi = np.load(tmp_path / "mpi.npz")
    assert int(mpi["ranks"]) == 2
    serial = solve_all(model, chis, "memory")
    assert_same_equilibria([(mpi["x"][n], mpi["e"][n], mpi["c"][n], mpi["ebond"][n]) for n in range(len(chis))],
                           serial)


def test_a_changed_plugin_source_is_built_afresh_into_a_clean_cache(tmp_path, monkeypatch, rng):
    """The cache is keyed by the source's bytes (with the compile line and the library): a changed
    bond_deto.cpp builds into its own folder of an empty cache, and that build runs the weights."""
    from deto_lammps.solvers.lammps import plugin

    source = tmp_path / "bond_deto.cpp"
    source.write_text(plugin.SOURCE.read_text() + "\n// a changed source\n")
    cache = tmp_path / "cache"
    cache.mkdir(mode=0o700)
    os.chmod(tmp_path, 0o700)
    monkeypatch.setenv("DETO_LAMMPS_CACHE", str(cache))
    monkeypatch.delenv("DETO_LAMMPS_PLUGIN", raising=False)
    before = plugin.resolve_plugin()  # the shipped source, built into the empty cache
    monkeypatch.setattr(plugin, "SOURCE", source)
    built = plugin.resolve_plugin()
    assert built != before and built.parent.parent == before.parent.parent == cache
    model = resolve_model(beam_case(8, 4, force=-0.3))
    chi = designs(model, rng, 1)
    assert_same_equilibria(solve_all(model, chi, "weights"), solve_all(model, chi, "memory"))
    assert built in plugin._loaded  # the run registered the fresh build
