"""Numerical stability at the extremes: every cell converges or stops with a clear message."""

import re
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import beam_case

from deto_lammps.mechanics.lattice import signed_measures
from deto_lammps.optim.loop import inverted_solid_triangles
from deto_lammps.optim.run import optimize
from deto_lammps.optim.zero_one import fraction_differing
from deto_lammps.setup.case import case_from_dict, load_case
from deto_lammps.setup.problem import resolve_model
from deto_lammps.solvers.exact import NewtonEngine
from deto_lammps.solvers.lammps.engine import LammpsEngine

ROOT = Path(__file__).resolve().parents[1]
MATRIX = tomllib.loads((ROOT / "benchmarks" / "extremes_matrix.toml").read_text())["cells"]
CLEAR_ERRORS = re.compile(
    r"LAMMPS \w+ stopped after .* raise solver\.|c = .* < 0, the equilibrium found lies above|"
    r"turns \d+ solid triangle\(s\) inside out|Newton stalled|is strained \d+ %, past the 50 %|Newton (did not reach|found no|line search)|lost atoms|non-finite"
)
SMALL = ["geometry.nelx=16", "geometry.nely=6", "optimizer.max_iterations=40", "output.progress=false"]


def check_cell(result):
    """Converged-or-running cleanly (finite c > 0, f, bounds) or a specific error message."""
    case = result.case
    for row in result.history:
        assert all(np.isfinite(v) for v in row.values() if isinstance(v, float)), row
    if result.error is None:
        assert np.isfinite(result.c) and result.c > 0
        assert result.chi.mean() == pytest.approx(case.optimizer.f, abs=1e-9)
        assert result.chi.min() >= case.optimizer.chi_min * (1 - 1e-12) and result.chi.max() <= 1.0
    else:
        assert CLEAR_ERRORS.search(result.error), result.error


SLOW_CELLS = ("rmin 10 D (a third of the domain)", "f 0.05")  # the longest cells: .ci/run runs them after pytest


@pytest.mark.parametrize("cell", [pytest.param(c, marks=pytest.mark.slow) if c in SLOW_CELLS else c
                                  for c in MATRIX if "beyond the domain" not in c])
def test_extreme_cell(cell):
    overrides = SMALL if cell != "lattice 3 x 2" else SMALL[2:]
    result = optimize(load_case(ROOT / "cases" / "quick.toml", overrides + MATRIX[cell]))
    check_cell(result)


def test_filter_wider_than_the_domain_is_refused():
    from deto_lammps.setup.case import CaseError

    with pytest.raises(CaseError, match="optimizer.rmin = 100 mm reaches across the whole domain"):
        resolve_model(load_case(ROOT / "cases" / "quick.toml", SMALL + MATRIX["rmin 100 D (beyond the domain)"]))


def test_consistent_rescaling_of_units_leaves_the_design_unchanged():
    tight = SMALL + ["solver.ftol=1e-6"]  # both runs well inside the tolerance the comparison needs
    base = optimize(load_case(ROOT / "cases" / "quick.toml", tight))
    scaled = optimize(load_case(ROOT / "cases" / "quick.toml",
                                tight + MATRIX["units rescaled (D x1e3, F x1e4, k0 x10, m x1e6)"]))
    assert scaled.c == pytest.approx(1e4 * 1e3 * base.c, rel=1e-4)  # c = F.u - U scales as force x length
    np.testing.assert_allclose(scaled.chi, base.chi, atol=1e-3)
    assert fraction_differing(scaled.chi_01, base.chi_01) == 0.0


def test_tiny_load_keeps_relative_precision():
    """At 1e-6 kN displacements are ~1e-8 of the positions; c must still match the exact
    solution (it scales as F^2) to well within the minimiser tolerance."""
    case = beam_case(16, 6, force=-1e-6, solver={"ftol": 1e-6})
    model = resolve_model(case)
    chi = np.full(model.lattice.n_particles, 0.6)
    k = model.bond_stiffness(chi)
    exact = NewtonEngine(model).solve(k)
    with LammpsEngine(model, ftol=1e-6) as lmp:
        eq = lmp.solve(k)
    c_exact = 0.5 * np.sum(k * exact.elongation**2)
    c_lammps = 0.5 * np.sum(k * eq.elongation**2)
    assert c_lammps == pytest.approx(c_exact, rel=1e-4)


@pytest.mark.slow
def test_island_cut_off_from_the_supports_floats_without_harm(rng):
    """An unloaded solid island inside void (held only by chi_min^2p k0 bonds) must not stop
    either engine, and both must agree on the loaded structure."""
    model = resolve_model(beam_case(20, 8, force=-0.5))
    x = model.lattice.positions
    chi = np.full(model.lattice.n_particles, 1.0)
    ring = (np.hypot(x[:, 0] - 5, x[:, 1] - 4.3) > 1.2) & (np.hypot(x[:, 0] - 5, x[:, 1] - 4.3) < 2.6)
    chi[ring] = 1e-3  # a void ring around an island centred at (5, 4.3)
    k = model.bond_stiffness(chi)
    with LammpsEngine(model, ftol=1e-6) as lmp:
        eq = lmp.solve(k)
    exact = NewtonEngine(model).solve(k)
    assert eq.residual <= 1e-6 * 0.5 and exact.residual <= 1e-6 * 0.5
    c = [float(np.sum(model.force * (e.positions - x)) - 0.5 * np.sum(k * e.elongation**2)) for e in (eq, exact)]
    # The ring (bonds of chi_min^2p k0 = 1e-10 kN/mm) admits more than one equilibrium: FIRE and
    # CG at any tolerance agree with each other but sit 8e-6 (relative c) from Newton's.
    assert c[0] == pytest.approx(c[1], rel=1e-4)
    assert np.all(np.isfinite(eq.positions))


def test_inverted_triangles_are_detected():
    model = resolve_model(beam_case(6, 3))
    lat = model.lattice
    chi = np.ones(lat.n_particles)
    assert len(inverted_solid_triangles(lat, chi, lat.positions)) == 0
    flipped = lat.positions.copy()
    i, j, k = lat.triangles[0]
    flipped[k] = flipped[i] + flipped[j] - flipped[k]  # mirror k through the side i-j
    assert signed_measures(flipped, lat.triangles[:1])[0] < 0
    assert 0 in inverted_solid_triangles(lat, chi, flipped)
    chi[k] = 1e-3  # a flipped void triangle is no error: void particles may fold freely
    assert 0 not in inverted_solid_triangles(lat, chi, flipped)


def test_triangles_follow_euler():
    from deto_lammps.mechanics.lattice import hexagonal_lattice

    for nelx, nely in ((3, 2), (7, 4), (30, 11)):
        lat = hexagonal_lattice(nelx, nely)
        assert len(lat.triangles) == lat.n_bonds - lat.n_particles + 1  # V - E + F = 1
        assert np.all(signed_measures(lat.positions, lat.triangles) > 0)


def test_case_defaults_need_only_supports_and_loads():
    case = case_from_dict({"supports": [{"select": "bottom-left", "fix": "xy"}, {"select": "bottom-right", "fix": "y"}],
                           "loads": [{"select": "top-middle", "force": [0, -1.0]}]})
    assert (case.geometry.nelx, case.geometry.nely, case.optimizer.f, case.material.k0) == (135, 45, 0.6, 100.0)
