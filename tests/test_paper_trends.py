"""The paper's qualitative results on small lattices, with the default LAMMPS engine."""

from pathlib import Path

import pytest

from deto_lammps.optim.run import optimize
from deto_lammps.optim.zero_one import fraction_differing
from deto_lammps.setup.case import load_case

CASES = Path(__file__).resolve().parents[1] / "cases"
QUIET = ["output.progress=false", "output.pictures=false"]


def run(case, *overrides):
    result = optimize(load_case(CASES / case, [*QUIET, *overrides]))
    assert result.error is None
    return result


def test_more_material_gives_a_stiffer_design():
    """Fig. 8: c falls as f grows."""
    c = [run("quick.toml", f"optimizer.f={f}").c for f in (0.5, 0.6, 0.7)]
    assert c[0] > c[1] > c[2]


@pytest.mark.slow
def test_a_wide_filter_costs_stiffness():
    """Fig. 10: c at rmin = 3D lies above c at rmin = 1.5D."""
    assert run("quick.toml", "optimizer.rmin=3.0").c > run("quick.toml", "optimizer.rmin=1.5").c


@pytest.mark.slow
@pytest.mark.parametrize("force,expect_differ", [(0.01, False), (3.0, True)])
def test_hinges_and_rollers_differ_only_under_large_load(force, expect_differ):
    """Sect. 4.5 on a 45 x 15 lattice: at a load small enough for linear theory the central-axis
    hinges carry no axial force and both designs coincide; at 3 kN (about the 10 kN of the
    135 x 45 beam, scaled by beam length) catenary action changes the hinged design."""
    common = ["geometry.nelx=45", "geometry.nely=15", f"loads.0.force=[0.0, {-force}]", "output.stress=false",
              "optimizer.max_iterations=600"]
    rollers = run("central_rollers.toml", *common)
    hinges = run("central_hinges.toml", *common)
    assert rollers.converged and hinges.converged
    differ = fraction_differing(rollers.chi_01, hinges.chi_01)
    if expect_differ:
        assert differ > 0.1
        assert hinges.c < rollers.c  # the hinges' horizontal reactions can only help
    else:
        assert differ < 0.01
        assert hinges.c == pytest.approx(rollers.c, rel=1e-3)
