"""A tiny load: the exact engines solve it (c scales as the load squared); on LAMMPS, whose FIRE
cannot reach a force tolerance below what double-precision positions resolve, it is refused at
once with the reason, before LAMMPS starts."""

from pathlib import Path

import numpy as np
import pytest

from deto_lammps.cli import main
from deto_lammps.optim.objective import complementary_energy
from deto_lammps.setup.case import CaseError, load_case
from deto_lammps.setup.problem import build_problem, resolve_model
from deto_lammps.solvers.exact import LinearEngine, NewtonEngine

QUICK = Path(__file__).resolve().parent.parent / "cases" / "quick.toml"


def load(kn: float, engine: str = "lammps") -> list[str]:
    return [f"loads.0.force=[0.0, {-kn!r}]", f"solver.engine={engine!r}"]


@pytest.mark.parametrize("kn", [1e-9, 1e-12])
def test_a_load_lammps_cannot_resolve_is_refused_at_once(tmp_path, capsys, kn):
    """1e-9 kN: ftol 3e-4 asks for |f| <= 3e-13 kN, under the 6.5e-13 kN that positions of ~30 mm
    resolve on k0 = 100 kN/mm (FIRE ran its 600,000 steps); 1e-12 kN is below the loads a case takes."""
    sets = [a for s in load(kn) for a in ("--set", s)]
    assert main(["run", str(QUICK), *sets, "--out", str(tmp_path / "run"), "--quiet"]) == 2
    err = capsys.readouterr().err
    if kn == 1e-9:
        assert "below what double-precision positions resolve" in err and "solver.engine = 'newton'" in err, err
        assert "at least 4.37e-09 kN" in err, err
    else:
        assert "loads[0].force" in err and "outside" in err, err
    assert not (tmp_path / "run" / "lammps.log").exists()


def test_a_load_lammps_resolves_is_not_refused():
    resolve_model(load_case(QUICK, load(1e-6)))


def test_the_exact_engines_solve_a_tiny_load_with_c_as_the_load_squared():
    for engine in (LinearEngine, NewtonEngine):
        c = {}
        for kn in (1e-9, 1e-6):
            case = load_case(QUICK, load(kn, engine.name))
            model = resolve_model(case)
            k = model.bond_stiffness(build_problem(case).initial_chi())
            eq = engine(model).solve(k)
            c[kn] = complementary_energy(model.force, eq.positions - model.lattice.positions,
                                         model.bond_energy(k, eq.elongation)) / kn**2
        assert c[1e-9] == pytest.approx(c[1e-6], rel=1e-6), (engine.name, c)
    with pytest.raises(CaseError, match="solver.engine"):
        resolve_model(load_case(QUICK, load(1e-9)))
