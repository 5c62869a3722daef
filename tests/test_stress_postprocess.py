"""Stress (Eq. 17-19) against a closed form and against LAMMPS; 0-1 design; pictures."""

import json
import struct

import numpy as np
import pytest
from conftest import beam_case

from deto_lammps.mechanics.lattice import hexagonal_lattice
from deto_lammps.mechanics.stress import hydrostatic, stress_volume, von_mises
from deto_lammps.optim.run import optimize
from deto_lammps.io.dumps import read_dump
from deto_lammps.optim.projection import project
from deto_lammps.optim.zero_one import fraction_differing, projected_threshold, zero_one_design
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers.lammps.engine import LammpsEngine


def affine(lattice, strain):
    return lattice.positions + lattice.positions @ np.asarray(strain).T


@pytest.mark.parametrize("strain", [[[1e-6, 0], [0, 0]], [[0, 0], [0, -2e-6]], [[0, 1e-6], [1e-6, 0]]])
def test_uniform_strain_patch_closed_form(strain):
    """Interior particle of a triangular spring network under uniform strain eps: the six
    bonds give S = 1/2 k r0^2 sum_6 (e.eps.e) e(x)e = 3/8 k r0^2 (tr(eps) I + 2 eps)."""
    lat = hexagonal_lattice(9, 7, diameter=1.3)
    k = 70.0
    x = affine(lat, strain)
    elong = np.hypot(*(x[lat.bonds[:, 1]] - x[lat.bonds[:, 0]]).T) - lat.diameter
    s = stress_volume(x, lat.bonds, k * elong)
    eps = np.asarray(strain, dtype=float)
    expected = 3 / 8 * k * lat.diameter**2 * (np.trace(eps) * np.eye(2) + 2 * eps)
    interior = np.bincount(lat.bonds.ravel(), minlength=lat.n_particles) == 6
    assert interior.sum() > 10
    scale = np.abs(expected).max()
    np.testing.assert_allclose(s[interior, 0], expected[0, 0], rtol=0, atol=1e-5 * scale)
    np.testing.assert_allclose(s[interior, 1], expected[1, 1], rtol=0, atol=1e-5 * scale)
    np.testing.assert_allclose(s[interior, 2], expected[0, 1], rtol=0, atol=1e-5 * scale)


def test_stress_invariants():
    s = np.array([[2.0, -1.0, 0.5]])
    assert hydrostatic(s)[0] == pytest.approx(1 / 3)
    assert von_mises(s)[0] == pytest.approx(np.sqrt(4 + 2 + 1 + 0.75))
    # uniaxial tension: von Mises equals the axial stress
    assert von_mises(np.array([[3.0, 0.0, 0.0]]))[0] == pytest.approx(3.0)


def test_lammps_stress_matches_numpy_eq17(rng):
    model = resolve_model(beam_case(10, 5, force=-1.0))
    chi = rng.uniform(0.3, 1, model.lattice.n_particles)
    k = model.bond_stiffness(chi)
    with LammpsEngine(model, ftol=1e-8) as engine:
        eq = engine.solve(k)
        s_lammps = engine.lammps_stress_volume()
        # a second equilibrium: the compute must follow the new state, not return the old one
        eq2 = engine.solve(2 * k)
        s_lammps2 = engine.lammps_stress_volume()
    s = stress_volume(eq.positions, model.lattice.bonds, k * eq.elongation)
    np.testing.assert_allclose(s_lammps, s, rtol=0, atol=1e-12 * np.abs(s).max())
    s2 = stress_volume(eq2.positions, model.lattice.bonds, 2 * k * eq2.elongation)
    np.testing.assert_allclose(s_lammps2, s2, rtol=0, atol=1e-12 * np.abs(s2).max())
    # the bottom deck of a beam loaded from above is in tension, the top in compression
    x = model.lattice.positions
    mid = np.abs(x[:, 0] - x[:, 0].mean()) < 2
    assert s[mid & (x[:, 1] == x[:, 1].min()), 0].mean() > 0
    assert s[mid & (x[:, 1] == x[:, 1].max()), 0].mean() < 0


def test_lammps_stress_on_an_affine_patch():
    """LAMMPS' compute stress/atom on a uniformly strained patch gives the closed form."""
    case = beam_case(9, 7)
    model = resolve_model(case)
    lat = model.lattice
    with LammpsEngine(model, coefficients="text") as engine:
        engine.session.command(
            "\n".join(f"bond_coeff {b + 1} {0.5 * 70.0} {lat.diameter}" for b in range(lat.n_bonds))
        )
        engine.session.place(affine(lat, [[1e-6, 0], [0, 0]]))
        s = engine.lammps_stress_volume()
    interior = np.bincount(lat.bonds.ravel(), minlength=lat.n_particles) == 6
    expected = 3 / 8 * 70.0 * np.array([3e-6, 1e-6, 0.0])
    np.testing.assert_allclose(s[interior], np.broadcast_to(expected, (interior.sum(), 3)), atol=1e-5 * expected[0])


def test_zero_one_design_keeps_the_solid_count(rng):
    chi = rng.uniform(0, 1, 1001)
    for f in (0.05, 0.5, 0.6, 0.95):
        binary = zero_one_design(chi, f, 1e-3)
        assert np.sum(binary == 1.0) == round(f * 1001)
        assert set(np.unique(binary)) <= {1e-3, 1.0}
        # solid particles are exactly the ones with the largest chi
        assert chi[binary == 1.0].min() >= chi[binary != 1.0].max()
    assert fraction_differing(chi, chi) == 0.0
    assert fraction_differing(np.array([0.9, 0.1]), np.array([0.1, 0.1])) == 0.5


@pytest.mark.parametrize("eta", [0.5, 0.3, 0.7])
def test_a_projected_design_is_thresholded_where_its_filtered_chi_is_eta(rng, eta):
    """chi >= projected_threshold is chi~ >= eta, at any beta (the projection is monotone)."""
    filtered = rng.uniform(0, 1, 2001)
    for beta in (1.0, 8.0, 256.0):
        chi = project(filtered, beta, eta, 1e-3)
        assert np.array_equal(chi >= projected_threshold(beta, eta, 1e-3), filtered >= eta)
    assert projected_threshold(8.0, 0.5, 1e-3) == pytest.approx(1e-3 + (1 - 1e-3) / 2, rel=1e-14)


def test_a_projected_run_thresholds_its_design_rather_than_counting(tmp_path):
    """A projected run's 0-1 design keeps every particle the projection left at chi >= 1/2 and no
    other, whatever their number: a count of round(f N) would cut some of them here."""
    case = beam_case(16, 6, optimizer={"method": "mma", "filter": "density", "projection": True, "beta": 2.0,
                                       "beta_max": 2.0, "max_iterations": 12},
                     output={"dump_every": 0, "pictures": False}, solver={"engine": "newton"})
    optimize(case, out=tmp_path / "r")
    _, final = read_dump(tmp_path / "r" / "final.dump")
    _, zero_one = read_dump(tmp_path / "r" / "final_01.dump")
    threshold = projected_threshold(2.0, 0.5, case.optimizer.chi_min)
    assert np.array_equal(zero_one["chi"] == 1.0, final["chi"] >= threshold)
    assert np.sum(final["chi"] >= threshold) != round(0.6 * len(final["chi"]))  # where the two rules differ
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["volume_fraction_01"] == pytest.approx(np.mean(final["chi"] >= threshold))


def _png_size(path):
    with open(path, "rb") as fh:
        head = fh.read(24)
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


def test_run_with_stress_zero_one_and_pictures(tmp_path):
    case = beam_case(16, 6, optimizer={"max_iterations": 15}, output={"stress": True, "dump_every": 0})
    result = optimize(case, out=tmp_path / "r")
    out = tmp_path / "r"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["volume_fraction_01"] == pytest.approx(round(0.6 * result.model.lattice.n_particles)
                                                         / result.model.lattice.n_particles)
    # the 0-1 design was re-solved: its c is an independent evaluation, not the grey one
    assert summary["c_01"] is not None and summary["c_01"] != summary["c"]
    header = next(line for line in (out / "final.dump").read_text().splitlines() if line.startswith("ITEM: ATOMS"))
    assert header.split()[-5:] == ["s_xx", "s_yy", "s_xy", "s_hyd", "s_vm"]
    for name in ("design.png", "design_01.png", "convergence.png", "stress.png"):
        w, h = _png_size(out / name)
        assert 600 <= w <= 1600 and 300 <= h <= 2000, (name, w, h)
    assert not list((out / "dumps").glob("*.dump"))  # dump_every = 0: final only


def test_no_stress_columns_unless_asked(tmp_path):
    optimize(beam_case(12, 5, optimizer={"max_iterations": 2}, output={"pictures": False}), out=tmp_path / "r")
    header = next(line for line in (tmp_path / "r" / "final.dump").read_text().splitlines()
                  if line.startswith("ITEM: ATOMS"))
    assert header.split()[2:] == ["id", "type", "x", "y", "z", "chi", "ux", "uy"]
    assert not (tmp_path / "r" / "design.png").exists()
